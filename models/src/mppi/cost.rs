//! MPPI's cost terms, per sample and step, in one unit: **centimetres**
//! (10 mm). The update's temperature is relative to each iteration's cost
//! spread (`planner.rs`), so the unit only fixes how the terms weigh
//! against each other.
//!
//! - pose: with a pose target (the task goal), the mean distance of the
//!   block's 9 keypoints to the target's (a distance, not its square, so
//!   the weights keep resolving differences of a few millimetres near the
//!   target, where squares would flatten). With the support region R as
//!   the target ([`RegionGoal`]), the distance to R itself in R's scaled
//!   metric (x mm, y mm, θ with 1° ≙ 1 mm), which is what entering R
//!   needs: θ counts as much as position, and any point of R will do; the
//!   keypoint distance to s_R is added with a small weight as a
//!   tie-breaker, so among plans that reach R those that go deeper win;
//! - approach: the closest the pusher's edge comes to the T over the
//!   horizon (0 if it touches it at any step), charged once at its end, so
//!   samples that never touch the block lose and the planner comes back to
//!   the block when no push helps within the horizon. It is the closest gap
//!   rather than the gap at every step because the way to a useful push
//!   often leads *around* the block: charged per step, a detour to the far
//!   face cost more than hovering next to the wrong one, and MPPI stalled
//!   there for seconds (docs/results.md, "The approach term");
//! - smoothness: squared step between consecutive targets;
//! - terminal (R only): the pusher placed to continue, i.e. behind the
//!   block relative to the way to R, so a horizon that ends short of R
//!   ends with the next push lined up rather than with the pusher on the
//!   wrong side.

use ndap_rt::task::pusht::{BAR, KEYPOINTS9_LOCAL_MM, PUSHER_RADIUS, STEM};

use ndap_rt::task::Pose2;

use crate::obs::STATE_DIM;
use crate::region::{RegionError, SupportRegion};

/// The cost unit, mm.
pub const COST_UNIT_MM: f32 = 10.0;

/// Frank–Wolfe iterations of the distance to R per sample step: an upper
/// bound within about a millimetre of the true distance for R of a few
/// tens of mm, at a few percent of a dynamics step's arithmetic.
const REGION_ITERATIONS: usize = 12;

/// Body-frame point the "behind the block" test aims through: the T's
/// centre of gravity (0, 45) mm.
pub(super) const BLOCK_CENTRE_MM: [f32; 2] = [0.0, 45.0];

/// Distances to R below this (mm) fade the placement term out: near R
/// there is no direction left to push in.
const BEHIND_FADE_MM: f32 = 20.0;

/// R as MPPI's target: the region, and s_R's keypoints for the tie-breaker.
#[derive(Debug, Clone)]
pub struct RegionGoal {
    region: SupportRegion,
    center: [f32; 3],
}

impl RegionGoal {
    /// Refuses a region with fewer configurations than its dimension.
    pub fn new(region: SupportRegion) -> Result<Self, RegionError> {
        region.check_plannable()?;
        let c = region.center();
        Ok(Self {
            center: [(c.x * 1e3) as f32, (c.y * 1e3) as f32, c.theta as f32],
            region,
        })
    }

    pub fn region(&self) -> &SupportRegion {
        &self.region
    }

    /// s_R, `[x mm, y mm, θ rad]`.
    pub fn center(&self) -> [f32; 3] {
        self.center
    }

    /// The step from the block in `state` to R's nearest point (x mm, y mm,
    /// θ scaled mm) and its length in scaled mm.
    #[inline]
    fn nearest(&self, state: &[f32; STATE_DIM]) -> ([f32; 3], f32) {
        let pose = Pose2::new(
            f64::from(state[0]) * 1e-3,
            f64::from(state[1]) * 1e-3,
            f64::from(state[2]),
        );
        let (step, d) = self.region.nearest(&pose, REGION_ITERATIONS);
        (step.map(|v| v as f32), d as f32)
    }
}

