//! Push primitives: scripted proposals that MPPI's Gaussian noise cannot
//! find on its own.
//!
//! Getting the block somewhere usually means first taking the pusher
//! *around* the block to the face opposite the way it must move, then
//! pushing. A smooth perturbation of the current plan almost never
//! contains such a detour, so MPPI stalls with the pusher on the wrong side
//! (the oracle split in docs/results.md: with perfect dynamics MPPI reached
//! R in 3 of 10 episodes). The expert (`sim-harness/src/expert/`) solves it
//! by sampling *contacts* instead of motions; this module does the same for
//! MPPI: each primitive is a contact point on one of the T's eight faces, a
//! push direction within ±[`MAX_PUSH_ANGLE_DEG`] of the face's inward
//! normal and a push speed, turned into H pusher targets: travel (straight
//! when that stays clear of the block, otherwise out to a circle around the
//! block, along it, and in), then the push. The rollouts on the learned
//! model score them like any other sample; the planner adopts the best one
//! only when it beats every perturbed plan (`planner.rs`), and refines it
//! from there, so a primitive never overrides a better plan.
//!
//! Everything is fixed-size and on the stack: generating `P × H` targets
//! allocates nothing.

use ndap_rt::task::Pose2;
use ndap_rt::task::pusht::{PUSHER_RADIUS, distance_to_block};

use super::noise::Gaussian;

/// Largest angle between a primitive's push and its face's inward normal:
/// an angled push slides along the face and also turns the block.
pub const MAX_PUSH_ANGLE_DEG: f32 = 30.0;

/// Gap between the pusher's disk and the face at the push's start, mm.
const STANDOFF_GAP_MM: f32 = 6.0;

/// The pusher disk's radius, mm.
const PUSHER_RADIUS_MM: f32 = PUSHER_RADIUS as f32 * 1e3;

/// The detour circle's radius around the T's centre of gravity, mm: the
/// farthest vertex (the stem's end corners, 76.5 mm away), the pusher's
/// radius and a 10 mm margin.
const DETOUR_RADIUS_MM: f32 = 76.5 + PUSHER_RADIUS_MM + 10.0;

/// The circle's centre: the point the cost's "behind" test aims through.
const CENTRE_MM: [f32; 2] = super::cost::BLOCK_CENTRE_MM;

/// A straight travel is taken when every point of it keeps this gap
/// between the pusher's disk and the block, mm.
const STRAIGHT_CLEARANCE_MM: f32 = 3.0;

/// Push speeds drawn per primitive, mm per planner step.
const PUSH_STEP_MM: (f32, f32) = (6.0, 20.0);

/// The T's eight faces in its body frame (mm): start, end and outward
/// normal (`ndap_rt::task::pusht::{BAR, STEM}`).
const FACES: [([f32; 2], [f32; 2], [f32; 2]); 8] = [
    ([-60.0, 0.0], [60.0, 0.0], [0.0, -1.0]),     // bar, bottom
    ([60.0, 0.0], [60.0, 30.0], [1.0, 0.0]),      // bar, right end
    ([60.0, 30.0], [15.0, 30.0], [0.0, 1.0]),     // bar, top right
    ([15.0, 30.0], [15.0, 120.0], [1.0, 0.0]),    // stem, right
    ([15.0, 120.0], [-15.0, 120.0], [0.0, 1.0]),  // stem, end
    ([-15.0, 120.0], [-15.0, 30.0], [-1.0, 0.0]), // stem, left
    ([-15.0, 30.0], [-60.0, 30.0], [0.0, 1.0]),   // bar, top left
    ([-60.0, 30.0], [-60.0, 0.0], [-1.0, 0.0]),   // bar, left end
];

/// Total length of [`FACES`], mm.
const PERIMETER_MM: f32 = 120.0 + 30.0 + 45.0 + 90.0 + 30.0 + 90.0 + 45.0 + 30.0;

#[inline]
fn rot(v: [f32; 2], c: f32, s: f32) -> [f32; 2] {
    [c * v[0] - s * v[1], s * v[0] + c * v[1]]
}

#[inline]
fn add(a: [f32; 2], b: [f32; 2]) -> [f32; 2] {
    [a[0] + b[0], a[1] + b[1]]
}

#[inline]
fn sub(a: [f32; 2], b: [f32; 2]) -> [f32; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

#[inline]
fn scale(a: [f32; 2], k: f32) -> [f32; 2] {
    [a[0] * k, a[1] * k]
}

#[inline]
fn len(a: [f32; 2]) -> f32 {
    a[0].hypot(a[1])
}

/// One primitive in the world frame: where its push starts and goes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Primitive {
    /// The pusher's centre at the push's start, mm.
    pub start: [f32; 2],
    /// Unit push direction.
    pub dir: [f32; 2],
    /// Push speed, mm per planner step.
    pub push_step: f32,
}

