//! The in-process lockstep rig: a planner's chunks go through the real
//! controller (IK, ruckig, limits) into the real simulator core.

use ndap_config::perturb::{PerturbSpec, Perturbation};
use ndap_config::{Config, RobotProfile};
use ndap_models::obs::{TaskState, action_to_m};
use ndap_models::planner::{ActionChunk, PlanError, PlanInput, PlanMode, PlanOutcome, Planner};
use ndap_rt::task::Pose2;
use ndap_sim::episode::InitialState;
use ndap_tools::lockstep::{EpisodeBatch, LockstepRig, run_parallel};
use std::sync::atomic::AtomicBool;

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

/// The physics each episode ran on, and its 10 Hz states (without the
/// seed, which would tell episodes apart by itself).
fn perturbed_batch(
    config: &Config,
    spec: Option<&PerturbSpec>,
    threads: usize,
) -> Vec<(Option<Perturbation>, Vec<[f32; 5]>)> {
    // The block sits on the square's second side, so the sweep pushes it.
    let pushed = InitialState {
        block: Pose2::new(0.25, 0.19, 0.0),
        pusher_xy: [0.1, 0.1],
    };
    let episodes: Vec<(u64, InitialState)> = (0..3).map(|s| (100 + s, pushed)).collect();
    let batch = EpisodeBatch {
        config,
        episodes: &episodes,
        threads,
        record: true,
        region: None,
        stop_in_region: false,
        perturb: spec,
        mcap: None,
    };
    run_parallel(
        &batch,
        || Box::new(Square { chunks: 0 }),
        &|_, _| {},
        &AtomicBool::new(false),
    )
    .unwrap()
    .into_iter()
    .map(|r| {
        let r = r.expect("every episode ran");
        assert!(!r.reflex_stop && r.completed_in_run);
        (r.physics, r.trajectory.expect("recorded").states)
    })
    .collect()
}

#[test]
fn a_perturbed_batch_repeats_from_its_seeds_on_any_thread_count() {
    let config = config(RobotProfile::Panda7);
    // Every episode starts from the same state and sweeps the same path:
    // only the block's world differs.
    let spec = PerturbSpec::parse("radius_mm=10:20,com_mm=-10:10,inertia=0.5:2").unwrap();
    let one = perturbed_batch(&config, Some(&spec), 1);
    assert_eq!(one, perturbed_batch(&config, Some(&spec), 2));
    for (i, (physics, _)) in one.iter().enumerate() {
        assert_eq!(physics.as_ref(), Some(&spec.draw(100 + i as u64)));
    }
    // The drawn worlds change what happens: the three episodes differ from
    // each other and from the unperturbed one, which records no physics.
    let nominal = perturbed_batch(&config, None, 2);
    assert!(nominal.iter().all(|(p, _)| p.is_none()));
    assert_eq!(nominal[0].1, nominal[1].1);
    for i in 0..3 {
        assert_ne!(one[i].1, nominal[i].1, "episode {i}");
        assert_ne!(
            one[i].1,
            one[(i + 1) % 3].1,
            "episodes {i} and {}",
            (i + 1) % 3
        );
    }
}
