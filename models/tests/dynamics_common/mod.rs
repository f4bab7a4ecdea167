//! Test-only planar physics and data collection, shared by the dynamics and
//! MPPI tests (`#[path]`-included; not a test target of its own).
//!
//! The physics is geometric and quasi-static, like the reference Push-T:
//! the pusher (a 15 mm disk) moves 90 % of the way to its target per tick
//! (the servo's lag), in 2 mm sub-steps; whenever it overlaps the T, the
//! block is moved out of it by the smallest motion of a free rigid body
//! (position-based dynamics: the correction is split between translation
//! and rotation about the centre of mass by the inverse mass and inverse
//! inertia). Off-centre pushes therefore turn the block, central pushes
//! slide it, and nothing moves without contact. There are no walls.

#![allow(dead_code)]

use ndap_models::data::{SetMeta, Trajectory, TrajectorySet};
use ndap_models::interaction::{RandomPusher, RandomPusherOptions};
use ndap_models::obs::TaskState;
use ndap_models::planner::{ActionChunk, PlanInput, Planner};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub const PUSHER_R: f32 = 15.0;
/// The T's centre of mass in the body frame, mm.
const COM: [f32; 2] = [0.0, 40.714];
/// Inertia / mass about the centre of mass, mm².
const GYRATION2: f32 = 1931.5;
const RECTS: [[f32; 4]; 2] = [[-60.0, 60.0, 0.0, 30.0], [-15.0, 15.0, 30.0, 120.0]];

fn rot(c: f32, s: f32, v: [f32; 2]) -> [f32; 2] {
    [c * v[0] - s * v[1], s * v[0] + c * v[1]]
}

/// Closest point of the T to a body-frame point, and the distance (0 inside).
fn closest_on_t(q: [f32; 2]) -> ([f32; 2], f32) {
    let mut best = ([0.0, 0.0], f32::INFINITY);
    for r in RECTS {
        let c = [q[0].clamp(r[0], r[1]), q[1].clamp(r[2], r[3])];
        let d = (q[0] - c[0]).hypot(q[1] - c[1]);
        if d < best.1 {
            best = (c, d);
        }
    }
    best
}

/// Gap between the pusher's edge and the T, mm (≤ 0 in contact).
pub fn gap_mm(s: &[f32; 5]) -> f32 {
    let (sn, c) = s[2].sin_cos();
    let d = [s[3] - s[0], s[4] - s[1]];
    let q = [c * d[0] + sn * d[1], -sn * d[0] + c * d[1]];
    closest_on_t(q).1 - PUSHER_R
}

/// Pushes the block out of the pusher at `p`, if they overlap.
fn resolve(b: &mut [f32; 3], p: [f32; 2]) {
    for _ in 0..3 {
        let (sn, c) = b[2].sin_cos();
        let d = [p[0] - b[0], p[1] - b[1]];
        let q = [c * d[0] + sn * d[1], -sn * d[0] + c * d[1]];
        let (cl, dist) = closest_on_t(q);
        if !(1e-4..PUSHER_R).contains(&dist) {
            return;
        }
        let pen = PUSHER_R - dist;
        // Normal from the block toward the pusher, table frame.
        let n = rot(c, sn, [(q[0] - cl[0]) / dist, (q[1] - cl[1]) / dist]);
        let com_l = COM;
        let r = rot(c, sn, [cl[0] - com_l[0], cl[1] - com_l[1]]);
        let rxn = r[0] * n[1] - r[1] * n[0];
        let lambda = pen / (1.0 + rxn * rxn / GYRATION2);
        let com = rot(c, sn, com_l);
        let com_w = [b[0] + com[0] - n[0] * lambda, b[1] + com[1] - n[1] * lambda];
        b[2] -= rxn * lambda / GYRATION2;
        let (sn2, c2) = b[2].sin_cos();
        let com2 = rot(c2, sn2, com_l);
        b[0] = com_w[0] - com2[0];
        b[1] = com_w[1] - com2[1];
    }
}

/// One 10 Hz tick of the toy physics.
pub fn toy_step(s: &[f32; 5], a: &[f32; 2]) -> [f32; 5] {
    let mut b = [s[0], s[1], s[2]];
    let p0 = [s[3], s[4]];
    let p1 = [p0[0] + 0.9 * (a[0] - p0[0]), p0[1] + 0.9 * (a[1] - p0[1])];
    let len = (p1[0] - p0[0]).hypot(p1[1] - p0[1]);
    let n = ((len / 2.0).ceil() as usize).max(1);
    for i in 1..=n {
        let f = i as f32 / n as f32;
        resolve(
            &mut b,
            [p0[0] + f * (p1[0] - p0[0]), p0[1] + f * (p1[1] - p0[1])],
        );
    }
    [b[0], b[1], b[2], p1[0], p1[1]]
}

/// A reference-like initial state: block in [100, 400]², any angle, the
/// pusher in [50, 450]² and not overlapping the block.
pub fn initial_state(rng: &mut ChaCha8Rng) -> [f32; 5] {
    loop {
        let s = [
            rng.random_range(100.0..400.0),
            rng.random_range(100.0..400.0),
            rng.random_range(-std::f32::consts::PI..std::f32::consts::PI),
            rng.random_range(50.0..450.0),
            rng.random_range(50.0..450.0),
        ];
        if gap_mm(&s) > 5.0 {
            return s;
        }
    }
}

/// Random-interaction episodes on the toy physics, driven through the
/// pusher's `Planner` interface exactly as the collector drives it.
pub fn collect(seed: u64, episodes: usize, steps: usize) -> TrajectorySet {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut pusher = RandomPusher::new(RandomPusherOptions::default(), seed ^ 0x5eed);
    let mut eps = Vec::with_capacity(episodes);
    for e in 0..episodes {
        pusher.reset();
        let mut s = initial_state(&mut rng);
        let mut states = vec![s];
        let mut actions = Vec::with_capacity(steps);
        let mut chunk = ActionChunk::default();
        for tick in 0..steps {
            let input = PlanInput {
                state: TaskState::from_row(&s),
                tick: tick as u64,
            };
            pusher.step(&input, &mut chunk).expect("finite state");
            let t = chunk.targets()[0];
            let a = [(t[0] * 1e3) as f32, (t[1] * 1e3) as f32];
            s = toy_step(&s, &a);
            actions.push(a);
            states.push(s);
        }
        eps.push(Trajectory {
            states,
            actions,
            success: false,
            max_coverage: 0.0,
            seed: seed + e as u64,
        });
    }
    TrajectorySet {
        meta: SetMeta {
            kind: "interactions".into(),
            task: "push-t".into(),
            reset: "toy".into(),
            seed,
            planner_rate_hz: 10,
            profile: "toy-physics".into(),
            collector_success_rate: 0.0,
            attempted_episodes: episodes as u32,
            command: "models/tests/dynamics_common".into(),
            dart_noise_mm: 0.0,
        },
        episodes: eps,
    }
}
