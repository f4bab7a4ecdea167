//! Warm-started MPPI on a batched dynamics model, and the [`Planner`] that
//! runs it at 10 Hz.
//!
//! One replan:
//! 1. **Warm start**: shift the previous plan one step (the first action
//!    has been executed) and repeat its last action at the end; a cold
//!    start (first replan, after `reset`, or when the pusher is far from
//!    where the plan left it) holds the pusher where it is.
//! 2. `iterations` times: draw K AR(1) noise sequences (sample 0 gets none,
//!    so the current plan is always among the candidates), add them to the
//!    plan, **clamp** each sequence to the action bounds (each step at most
//!    `max_step_mm` from the previous target, every target on the table),
//!    roll all K out through the model (one batched step per horizon step),
//!    and replace the plan by the exp(−(c − min)/(λ·(max − min)))-weighted
//!    average of the clamped sequences. The temperature is relative to the
//!    iteration's cost spread, so the update stays equally selective far
//!    from the target (costs differ by metres) and close to it (they differ
//!    by fractions of a millimetre); a fixed λ in cost units averaged
//!    nearly all samples in one case and a single one in the other. Averaging the clamped sequences (rather than
//!    adding weighted raw noise) is pytorch_mppi's "noise recomputed after
//!    clamping"; the bounds are convex, so the average satisfies them too.
//! 3. A NaN or Inf anywhere in the costs (the model blew up) discards the
//!    whole replan: the previous plan is restored, a counter is bumped and
//!    the caller gets [`MppiError::NonFinite`].
//!
//! Every buffer is sized in [`Mppi::new`]; a replan never allocates.

use ndap_config::MppiConfig;
use ndap_rt::task::Pose2;
use ndap_rt::task::pusht::GOAL_POSE;

use super::cost::{CostModel, CostTarget, CostWeights, RegionGoal};
use super::noise::{Gaussian, fill_ar1};
use super::primitives;
use super::{ACTION_MAX_MM, ACTION_MIN_MM, MppiError};
use crate::dynamics::{BatchDynamics, DynamicsRuntime};
use crate::obs::{ACTION_DIM, STATE_DIM, TaskState, action_to_m};
use crate::planner::{
    ActionChunk, MAX_CHUNK, PlanError, PlanInput, PlanMode, PlanOutcome, Planner,
};

/// A warm start is dropped when the pusher is more than this many step
/// bounds away from the plan's last executed target (the servo follows a
/// target within about one tick, so a healthy loop is well inside it).
const STALE_STEPS: f32 = 3.0;

/// Counters and the last replan's numbers, for status and logs.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MppiStats {
    pub replans: u64,
    /// Replans discarded because a rollout produced NaN or Inf.
    pub non_finite: u64,
    /// Lowest and weighted-mean sample cost of the last iteration.
    pub last_min_cost: f32,
    pub last_mean_cost: f32,
    /// Effective sample size 1/Σw² of the last iteration (1..=K): how many
    /// samples the update really averaged.
    pub last_ess: f32,
    /// Replans that started cold (no plan to shift, a stale one, or warm
    /// start off).
    pub cold_starts: u64,
    /// Replans whose plan was replaced by a push primitive.
    pub primitive_wins: u64,
}

pub struct Mppi<D: BatchDynamics = DynamicsRuntime> {
    model: D,
    k: usize,
    h: usize,
    iterations: usize,
    /// Temperature as a fraction of each iteration's cost spread.
    lambda: f32,
    sigma: f32,
    rho: f32,
    max_step: f32,
    weights: CostWeights,
    warm_start: bool,
    /// Push primitives in the first iteration's samples 1..=primitives.
    primitives: usize,
    /// One primitive's H targets, before the step bound.
    primitive_buf: Vec<[f32; ACTION_DIM]>,
    /// `mppi.committed_steps`: leading steps of a warm-started plan that a
    /// replan keeps (the step being executed while it runs).
    committed_steps: usize,
    /// The plan: H pusher targets, mm.
    u: Vec<[f32; ACTION_DIM]>,
    u_saved: Vec<[f32; ACTION_DIM]>,
    /// The target executed before `u[0]` (the step bound's reference);
    /// `None` until the first replan.
    prev_action: Option<[f32; ACTION_DIM]>,
    prev_saved: Option<[f32; ACTION_DIM]>,
    /// Sampled sequences and their noise, step-major `[H][K]`.
    samples: Vec<[f32; ACTION_DIM]>,
    noise: Vec<[f32; ACTION_DIM]>,
    cur: Vec<[f32; STATE_DIM]>,
    next: Vec<[f32; STATE_DIM]>,
    cost: Vec<f32>,
    /// Per sample, the closest the pusher came to the T so far (cost units).
    closest: Vec<f32>,
    weight: Vec<f32>,
    gauss: Gaussian,
    seed: u64,
    stats: MppiStats,
}

