//! The Push-T task: T-block geometry, goal, table and walls, keypoints, and
//! exact goal coverage.
//!
//! Source of every number: the reference environments, huggingface
//! gym-pusht 0.1.8 `gym_pusht/envs/pusht.py` (PyPI `gym-pusht`) and
//! real-stanford/diffusion_policy `diffusion_policy/env/pusht/pusht_env.py`,
//! which agree on all of them. They work in pixels; here 1 px = 1 mm.
//!
//! # Body frame and which point the pose refers to
//! The block's body frame is the reference's: the bar spans x ∈ [−60, 60] mm,
//! y ∈ [0, 30] mm and the stem x ∈ [−15, 15] mm, y ∈ [30, 120] mm. A
//! [`Pose2`] of the block is the pose of this frame's **origin** (the middle
//! of the bar's outer edge), exactly what the reference reports as
//! `block.position` / `block.angle` (pymunk's position getter returns the
//! body origin, not the centre of gravity). So our poses compare 1:1 with
//! gym-pusht's `info["block_pose"]` (after the mm → m scaling).
//!
//! The reference sets the block's centre of gravity to (0, 45) mm, the mean
//! of the two rectangles' centroids, which is not the true area centroid
//! (0, 40.71) mm; see [`REFERENCE_COG`] and [`TRUE_COM`]. That only changes
//! how the block responds to pushes (physics), never the geometry here.

use super::polygon::{ConvexPoly, quad_intersection_area};
use super::pose::Pose2;
use core::f64::consts::FRAC_PI_4;

/// Millimetres → metres (the reference's pixels are millimetres).
pub const MM: f64 = 1e-3;

/// Side of the square table (the reference's 512 px window), m.
pub const TABLE_SIZE: f64 = 512.0 * MM;

/// The goal pose of the block: (256 mm, 256 mm, π/4).
pub const GOAL_POSE: Pose2 = Pose2::new(256.0 * MM, 256.0 * MM, FRAC_PI_4);

/// Success threshold on coverage (Diffusion Policy's metric: success when
/// coverage is strictly greater than this).
pub const SUCCESS_COVERAGE: f64 = 0.95;

/// Radius of the pusher disk (the reference's agent circle), m.
pub const PUSHER_RADIUS: f64 = 15.0 * MM;

/// Mass of the block. The reference uses mass 1 in its own units; under its
/// quasi-static contact model only the ratio inertia / mass matters, so ndap
/// uses 1 kg and scales the inertia from mm² to m².
pub const BLOCK_MASS: f64 = 1.0;

/// An axis-aligned rectangle in a body frame, m.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rect {
    /// Minimum x, m.
    pub x_min: f64,
    /// Maximum x, m.
    pub x_max: f64,
    /// Minimum y, m.
    pub y_min: f64,
    /// Maximum y, m.
    pub y_max: f64,
}

impl Rect {
    /// Width along x, m.
    pub const fn width(&self) -> f64 {
        self.x_max - self.x_min
    }

    /// Height along y, m.
    pub const fn height(&self) -> f64 {
        self.y_max - self.y_min
    }

    /// Area, m².
    pub const fn area(&self) -> f64 {
        self.width() * self.height()
    }

    /// Centroid in the body frame, m.
    pub const fn centroid(&self) -> [f64; 2] {
        [
            0.5 * (self.x_min + self.x_max),
            0.5 * (self.y_min + self.y_max),
        ]
    }

    /// Corners in the body frame, counter-clockwise, starting at
    /// (x_min, y_min): the order pymunk reports for the reference's polygons.
    pub const fn corners(&self) -> [[f64; 2]; 4] {
        [
            [self.x_min, self.y_min],
            [self.x_max, self.y_min],
            [self.x_max, self.y_max],
            [self.x_min, self.y_max],
        ]
    }

    /// Corners mapped to the table frame by `pose` (still counter-clockwise:
    /// a rotation preserves orientation).
    pub fn corners_at(&self, pose: &Pose2) -> [[f64; 2]; 4] {
        self.corners().map(|c| pose.transform_point(c))
    }

    /// Distance from a body-frame point to the rectangle (0 inside), m.
    pub fn distance_to(&self, p: [f64; 2]) -> f64 {
        let dx = (self.x_min - p[0]).max(0.0).max(p[0] - self.x_max);
        let dy = (self.y_min - p[1]).max(0.0).max(p[1] - self.y_max);
        dx.hypot(dy)
    }
}

