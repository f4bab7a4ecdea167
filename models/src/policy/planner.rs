//! [`DiffusionPlanner`]: the diffusion policy behind the planner interface.
//!
//! Each 10 Hz tick it records the observation; every `n_action_steps`
//! ticks (or fewer, [`DiffusionPlanner::set_replan_steps`]; and on tick 0, or when the tick count jumps backwards: a new
//! episode) it samples an action sequence and hands over the executed
//! slice, steps `n_obs − 1 .. n_obs − 1 + n_action` of the sequence (DP's
//! convention: step `n_obs − 1` is the action for the newest observation).
//! With a [`ChunkSelector`] ([`DiffusionPlanner::set_selector`]) each
//! replan samples N sequences and executes the one the dynamics model
//! rolls out nearest the goal (`super::select`).
//! After construction `step` never allocates: the history, conditioning and
//! action buffers are owned, the sampler's too, and the noise comes from a
//! stack RNG.

use std::path::Path;

use super::PolicyError;
use super::dataset::Horizons;
use super::file::TrainedPolicy;
use super::noise::GaussianRng;
use super::normalizer::PolicyNormalizer;
use super::sampler::RuntimeSampler;
use super::select::{ChunkSelector, SelectStats};
use crate::obs::{ACTION_DIM, OBS_DIM, ObsFrame, action_from_frame, action_to_m, observation_in};
use crate::planner::{ActionChunk, PlanError, PlanInput, PlanMode, PlanOutcome, Planner};

pub struct DiffusionPlanner {
    sampler: RuntimeSampler,
    normalizer: PolicyNormalizer,
    horizons: Horizons,
    /// The frame the network sees and writes in; targets go back to the
    /// table from the newest observed state.
    frame: ObsFrame,
    seed: u64,
    rng: GaussianRng,
    /// The last `n_obs` observations, oldest first (raw, mm).
    history: Vec<f32>,
    has_history: bool,
    /// The normalised conditioning and the sampled sequence.
    cond: Vec<f32>,
    actions: Vec<f32>,
    /// Tick of the newest chunk.
    planned_at: Option<u64>,
    /// Ticks between samples, 1..=n_action_steps.
    replan_every: u64,
    /// Chooses among `candidates` samples per replan, when set.
    selector: Option<ChunkSelector>,
    /// `[candidates][sample_len]`, raw mm (empty without a selector).
    candidates: Vec<f32>,
}

impl DiffusionPlanner {
    /// Runs `policy` with its own sampler; `seed` seeds the sampling noise
    /// (and is restored by `reset`).
    pub fn new(policy: &TrainedPolicy, seed: u64) -> Result<Self, PolicyError> {
        let sampler = RuntimeSampler::new(policy)?;
        Ok(Self::with_sampler(sampler, policy, seed))
    }

    /// As [`Self::new`] with the network on `isa`'s kernels (tests force
    /// every path this CPU runs).
    pub fn with_isa(
        policy: &TrainedPolicy,
        seed: u64,
        isa: crate::kernels::Isa,
    ) -> Result<Self, PolicyError> {
        let net =
            crate::runtime::UnetRuntime::from_varmap_isa(&policy.meta.unet, &policy.weights, isa)?;
        let sampler = RuntimeSampler::from_runtime(net, &policy.meta);
        Ok(Self::with_sampler(sampler, policy, seed))
    }

    /// Loads a policy file (see [`TrainedPolicy::load`]).
    pub fn load(path: &Path, seed: u64) -> Result<Self, PolicyError> {
        Self::new(&TrainedPolicy::load(path)?, seed)
    }

    fn with_sampler(sampler: RuntimeSampler, policy: &TrainedPolicy, seed: u64) -> Self {
        let h = policy.meta.horizons;
        Self {
            normalizer: policy.meta.normalizer.clone(),
            history: vec![0.0; h.n_obs_steps * OBS_DIM],
            has_history: false,
            cond: vec![0.0; h.n_obs_steps * OBS_DIM],
            actions: vec![0.0; sampler.sample_len()],
            sampler,
            horizons: h,
            frame: policy.meta.frame(),
            seed,
            rng: GaussianRng::new(seed),
            planned_at: None,
            replan_every: h.n_action_steps as u64,
            selector: None,
            candidates: Vec::new(),
        }
    }

    /// Samples `selector.candidates()` sequences per replan and executes
    /// the one `selector` picks (module docs). The first candidate uses
    /// the noise the plain policy would have used.
    pub fn set_selector(&mut self, selector: ChunkSelector) {
        self.candidates = vec![0.0; selector.candidates() * self.actions.len()];
        self.selector = Some(selector);
    }

    /// The selector's counters (`None` without one).
    pub fn select_stats(&self) -> Option<SelectStats> {
        self.selector.as_ref().map(ChunkSelector::stats)
    }

