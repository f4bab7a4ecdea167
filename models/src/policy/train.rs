//! DDPM training of the diffusion policy (Diffusion Policy's low-dim
//! recipe): ε-prediction MSE at uniformly drawn timesteps, AdamW, a cosine
//! learning rate with warm-up, and an EMA of the weights for inference.
//!
//! Determinism: the weights are initialised from the seed (see
//! [`super::init`]), and the batch order, timesteps and noise come from one
//! ChaCha8 stream, so two runs with the same options and data give the same
//! weights bit for bit. The same digest came out with RAYON_NUM_THREADS=1
//! and 2 (tiny config, batch 16): candle's CPU matmul splits work over
//! output tiles, so each sum is still taken in one order.

use std::time::Instant;

use candle_core::{Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarMap};
use rand::Rng;
use rand::seq::SliceRandom;

use super::PolicyError;
use super::dataset::{Horizons, Windows, fit_normalizer};
use super::ema::Ema;
use super::file::{FORMAT_VERSION, PolicyMeta, TrainedPolicy};
use super::init::new_unet;
use super::lr::cosine_with_warmup;
use super::noise::GaussianRng;
use super::normalizer::PolicyNormalizer;
use super::reference::{CoefTensors, diffuse};
use super::schedule::{NoiseSchedule, SamplerSpec};
use crate::data::TrajectorySet;
use crate::obs::{ACTION_DIM, OBS_DIM, ObsFrame};
use crate::progress::Progress;

pub use super::recipe::{OptimOptions, TrainLength, TrainOptions, TrainSummary};

/// AdamW's settings from the options, at learning rate `lr`.
fn adamw_params(o: &OptimOptions, lr: f64) -> ParamsAdamW {
    ParamsAdamW {
        lr,
        beta1: o.betas[0],
        beta2: o.betas[1],
        eps: o.adam_eps,
        weight_decay: o.weight_decay,
    }
}

/// Normalised training windows and their batches.
pub(crate) struct Batches {
    pub windows: Windows,
    order: Vec<usize>,
    pos: usize,
}

impl Batches {
    pub fn new(
        data: &TrajectorySet,
        h: Horizons,
        frame: ObsFrame,
        n: &PolicyNormalizer,
    ) -> Result<Self, PolicyError> {
        let mut windows = Windows::new(data, h, frame)?;
        windows.normalize(n);
        let order = (0..windows.len()).collect();
        Ok(Self {
            windows,
            order,
            pos: usize::MAX,
        })
    }

    /// The next batch as (x₀ `[B, H, A]`, cond `[B, G]`), reshuffling at
    /// the start of each pass (the last batch of a pass may be short).
    pub fn next(
        &mut self,
        batch: usize,
        rng: &mut GaussianRng,
    ) -> candle_core::Result<(Tensor, Tensor)> {
        let r = self.next_indices(batch, rng);
        let idx = &self.order[r];
        let w = &self.windows;
        let (h, g) = (w.horizons.horizon, w.cond_dim());
        let x0: Vec<f32> = idx
            .iter()
            .flat_map(|&i| w.action_row(i).iter().copied())
            .collect();
        let cond: Vec<f32> = idx
            .iter()
            .flat_map(|&i| w.cond_row(i).iter().copied())
            .collect();
        Ok((
            Tensor::from_vec(x0, (idx.len(), h, ACTION_DIM), &Device::Cpu)?,
            Tensor::from_vec(cond, (idx.len(), g), &Device::Cpu)?,
        ))
    }
}

impl Batches {
    /// Where in [`Batches::order_state`]'s order the next batch's window
    /// indices are, reshuffling at the start of each pass (the last batch
    /// of a pass may be short). Allocates nothing.
    pub fn next_indices(&mut self, batch: usize, rng: &mut GaussianRng) -> std::ops::Range<usize> {
        if self.pos >= self.order.len() {
            self.order.shuffle(rng.uniform());
            self.pos = 0;
        }
        let start = self.pos;
        self.pos = (self.pos + batch).min(self.order.len());
        start..self.pos
    }

    /// The pass order and position (what a checkpoint must keep to resume
    /// the same batches).
    pub fn order_state(&self) -> (&[usize], usize) {
        (&self.order, self.pos)
    }

    /// Restores [`Batches::order_state`]; the error says why it does not fit.
    pub fn set_order_state(&mut self, order: Vec<usize>, pos: usize) -> Result<(), String> {
        let mut seen = vec![false; self.windows.len()];
        if order.len() != seen.len()
            || order
                .iter()
                .any(|&i| i >= seen.len() || std::mem::replace(&mut seen[i], true))
        {
            return Err(format!(
                "batch order is not a permutation of the {} windows",
                seen.len()
            ));
        }
        if pos != usize::MAX && pos > order.len() {
            return Err(format!(
                "batch position {pos} is past the {} windows",
                order.len()
            ));
        }
        self.order = order;
        self.pos = pos;
        Ok(())
    }
}

