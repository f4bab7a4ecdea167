//! Training the dynamics MLP on random interactions: AdamW on a multi-step
//! open-loop rollout loss.
//!
//! # The loss
//! A window of `rollout_steps` (default 10) consecutive steps is taken from
//! an episode. Starting from its first true state the model is stepped with
//! the recorded actions, **fed its own predictions**, and at every step the
//! predicted state is compared with the recorded one through the block's 9
//! keypoints (mm) plus the pusher (weighted by `pusher_weight`):
//!
//! `loss = mean_k mean_batch [ mean_i ‖kp_i(ŝ_k) − kp_i(s_k)‖² + w_p ‖p̂_k − p_k‖² ] / σ²`
//!
//! Keypoints fold position and rotation into one unit (mm) with the lever
//! arms of the real block, and they are what MPPI's cost and the evaluation
//! measure. σ² is the same quantity for a one-step *zero-motion* prediction
//! over the training data, so a loss of 1 at one step means "no better than
//! predicting that nothing moves". Training through the rollout (backprop
//! through all steps) teaches the model to stay accurate on its own
//! predictions, which is how MPPI uses it (key_dynam's recipe).
//!
//! Deterministic for a seed: initialisation, the held-out split and the
//! batch sampling all come from one ChaCha stream, and candle's CPU kernels
//! are deterministic for a fixed thread count.

use std::sync::Arc;
use std::time::Instant;