impl Primitive {
    /// The primitive at the point `u ∈ [0, 1)` of the perimeter, pushing at
    /// `angle` (rad) from the inward normal, for the block at
    /// `block = [x mm, y mm, θ rad]`.
    pub fn at(block: [f32; 3], u: f32, angle: f32, push_step: f32) -> Self {
        let mut along = u.rem_euclid(1.0) * PERIMETER_MM;
        let mut face = FACES[FACES.len() - 1];
        for f in FACES {
            let l = len(sub(f.1, f.0));
            if along <= l {
                face = f;
                break;
            }
            along -= l;
        }
        let (a, b, n) = face;
        let l = len(sub(b, a));
        let t = (along / l).clamp(0.0, 1.0);
        let contact = add(a, scale(sub(b, a), t));
        let start_body = add(contact, scale(n, PUSHER_RADIUS_MM + STANDOFF_GAP_MM));
        let (ca, sa) = (angle.cos(), angle.sin());
        let dir_body = rot([-n[0], -n[1]], ca, sa);
        let (c, s) = (block[2].cos(), block[2].sin());
        Self {
            start: add([block[0], block[1]], rot(start_body, c, s)),
            dir: rot(dir_body, c, s),
            push_step,
        }
    }

    /// Writes the pusher targets of this primitive, one per planner step,
    /// from the pusher at `pusher` (mm): the travel at `travel_step` mm per
    /// step, then the push. `out.len()` is the horizon.
    pub fn targets(
        &self,
        block: [f32; 3],
        pusher: [f32; 2],
        travel_step: f32,
        out: &mut [[f32; 2]],
    ) {
        let route = Route::plan(block, pusher, self.start);
        let travel = route.length();
        for (i, slot) in out.iter_mut().enumerate() {
            let s = (i + 1) as f32 * travel_step;
            *slot = if s <= travel {
                route.point_at(s)
            } else {
                // Steps are timed from the end of the travel, at push speed.
                let steps_pushing = (i + 1) as f32 - travel / travel_step;
                add(self.start, scale(self.dir, steps_pushing * self.push_step))
            };
        }
    }
}

/// The travel to a push's start: straight, or out to the detour circle,
/// along it the shorter way, and in.
#[derive(Debug, Clone, Copy)]
struct Route {
    from: [f32; 2],
    to: [f32; 2],
    detour: Option<Detour>,
}

#[derive(Debug, Clone, Copy)]
struct Detour {
    centre: [f32; 2],
    /// Where the travel meets the circle and leaves it.
    enter: [f32; 2],
    leave: [f32; 2],
    angle0: f32,
    /// Signed angle swept along the circle, rad.
    sweep: f32,
}

impl Route {
    fn plan(block: [f32; 3], from: [f32; 2], to: [f32; 2]) -> Self {
        let pose = Pose2::new(
            f64::from(block[0]) * 1e-3,
            f64::from(block[1]) * 1e-3,
            f64::from(block[2]),
        );
        let clear = |p: [f32; 2]| {
            let d = distance_to_block(&pose, [f64::from(p[0]) * 1e-3, f64::from(p[1]) * 1e-3]);
            d * 1e3 >= PUSHER_RADIUS * 1e3 + f64::from(STRAIGHT_CLEARANCE_MM)
        };
        const CHECKS: usize = 12;
        let straight_clear =
            (1..CHECKS).all(|i| clear(add(from, scale(sub(to, from), i as f32 / CHECKS as f32))));
        if straight_clear {
            return Self {
                from,
                to,
                detour: None,
            };
        }
        let (c, s) = (block[2].cos(), block[2].sin());
        let centre = add([block[0], block[1]], rot(CENTRE_MM, c, s));
        let on_circle = |p: [f32; 2]| {
            let d = sub(p, centre);
            let l = len(d).max(1e-3);
            add(centre, scale(d, DETOUR_RADIUS_MM / l))
        };
        let (enter, leave) = (on_circle(from), on_circle(to));
        let a0 = (enter[1] - centre[1]).atan2(enter[0] - centre[0]);
        let a1 = (leave[1] - centre[1]).atan2(leave[0] - centre[0]);
        let mut sweep = a1 - a0;
        if sweep > std::f32::consts::PI {
            sweep -= std::f32::consts::TAU;
        } else if sweep < -std::f32::consts::PI {
            sweep += std::f32::consts::TAU;
        }
        Self {
            from,
            to,
            detour: Some(Detour {
                centre,
                enter,
                leave,
                angle0: a0,
                sweep,
            }),
        }
    }

    fn length(&self) -> f32 {
        match self.detour {
            None => len(sub(self.to, self.from)),
            Some(d) => {
                len(sub(d.enter, self.from))
                    + d.sweep.abs() * DETOUR_RADIUS_MM
                    + len(sub(self.to, d.leave))
            }
        }
    }

