//! Planners used only by the tool: the privileged expert (demonstrations)
//! and the random pusher (interactions), adapted to the `Planner` interface
//! the lockstep rig drives.

use ndap_config::Config;
use ndap_models::dart::{DartError, DartNoise};
use ndap_models::planner::{ActionChunk, PlanError, PlanInput, PlanMode, PlanOutcome, Planner};
use ndap_rt::task::pusht::{GOAL_POSE, TABLE_SIZE};
use ndap_sim::expert::{Expert, ExpertParams};
use ndap_sim::physics::PhysicsParams;

/// The sim-harness expert, one target per 10 Hz tick; with DART noise it
/// executes its target plus a perturbation and records the target itself
/// ([`ndap_models::dart`]).
pub struct ExpertPlanner {
    expert: Expert,
    dart: Option<DartNoise>,
    intended_m: Option<[f64; 2]>,
}

impl ExpertPlanner {
    fn with_params(config: &Config, seed: u64, params: ExpertParams) -> Self {
        // The configured world: with `--perturb` the expert keeps planning
        // on it while each demonstration runs on its drawn one.
        let physics = PhysicsParams {
            tick_dt: 1.0 / f64::from(config.sim.rate_hz),
            // Insert-T: the expert's lookahead rolls out the fixture too.
            slot_fixture: config.task.name == ndap_config::TaskName::InsertT,
            ..PhysicsParams::default()
        }
        .with_sim_config(&config.sim);
        Self {
            expert: Expert::new(params, &physics, seed),
            dart: None,
            intended_m: None,
        }
    }

    /// The same expert under DART noise of `noise_mm` per axis (0: none);
    /// `replan_every_decision`: see [`ExpertParams::replan_every_decision`].
    pub fn with_dart(
        config: &Config,
        noise_mm: f64,
        replan_every_decision: bool,
    ) -> Result<Self, DartError> {
        ndap_models::dart::validate_noise_mm(noise_mm)?;
        let params = ExpertParams {
            replan_every_decision,
            ..ExpertParams::default()
        };
        let mut p = Self::with_params(config, 0, params);
        if noise_mm > 0.0 {
            p.dart = Some(DartNoise::new(noise_mm, DART_RHO, 0)?);
        }
        Ok(p)
    }
}

impl Planner for ExpertPlanner {
    fn name(&self) -> &'static str {
        "expert"
    }
    fn reset(&mut self) {
        self.expert.reset();
        self.intended_m = None;
        if let Some(d) = &mut self.dart {
            d.reset();
        }
    }
    fn begin_episode(&mut self, episode_seed: u64) {
        self.reset();
        if let Some(d) = &mut self.dart {
            // Each demonstration its own perturbation sequence.
            *d = DartNoise::new(d.noise_mm(), DART_RHO, episode_seed ^ DART_SEED_SALT)
                .expect("validated at construction");
        }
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
        let intended = self
            .expert
            .act(input.state.block, input.state.pusher_xy, GOAL_POSE);
        let executed = match &mut self.dart {
            Some(d) => {
                let e = d.next_offset_m();
                [
                    (intended[0] + e[0]).clamp(0.0, TABLE_SIZE),
                    (intended[1] + e[1]).clamp(0.0, TABLE_SIZE),
                ]
            }
            None => intended,
        };
        self.intended_m = self.dart.is_some().then_some(intended);
        chunk.targets_m[0] = executed;
        chunk.len = 1;
        Ok(PlanOutcome::NewChunk)
    }
    fn recorded_target_m(&self) -> Option<[f64; 2]> {
        self.intended_m
    }
}

/// Tick-to-tick correlation of the demonstrations' DART noise.
const DART_RHO: f64 = ndap_models::dart::DEFAULT_RHO;
/// Keeps the noise stream apart from other users of the episode seed (the
/// initial state is drawn from the same seed).
const DART_SEED_SALT: u64 = 0xDA27_0000_0000_0001;

/// The task-agnostic random pusher of the dynamics data.
pub fn random_pusher(seed: u64) -> Box<dyn Planner> {
    Box::new(ndap_models::interaction::RandomPusher::new(
        ndap_models::interaction::RandomPusherOptions::default(),
        seed,
    ))
}