    /// Samples a new chunk every `steps` ticks instead of every
    /// `n_action_steps` (the chunk still holds `n_action_steps` targets, so
    /// a late sample never leaves the servo loop without one). Receding the
    /// horizon sooner lets the policy correct the arm's tracking lag and
    /// the block's response within a chunk. Refuses 0 and values above
    /// `n_action_steps`, naming the valid range.
    pub fn set_replan_steps(&mut self, steps: usize) -> Result<(), String> {
        let n = self.horizons.n_action_steps;
        if steps == 0 || steps > n {
            return Err(format!(
                "replan steps {steps} must be in 1..={n} (the policy's n_action_steps)"
            ));
        }
        self.replan_every = steps as u64;
        Ok(())
    }

    /// Ticks between samples (see [`Self::set_replan_steps`]).
    pub fn replan_steps(&self) -> usize {
        self.replan_every as usize
    }

    pub fn sampler(&self) -> &RuntimeSampler {
        &self.sampler
    }

    fn push_observation(&mut self, obs: &[f32; OBS_DIM], restart: bool) {
        if restart || !self.has_history {
            // DP's environment wrapper pads the first window by repeating
            // the first observation; the training windows do the same.
            for slot in self.history.chunks_exact_mut(OBS_DIM) {
                slot.copy_from_slice(obs);
            }
            self.has_history = true;
        } else {
            self.history.copy_within(OBS_DIM.., 0);
            let n = self.history.len();
            self.history[n - OBS_DIM..].copy_from_slice(obs);
        }
    }
}

impl Planner for DiffusionPlanner {
    fn name(&self) -> &'static str {
        "dp"
    }

    fn reset(&mut self) {
        self.has_history = false;
        self.planned_at = None;
        self.rng.reseed(self.seed);
    }

    fn begin_episode(&mut self, episode_seed: u64) {
        self.reset();
        self.rng
            .reseed(super::noise::episode_seed(self.seed, episode_seed));
    }

    fn mode(&self) -> PlanMode {
        PlanMode::Policy
    }

    fn step(
        &mut self,
        input: &PlanInput,
        chunk: &mut ActionChunk,
    ) -> Result<PlanOutcome, PlanError> {
        if !input.state.is_finite() {
            return Err(PlanError::BadInput);
        }
        let tick = input.tick;
        let restart = tick == 0 || self.planned_at.is_some_and(|p| tick < p);
        let mut obs = [0.0f32; OBS_DIM];
        observation_in(self.frame, &input.state, &mut obs);
        self.push_observation(&obs, restart);
        let due = match self.planned_at {
            None => true,
            Some(p) => restart || tick - p >= self.replan_every,
        };
        if !due {
            return Ok(PlanOutcome::Keep);
        }
        self.cond.copy_from_slice(&self.history);
        self.normalizer.obs.normalize(&mut self.cond);
        let first = self.horizons.n_obs_steps - 1;
        // One draw: sample, refuse NaN, back to mm. On an error `planned_at`
        // is left alone: the next tick tries again while the servo loop
        // keeps executing the previous chunk.
        let (sampler, rng, normalizer, cond, frame) = (
            &mut self.sampler,
            &mut self.rng,
            &self.normalizer,
            &self.cond,
            self.frame,
        );
        let from = input.state;
        let mut draw = |seq: &mut [f32]| {
            sampler.sample(cond, rng, seq);
            if seq.iter().any(|v| !v.is_finite()) {
                return Err(PlanError::NonFinite);
            }
            normalizer.action.unnormalize(seq);
            if frame != ObsFrame::Table {
                for a in seq.chunks_exact_mut(ACTION_DIM) {
                    let t = action_from_frame(frame, &from, [a[0], a[1]]);
                    a.copy_from_slice(&t);
                }
            }
            Ok(())
        };
        match &mut self.selector {
            None => draw(&mut self.actions)?,
            Some(selector) => {
                let len = self.actions.len();
                for seq in self.candidates.chunks_exact_mut(len) {
                    draw(seq)?;
                }
                let row = input.state.to_row();
                let k = selector.choose(&row, &self.candidates, len / ACTION_DIM, first);
                self.actions
                    .copy_from_slice(&self.candidates[k * len..(k + 1) * len]);
            }
        }
        let n = self.horizons.n_action_steps;
        for (i, a) in self.actions[first * ACTION_DIM..(first + n) * ACTION_DIM]
            .chunks_exact(ACTION_DIM)
            .enumerate()
        {
            chunk.targets_m[i] = action_to_m([a[0], a[1]]);
        }
        chunk.len = n;
        self.planned_at = Some(tick);
        Ok(PlanOutcome::NewChunk)
    }
}