/// A progress display showing the loss, or a hidden one.
pub(crate) fn progress_bar(total: usize, show: bool, what: &str) -> Progress {
    Progress::new(
        total,
        show,
        "{prefix} [{elapsed_precise}<{eta_precise}] {wide_bar} {pos}/{len} loss {msg}",
        what,
    )
}

/// An optimizer loop over `steps` steps: `loss(step, rng)` builds the
/// step's loss; AdamW with the cosine schedule, then the EMA. Returns the
/// weights inference uses (the EMA, or the raw weights) and the losses.
pub(crate) fn optimize(
    weights: &VarMap,
    o: &OptimOptions,
    steps: usize,
    rng: &mut GaussianRng,
    pb: &Progress,
    mut loss: impl FnMut(usize, &mut GaussianRng) -> candle_core::Result<Tensor>,
) -> Result<(VarMap, Vec<f32>), PolicyError> {
    let mut opt = AdamW::new(weights.all_vars(), adamw_params(o, o.lr))?;
    let mut ema = if o.ema {
        Some(Ema::new(weights, o.ema_power, o.ema_max)?)
    } else {
        None
    };
    let mut losses = Vec::with_capacity(steps);
    for step in 0..steps {
        opt.set_learning_rate(o.lr * cosine_with_warmup(step, o.warmup_steps, steps));
        let l = loss(step, rng)?;
        opt.backward_step(&l)?;
        if let Some(e) = ema.as_mut() {
            e.update(weights)?;
        }
        let v = l.to_scalar::<f32>()?;
        if !v.is_finite() {
            return Err(PolicyError::Data(format!("loss became {v} at step {step}")));
        }
        losses.push(v);
        pb.inc();
        if step % 10 == 0 || step + 1 == steps {
            pb.set_message(format!("{v:.4}"));
        }
    }
    pb.finish();
    let out = match ema {
        Some(e) => e.to_varmap()?,
        None => super::init::clone_varmap(weights)?,
    };
    Ok((out, losses))
}

/// Trains a diffusion policy on `data` (demonstrations).
pub fn train_dp(
    opts: &TrainOptions,
    data: &TrajectorySet,
    progress: bool,
) -> Result<TrainedPolicy, PolicyError> {
    opts.validate()?;
    data.meta.trainable_rate().map_err(PolicyError::Data)?;
    let started = Instant::now();
    let normalizer = fit_normalizer(data, opts.horizons, opts.frame)?;
    let mut batches = Batches::new(data, opts.horizons, opts.frame, &normalizer)?;
    let schedule = NoiseSchedule::new(&opts.schedule);
    let o = &opts.optim;
    let steps = o.length.steps(batches.windows.len(), o.batch_size);
    let (net, weights) = new_unet(&opts.unet, o.seed)?;
    let mut rng = GaussianRng::new(o.seed);
    let pb = progress_bar(steps, progress, "train dp");
    let t_max = schedule.train_steps();
    let (final_weights, losses) = optimize(&weights, o, steps, &mut rng, &pb, |_, rng| {
        let (x0, cond) = batches.next(o.batch_size, rng)?;
        let b = x0.dim(0)?;
        let ts: Vec<usize> = (0..b)
            .map(|_| rng.uniform().random_range(0..t_max))
            .collect();
        let eps = Tensor::from_vec(rng.vec(x0.elem_count()), x0.shape(), &Device::Cpu)?;
        let coefs: Vec<_> = ts.iter().map(|&t| schedule.coef(t, None, false)).collect();
        let c = CoefTensors::new(&coefs)?;
        let z = diffuse(&x0, &eps, &c)?;
        let pred = net.forward(&z, &c.timestep, &cond)?;
        (pred - eps)?.sqr()?.mean_all()
    })?;
    Ok(dp_policy(
        opts,
        data,
        normalizer,
        batches.windows.len(),
        final_weights,
        losses,
        started.elapsed().as_secs_f64(),
    ))
}

/// The policy file's contents after a DP training run (either trainer).
pub(crate) fn dp_policy(
    opts: &TrainOptions,
    data: &TrajectorySet,
    normalizer: PolicyNormalizer,
    windows: usize,
    weights: VarMap,
    losses: Vec<f32>,
    seconds: f64,
) -> TrainedPolicy {
    let summary = TrainSummary::from_losses(&losses, windows, seconds);
    let meta = PolicyMeta {
        format_version: FORMAT_VERSION,
        task: opts.task.clone(),
        unet: opts.unet.clone(),
        horizons: opts.horizons,
        obs_dim: OBS_DIM,
        action_dim: ACTION_DIM,
        // Checked by both trainers before they start.
        planner_rate_hz: data.meta.planner_rate_hz,
        normalizer,
        schedule: opts.schedule.clone(),
        sampler: SamplerSpec::ddim(opts.schedule.train_steps, opts.ddim_steps),
        training: opts.clone(),
        training_summary: summary,
        distillation: None,
        data_hash: data.content_hash(),
        n_demos: data.episodes.len(),
        support_region: None,
        augmentation: Vec::new(),
        practice: Vec::new(),
        state_tube: None,
        imported: None,
    };
    TrainedPolicy {
        meta,
        weights,
        losses,
    }
}
