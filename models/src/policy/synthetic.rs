//! A small synthetic demonstration set whose actions are a known function
//! of the observation, for tests and for exercising the training pipeline
//! in CI without the simulator.
//!
//! Each episode places the T-block at a random pose (it never moves) and the
//! pusher at a random point; at every tick the demonstrator commands
//! `pusher + GAIN · (approach(block) − pusher)`, where `approach(block)` is
//! the point 60 mm below the block's origin in its own frame, and the pusher
//! reaches each target by the next tick. So the whole action sequence is a
//! deterministic function of the current observation (the keypoints fix
//! the block pose, the last two entries are the pusher), which a trained
//! policy must reproduce.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::data::{SetMeta, Trajectory, TrajectorySet};
use crate::obs::{ACTION_DIM, TaskState};
use ndap_rt::task::Pose2;

/// Fraction of the remaining distance covered per tick.
pub const GAIN: f64 = 0.3;
/// The approach point in the block frame (m).
pub const APPROACH_LOCAL: [f64; 2] = [0.0, -0.06];

/// The demonstrator's action (mm) for a state.
pub fn synthetic_action(s: &TaskState) -> [f32; ACTION_DIM] {
    let g = s.block.transform_point(APPROACH_LOCAL);
    let a = [
        s.pusher_xy[0] + GAIN * (g[0] - s.pusher_xy[0]),
        s.pusher_xy[1] + GAIN * (g[1] - s.pusher_xy[1]),
    ];
    [(a[0] * 1e3) as f32, (a[1] * 1e3) as f32]
}

/// `episodes` episodes of `steps` actions each, drawn from `seed`.
pub fn synthetic_demos(episodes: usize, steps: usize, seed: u64) -> TrajectorySet {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let eps = (0..episodes)
        .map(|e| {
            let block = Pose2::new(
                rng.random_range(0.15..0.35),
                rng.random_range(0.15..0.35),
                rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
            );
            let mut s = TaskState {
                block,
                pusher_xy: [rng.random_range(0.05..0.45), rng.random_range(0.05..0.45)],
            };
            let mut states = vec![s.to_row()];
            let mut actions = Vec::with_capacity(steps);
            for _ in 0..steps {
                let a = synthetic_action(&s);
                actions.push(a);
                s.pusher_xy = [f64::from(a[0]) * 1e-3, f64::from(a[1]) * 1e-3];
                states.push(s.to_row());
            }
            Trajectory {
                states,
                actions,
                success: true,
                max_coverage: 0.0,
                seed: seed.wrapping_add(e as u64),
            }
        })
        .collect();
    TrajectorySet {
        meta: SetMeta {
            kind: "demos".into(),
            task: "synthetic-approach".into(),
            reset: "uniform".into(),
            seed,
            planner_rate_hz: crate::obs::PLANNER_RATE_HZ,
            profile: "gantry2".into(),
            collector_success_rate: 1.0,
            attempted_episodes: episodes as u32,
            command: "policy::synthetic::synthetic_demos".into(),
            dart_noise_mm: 0.0,
        },
        episodes: eps,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pusher_converges_on_the_approach_point() {
        let set = synthetic_demos(3, 30, 1);
        for ep in &set.episodes {
            let last = TaskState::from_row(ep.states.last().unwrap());
            let g = last.block.transform_point(APPROACH_LOCAL);
            let d =
                ((last.pusher_xy[0] - g[0]).powi(2) + (last.pusher_xy[1] - g[1]).powi(2)).sqrt();
            assert!(d < 1e-3, "{d} m from the approach point after 30 ticks");
            assert_eq!(ep.states.len(), 31);
        }
        assert_eq!(set.content_hash(), synthetic_demos(3, 30, 1).content_hash());
    }
}
