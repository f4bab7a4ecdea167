//! Planners used only by the tool: the privileged expert (demonstrations)
//! and the random pusher (interactions), adapted to the `Planner` interface
//! the lockstep rig drives.

use ndap_config::Config;
use ndap_models::planner::{ActionChunk, PlanError, PlanInput, PlanMode, PlanOutcome, Planner};
use ndap_rt::task::pusht::GOAL_POSE;
use ndap_sim::expert::{Expert, ExpertParams};
use ndap_sim::physics::PhysicsParams;

/// The sim-harness expert, one target per 10 Hz tick.
pub struct ExpertPlanner {
    expert: Expert,
}

impl ExpertPlanner {
    pub fn new(config: &Config, seed: u64) -> Self {
        let physics = PhysicsParams {
            tick_dt: 1.0 / f64::from(config.sim.rate_hz),
            reference_quirks: config.sim.reference_quirks,
            // Insert-T: the expert's lookahead rolls out the fixture too.
            slot_fixture: config.task.name == ndap_config::TaskName::InsertT,
            ..PhysicsParams::default()
        };
        Self {
            expert: Expert::new(ExpertParams::default(), &physics, seed),
        }
    }
}

impl Planner for ExpertPlanner {
    fn name(&self) -> &'static str {
        "expert"
    }
    fn reset(&mut self) {
        self.expert.reset();
    }
    fn mode(&self) -> PlanMode {
        PlanMode::Scripted
    }
    fn step(
        &mut self,
        input: &PlanInput,
        chunk: &mut ActionChunk,
    ) -> Result<PlanOutcome, PlanError> {
        if !input.state.is_finite() {
            return Err(PlanError::BadInput);
        }
        chunk.targets_m[0] = self
            .expert
            .act(input.state.block, input.state.pusher_xy, GOAL_POSE);
        chunk.len = 1;
        Ok(PlanOutcome::NewChunk)
    }
}

/// The task-agnostic random pusher of the dynamics data.
pub fn random_pusher(seed: u64) -> Box<dyn Planner> {
    Box::new(ndap_models::interaction::RandomPusher::new(
        ndap_models::interaction::RandomPusherOptions::default(),
        seed,
    ))
}