use candle_core::{D, Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::DynamicsError;
use super::engine::RolloutLoss;
use super::file::{DynamicsWeights, TrainingMeta};
use super::model::DynamicsModel;
use super::norm::Normaliser;
use crate::data::TrajectorySet;
use crate::engine::optim::AdamW as FlatAdamW;
use crate::engine::pool::{Pool, ShardedLoss};
use crate::engine::{EngineError, EngineRun};
use crate::progress::Progress;
use ndap_rt::task::pusht::KEYPOINTS9_LOCAL_MM;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrainOptions {
    /// Hidden widths. Two layers of 256 keep MPPI's default replan (256
    /// samples × 12 steps × 2 iterations) within budget on one core.
    pub hidden: Vec<usize>,
    /// Open-loop rollout length of the loss, steps.
    pub rollout_steps: usize,
    /// Windows per batch.
    pub batch: usize,
    /// Optimiser steps.
    pub steps: usize,
    pub lr: f64,
    pub weight_decay: f64,
    /// Linear learning-rate warm-up, then cosine decay to 0.
    pub warmup_steps: usize,
    /// Weight of the pusher's squared error relative to the block keypoints'
    /// mean. 1 by default: the pusher's position decides the next contact,
    /// so a rollout that loses the pusher loses the block a step later.
    pub pusher_weight: f64,
    /// Fraction of episodes held out for the validation loss.
    pub val_fraction: f64,
    pub seed: u64,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256],
            rollout_steps: 10,
            batch: 256,
            steps: 4000,
            lr: 1e-3,
            weight_decay: 1e-4,
            warmup_steps: 100,
            pusher_weight: 1.0,
            val_fraction: 0.1,
            seed: 0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrainSummary {
    pub steps: usize,
    /// Exponential moving average of the batch loss at the end.
    pub final_train_loss: f64,
    /// Rollout loss on held-out episodes and the zero-motion baseline's
    /// (NaN when nothing was held out).
    pub val_loss: f64,
    pub val_baseline_loss: f64,
    pub train_episodes: usize,
    pub val_episodes: usize,
    pub windows: usize,
    pub seconds: f64,
}

/// A window: episode index and first step.
type Window = (usize, usize);

/// The batch tensors of a set of windows.
pub(super) struct Batch {
    s0: Tensor,
    /// `[L, B, 2]`.
    actions: Tensor,
    /// `[L, B, 5]`: the true states after each step.
    truth: Tensor,
}

fn batch(
    data: &TrajectorySet,
    windows: &[Window],
    l: usize,
    dev: &Device,
) -> candle_core::Result<Batch> {
    let (states, actions): (Vec<_>, Vec<_>) = windows
        .iter()
        .map(|&(e, t)| {
            let ep = &data.episodes[e];
            (&ep.states[t..t + l + 1], &ep.actions[t..t + l])
        })
        .unzip();
    batch_of(&states, &actions, l, dev)
}

/// The batch of windows given as their states (`l + 1` each, the first is
/// where the rollout starts) and actions (`l` each).
pub(super) fn batch_of(
    states: &[impl AsRef<[[f32; 5]]>],
    actions: &[impl AsRef<[[f32; 2]]>],
    l: usize,
    dev: &Device,
) -> candle_core::Result<Batch> {
    let b = states.len();
    let mut s0 = Vec::with_capacity(b * 5);
    let mut acts = vec![0.0f32; l * b * 2];
    let mut truth = vec![0.0f32; l * b * 5];
    for (j, (st, ac)) in states.iter().zip(actions).enumerate() {
        let (st, ac) = (st.as_ref(), ac.as_ref());
        s0.extend_from_slice(&st[0]);
        for k in 0..l {
            acts[(k * b + j) * 2..(k * b + j) * 2 + 2].copy_from_slice(&ac[k]);
            truth[(k * b + j) * 5..(k * b + j) * 5 + 5].copy_from_slice(&st[k + 1]);
        }
    }
    Ok(Batch {
        s0: Tensor::from_vec(s0, (b, 5), dev)?,
        actions: Tensor::from_vec(acts, (l, b, 2), dev)?,
        truth: Tensor::from_vec(truth, (l, b, 5), dev)?,
    })
}

/// The loss terms that compare two state batches.
pub(super) struct Metric {
    kx: Tensor,
    ky: Tensor,
    pusher_weight: f64,
    inv_scale: f64,
}

impl Metric {
    pub(super) fn new(
        pusher_weight: f64,
        scale_mm2: f64,
        dev: &Device,
    ) -> candle_core::Result<Self> {
        let kx: Vec<f32> = KEYPOINTS9_LOCAL_MM.iter().map(|k| k[0] as f32).collect();
        let ky: Vec<f32> = KEYPOINTS9_LOCAL_MM.iter().map(|k| k[1] as f32).collect();
        Ok(Self {
            kx: Tensor::from_vec(kx, (1, 9), dev)?,
            ky: Tensor::from_vec(ky, (1, 9), dev)?,
            pusher_weight,
            inv_scale: 1.0 / scale_mm2,
        })
    }

    /// Keypoints `[B, 9]` (x and y) of a state batch.
    fn keypoints(&self, s: &Tensor) -> candle_core::Result<(Tensor, Tensor)> {
        let (bx, by, th) = (s.narrow(1, 0, 1)?, s.narrow(1, 1, 1)?, s.narrow(1, 2, 1)?);
        let (c, sn) = (th.cos()?, th.sin()?);
        let x = c
            .broadcast_mul(&self.kx)?
            .sub(&sn.broadcast_mul(&self.ky)?)?
            .broadcast_add(&bx)?;
        let y = sn
            .broadcast_mul(&self.kx)?
            .add(&c.broadcast_mul(&self.ky)?)?
            .broadcast_add(&by)?;
        Ok((x, y))
    }

    /// Scalar mean over the batch of the per-sample error, in σ² units.
    fn loss(&self, pred: &Tensor, truth: &Tensor) -> candle_core::Result<Tensor> {
        let (px, py) = self.keypoints(pred)?;
        let (tx, ty) = self.keypoints(truth)?;
        let kp = ((px - tx)?.sqr()? + (py - ty)?.sqr()?)?.mean(D::Minus1)?;
        let dp = (pred.narrow(1, 3, 2)? - truth.narrow(1, 3, 2)?)?
            .sqr()?
            .sum(D::Minus1)?;
        (kp + (dp * self.pusher_weight)?)?.mean_all()? * self.inv_scale
    }
}

/// The rollout loss of a batch; `model: None` is the zero-motion baseline.
pub(super) fn rollout_loss(
    model: Option<&DynamicsModel>,
    metric: &Metric,
    b: &Batch,
    l: usize,
) -> candle_core::Result<Tensor> {
    let mut s = b.s0.clone();
    let mut total: Option<Tensor> = None;
    for k in 0..l {
        if let Some(m) = model {
            s = m.step(&s, &b.actions.get(k)?)?;
        }
        let lk = metric.loss(&s, &b.truth.get(k)?)?;
        total = Some(match total {
            None => lk,
            Some(t) => (t + lk)?,
        });
    }
    total.expect("l ≥ 1") / l as f64
}

/// Mean squared one-step keypoint (+ pusher) displacement of the training
/// transitions, mm²: the loss unit.
fn zero_motion_scale(data: &TrajectorySet, episodes: &[usize], pusher_weight: f64) -> f64 {
    let (mut sum, mut n) = (0.0f64, 0usize);
    for &e in episodes {
        let ep = &data.episodes[e];
        for t in 0..ep.actions.len() {
            let (a, b) = (&ep.states[t], &ep.states[t + 1]);
            let (sa, ca) = f64::from(a[2]).sin_cos();
            let (sb, cb) = f64::from(b[2]).sin_cos();
            let mut kp = 0.0;
            for k in KEYPOINTS9_LOCAL_MM {
                let dx = (cb * k[0] - sb * k[1] + f64::from(b[0]))
                    - (ca * k[0] - sa * k[1] + f64::from(a[0]));
                let dy = (sb * k[0] + cb * k[1] + f64::from(b[1]))
                    - (sa * k[0] + ca * k[1] + f64::from(a[1]));
                kp += dx * dx + dy * dy;
            }
            let dp = (f64::from(b[3]) - f64::from(a[3])).powi(2)
                + (f64::from(b[4]) - f64::from(a[4])).powi(2);
            sum += kp / 9.0 + pusher_weight * dp;
            n += 1;
        }
    }
    // A floor of 1 mm² keeps the unit sane on data where nothing moves.
    (sum / n.max(1) as f64).max(1.0)
}

fn windows_of(data: &TrajectorySet, episodes: &[usize], l: usize) -> Vec<Window> {
    episodes
        .iter()
        .flat_map(|&e| {
            let n = data.episodes[e].actions.len();
            (0..(n + 1).saturating_sub(l)).map(move |t| (e, t))
        })
        .collect()
}

fn check_options(o: &TrainOptions) -> Result<(), DynamicsError> {
    let bad = |field: &str, why: &str| Err(DynamicsError::Options(format!("{field}: {why}")));
    if o.hidden.is_empty() || o.hidden.contains(&0) {
        return bad("hidden", "needs at least one nonzero width");
    }
    if o.rollout_steps == 0 {
        return bad("rollout_steps", "must be at least 1");
    }
    if o.batch == 0 || o.steps == 0 {
        return bad("batch/steps", "must be positive");
    }
    if !(o.lr > 0.0 && o.lr.is_finite()) {
        return bad("lr", "must be a positive number");
    }
    if !(0.0..1.0).contains(&o.val_fraction) {
        return bad("val_fraction", "must be in [0, 1)");
    }
    if !(o.pusher_weight >= 0.0 && o.weight_decay >= 0.0) {
        return bad("pusher_weight/weight_decay", "must be ≥ 0");
    }
    Ok(())
}

/// Trains a dynamics model on `data` (a trajectory set of random
/// interactions) on candle, the reference path. With `progress`, a
/// progress display shows the loss (`crate::progress`).
pub fn train_dynamics(
    opts: &TrainOptions,
    data: &TrajectorySet,
    progress: bool,
) -> Result<(DynamicsWeights, TrainSummary), DynamicsError> {
    train_dynamics_on(opts, data, progress, None)
}

/// [`train_dynamics`] on the training engine (`Some`: its threads and
/// kernels, `super::engine`) or on candle (`None`). Both draw the same
/// initial weights, split and batches from the seed, so they differ only
/// by the gradients' rounding.
pub fn train_dynamics_on(
    opts: &TrainOptions,
    data: &TrajectorySet,
    progress: bool,
    engine: Option<&EngineRun>,
) -> Result<(DynamicsWeights, TrainSummary), DynamicsError> {
    check_options(opts)?;
    let rate = data.meta.trainable_rate().map_err(DynamicsError::Data)?;
    let started = Instant::now();
    let dev = Device::Cpu;
    let l = opts.rollout_steps;
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);

    // Held-out episodes: a seeded shuffle, so the split does not depend on
    // the order episodes were collected in.
    let mut order: Vec<usize> = (0..data.episodes.len()).collect();
    order.shuffle(&mut rng);
    let n_val = ((order.len() as f64) * opts.val_fraction).floor() as usize;
    let (val_eps, train_eps) = order.split_at(n_val);
    let mut train_eps = train_eps.to_vec();
    train_eps.sort_unstable();
    let windows = windows_of(data, &train_eps, l);
    if windows.is_empty() {
        return Err(DynamicsError::Data(format!(
            "no training episode has {l} steps (rollout_steps); {} episodes, {} actions",
            data.episodes.len(),
            data.total_actions()
        )));
    }
    let norm = Normaliser::fit(data, &train_eps).expect("windows imply transitions");
    let scale = zero_motion_scale(data, &train_eps, opts.pusher_weight);
    let metric = Metric::new(opts.pusher_weight, scale, &dev)?;

    let init = DynamicsWeights::random_init(&opts.hidden, norm, rng.random());
    let bar = Progress::new(
        opts.steps,
        progress,
        "{prefix} {bar:30} {pos}/{len} {msg} [{elapsed_precise} < {eta_precise}]",
        "dynamics",
    );
    let fit = Fit {
        opts,
        data,
        windows: &windows,
        bar: &bar,
    };
    let (mut model, ema) = match engine {
        None => fit.on_candle(&init, &metric, &mut rng)?,
        Some(run) => {
            let trained = fit.on_engine(&init, scale, run, &mut rng)?;
            (DynamicsModel::from_weights(&trained.0, &dev)?, trained.1)
        }
    };
    bar.finish();

    let (val_loss, val_base) = validation(&model, &metric, data, val_eps, l, &dev)?;
    let meta = model.meta_mut();
    meta.planner_rate_hz = rate;
    meta.training = TrainingMeta {
        data_hash: data.content_hash(),
        data_kind: data.meta.kind.clone(),
        data_episodes: data.episodes.len(),
        train_transitions: train_eps
            .iter()
            .map(|&e| data.episodes[e].actions.len())
            .sum(),
        val_episodes: val_eps.len(),
        seed: opts.seed,
        steps: opts.steps,
        batch: opts.batch,
        rollout_steps: l,
        lr: opts.lr,
        weight_decay: opts.weight_decay,
        loss_scale_mm2: scale,
        final_train_loss: ema,
        val_loss: val_loss.is_finite().then_some(val_loss),
        val_baseline_loss: val_base.is_finite().then_some(val_base),
    };
    let weights = model.to_weights()?;
    let summary = TrainSummary {
        steps: opts.steps,
        final_train_loss: ema,
        val_loss,
        val_baseline_loss: val_base,
        train_episodes: train_eps.len(),
        val_episodes: val_eps.len(),
        windows: windows.len(),
        seconds: started.elapsed().as_secs_f64(),
    };
    Ok((weights, summary))
}

