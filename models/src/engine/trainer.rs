//! The optimizer loop on the engine: a [`Pool`] for forward + backward,
//! AdamW with the cosine schedule, and the EMA, all in place on flat
//! vectors. [`Trainer::step`] allocates nothing.

use std::sync::Arc;
use std::time::Instant;

use super::EngineError;
use super::net::Net;
use super::optim::{AdamW, FlatEma};
use super::pool::{BatchBuf, Pool};
use crate::kernels::Isa;
use crate::nn::unet::UnetConfig;
use crate::policy::lr::cosine_with_warmup;
use crate::policy::train::OptimOptions;

/// One training run's optimiser state on the engine.
pub struct Trainer {
    pub(crate) pool: Pool,
    pub(crate) adam: AdamW,
    pub(crate) ema: Option<FlatEma>,
    pub(crate) optim: OptimOptions,
    pub(crate) total_steps: usize,
    pub(crate) step: usize,
    /// Loss per step taken (capacity for every step, so pushing never
    /// allocates).
    pub(crate) losses: Vec<f32>,
    /// Training wall time of earlier sittings (restored from a checkpoint),
    /// so a resumed run reports the whole run's time, not its last part.
    pub(crate) seconds_before: f64,
    pub(crate) sitting_started: Instant,
}

impl Trainer {
    /// A trainer for `cfg` starting from `params` (engine layout, see
    /// [`super::ParamLayout::from_varmap`]), for `total_steps` steps at
    /// batch `optim.batch_size` over `threads` threads.
    pub fn new(
        cfg: &UnetConfig,
        params: Vec<f32>,
        optim: &OptimOptions,
        total_steps: usize,
        threads: usize,
        isa: Isa,
    ) -> Result<Self, EngineError> {
        let net = Arc::new(Net::new(cfg)?);
        let n = params.len();
        let ema = optim
            .ema
            .then(|| FlatEma::new(&params, optim.ema_power, optim.ema_max));
        let pool = Pool::new(net, params, optim.batch_size, threads, isa)?;
        Ok(Self {
            pool,
            adam: AdamW::new(n, optim.betas, optim.adam_eps, optim.weight_decay),
            ema,
            optim: optim.clone(),
            total_steps,
            step: 0,
            losses: Vec::with_capacity(total_steps),
            seconds_before: 0.0,
            sitting_started: Instant::now(),
        })
    }

    pub fn net(&self) -> &Net {
        self.pool.job()
    }

    pub fn threads(&self) -> usize {
        self.pool.threads()
    }

    /// Steps taken so far.
    pub fn steps_done(&self) -> usize {
        self.step
    }

    pub fn total_steps(&self) -> usize {
        self.total_steps
    }

    /// Wall time spent training, over every sitting of the run.
    pub fn trained_seconds(&self) -> f64 {
        self.seconds_before + self.sitting_started.elapsed().as_secs_f64()
    }

    pub fn losses(&self) -> &[f32] {
        &self.losses
    }

    /// One optimizer step on the batch `fill` writes (it must set
    /// `len` ≤ the batch size; a short last batch of a pass is fine).
    /// Returns the batch's loss; a non-finite loss is an error.
    pub fn step(&mut self, fill: impl FnOnce(&mut BatchBuf)) -> Result<f32, EngineError> {
        let len = self.pool.with_batch(|b| {
            fill(b);
            b.len
        });
        if len == 0 || len > self.optim.batch_size {
            return Err(EngineError::shape(
                "batch_size",
                format!(
                    "a batch of {len} rows, the trainer was built for 1..={}",
                    self.optim.batch_size
                ),
            ));
        }
        let loss = self.pool.compute();
        if !loss.is_finite() {
            return Err(EngineError::shape(
                "loss",
                format!("became {loss} at step {}", self.step),
            ));
        }
        let lr = self.optim.lr
            * cosine_with_warmup(self.step, self.optim.warmup_steps, self.total_steps);
        let (mut params, grads) = self.pool.params_and_grads();
        self.adam.step(lr, &mut params, grads);
        if let Some(e) = self.ema.as_mut() {
            e.update(&params);
        }
        drop(params);
        self.step += 1;
        if self.losses.len() < self.losses.capacity() {
            self.losses.push(loss);
        }
        Ok(loss)
    }

    /// The weights inference uses: the EMA if on, else the raw weights.
    pub fn inference_params(&self) -> Vec<f32> {
        match &self.ema {
            Some(e) => e.shadow.clone(),
            None => self.pool.params().clone(),
        }
    }

    /// The raw (optimised) weights.
    pub fn params(&self) -> Vec<f32> {
        self.pool.params().clone()
    }
}