fn check_cfg(cfg: &MppiConfig, capacity: usize) -> Result<(), MppiError> {
    let bad = |field: &'static str, why: String| Err(MppiError::Config { field, why });
    if cfg.samples < 2 || cfg.samples as usize > capacity {
        return bad(
            "mppi.samples",
            format!(
                "{} must be in 2..={capacity} (the model's batch capacity)",
                cfg.samples
            ),
        );
    }
    if cfg.horizon_steps == 0 {
        return bad("mppi.horizon_steps", "must be at least 1".into());
    }
    if cfg.iterations == 0 {
        return bad("mppi.iterations", "must be at least 1".into());
    }
    if cfg.committed_steps != 0 && cfg.committed_steps >= cfg.horizon_steps {
        return bad(
            "mppi.committed_steps",
            format!(
                "{} must be below mppi.horizon_steps ({}): a replan needs steps of its own",
                cfg.committed_steps, cfg.horizon_steps
            ),
        );
    }
    if cfg.primitives != 0 && cfg.primitives >= cfg.samples {
        return bad(
            "mppi.primitives",
            format!(
                "{} must be below mppi.samples ({}): sample 0 is the current plan",
                cfg.primitives, cfg.samples
            ),
        );
    }
    let positive = [
        ("mppi.temperature", cfg.temperature),
        ("mppi.max_step_mm", cfg.max_step_mm),
    ];
    for (field, v) in positive {
        if !(v.is_finite() && v > 0.0) {
            return bad(field, format!("{v} must be a positive number"));
        }
    }
    let non_negative = [
        ("mppi.noise_sigma_mm", cfg.noise_sigma_mm),
        ("mppi.weight_pose", cfg.weight_pose),
        ("mppi.weight_approach", cfg.weight_approach),
        ("mppi.weight_smooth", cfg.weight_smooth),
        ("mppi.weight_center", cfg.weight_center),
        ("mppi.weight_behind", cfg.weight_behind),
    ];
    for (field, v) in non_negative {
        if !(v.is_finite() && v >= 0.0) {
            return bad(field, format!("{v} must be a finite number ≥ 0"));
        }
    }
    if !(0.0..1.0).contains(&cfg.noise_correlation) {
        return bad(
            "mppi.noise_correlation",
            format!("{} must be in [0, 1)", cfg.noise_correlation),
        );
    }
    Ok(())
}

/// Moves `a` to at most `max_step` from `prev`, then onto the table.
#[inline(always)]
fn bound(a: [f32; 2], prev: [f32; 2], max_step: f32) -> [f32; 2] {
    let (dx, dy) = (a[0] - prev[0], a[1] - prev[1]);
    let d2 = dx * dx + dy * dy;
    let (dx, dy) = if d2 > max_step * max_step {
        let s = max_step / d2.sqrt();
        (dx * s, dy * s)
    } else {
        (dx, dy)
    };
    // The box is convex and holds `prev`, so clamping never lengthens the step.
    [
        (prev[0] + dx).clamp(ACTION_MIN_MM, ACTION_MAX_MM),
        (prev[1] + dy).clamp(ACTION_MIN_MM, ACTION_MAX_MM),
    ]
}