    fn point_at(&self, s: f32) -> [f32; 2] {
        let lerp = |a: [f32; 2], b: [f32; 2], s: f32| {
            let l = len(sub(b, a));
            if l < 1e-6 {
                b
            } else {
                add(a, scale(sub(b, a), (s / l).min(1.0)))
            }
        };
        match self.detour {
            None => lerp(self.from, self.to, s),
            Some(d) => {
                let out = len(sub(d.enter, self.from));
                if s <= out {
                    return lerp(self.from, d.enter, s);
                }
                let arc = d.sweep.abs() * DETOUR_RADIUS_MM;
                if s <= out + arc {
                    let a = d.angle0 + d.sweep.signum() * (s - out) / DETOUR_RADIUS_MM;
                    return add(
                        d.centre,
                        [DETOUR_RADIUS_MM * a.cos(), DETOUR_RADIUS_MM * a.sin()],
                    );
                }
                lerp(d.leave, self.to, s - out - arc)
            }
        }
    }
}

/// Draws primitive `i` of `count` for one iteration: contacts spread evenly
/// over the perimeter with a random offset shared by the iteration, and a
/// random angle and push speed each.
pub fn draw(block: [f32; 3], i: usize, count: usize, offset: f32, g: &mut Gaussian) -> Primitive {
    let u = offset + i as f32 / count.max(1) as f32;
    let max = MAX_PUSH_ANGLE_DEG.to_radians();
    let angle = (0.5 * max * g.sample()).clamp(-max, max);
    let (lo, hi) = PUSH_STEP_MM;
    let push_step = (0.5 * (lo + hi) + 0.25 * (hi - lo) * g.sample()).clamp(lo, hi);
    Primitive::at(block, u, angle, push_step)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn block_at(p: [f32; 2]) -> Pose2 {
        Pose2::new(f64::from(p[0]) * 1e-3, f64::from(p[1]) * 1e-3, 0.0)
    }

    #[test]
    fn a_primitive_starts_off_its_face_and_pushes_into_it() {
        let block = [250.0, 250.0, 0.0];
        // u = 0.5/PERIMETER·60: the middle of the bar's bottom face.
        let p = Primitive::at(block, 60.0 / PERIMETER_MM, 0.0, 10.0);
        assert!((p.start[0] - 250.0).abs() < 1e-3);
        assert!((p.start[1] - (250.0 - 21.0)).abs() < 1e-3, "{:?}", p.start);
        assert!(
            (p.dir[1] - 1.0).abs() < 1e-6,
            "pushes up into the bar: {:?}",
            p.dir
        );
        // The start is clear of the block by the standoff gap.
        let d = distance_to_block(&block_at([250.0, 250.0]), [0.25, 0.229]) * 1e3;
        assert!((d - 21.0).abs() < 1e-3, "{d}");
    }

    #[test]
    fn a_travel_from_the_far_side_goes_around_the_block_never_through_it() {
        let block = [250.0, 250.0, 0.3];
        let pose = Pose2::new(0.25, 0.25, 0.3);
        // The pusher above the stem's end, the push from under the bar.
        let pusher = [220.0, 420.0];
        let p = Primitive::at(block, 60.0 / PERIMETER_MM, 0.0, 10.0);
        let mut out = [[0.0f32; 2]; 40];
        p.targets(block, pusher, 10.0, &mut out);
        let route = Route::plan(block, pusher, p.start);
        assert!(route.detour.is_some(), "the straight line crosses the T");
        let travel_steps = (route.length() / 10.0) as usize;
        for (i, t) in out[..travel_steps].iter().enumerate() {
            let gap = distance_to_block(&pose, [f64::from(t[0]) * 1e-3, f64::from(t[1]) * 1e-3])
                * 1e3
                - 15.0;
            assert!(
                gap > 2.0,
                "step {i}: the pusher disk {gap} mm from the block"
            );
        }
        // Consecutive targets never jump by more than the travel step.
        let mut prev = pusher;
        for t in &out[..travel_steps] {
            assert!(len(sub(*t, prev)) <= 10.0 + 1e-3);
            prev = *t;
        }
        // After the travel, the targets move along the push direction.
        let last = out[39];
        let along = (last[0] - p.start[0]) * p.dir[0] + (last[1] - p.start[1]) * p.dir[1];
        assert!(along > 0.0, "{along}");
    }

    #[test]
    fn a_clear_travel_is_straight() {
        let block = [250.0, 250.0, 0.0];
        let p = Primitive::at(block, 60.0 / PERIMETER_MM, 0.0, 10.0);
        let route = Route::plan(block, [250.0, 150.0], p.start);
        assert!(route.detour.is_none());
        assert!((route.length() - 79.0).abs() < 1e-3, "{}", route.length());
    }

    #[test]
    fn drawn_primitives_cover_every_face() {
        let mut g = Gaussian::new(3);
        let block = [250.0, 250.0, 0.0];
        let mut normals_seen = [false; 4];
        for i in 0..16 {
            let p = draw(block, i, 16, 0.01, &mut g);
            let k = if p.dir[1] > 0.7 {
                0
            } else if p.dir[1] < -0.7 {
                1
            } else if p.dir[0] > 0.7 {
                2
            } else {
                3
            };
            normals_seen[k] = true;
            assert!((len(p.dir) - 1.0).abs() < 1e-5);
            assert!((PUSH_STEP_MM.0..=PUSH_STEP_MM.1).contains(&p.push_step));
        }
        assert_eq!(normals_seen, [true; 4], "pushes up, down, right and left");
    }
}
