//! The in-process lockstep rig: a planner's chunks go through the real
//! controller (IK, ruckig, limits) into the real simulator core.

use ndap_config::{Config, RobotProfile};
use ndap_models::obs::{TaskState, action_to_m};
use ndap_models::planner::{ActionChunk, PlanError, PlanInput, PlanMode, PlanOutcome, Planner};
use ndap_rt::task::Pose2;
use ndap_sim::episode::InitialState;
use ndap_tools::lockstep::LockstepRig;

/// Sweeps the pusher along a square, 8 steps per chunk, replanning every
/// 8 ticks like the diffusion policy.
struct Square {
    chunks: u32,
}

impl Planner for Square {
    fn name(&self) -> &'static str {
        "square"
    }
    fn reset(&mut self) {
        self.chunks = 0;
    }
    fn mode(&self) -> PlanMode {
        PlanMode::Scripted
    }
    fn step(
        &mut self,
        input: &PlanInput,
        chunk: &mut ActionChunk,
    ) -> Result<PlanOutcome, PlanError> {
        if !input.tick.is_multiple_of(8) {
            return Ok(PlanOutcome::Keep);
        }
        // 150 mm per 0.8 s chunk: a speed the arm follows at limit_scale 0.5.
        let corners = [[0.1, 0.1], [0.25, 0.1], [0.25, 0.25], [0.1, 0.25]];
        let from = input.state.pusher_xy;
        let to = corners[(self.chunks % 4) as usize];
        self.chunks += 1;
        chunk.len = 8;
        for i in 0..8 {
            let f = (i + 1) as f64 / 8.0;
            chunk.targets_m[i] = [
                from[0] + f * (to[0] - from[0]),
                from[1] + f * (to[1] - from[1]),
            ];
        }
        Ok(PlanOutcome::NewChunk)
    }
}

fn config(profile: RobotProfile) -> Config {
    let mut c = Config::shipped_default();
    c.robot.profile = profile;
    c.task.max_seconds = 4.0;
    c
}

fn init() -> InitialState {
    InitialState {
        block: Pose2::new(0.38, 0.38, 0.3),
        pusher_xy: [0.1, 0.1],
    }
}

#[test]
fn chunks_drive_the_arm_without_a_reflex_and_episodes_repeat_bit_for_bit() {
    for profile in [RobotProfile::Panda7, RobotProfile::Gantry2] {
        let mut rig = LockstepRig::new(&config(profile)).unwrap();
        let mut planner = Square { chunks: 0 };
        let a = rig
            .run_episode(1, init(), &mut planner, true, None)
            .unwrap();
        assert!(!a.reflex_stop, "{profile:?}: the arm reflex-stopped");
        assert!(a.completed_in_run, "{profile:?}");
        assert_eq!(a.planner_errors, 0);
        let t = a.trajectory.as_ref().unwrap();
        assert_eq!(t.states.len(), t.actions.len() + 1);
        assert!(
            (38..=41).contains(&t.actions.len()),
            "{} steps in 4 s",
            t.actions.len()
        );
        // The pusher follows the chunk: by the end of each 8-step chunk it
        // is close to that chunk's last target.
        for k in 1..4 {
            let target = action_to_m(t.actions[8 * k - 1]);
            let reached = TaskState::from_row(&t.states[8 * k]).pusher_xy;
            let d = ((target[0] - reached[0]).powi(2) + (target[1] - reached[1]).powi(2)).sqrt();
            assert!(
                d < 0.03,
                "{profile:?}: chunk {k} ended {:.1} mm from its target",
                d * 1e3
            );
        }
        // A second episode on the same rig, from the same state, repeats it.
        let b = rig
            .run_episode(1, init(), &mut planner, true, None)
            .unwrap();
        assert_eq!(a.trajectory, b.trajectory, "{profile:?}");
    }
}