impl<D: BatchDynamics> Mppi<D> {
    pub fn new(cfg: &MppiConfig, model: D) -> Result<Self, MppiError> {
        check_cfg(cfg, model.capacity())?;
        let (k, h) = (cfg.samples as usize, cfg.horizon_steps as usize);
        Ok(Self {
            model,
            k,
            h,
            iterations: cfg.iterations as usize,
            lambda: cfg.temperature as f32,
            sigma: cfg.noise_sigma_mm as f32,
            rho: cfg.noise_correlation as f32,
            max_step: cfg.max_step_mm as f32,
            weights: CostWeights {
                pose: cfg.weight_pose as f32,
                approach: cfg.weight_approach as f32,
                smooth: cfg.weight_smooth as f32,
                center: cfg.weight_center as f32,
                behind: cfg.weight_behind as f32,
            },
            warm_start: cfg.warm_start,
            primitives: cfg.primitives as usize,
            primitive_buf: vec![[0.0; ACTION_DIM]; h],
            committed_steps: cfg.committed_steps as usize,
            u: vec![[0.0; ACTION_DIM]; h],
            u_saved: vec![[0.0; ACTION_DIM]; h],
            prev_action: None,
            prev_saved: None,
            samples: vec![[0.0; ACTION_DIM]; h * k],
            noise: vec![[0.0; ACTION_DIM]; h * k],
            cur: vec![[0.0; STATE_DIM]; k],
            next: vec![[0.0; STATE_DIM]; k],
            cost: vec![0.0; k],
            closest: vec![0.0; k],
            weight: vec![0.0; k],
            gauss: Gaussian::new(cfg.seed),
            seed: cfg.seed,
            stats: MppiStats::default(),
        })
    }

    pub fn samples(&self) -> usize {
        self.k
    }

    pub fn horizon(&self) -> usize {
        self.h
    }

    pub fn iterations(&self) -> usize {
        self.iterations
    }

    pub fn stats(&self) -> MppiStats {
        self.stats
    }

    /// The current plan (empty before the first replan).
    pub fn plan(&self) -> &[[f32; ACTION_DIM]] {
        if self.prev_action.is_some() {
            &self.u
        } else {
            &[]
        }
    }

    pub fn model(&self) -> &D {
        &self.model
    }

    pub fn model_mut(&mut self) -> &mut D {
        &mut self.model
    }

    /// Sample-steps rolled out per replan (K × H × iterations).
    pub fn sample_steps_per_replan(&self) -> u64 {
        (self.k * self.h * self.iterations) as u64
    }

    /// Changes the noise's standard deviation (mm), e.g. to explore less
    /// once the block is close to its target.
    pub fn set_noise_sigma_mm(&mut self, sigma: f32) {
        self.sigma = sigma.max(0.0);
    }

    /// Forgets the plan and restarts the noise stream: a new episode
    /// replans exactly as a fresh planner would.
    pub fn reset(&mut self) {
        self.prev_action = None;
        self.gauss = Gaussian::new(self.seed);
    }

    /// A reset whose sampling noise comes from `episode_seed` mixed with the
    /// configured seed, so evaluation episodes do not share one stream.
    pub fn reset_for_episode(&mut self, episode_seed: u64) {
        self.prev_action = None;
        self.gauss = Gaussian::new(crate::policy::noise::episode_seed(self.seed, episode_seed));
    }

    /// Step 1 of a replan: the plan one step later. Public so the warm
    /// start can be tested on its own.
    pub fn shift_plan(&mut self) {
        if self.prev_action.is_none() {
            return;
        }
        self.prev_action = Some(self.u[0]);
        self.u.copy_within(1.., 0);
        // `copy_within` leaves the last element as it was: the old last
        // action, which is the fill we want.
    }

    /// Plans from `state` (`[block x mm, y mm, θ rad, pusher x mm, y mm]`)
    /// toward the block pose `target` (`[x mm, y mm, θ rad]`), returning
    /// the H-step plan of pusher targets (mm). Never allocates.
    pub fn replan(
        &mut self,
        state: &[f32; STATE_DIM],
        target: &[f32; 3],
    ) -> Result<&[[f32; ACTION_DIM]], MppiError> {
        if !target.iter().all(|v| v.is_finite()) {
            return Err(MppiError::BadState);
        }
        self.replan_to(state, CostTarget::Pose(*target))
    }