/// What the pose term measures against.
#[derive(Debug, Clone, Copy)]
pub enum CostTarget<'a> {
    /// A block pose `[x mm, y mm, θ rad]`.
    Pose([f32; 3]),
    Region(&'a RegionGoal),
}

/// The cost weights (the config's `mppi.weight_*`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CostWeights {
    pub pose: f32,
    pub approach: f32,
    pub smooth: f32,
    /// The tie-breaker toward s_R, relative to the distance to R.
    pub center: f32,
    /// The terminal placement of the pusher behind the block.
    pub behind: f32,
}

/// The target's keypoints and the weights, prepared once per replan.
#[derive(Debug, Clone, Copy)]
pub struct CostModel<'a> {
    target_kp: [[f32; 2]; 9],
    region: Option<&'a RegionGoal>,
    pub w: CostWeights,
}

/// The 9 keypoints of a pose (mm, rad) given its (cos, sin).
#[inline(always)]
fn keypoints(x: f32, y: f32, c: f32, s: f32) -> [[f32; 2]; 9] {
    KEYPOINTS9_LOCAL_MM.map(|k| {
        let (kx, ky) = (k[0] as f32, k[1] as f32);
        [c * kx - s * ky + x, s * kx + c * ky + y]
    })
}

/// The T's rectangles in the body frame, mm.
const RECTS_MM: [[f32; 4]; 2] = [
    [
        (BAR.x_min * 1e3) as f32,
        (BAR.x_max * 1e3) as f32,
        (BAR.y_min * 1e3) as f32,
        (BAR.y_max * 1e3) as f32,
    ],
    [
        (STEM.x_min * 1e3) as f32,
        (STEM.x_max * 1e3) as f32,
        (STEM.y_min * 1e3) as f32,
        (STEM.y_max * 1e3) as f32,
    ],
];
const PUSHER_RADIUS_MM: f32 = (PUSHER_RADIUS * 1e3) as f32;

impl<'a> CostModel<'a> {
    pub fn new(target: CostTarget<'a>, w: CostWeights) -> Self {
        let (pose, region) = match target {
            CostTarget::Pose(p) => (p, None),
            CostTarget::Region(r) => (r.center, Some(r)),
        };
        let (s, c) = pose[2].sin_cos();
        Self {
            target_kp: keypoints(pose[0], pose[1], c, s),
            region,
            w,
        }
    }

    /// The pose term of `state` (unweighted): the keypoint distance to the
    /// target pose, or the distance to R plus the tie-breaker.
    #[inline]
    pub fn goal(&self, state: &[f32; STATE_DIM]) -> f32 {
        match self.region {
            None => self.pose(state),
            Some(r) => r.nearest(state).1 / COST_UNIT_MM + self.w.center * self.pose(state),
        }
    }

    /// How far the pusher in `state` is from lined up behind the block on
    /// the way to R: 0 with the pusher on the far side of the block's centre
    /// from R, 1 with it on the near side (½(1 + cos) of the angle between
    /// block→pusher and block→R), faded out as the block nears R. 0 with a
    /// pose target.
    #[inline]
    pub fn behind(&self, state: &[f32; STATE_DIM]) -> f32 {
        let Some(r) = self.region else {
            return 0.0;
        };
        let (step, _) = r.nearest(state);
        let to_r = step[0].hypot(step[1]);
        if to_r < 1e-3 {
            return 0.0;
        }
        let (s, c) = state[2].sin_cos();
        let (bx, by) = (BLOCK_CENTRE_MM[0], BLOCK_CENTRE_MM[1]);
        let centre = [state[0] + c * bx - s * by, state[1] + s * bx + c * by];
        let (px, py) = (state[3] - centre[0], state[4] - centre[1]);
        let p_len = px.hypot(py);
        if p_len < 1e-3 {
            return 0.0;
        }
        let cos = (px * step[0] + py * step[1]) / (p_len * to_r);
        0.5 * (1.0 + cos) * (to_r / BEHIND_FADE_MM).min(1.0)
    }