/// What both optimiser loops need.
struct Fit<'a> {
    opts: &'a TrainOptions,
    data: &'a TrajectorySet,
    windows: &'a [Window],
    bar: &'a Progress,
}

impl Fit<'_> {
    /// The batch's windows, drawn from `rng` (one draw per row, the same
    /// sequence on both paths).
    fn pick(&self, rng: &mut ChaCha8Rng) -> Window {
        self.windows[rng.random_range(0..self.windows.len())]
    }

    /// Records step `step`'s loss `v` in the running average `ema`.
    fn record(&self, step: usize, v: f64, ema: &mut f64) -> Result<(), DynamicsError> {
        if !v.is_finite() {
            return Err(DynamicsError::Diverged { step, loss: v });
        }
        *ema = if ema.is_nan() {
            v
        } else {
            0.98 * *ema + 0.02 * v
        };
        if step.is_multiple_of(10) || step + 1 == self.opts.steps {
            self.bar.set_message(format!("loss {ema:.4}"));
        }
        self.bar.inc();
        Ok(())
    }

    /// candle's autodiff and AdamW.
    fn on_candle(
        &self,
        init: &DynamicsWeights,
        metric: &Metric,
        rng: &mut ChaCha8Rng,
    ) -> Result<(DynamicsModel, f64), DynamicsError> {
        let (opts, dev) = (self.opts, Device::Cpu);
        let model = DynamicsModel::from_weights(init, &dev)?;
        let params = ParamsAdamW {
            lr: opts.lr,
            beta1: ADAM_BETAS[0],
            beta2: ADAM_BETAS[1],
            eps: ADAM_EPS,
            weight_decay: opts.weight_decay,
        };
        let mut opt = AdamW::new(model.vars(), params)?;
        let mut ema = f64::NAN;
        let mut picks: Vec<Window> = Vec::with_capacity(opts.batch);
        for step in 0..opts.steps {
            opt.set_learning_rate(lr_at(opts, step));
            picks.clear();
            picks.extend((0..opts.batch).map(|_| self.pick(rng)));
            let b = batch(self.data, &picks, opts.rollout_steps, &dev)?;
            let loss = rollout_loss(Some(&model), metric, &b, opts.rollout_steps)?;
            opt.backward_step(&loss)?;
            self.record(step, f64::from(loss.to_scalar::<f32>()?), &mut ema)?;
        }
        // The optimiser updated the model's variables in place.
        Ok((model, ema))
    }

    /// The engine: the hand-written backward (`super::engine`) over the
    /// worker pool, the engine's AdamW (candle's arithmetic).
    fn on_engine(
        &self,
        init: &DynamicsWeights,
        scale_mm2: f64,
        run: &EngineRun,
        rng: &mut ChaCha8Rng,
    ) -> Result<(DynamicsWeights, f64), DynamicsError> {
        let (opts, l) = (self.opts, self.opts.rollout_steps);
        let engine_err = |e: EngineError| DynamicsError::Options(e.to_string());
        let job =
            Arc::new(RolloutLoss::new(init, l, opts.pusher_weight, scale_mm2).map_err(engine_err)?);
        let params = job.layout().flatten(init).map_err(engine_err)?;
        let mut pool = Pool::new(Arc::clone(&job), params, opts.batch, run.threads, run.isa)
            .map_err(engine_err)?;
        let mut adam = FlatAdamW::new(job.params_len(), ADAM_BETAS, ADAM_EPS, opts.weight_decay);
        let mut ema = f64::NAN;
        for step in 0..opts.steps {
            pool.with_batch(|b| {
                b.len = opts.batch;
                for j in 0..opts.batch {
                    let (e, t) = self.pick(rng);
                    let ep = &self.data.episodes[e];
                    b.set_row(j, &ep.states[t..t + l + 1], &ep.actions[t..t + l]);
                }
            });
            let v = f64::from(pool.compute());
            self.record(step, v, &mut ema)?;
            let (mut p, g) = pool.params_and_grads();
            adam.step(lr_at(opts, step), &mut p, g);
        }
        let mut trained = init.clone();
        job.layout().unflatten(&pool.params(), &mut trained);
        Ok((trained, ema))
    }
}