/// The T's bar: x ∈ [−60, 60] mm, y ∈ [0, 30] mm (reference `vertices1`).
pub const BAR: Rect = Rect {
    x_min: -60.0 * MM,
    x_max: 60.0 * MM,
    y_min: 0.0,
    y_max: 30.0 * MM,
};

/// The T's stem: x ∈ [−15, 15] mm, y ∈ [30, 120] mm (reference `vertices2`).
pub const STEM: Rect = Rect {
    x_min: -15.0 * MM,
    x_max: 15.0 * MM,
    y_min: 30.0 * MM,
    y_max: 120.0 * MM,
};

/// The block as the union of two interior-disjoint rectangles, in the
/// reference's shape order (bar, then stem).
pub const BLOCK_PARTS: [Rect; 2] = [BAR, STEM];

/// Area of the T, m² (6300 mm²).
pub const BLOCK_AREA: f64 = BAR.area() + STEM.area();

/// The reference's centre of gravity, (0, 45) mm: the *mean of the two
/// rectangles' centroids*, not the area-weighted centroid.
pub const REFERENCE_COG: [f64; 2] = [0.0, 45.0 * MM];

/// The true centre of mass of a uniform T, (0, 40.714…) mm.
pub const TRUE_COM: [f64; 2] = [
    0.0,
    (BAR.area() * BAR.centroid()[1] + STEM.area() * STEM.centroid()[1]) / BLOCK_AREA,
];

/// Moment of inertia of a uniform rectangle of mass `m` about `point`.
const fn rect_inertia_about(r: &Rect, m: f64, point: [f64; 2]) -> f64 {
    let c = r.centroid();
    let (dx, dy) = (c[0] - point[0], c[1] - point[1]);
    m * ((r.width() * r.width() + r.height() * r.height()) / 12.0 + dx * dx + dy * dy)
}

/// The reference's moment of inertia, kg·m²: pymunk's
/// `moment_for_poly(mass, vertices1)` (the bar, mass 1, about the body
/// origin) added **twice**, because the reference passes `vertices1` for
/// both shapes. 2 × 1500 mm² = 0.003 kg·m², used about [`REFERENCE_COG`].
pub const REFERENCE_INERTIA: f64 = 2.0 * rect_inertia_about(&BAR, BLOCK_MASS, [0.0, 0.0]);

/// The true moment of inertia of a uniform T of mass [`BLOCK_MASS`] about
/// [`TRUE_COM`], kg·m² (≈ 1931.5 mm²·kg).
pub const TRUE_INERTIA: f64 =
    rect_inertia_about(&BAR, BLOCK_MASS * BAR.area() / BLOCK_AREA, TRUE_COM)
        + rect_inertia_about(&STEM, BLOCK_MASS * STEM.area() / BLOCK_AREA, TRUE_COM);

/// Radius of the reference's static wall segments, m.
pub const WALL_RADIUS: f64 = 2.0 * MM;

/// The reference's four static walls: segments (endpoints in the table
/// frame, m) with radius [`WALL_RADIUS`], in the reference's order. Their
/// inner faces are at 7 mm and 504 mm.
pub const WALLS: [[[f64; 2]; 2]; 4] = [
    [[5.0 * MM, 506.0 * MM], [5.0 * MM, 5.0 * MM]],
    [[5.0 * MM, 5.0 * MM], [506.0 * MM, 5.0 * MM]],
    [[506.0 * MM, 5.0 * MM], [506.0 * MM, 506.0 * MM]],
    [[5.0 * MM, 506.0 * MM], [506.0 * MM, 506.0 * MM]],
];

/// The reference's reset range for the pusher position (each axis,
/// `randint(50, 450)`), m.
pub const RESET_PUSHER_RANGE: [f64; 2] = [50.0 * MM, 450.0 * MM];

/// The reference's reset range for the block position (each axis,
/// `randint(100, 400)`), m. The reference draws the angle uniformly in
/// [−π, π).
pub const RESET_BLOCK_RANGE: [f64; 2] = [100.0 * MM, 400.0 * MM];