    /// As [`Self::replan`], into the support region R ([`RegionGoal`]).
    pub fn replan_into(
        &mut self,
        state: &[f32; STATE_DIM],
        goal: &RegionGoal,
    ) -> Result<&[[f32; ACTION_DIM]], MppiError> {
        self.replan_to(state, CostTarget::Region(goal))
    }

    fn replan_to(
        &mut self,
        state: &[f32; STATE_DIM],
        target: CostTarget<'_>,
    ) -> Result<&[[f32; ACTION_DIM]], MppiError> {
        if !state.iter().all(|v| v.is_finite()) {
            return Err(MppiError::BadState);
        }
        self.u_saved.copy_from_slice(&self.u);
        self.prev_saved = self.prev_action;
        let pusher = [state[3], state[4]];
        // A plan the pusher is nowhere near (another planner drove it
        // meanwhile, or the servo held it) would anchor the step bound at
        // a stale point: start cold instead.
        let stale = self.prev_action.is_some_and(|p| {
            (p[0] - pusher[0]).hypot(p[1] - pusher[1]) > STALE_STEPS * self.max_step
        });
        // Only a warm-started plan is being executed: a cold start commits
        // to nothing.
        let committed = if self.warm_start && self.prev_action.is_some() && !stale {
            self.shift_plan();
            self.committed_steps
        } else {
            self.u.fill(pusher);
            self.prev_action = Some(pusher);
            self.stats.cold_starts += 1;
            0
        };
        let anchor = self.prev_action.expect("set above");
        // The shifted plan was bounded relative to the old first action;
        // project it again in case the anchor moved (e.g. after a reset).
        let mut prev = anchor;
        for a in self.u.iter_mut() {
            *a = bound(*a, prev, self.max_step);
            prev = *a;
        }
        let cost = CostModel::new(target, self.weights);
        for i in 0..self.iterations {
            if let Err(e) = self.iterate(state, anchor, committed, &cost, i == 0) {
                self.u.copy_from_slice(&self.u_saved);
                self.prev_action = self.prev_saved;
                self.stats.non_finite += 1;
                return Err(e);
            }
        }
        self.stats.replans += 1;
        Ok(&self.u)
    }