/// AdamW's moment decays and ε (the same on both paths).
const ADAM_BETAS: [f64; 2] = [0.9, 0.999];
const ADAM_EPS: f64 = 1e-8;

fn lr_at(o: &TrainOptions, step: usize) -> f64 {
    if step < o.warmup_steps {
        return o.lr * (step + 1) as f64 / o.warmup_steps as f64;
    }
    let span = (o.steps - o.warmup_steps.min(o.steps)).max(1) as f64;
    let t = (step - o.warmup_steps) as f64 / span;
    o.lr * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
}

/// Mean rollout loss of the model and of zero motion over (at most 4096,
/// evenly spaced) held-out windows.
fn validation(
    model: &DynamicsModel,
    metric: &Metric,
    data: &TrajectorySet,
    val_eps: &[usize],
    l: usize,
    dev: &Device,
) -> Result<(f64, f64), DynamicsError> {
    let all = windows_of(data, val_eps, l);
    if all.is_empty() {
        return Ok((f64::NAN, f64::NAN));
    }
    let stride = all.len().div_ceil(4096);
    let picked: Vec<Window> = all.iter().step_by(stride).copied().collect();
    let (mut m, mut z, mut n) = (0.0, 0.0, 0.0);
    for chunk in picked.chunks(512) {
        let b = batch(data, chunk, l, dev)?;
        let w = chunk.len() as f64;
        m += w * f64::from(rollout_loss(Some(model), metric, &b, l)?.to_scalar::<f32>()?);
        z += w * f64::from(rollout_loss(None, metric, &b, l)?.to_scalar::<f32>()?);
        n += w;
    }
    Ok((m / n, z / n))
}
