//! The scene's mirror symmetry: reflection across the goal's stem axis.
//!
//! The T is symmetric about its body y axis (bar and stem both span
//! x ∈ [−a, a]), so reflecting the whole scene across the line through the
//! goal's origin along the goal's body y axis maps the goal T onto itself.
//! With the goal at (256 mm, 256 mm, π/4) that line is the table's
//! anti-diagonal x + y = 512 mm, so the table maps onto itself, and
//! Insert-T's fixture (defined symmetric in the goal frame)
//! too. The physics is symmetric as well (the reference's centre of gravity
//! (0, 45) mm lies on the axis; friction is isotropic). A trajectory
//! reflected this way is therefore another valid trajectory of the same
//! task, ending at the same goal: a demonstration set can be doubled
//! without asking the expert for more (the policy's data augmentation,
//! `models/src/augment.rs`).
//!
//! Two imperfections, inherited from the reference: its walls form the
//! square [5, 506] mm, centred at 255.5 mm rather than 256, so a reflected
//! wall lies 1 mm from a real one (only episodes that push the block against
//! a wall notice); and its block reset square [100, 400] mm is centred at
//! 250 mm, so a reflected start can lie up to 12 mm outside it. The tests
//! below pin both.

use super::pose::Pose2;
use super::pusht::GOAL_POSE;

/// Direction of the mirror axis (the goal's body y axis), as (cos 2φ,
/// sin 2φ) of its angle φ = θ_goal + π/2: the reflection matrix is
/// `[[cos 2φ, sin 2φ], [sin 2φ, −cos 2φ]]`.
fn axis_cos_sin_2phi() -> (f64, f64) {
    let two_phi = 2.0 * GOAL_POSE.theta + core::f64::consts::PI;
    (two_phi.cos(), two_phi.sin())
}

/// A table-frame point reflected across the goal's stem axis, m.
pub fn mirror_point(p: [f64; 2]) -> [f64; 2] {
    let (c, s) = axis_cos_sin_2phi();
    let d = [p[0] - GOAL_POSE.x, p[1] - GOAL_POSE.y];
    [
        GOAL_POSE.x + c * d[0] + s * d[1],
        GOAL_POSE.y + s * d[0] - c * d[1],
    ]
}

/// A table-frame vector (velocity, displacement) reflected the same way.
pub fn mirror_vector(v: [f64; 2]) -> [f64; 2] {
    let (c, s) = axis_cos_sin_2phi();
    [c * v[0] + s * v[1], s * v[0] - c * v[1]]
}

/// The pose of the reflected T. Reflecting the block's shape gives a T
/// whose body frame is the reflected frame composed with the T's own
/// symmetry x → −x, a proper rotation by 2·θ_goal − θ: the goal maps to
/// itself, and θ stays continuous along a trajectory (no wrapping, as
/// [`Pose2`] keeps it).
pub fn mirror_pose(pose: &Pose2) -> Pose2 {
    let [x, y] = mirror_point(pose.xy());
    Pose2::new(x, y, 2.0 * GOAL_POSE.theta - pose.theta)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::task::insertt;
    use crate::task::pusht::{MM, RESET_BLOCK_RANGE, TABLE_SIZE, WALLS, corners8, coverage};
    use proptest::prelude::*;

    fn close(a: [f64; 2], b: [f64; 2], tol: f64) -> bool {
        (a[0] - b[0]).hypot(a[1] - b[1]) <= tol
    }

    #[test]
    fn the_goal_is_fixed() {
        let g = mirror_pose(&GOAL_POSE);
        assert!(close(g.xy(), GOAL_POSE.xy(), 1e-12));
        assert!((g.theta - GOAL_POSE.theta).abs() < 1e-12);
    }

    #[test]
    fn the_table_maps_onto_itself() {
        for c in [
            [0.0, 0.0],
            [TABLE_SIZE, 0.0],
            [0.0, TABLE_SIZE],
            [TABLE_SIZE; 2],
        ] {
            let m = mirror_point(c);
            assert!(
                m.iter().all(|v| (-1e-12..=TABLE_SIZE + 1e-12).contains(v)),
                "{c:?} -> {m:?}"
            );
        }
        // The reference's block reset square [100, 400] mm is centred at
        // 250 mm, not 256: it maps 12 mm off itself (a reflected start may
        // lie just outside the reset distribution, never off the table).
        let [lo, hi] = RESET_BLOCK_RANGE;
        let m = mirror_point([lo, lo]);
        assert!(close(m, [512.0 * MM - lo, 512.0 * MM - lo], 1e-12));
        assert!((m[0] - hi - 12.0 * MM).abs() < 1e-12);
    }

    #[test]
    fn every_wall_maps_to_within_1_mm_of_a_wall() {
        for w in WALLS {
            let m = [mirror_point(w[0]), mirror_point(w[1])];
            let matched = WALLS.iter().any(|o| {
                (close(m[0], o[0], 1.5 * MM) && close(m[1], o[1], 1.5 * MM))
                    || (close(m[0], o[1], 1.5 * MM) && close(m[1], o[0], 1.5 * MM))
            });
            assert!(matched, "wall {w:?} mirrors to {m:?}");
        }
    }

    #[test]
    fn the_insert_t_fixture_maps_onto_itself() {
        let parts = insertt::fixture_quads();
        for quad in parts {
            for c in quad {
                let m = mirror_point(c);
                let hit = parts.iter().any(|q| q.iter().any(|o| close(*o, m, 1e-9)));
                assert!(
                    hit,
                    "fixture corner {c:?} mirrors to {m:?}, no corner there"
                );
            }
        }
    }

    proptest! {
        #[test]
        fn it_is_an_involution(x in 0.0..0.512f64, y in 0.0..0.512f64, th in -7.0..7.0f64) {
            let p = Pose2::new(x, y, th);
            let back = mirror_pose(&mirror_pose(&p));
            prop_assert!(close(back.xy(), p.xy(), 1e-12));
            prop_assert!((back.theta - p.theta).abs() < 1e-12);
        }

        #[test]
        fn the_reflected_pose_is_the_reflected_shape(
            x in 0.1..0.4f64, y in 0.1..0.4f64, th in -7.0..7.0f64,
        ) {
            // The same set of corners, the same coverage (the goal is
            // symmetric) and Insert-T overlap. (The 9 observation keypoints
            // are not symmetric — farthest-point samples — so a reflected
            // state's observation is computed from its pose, never by
            // reflecting keypoints.)
            let p = Pose2::new(x, y, th);
            let m = mirror_pose(&p);
            let have = corners8(&m);
            for c in corners8(&p) {
                let r = mirror_point(c);
                prop_assert!(have.iter().any(|h| close(*h, r, 1e-9)), "{r:?} not a corner of {m:?}");
            }
            prop_assert!((coverage(&m) - coverage(&p)).abs() < 1e-9);
            prop_assert!((insertt::overlap_area(&m) - insertt::overlap_area(&p)).abs() < 1e-12);
        }

        #[test]
        fn vectors_reflect_like_differences_of_points(
            a in prop::array::uniform2(0.0..0.5f64), b in prop::array::uniform2(0.0..0.5f64),
        ) {
            let d = mirror_vector([b[0] - a[0], b[1] - a[1]]);
            let (ma, mb) = (mirror_point(a), mirror_point(b));
            prop_assert!(close(d, [mb[0] - ma[0], mb[1] - ma[1]], 1e-12));
        }
    }
}