/// Diffusion Policy's 9 low-dim Push-T block keypoints in the block's body
/// frame, **mm**.
///
/// diffusion_policy (`env/pusht/pymunk_keypoint_manager.py`,
/// `PymunkKeypointManager.create_from_pusht_env(env, n_block_kps=9, seed=0)`)
/// does not hard-code these: at start-up it renders the block at
/// (256, 300, 0), takes the non-white pixels (the T plus its 2 px drawn
/// outline), runs farthest-point sampling from `default_rng(0).choice(N)`
/// and adds `uniform(0, 1)` jitter. The values below are that procedure's
/// output, recomputed by `sim-harness/fidelity/keypoints9.py` with
/// gym-pusht 0.1.8's renderer (pygame 2.6.1, 7507 mask pixels). The
/// outline is why some points sit up to ~3 mm outside the T.
pub const KEYPOINTS9_LOCAL_MM: [[f64; 2]; 9] = [
    [9.269786713763871, 90.04097352393619],
    [-60.983472364471474, -1.1867297607997276],
    [60.91275557727772, -1.3933642242328201],
    [-0.2705034390160016, 25.54362499146542],
    [-14.064927576212233, 122.81585355412153],
    [39.002738500170146, 32.857404276587566],
    [-39.966414424694534, 32.729655446429945],
    [-16.82434437939744, 62.86317892234989],
    [23.54146122024909, -1.7002881094626152],
];

/// Diffusion Policy's 9 block keypoints (see [`KEYPOINTS9_LOCAL_MM`]) at
/// `pose`, in the table frame, m. Like the reference
/// (`get_keypoints_global`), the local points are transformed by the body
/// origin pose.
pub fn keypoints9(pose: &Pose2) -> [[f64; 2]; 9] {
    KEYPOINTS9_LOCAL_MM.map(|k| pose.transform_point([k[0] * MM, k[1] * MM]))
}

/// gym-pusht's 8 keypoints (`obs_type="environment_state_agent_pos"`): the
/// polygon corners at `pose`, table frame, m, in the order pymunk reports
/// them: bar (−60,0), (60,0), (60,30), (−60,30), then stem (−15,30), (15,30),
/// (15,120), (−15,120) mm. (gym-pusht's docstring diagram numbers them
/// differently; this is the order its code actually returns.)
pub fn corners8(pose: &Pose2) -> [[f64; 2]; 8] {
    let b = BAR.corners_at(pose);
    let s = STEM.corners_at(pose);
    [b[0], b[1], b[2], b[3], s[0], s[1], s[2], s[3]]
}

/// Area of (T at `a`) ∩ (T at `b`), m², exact up to rounding.
///
/// Each T is the union of two interior-disjoint rectangles, so the
/// intersection is the disjoint union of the four rectangle-pair
/// intersections; each of those is a convex polygon computed by clipping one
/// quad by the other.
pub fn intersection_area(a: &Pose2, b: &Pose2) -> f64 {
    let qa = [BAR.corners_at(a), STEM.corners_at(a)];
    let qb = [BAR.corners_at(b), STEM.corners_at(b)];
    let mut area = 0.0;
    for pa in &qa {
        for pb in &qb {
            area += quad_intersection_area(pa, pb);
        }
    }
    area
}

/// Coverage of a goal T by a block T: area(goal ∩ block) / area(goal), in
/// [0, 1]. Symmetric in its arguments, since both Ts have the same area.
pub fn coverage_between(goal: &Pose2, block: &Pose2) -> f64 {
    (intersection_area(goal, block) / BLOCK_AREA).clamp(0.0, 1.0)
}

/// Coverage of [`GOAL_POSE`] by the block at `block` (the reference's
/// `_get_coverage`).
pub fn coverage(block: &Pose2) -> f64 {
    coverage_between(&GOAL_POSE, block)
}

/// The reference's success test: coverage > [`SUCCESS_COVERAGE`].
pub fn is_success(block: &Pose2) -> bool {
    coverage(block) > SUCCESS_COVERAGE
}

/// The reference's reward: clip(coverage / 0.95, 0, 1).
pub fn reward(block: &Pose2) -> f64 {
    (coverage(block) / SUCCESS_COVERAGE).clamp(0.0, 1.0)
}

/// Distance from a table-frame point to the T at `pose` (0 inside), m.
pub fn distance_to_block(pose: &Pose2, p: [f64; 2]) -> f64 {
    let local = pose.inverse_transform_point(p);
    BAR.distance_to(local).min(STEM.distance_to(local))
}

/// True when a table-frame point lies in the T at `pose` (boundary included).
pub fn block_contains(pose: &Pose2, p: [f64; 2]) -> bool {
    distance_to_block(pose, p) == 0.0
}

