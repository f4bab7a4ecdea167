//! How far a block pose is from the goal, in one number the planner can
//! compare across very different poses.

use ndap_rt::task::Pose2;
use ndap_rt::task::pusht::{BLOCK_MASS, TRUE_COM, TRUE_INERTIA, coverage_between};

/// The root-mean-square displacement between the block and the goal T,
/// averaged over the T's area, with rotation weighted up.
///
/// For two rigid poses the mean squared displacement over a body's area is
/// exactly `|Δc|² + 2(1 − cos Δθ)·ρ²`, with `Δc` the offset of the area
/// centroids and `ρ` the area's polar radius of gyration (43.9 mm for the
/// T). It is smooth, wraps correctly at ±π and needs no polygon clipping,
/// so a rollout can score every step. Near the goal coverage is what counts,
/// and there a degree costs 2.1 % of coverage against 1.9 % per millimetre,
/// so `rotation_radius` (ρ times the weight) defaults to 62 mm, which makes
/// a degree and 1.09 mm cost the same, as they do in coverage.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseError {
    goal: Pose2,
    goal_centroid: [f64; 2],
    rotation_radius: f64,
}

/// Polar radius of gyration of the T's area about its centroid, m.
pub fn radius_of_gyration() -> f64 {
    (TRUE_INERTIA / BLOCK_MASS).sqrt()
}

impl PoseError {
    pub fn new(goal: Pose2, rotation_radius: f64) -> Self {
        Self {
            goal,
            goal_centroid: goal.transform_point(TRUE_COM),
            rotation_radius,
        }
    }

    pub fn goal(&self) -> &Pose2 {
        &self.goal
    }

    /// The weighted RMS displacement of `pose` from the goal, m.
    #[inline]
    pub fn of(&self, pose: &Pose2) -> f64 {
        let c = pose.transform_point(TRUE_COM);
        let (dx, dy) = (c[0] - self.goal_centroid[0], c[1] - self.goal_centroid[1]);
        let rot = 2.0 * (1.0 - (pose.theta - self.goal.theta).cos());
        (dx * dx + dy * dy + self.rotation_radius * self.rotation_radius * rot).sqrt()
    }

    /// Goal coverage of `pose` (the reference's success metric).
    pub fn coverage(&self, pose: &Pose2) -> f64 {
        coverage_between(&self.goal, pose)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndap_rt::task::pusht::{GOAL_POSE, TRUE_COM};

    /// The closed form equals the area average it stands for (ρ unweighted).
    #[test]
    fn matches_the_area_average_of_squared_displacements() {
        let e = PoseError::new(GOAL_POSE, radius_of_gyration());
        let other = Pose2::new(0.21, 0.32, 2.4);
        let (mut sum, mut area) = (0.0, 0.0);
        let h = 0.5e-3;
        for r in ndap_rt::task::pusht::BLOCK_PARTS {
            let (nx, ny) = ((r.width() / h) as usize, (r.height() / h) as usize);
            for i in 0..nx {
                for j in 0..ny {
                    let p = [
                        r.x_min + (i as f64 + 0.5) * h,
                        r.y_min + (j as f64 + 0.5) * h,
                    ];
                    let a = GOAL_POSE.transform_point(p);
                    let b = other.transform_point(p);
                    sum += ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)) * h * h;
                    area += h * h;
                }
            }
        }
        let rms = (sum / area).sqrt();
        assert!(
            (rms - e.of(&other)).abs() < 1e-5,
            "{rms} vs {}",
            e.of(&other)
        );
        assert!(e.of(&GOAL_POSE) < 1e-12);
        assert!((TRUE_COM[1] - 0.040714).abs() < 1e-5);
    }
}