    /// The terminal cost of ending the horizon in `state` after the
    /// pusher came `closest` to the T ([`Self::closer`]): the pose term
    /// again (so plans that finish at the target win over plans that pass
    /// by it), the approach term, and the pusher's placement for the next
    /// push.
    #[inline]
    pub fn terminal(&self, state: &[f32; STATE_DIM], closest: f32) -> f32 {
        self.w.pose * self.goal(state)
            + self.w.approach * closest
            + self.w.behind * self.behind(state)
    }

    /// Mean keypoint distance of the block in `state` to the target, in
    /// cost units (unweighted).
    #[inline]
    pub fn pose(&self, state: &[f32; STATE_DIM]) -> f32 {
        let (s, c) = state[2].sin_cos();
        let kp = keypoints(state[0], state[1], c, s);
        let mut sum = 0.0;
        for (p, t) in kp.iter().zip(&self.target_kp) {
            let (dx, dy) = (p[0] - t[0], p[1] - t[1]);
            sum += (dx * dx + dy * dy).sqrt();
        }
        sum / (9.0 * COST_UNIT_MM)
    }

    /// `closest` after a step that ended in `state`: the smaller of the
    /// two gaps ([`Self::approach`]), NaN if either is NaN so a blown-up
    /// rollout is still caught.
    #[inline]
    pub fn closer(closest: f32, state: &[f32; STATE_DIM]) -> f32 {
        let gap = Self::approach(state);
        if gap.is_nan() || gap < closest {
            gap
        } else {
            closest
        }
    }

    /// Gap between the pusher disk and the T, cost units (0 in contact).
    #[inline]
    pub fn approach(state: &[f32; STATE_DIM]) -> f32 {
        let (s, c) = state[2].sin_cos();
        let (dx, dy) = (state[3] - state[0], state[4] - state[1]);
        let (lx, ly) = (c * dx + s * dy, -s * dx + c * dy);
        // `f32::max` below would turn a NaN into a distance; report it.
        if lx.is_nan() || ly.is_nan() {
            return f32::NAN;
        }
        let mut d = f32::INFINITY;
        for r in RECTS_MM {
            let ex = (r[0] - lx).max(0.0).max(lx - r[1]);
            let ey = (r[2] - ly).max(0.0).max(ly - r[3]);
            d = d.min((ex * ex + ey * ey).sqrt());
        }
        (d - PUSHER_RADIUS_MM).max(0.0) / COST_UNIT_MM
    }

    /// Squared step between consecutive targets, cost units².
    #[inline]
    pub fn smooth(a: &[f32; 2], prev: &[f32; 2]) -> f32 {
        let (dx, dy) = (a[0] - prev[0], a[1] - prev[1]);
        (dx * dx + dy * dy) / (COST_UNIT_MM * COST_UNIT_MM)
    }

