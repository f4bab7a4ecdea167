//! Ground-truth evaluation of one straight push on a copy of the physics.

use super::cost::PoseError;
use super::geometry::{add, scale};
use crate::physics::PushTWorld;
use ndap_rt::task::Pose2;
use ndap_rt::task::pusht::{PUSHER_RADIUS, distance_to_block};

/// A straight push: the pusher starts at `start` (table frame, m) and moves
/// along the unit vector `dir` for at most `max_length` m.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Push {
    pub start: [f64; 2],
    pub dir: [f64; 2],
    pub max_length: f64,
}

/// Where along a push the block ends up best, by the planner's score.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PushOutcome {
    /// Distance along the push at which to stop, m.
    pub length: f64,
    /// The block pose there (at rest: the contact is quasi-static).
    pub block: Pose2,
    /// The planner's score there (lower is better).
    pub score: f64,
    /// The pusher touched the block at this distance along the push, m.
    pub contact_at: f64,
}

/// How [`evaluate`] scores a stopping point. The block is at rest the moment
/// the pusher stops, so every prefix of a push is itself a candidate action
/// and one rollout scores all of them.
pub trait Score {
    /// Score of stopping after `length` m of push with the block at `block`.
    fn score(&self, block: &Pose2, length: f64) -> f64;
}

/// Rolls `push` out in `world` (reset to `block` first) with the pusher
/// advancing `step` m per physics step while near the block, and returns
/// the best stopping point, or `None` if the pusher never touches the block.
///
/// Far from the block the pusher jumps in one step to 1 step short of
/// contact: nothing can happen there, and a big step with no contact in
/// sight is safe (contacts are detected `prediction_distance` ahead).
/// The rollout stops once the pusher has slid off the block for 10 mm.
pub fn evaluate(
    world: &mut PushTWorld,
    block: &Pose2,
    push: &Push,
    step: f64,
    score: &impl Score,
) -> Option<PushOutcome> {
    world.reset(*block, push.start);
    let mut s = 0.0;
    let mut contact_at = None;
    let mut last_contact = 0.0;
    let mut best: Option<PushOutcome> = None;
    while s < push.max_length - 1e-9 {
        let pose = world.block_pose();
        let gap = distance_to_block(&pose, world.pusher_xy()) - PUSHER_RADIUS;
        let ds = if gap > 3.0 * step { gap - step } else { step };
        s = (s + ds).min(push.max_length);
        world.step(add(push.start, scale(push.dir, s)));
        let pose = world.block_pose();
        let touching = distance_to_block(&pose, world.pusher_xy()) <= PUSHER_RADIUS + 5e-4;
        if touching {
            last_contact = s;
            contact_at.get_or_insert(s);
        }
        let Some(c) = contact_at else { continue };
        let sc = score.score(&pose, s);
        if best.is_none_or(|b| sc < b.score) {
            best = Some(PushOutcome {
                length: s,
                block: pose,
                score: sc,
                contact_at: c,
            });
        }
        if s - last_contact > 0.01 {
            break;
        }
    }
    best
}

/// The planner's score: the rate of progress, `ln((E + floor) / (E₀ +
/// floor)) / (time + min_time)`, with `E` the [`PoseError`] after the push,
/// `E₀` before, and `time` the travel plus push time (negative is progress;
/// lower is better). A ratio rather than a sum of error and time, so that a
/// quick push that achieves nothing never beats a slow one that helps, and
/// logarithmic so the trade-off is the same far from the goal and at the
/// last millimetre. A rollout that reaches the success coverage (with a
/// margin) scores below every one that does not, the fastest best.
pub struct LogErrorRate<'a> {
    pub error: &'a PoseError,
    /// `ln(E₀ + floor)`.
    pub log_e0: f64,
    pub floor: f64,
    /// Added to every time, s: a push takes at least a decision or so.
    pub min_time: f64,
    /// Time before the push starts, s.
    pub lead_time: f64,
    /// Push speed, m/s.
    pub push_speed: f64,
    /// Errors below this are checked for success by coverage, m.
    pub success_check_below: f64,
    /// Coverage counted as success.
    pub success_coverage: f64,
}

/// Score offset of a successful stopping point (any success beats any
/// failure).
pub const SUCCESS_SCORE: f64 = -1000.0;

impl Score for LogErrorRate<'_> {
    fn score(&self, block: &Pose2, length: f64) -> f64 {
        let time = self.lead_time + length / self.push_speed + self.min_time;
        let e = self.error.of(block);
        if e < self.success_check_below && self.error.coverage(block) > self.success_coverage {
            return SUCCESS_SCORE + time;
        }
        ((e + self.floor).ln() - self.log_e0) / time
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::expert::geometry::rotate;
    use crate::expert::{ExpertParams, rollout_physics};
    use crate::physics::PhysicsParams;

    struct Final;
    impl Score for Final {
        /// Prefers the longest push, so the outcome is the push's end.
        fn score(&self, _: &Pose2, length: f64) -> f64 {
            -length
        }
    }

    /// The coarse rollout (2 mm of travel per 10 ms rapier step) lands the
    /// block where the simulator's 1 kHz physics does, with the pusher moving
    /// 0.25 mm per tick as the arm does at 0.25 m/s.
    #[test]
    fn coarse_rollouts_agree_with_the_1khz_simulation() {
        let sim = PhysicsParams::default();
        let params = ExpertParams::default();
        let mut coarse = PushTWorld::new(&rollout_physics(&params, &sim));
        let mut fine = PushTWorld::new(&sim);
        let block = Pose2::new(0.25, 0.25, 0.3);
        let mut worst: (f64, f64) = (0.0, 0.0);
        // Pushes on the bar's outer edge, its end, the stem's side and into
        // the notch beside the stem, straight and at an angle.
        for (local, normal) in [
            ([0.04, 0.0], [0.0, -1.0]),
            ([-0.05, 0.0], [0.0, -1.0]),
            ([0.06, 0.015], [1.0, 0.0]),
            ([-0.015, 0.09], [-1.0, 0.0]),
            ([0.04, 0.03], [0.0, 1.0]),
        ] {
            for angle in [-0.5f64, 0.0, 0.5] {
                let n = block.rotate_vector(normal);
                let start = block.transform_point(local);
                let start = [start[0] + 0.025 * n[0], start[1] + 0.025 * n[1]];
                let dir = rotate([-n[0], -n[1]], angle);
                let push = Push {
                    start,
                    dir,
                    max_length: 0.07,
                };
                let Some(o) = evaluate(&mut coarse, &block, &push, params.rollout_step, &Final)
                else {
                    continue;
                };
                fine.reset(block, start);
                // The rollout may end early, once the pusher slid off.
                let ticks = (o.length / 0.25e-3).round() as usize;
                for k in 1..=ticks {
                    let s = o.length * k as f64 / ticks as f64;
                    fine.step(add(start, scale(dir, s)));
                }
                let f = fine.block_pose();
                assert!(o.length > 0.02, "{:.1} mm", o.length * 1e3);
                worst.0 = worst.0.max(f.distance(&o.block));
                worst.1 = worst.1.max(f.angle_error(&o.block));
            }
        }
        assert!(
            worst.0 < 1.0e-3 && worst.1 < 1f64.to_radians(),
            "worst error {:.2} mm, {:.2}°",
            worst.0 * 1e3,
            worst.1.to_degrees()
        );
        eprintln!(
            "worst error {:.2} mm, {:.2}°",
            worst.0 * 1e3,
            worst.1.to_degrees()
        );
    }
}
