//! MPPI's cost terms, per sample and step, in one unit: **centimetres**
//! (10 mm). `MppiConfig::temperature` (λ) is in that unit, so the default
//! λ = 0.05 means a sample whose horizon-averaged keypoint distance is
//! 0.5 mm worse gets e⁻¹ of the weight. That is selective (on the analytic
//! push test the update averages the best ~2–5 % of 256 samples), which is
//! what lets the plan keep improving when the block is within a few mm of
//! its target and every sample's cost differs by fractions of a mm; a unit
//! of 10 cm left the weights nearly uniform and the block stalled ~7 mm
//! short (measured with `models/tests/mppi_planner.rs`'s analytic model).
//!
//! - pose: mean distance of the block's 9 keypoints to the target's (a
//!   distance, not its square, so the weights keep resolving differences
//!   of a few millimetres near the target, where squares would flatten);
//! - approach: how far the pusher's edge is from the T (0 in contact), so
//!   samples that wander off without touching the block lose, and the
//!   planner comes back to the block when no push helps within the horizon;
//! - smoothness: squared step between consecutive targets.

use ndap_rt::task::pusht::{BAR, KEYPOINTS9_LOCAL_MM, PUSHER_RADIUS, STEM};

use crate::obs::STATE_DIM;

/// The cost unit, mm.
pub const COST_UNIT_MM: f32 = 10.0;

/// The target's keypoints and the weights, prepared once per replan.
#[derive(Debug, Clone, Copy)]
pub struct CostModel {
    target_kp: [[f32; 2]; 9],
    pub w_pose: f32,
    pub w_approach: f32,
    pub w_smooth: f32,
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

impl CostModel {
    /// `target`: block pose `[x mm, y mm, θ rad]`.
    pub fn new(target: &[f32; 3], w_pose: f32, w_approach: f32, w_smooth: f32) -> Self {
        let (s, c) = target[2].sin_cos();
        Self {
            target_kp: keypoints(target[0], target[1], c, s),
            w_pose,
            w_approach,
            w_smooth,
        }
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

    /// The running cost of arriving in `next` by `a` after `prev`.
    #[inline]
    pub fn running(&self, next: &[f32; STATE_DIM], a: &[f32; 2], prev: &[f32; 2]) -> f32 {
        self.w_pose * self.pose(next)
            + self.w_approach * Self::approach(next)
            + self.w_smooth * Self::smooth(a, prev)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cost_terms_measure_what_they_say() {
        let target = [256.0, 256.0, 0.5];
        let m = CostModel::new(&target, 1.0, 1.0, 1.0);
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
    }
}