    /// The running cost of arriving in `next` by `a` after `prev` (the
    /// approach term is the horizon's, in [`Self::terminal`]).
    #[inline]
    pub fn running(&self, next: &[f32; STATE_DIM], a: &[f32; 2], prev: &[f32; 2]) -> f32 {
        self.w.pose * self.goal(next) + self.w.smooth * Self::smooth(a, prev)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cost_terms_measure_what_they_say() {
        let target = [256.0, 256.0, 0.5];
        let m = CostModel::new(CostTarget::Pose(target), WEIGHTS);
        let at = [256.0, 256.0, 0.5, 0.0, 0.0];
        assert!(m.pose(&at) < 1e-5);
        // A pure 10 mm shift moves every keypoint 10 mm: 1 unit.
        let shifted = [266.0, 256.0, 0.5, 0.0, 0.0];
        assert!((m.pose(&shifted) - 1.0).abs() < 1e-4);
        // Pusher 15 mm below the bar's outer edge (y = −15 local): touching.
        let touching = [100.0, 100.0, 0.0, 100.0, 85.0];
        assert_eq!(CostModel::approach(&touching), 0.0);
        let away = [100.0, 100.0, 0.0, 100.0, 35.0]; // 65 mm from the edge
        assert!((CostModel::approach(&away) - 5.0).abs() < 1e-4);
        // Rotated block: pusher beyond the stem's tip (120 mm along local y).
        let rot = [100.0, 100.0, core::f32::consts::FRAC_PI_2, -55.0, 100.0];
        assert!((CostModel::approach(&rot) - 2.0).abs() < 1e-3);
        assert!((CostModel::smooth(&[30.0, 40.0], &[0.0, 0.0]) - 25.0).abs() < 1e-4);
        assert!(m.pose(&[f32::NAN, 0.0, 0.0, 0.0, 0.0]).is_nan());
        assert!(CostModel::approach(&[0.0, 0.0, 0.0, f32::NAN, 0.0]).is_nan());
        // The horizon's closest gap: a touch anywhere makes it 0, a later
        // step away does not undo that, and a NaN step is never hidden.
        let closest = CostModel::closer(CostModel::closer(f32::INFINITY, &away), &touching);
        assert_eq!(CostModel::closer(closest, &away), 0.0);
        assert!(CostModel::closer(closest, &[0.0, 0.0, 0.0, f32::NAN, 0.0]).is_nan());
        assert_eq!(m.behind(&shifted), 0.0, "no placement term without R");
    }

    const WEIGHTS: CostWeights = CostWeights {
        pose: 1.0,
        approach: 1.0,
        smooth: 1.0,
        center: 0.1,
        behind: 1.0,
    };

    fn region_goal() -> RegionGoal {
        // A 20 × 20 mm, ±10° box around (200 mm, 300 mm, 0).
        let mut corners = Vec::new();
        for x in [190.0, 210.0] {
            for y in [290.0, 310.0] {
                for t in [-10.0f64, 10.0] {
                    corners.push(Pose2::new(x * 1e-3, y * 1e-3, t.to_radians()));
                }
            }
        }
        RegionGoal::new(SupportRegion::from_poses(&corners, 5.0).unwrap()).unwrap()
    }

    #[test]
    fn the_region_goal_measures_the_distance_to_r_in_its_metric() {
        let r = region_goal();
        let m = CostModel::new(CostTarget::Region(&r), WEIGHTS);
        let at_center = [200.0, 300.0, 0.0, 0.0, 0.0];
        assert!(m.goal(&at_center) < 1e-4);
        // Inside R but off s_R: only the tie-breaker (0.1 × 0.5 units), and
        // the few-iteration distance's slack (under 0.2 mm here).
        let inside = [205.0, 300.0, 0.0, 0.0, 0.0];
        assert!((m.goal(&inside) - 0.05).abs() < 0.02, "{}", m.goal(&inside));
        // 30 mm right of R: 3 units, plus the tie-breaker's 0.1 × 4.
        let right = [240.0, 300.0, 0.0, 0.0, 0.0];
        assert!((m.goal(&right) - 3.4).abs() < 0.05, "{}", m.goal(&right));
        // 20° beyond R's +10°: 2 units from θ alone (1° ≙ 1 mm).
        let turned = [200.0, 300.0, 30f32.to_radians(), 0.0, 0.0];
        let d = m.goal(&turned) - 0.1 * m.pose(&turned);
        assert!((d - 2.0).abs() < 0.05, "{d}");
        // Pusher placement: the block 60 mm right of R (its centre of
        // gravity at y = 345); a pusher right of it (behind, pushing toward
        // R) costs nothing, one left of it costs 1.
        let far = [270.0, 300.0, 0.0, 330.0, 345.0];
        assert!(m.behind(&far) < 1e-4, "{}", m.behind(&far));
        let wrong = [270.0, 300.0, 0.0, 210.0, 345.0];
        assert!(m.behind(&wrong) > 0.999, "{}", m.behind(&wrong));
        // Near R the placement term fades out.
        assert!(m.behind(&[212.0, 300.0, 0.0, 150.0, 345.0]) <= 0.1 + 1e-4);
        assert!(
            RegionGoal::new(
                SupportRegion::from_poses(&[Pose2::new(0.2, 0.3, 0.0); 2], 5.0).unwrap()
            )
            .is_err(),
            "two configurations are fewer than R's dimension"
        );
    }
}