    /// One sample–rollout–update round. The first `committed` steps of
    /// `u` are the same in every sample and are left as they are.
    fn iterate(
        &mut self,
        state: &[f32; STATE_DIM],
        anchor: [f32; 2],
        committed: usize,
        cost: &CostModel,
        first: bool,
    ) -> Result<(), MppiError> {
        let (k, h) = (self.k, self.h);
        fill_ar1(&mut self.gauss, self.sigma, self.rho, h, k, &mut self.noise);
        for t in 0..h {
            self.noise[t * k] = [0.0; 2];
        }
        // The committed steps carry no noise, so every sample keeps them.
        self.noise[..committed * k].fill([0.0; 2]);
        // Samples 1..=n are push primitives in the first iteration; with
        // committed steps, each starts where those end.
        let n_prim = if first { self.primitives } else { 0 };
        if n_prim > 0 {
            let block = [state[0], state[1], state[2]];
            let offset = 0.5 + 0.5 * self.gauss.sample().clamp(-1.0, 1.0);
            let start = committed.checked_sub(1).map_or(anchor, |t| self.u[t]);
            for j in 1..=n_prim {
                let p = primitives::draw(block, j - 1, n_prim, offset, &mut self.gauss);
                p.targets(block, start, self.max_step, &mut self.primitive_buf);
                for t in 0..committed {
                    self.samples[t * k + j] = self.u[t];
                }
                let mut prev = start;
                for t in committed..h {
                    let a = bound(self.primitive_buf[t - committed], prev, self.max_step);
                    self.samples[t * k + j] = a;
                    prev = a;
                }
            }
        }
        for t in 0..h {
            for j in (0..k).filter(|&j| j == 0 || j > n_prim) {
                let prev = if t == 0 {
                    anchor
                } else {
                    self.samples[(t - 1) * k + j]
                };
                let e = self.noise[t * k + j];
                let v = [self.u[t][0] + e[0], self.u[t][1] + e[1]];
                self.samples[t * k + j] = bound(v, prev, self.max_step);
            }
        }
        self.cur.fill(*state);
        self.cost.fill(0.0);
        self.closest.fill(f32::INFINITY);
        let inv_h = 1.0 / h as f32;
        for t in 0..h {
            let acts = &self.samples[t * k..(t + 1) * k];
            self.model.step_batch(&self.cur, acts, &mut self.next);
            for (j, a) in acts.iter().enumerate() {
                let prev = if t == 0 {
                    anchor
                } else {
                    self.samples[(t - 1) * k + j]
                };
                self.cost[j] += inv_h * cost.running(&self.next[j], a, &prev);
                self.closest[j] = CostModel::closer(self.closest[j], &self.next[j]);
            }
            std::mem::swap(&mut self.cur, &mut self.next);
        }
        // Terminal: where the block ends up counts as much again as the
        // whole running average, so plans that finish at the target win
        // over plans that pass by it; then the closest the pusher came to
        // the block; with R as the target, also where the pusher ends up
        // (lined up for the next push).
        let (mut min, mut max) = (f32::INFINITY, f32::NEG_INFINITY);
        for j in 0..k {
            self.cost[j] += cost.terminal(&self.cur[j], self.closest[j]);
            if !self.cost[j].is_finite() {
                return Err(MppiError::NonFinite);
            }
            min = min.min(self.cost[j]);
            max = max.max(self.cost[j]);
        }
        // A primitive is adopted whole (averaging pushes from different
        // faces would mean nothing), and only when it beats every
        // perturbation of the current plan; the next iterations refine it.
        if n_prim > 0 {
            let best = (0..k)
                .min_by(|&a, &b| self.cost[a].total_cmp(&self.cost[b]))
                .expect("k ≥ 2");
            if (1..=n_prim).contains(&best) {
                for t in 0..h {
                    self.u[t] = self.samples[t * k + best];
                }
                self.stats.primitive_wins += 1;
                self.stats.last_min_cost = min;
                self.stats.last_mean_cost = self.cost[best];
                self.stats.last_ess = 1.0;
                return Ok(());
            }
        }
        // All costs equal (spread 0): every sample weighs the same.
        let inv_temp = 1.0 / (self.lambda * (max - min)).max(f32::MIN_POSITIVE);
        let mut sum = 0.0;
        for j in 0..k {
            // Primitives that lost take no part in the average.
            let w = if (1..=n_prim).contains(&j) {
                0.0
            } else {
                (-(self.cost[j] - min) * inv_temp).exp()
            };
            self.weight[j] = w;
            sum += w;
        }
        // sum ≥ 1: the best sample (not a primitive, or it would have been
        // adopted above) has weight exp(0).
        let (mut ess_den, mut mean) = (0.0, 0.0);
        for j in 0..k {
            self.weight[j] /= sum;
            ess_den += self.weight[j] * self.weight[j];
            mean += self.weight[j] * self.cost[j];
        }
        // The committed steps are every sample's: their average is
        // themselves, kept exact.
        for t in committed..h {
            let mut acc = [0.0f32; 2];
            for j in 0..k {
                let (w, a) = (self.weight[j], self.samples[t * k + j]);
                acc[0] += w * a[0];
                acc[1] += w * a[1];
            }
            self.u[t] = acc;
        }
        self.stats.last_min_cost = min;
        self.stats.last_mean_cost = mean;
        self.stats.last_ess = 1.0 / ess_den;
        Ok(())
    }
}

/// MPPI as the 10 Hz planner: each tick it replans toward its target and
/// hands the servo loop the first `chunk_steps` actions of the plan (more
/// than one, so the pusher keeps moving along the plan if the next replan
/// is late).
pub struct MppiPlanner<D: BatchDynamics = DynamicsRuntime> {
    mppi: Mppi<D>,
    target: PlannerTarget,
    chunk_steps: usize,
}