/// The T at `pose` as its two table-frame convex parts (bar, stem).
pub fn block_polygons(pose: &Pose2) -> [ConvexPoly; 2] {
    [
        ConvexPoly::from_quad(&BAR.corners_at(pose)),
        ConvexPoly::from_quad(&STEM.corners_at(pose)),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::f64::consts::PI;
    use proptest::prelude::*;

    /// The goal pose moved by `d` along its own body axis `axis` (0 = x, 1 = y).
    fn shifted_goal(axis: usize, d: f64) -> Pose2 {
        let mut v = [0.0; 2];
        v[axis] = d;
        let w = GOAL_POSE.rotate_vector(v);
        Pose2::new(GOAL_POSE.x + w[0], GOAL_POSE.y + w[1], GOAL_POSE.theta)
    }

    #[test]
    fn constants_match_reference() {
        assert!((BLOCK_AREA - 6300e-6).abs() < 1e-18);
        // pymunk reports moment 3000 (mass·px²) and cog (0, 45) for the block.
        assert!((REFERENCE_INERTIA - 3000e-6).abs() < 1e-15);
        assert!((TRUE_COM[1] - 256.5 / 6300.0).abs() < 1e-15);
        // Parallel-axis check of the true inertia by hand, in mm²:
        // bar 4/7 · (15300/12 + 25.714²), stem 3/7 · (9000/12 + 34.286²).
        let yc: f64 = 256.5 / 6.3; // mm
        let hand = 4.0 / 7.0 * (15300.0 / 12.0 + (yc - 15.0).powi(2))
            + 3.0 / 7.0 * (9000.0 / 12.0 + (75.0 - yc).powi(2));
        assert!(
            (TRUE_INERTIA * 1e6 - hand).abs() < 1e-9,
            "{}",
            TRUE_INERTIA * 1e6
        );
    }

    #[test]
    fn goal_pose_gives_full_coverage() {
        let c = coverage(&GOAL_POSE);
        assert!((c - 1.0).abs() < 1e-12, "{c}");
        assert!(is_success(&GOAL_POSE));
        assert!((reward(&GOAL_POSE) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn far_pose_gives_zero_coverage() {
        assert_eq!(coverage(&Pose2::new(0.05, 0.05, 0.3)), 0.0);
        assert_eq!(coverage(&Pose2::new(10.0, -3.0, 1.0)), 0.0);
    }

    #[test]
    fn goal_flipped_about_its_origin_only_touches() {
        // Rotating by π about the body origin mirrors the T through the bar's
        // outer edge: the two Ts share the segment y = 0 and nothing else.
        let flipped = Pose2::new(GOAL_POSE.x, GOAL_POSE.y, GOAL_POSE.theta + PI);
        assert!(coverage(&flipped) < 1e-12);
    }

    #[test]
    fn shift_along_body_x_matches_hand_derivation() {
        // Shift the goal T by d (0 < d < 30 mm) along its own x axis, and work
        // in the goal's body frame (mm):
        //   bar  ∩ bar'  = [−60+d, 60] × [0, 30]     = (120 − d)·30
        //   stem ∩ stem' = [−15+d, 15] × [30, 120]   = (30 − d)·90
        //   bar  ∩ stem' = y ∈ [0,30] ∩ [30,120]     = a segment, area 0
        //   stem ∩ bar'  = likewise 0
        // total = 3600 − 30d + 2700 − 90d = 6300 − 120d, coverage = 1 − 120d/6300.
        for d_mm in [1.0, 10.0, 25.0] {
            let c = coverage(&shifted_goal(0, d_mm * MM));
            let expected = 1.0 - 120.0 * d_mm / 6300.0;
            assert!((c - expected).abs() < 1e-12, "d={d_mm}: {c} vs {expected}");
        }
        // d = 10 mm: 5100/6300 = 0.809523…
        assert!((coverage(&shifted_goal(0, 0.010)) - 5100.0 / 6300.0).abs() < 1e-12);
    }

    #[test]
    fn shift_along_body_y_matches_hand_derivation() {
        // Shift by d (0 < d < 30 mm) along the goal's own y axis (mm):
        //   bar  ∩ bar'  = [−60, 60] × [d, 30]       = 120·(30 − d)
        //   stem ∩ stem' = [−15, 15] × [30+d, 120]   = 30·(90 − d)
        //   stem ∩ bar'  = [−15, 15] × [30, 30+d]    = 30·d   (the moved bar
        //                  reaches up into the goal's stem)
        //   bar  ∩ stem' = y ∈ [0,30] ∩ [30+d,120+d] = empty
        // total = 3600 − 120d + 2700 − 30d + 30d = 6300 − 120d.
        for d_mm in [2.0, 15.0] {
            let c = coverage(&shifted_goal(1, d_mm * MM));
            let expected = (6300.0 - 120.0 * d_mm) / 6300.0;
            assert!((c - expected).abs() < 1e-12, "d={d_mm}: {c} vs {expected}");
        }
    }

    #[test]
    fn keypoints_follow_the_pose() {
        let kp = keypoints9(&Pose2::IDENTITY);
        assert!((kp[4][1] - 0.12281585355412153).abs() < 1e-15);
        let p = Pose2::new(0.2, 0.3, 1.0);
        let kp = keypoints9(&p);
        for (k, l) in kp.iter().zip(KEYPOINTS9_LOCAL_MM) {
            let back = p.inverse_transform_point(*k);
            assert!((back[0] - l[0] * MM).abs() < 1e-15 && (back[1] - l[1] * MM).abs() < 1e-15);
            // Every keypoint is a pixel of the T or of its drawn outline (2 px
            // half-width, pixel rounding) plus < 1 px of jitter per axis.
            assert!(distance_to_block(&p, *k) < 4.0 * MM);
        }
        let c = corners8(&Pose2::new(0.1, 0.0, 0.0));
        assert_eq!(c[0], [0.1 - 0.060, 0.0]);
        assert_eq!(c[6], [0.1 + 0.015, 0.120]);
    }

    /// Coverage by brute-force sampling on a grid, for cross-checking.
    fn coverage_by_grid(goal: &Pose2, block: &Pose2, n: usize) -> f64 {
        // Sample the goal's bounding box in its body frame.
        let (x0, x1, y0, y1) = (-0.060, 0.060, 0.0, 0.120);
        let mut inside = 0usize;
        let mut total = 0usize;
        for i in 0..n {
            for j in 0..n {
                let l = [
                    x0 + (i as f64 + 0.5) / n as f64 * (x1 - x0),
                    y0 + (j as f64 + 0.5) / n as f64 * (y1 - y0),
                ];
                let p = goal.transform_point(l);
                if block_contains(goal, p) {
                    total += 1;
                    if block_contains(block, p) {
                        inside += 1;
                    }
                }
            }
        }
        inside as f64 / total as f64
    }

    #[test]
    fn matches_grid_sampling_for_rotated_overlap() {
        let block = Pose2::new(0.256 + 0.012, 0.256 - 0.020, FRAC_PI_4 + 0.4);
        let exact = coverage(&block);
        let grid = coverage_by_grid(&GOAL_POSE, &block, 600);
        assert!(exact > 0.2 && exact < 0.9, "{exact}");
        assert!((exact - grid).abs() < 5e-3, "exact {exact} grid {grid}");
    }

    fn pose_strategy() -> impl Strategy<Value = Pose2> {
        (0.1..0.4f64, 0.1..0.4f64, -7.0..7.0f64).prop_map(|(x, y, t)| Pose2::new(x, y, t))
    }

    proptest! {
        #[test]
        fn coverage_is_bounded_and_symmetric(a in pose_strategy(), b in pose_strategy()) {
            let ab = coverage_between(&a, &b);
            let ba = coverage_between(&b, &a);
            prop_assert!((0.0..=1.0).contains(&ab));
            prop_assert!((ab - ba).abs() < 1e-12, "{} vs {}", ab, ba);
            let raw = intersection_area(&a, &b);
            prop_assert!((-1e-15..=BLOCK_AREA * (1.0 + 1e-12)).contains(&raw));
        }

        #[test]
        fn coverage_is_rigid_motion_invariant(a in pose_strategy(), b in pose_strategy(),
                                              t in -3.0..3.0f64) {
            let m = Pose2::new(0.05, -0.02, t);
            let c0 = coverage_between(&a, &b);
            let c1 = coverage_between(&m.compose(&a), &m.compose(&b));
            prop_assert!((c0 - c1).abs() < 1e-9, "{} vs {}", c0, c1);
        }

        #[test]
        fn self_coverage_is_one(a in pose_strategy()) {
            prop_assert!((coverage_between(&a, &a) - 1.0).abs() < 1e-12);
        }

        #[test]
        fn nearby_poses_have_high_coverage(dx in -0.002..0.002f64, dy in -0.002..0.002f64,
                                           dt in -0.02..0.02f64) {
            // Every point of the T moves by at most |d| + |dt|·r_max
            // = 2.83 + 0.02·122 ≈ 5.3 mm, and moving a convex part by δ uncovers
            // at most δ × its diameter (bar 123.7 mm, stem 94.9 mm), so at most
            // 5.3 × 218.6 ≈ 1160 mm² of 6300 mm² is lost: coverage > 0.8.
            let p = Pose2::new(GOAL_POSE.x + dx, GOAL_POSE.y + dy, GOAL_POSE.theta + dt);
            let c = coverage(&p);
            prop_assert!(c > 0.8 && c <= 1.0);
        }
    }
}