/// What [`MppiPlanner`] plans toward.
#[derive(Debug, Clone)]
pub enum PlannerTarget {
    /// A block pose `[x mm, y mm, θ rad]` (the task goal).
    Pose([f32; 3]),
    /// Into the support region R (NDAP's MPPI mode).
    Region(RegionGoal),
}

/// A block pose in metres to the planner's `[mm, mm, rad]`.
fn target_row(p: &Pose2) -> [f32; 3] {
    [(p.x * 1e3) as f32, (p.y * 1e3) as f32, p.theta as f32]
}

impl<D: BatchDynamics> MppiPlanner<D> {
    /// Plans toward the block pose `target`, emitting `chunk_steps`
    /// (1..=min(H, 16)) actions per tick.
    pub fn new(mppi: Mppi<D>, target: Pose2, chunk_steps: usize) -> Result<Self, MppiError> {
        if !target.is_finite() {
            return Err(MppiError::Config {
                field: "target",
                why: "the target pose is not finite".into(),
            });
        }
        Self::with_target(mppi, PlannerTarget::Pose(target_row(&target)), chunk_steps)
    }

    /// Plans into the support region R.
    pub fn into_region(
        mppi: Mppi<D>,
        goal: RegionGoal,
        chunk_steps: usize,
    ) -> Result<Self, MppiError> {
        Self::with_target(mppi, PlannerTarget::Region(goal), chunk_steps)
    }

    fn with_target(
        mppi: Mppi<D>,
        target: PlannerTarget,
        chunk_steps: usize,
    ) -> Result<Self, MppiError> {
        let most = mppi.horizon().min(MAX_CHUNK);
        if chunk_steps == 0 || chunk_steps > most {
            return Err(MppiError::Config {
                field: "chunk_steps",
                why: format!("{chunk_steps} must be in 1..={most} (horizon and chunk limit)"),
            });
        }
        Ok(Self {
            mppi,
            target,
            chunk_steps,
        })
    }

    /// Plans toward the task's goal pose.
    pub fn towards_goal(mppi: Mppi<D>, chunk_steps: usize) -> Result<Self, MppiError> {
        Self::new(mppi, GOAL_POSE, chunk_steps)
    }

    /// Plans toward the block pose `target` from now on.
    pub fn set_target(&mut self, target: Pose2) {
        self.target = PlannerTarget::Pose(target_row(&target));
    }

    pub fn target(&self) -> &PlannerTarget {
        &self.target
    }

    pub fn mppi(&self) -> &Mppi<D> {
        &self.mppi
    }

    pub fn mppi_mut(&mut self) -> &mut Mppi<D> {
        &mut self.mppi
    }
}

impl<D: BatchDynamics> Planner for MppiPlanner<D> {
    fn name(&self) -> &'static str {
        "mppi"
    }

    fn reset(&mut self) {
        self.mppi.reset();
    }

    fn begin_episode(&mut self, episode_seed: u64) {
        self.mppi.reset_for_episode(episode_seed);
    }

    fn mode(&self) -> PlanMode {
        PlanMode::Mppi
    }

    fn step(
        &mut self,
        input: &PlanInput,
        chunk: &mut ActionChunk,
    ) -> Result<PlanOutcome, PlanError> {
        if !input.state.is_finite() {
            return Err(PlanError::BadInput);
        }
        let row = TaskState::to_row(&input.state);
        let n = self.chunk_steps;
        let planned = match &self.target {
            PlannerTarget::Pose(p) => self.mppi.replan(&row, p),
            PlannerTarget::Region(r) => self.mppi.replan_into(&row, r),
        };
        match planned {
            Ok(plan) => {
                for (dst, a) in chunk.targets_m.iter_mut().zip(&plan[..n]) {
                    *dst = action_to_m(*a);
                }
                chunk.len = n;
                Ok(PlanOutcome::NewChunk)
            }
            Err(MppiError::BadState) => Err(PlanError::BadInput),
            Err(_) => Err(PlanError::NonFinite),
        }
    }
}
