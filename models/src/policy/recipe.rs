//! How a policy was made: the options of its training, distillation or
//! import and the summaries of those runs, as its file records them
//! (`file::PolicyMeta`). Plain data with their defaults and
//! checks, so the file format depends on them and not on the code that
//! trains, distils or imports (which depends on the file format).

use serde::{Deserialize, Serialize};

use super::PolicyError;
use super::dataset::Horizons;
use super::schedule::{Parameterisation, SamplerSpec, ScheduleSpec};
use crate::nn::unet::UnetConfig;
use crate::obs::{ACTION_DIM, OBS_DIM, ObsFrame};

/// How long to train.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrainLength {
    /// Passes over the windows (the last batch of a pass may be short).
    Epochs(usize),
    /// Optimizer steps.
    Steps(usize),
}

impl TrainLength {
    /// Optimizer steps for `n_windows` windows in batches of `batch`.
    pub fn steps(&self, n_windows: usize, batch: usize) -> usize {
        match *self {
            TrainLength::Steps(s) => s,
            TrainLength::Epochs(e) => e * n_windows.div_ceil(batch.max(1)),
        }
    }
}

/// Optimiser settings shared by training and each distillation round.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OptimOptions {
    pub length: TrainLength,
    pub batch_size: usize,
    /// Peak learning rate (after warm-up).
    pub lr: f64,
    pub betas: [f64; 2],
    pub adam_eps: f64,
    pub weight_decay: f64,
    pub warmup_steps: usize,
    /// Keep an EMA of the weights and return it (DP: on).
    pub ema: bool,
    pub ema_power: f64,
    pub ema_max: f64,
    /// Seeds the weight initialisation, batch order, timesteps and noise.
    pub seed: u64,
}

impl Default for OptimOptions {
    /// Diffusion Policy's: AdamW lr 1e-4, betas (0.95, 0.999), weight decay
    /// 1e-6, 500 warm-up steps, batch 256, EMA power 0.75 / max 0.9999.
    fn default() -> Self {
        Self {
            length: TrainLength::Steps(20_000),
            batch_size: 256,
            lr: 1e-4,
            betas: [0.95, 0.999],
            adam_eps: 1e-8,
            weight_decay: 1e-6,
            warmup_steps: 500,
            ema: true,
            ema_power: 0.75,
            ema_max: 0.9999,
            seed: 0,
        }
    }
}

impl OptimOptions {
    /// The first bad field and why, if any.
    pub fn validate(&self) -> Result<(), PolicyError> {
        let bad = |f: &str, w: String| Err(PolicyError::options(f, w));
        if self.batch_size == 0 {
            return bad("batch_size", "must be at least 1".into());
        }
        if matches!(self.length, TrainLength::Steps(0) | TrainLength::Epochs(0)) {
            return bad("length", "must be at least one step or epoch".into());
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return bad("lr", format!("{} is not a positive number", self.lr));
        }
        if self.betas.iter().any(|b| !(0.0..1.0).contains(b)) {
            return bad("betas", format!("{:?} must lie in [0, 1)", self.betas));
        }
        if !(self.weight_decay >= 0.0 && self.adam_eps > 0.0) {
            return bad("weight_decay", "weight_decay ≥ 0 and adam_eps > 0".into());
        }
        if !(0.0..1.0).contains(&self.ema_max) || self.ema_power <= 0.0 {
            return bad(
                "ema_max",
                format!(
                    "ema_max {} must lie in [0, 1) and ema_power {} be > 0",
                    self.ema_max, self.ema_power
                ),
            );
        }
        Ok(())
    }
}

/// Everything `train::train_dp` needs besides the data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainOptions {
    pub task: String,
    pub unet: UnetConfig,
    pub horizons: Horizons,
    pub schedule: ScheduleSpec,
    pub optim: OptimOptions,
    /// Steps of the DDIM sampler written into the file (DP: 8). The network
    /// can also be run by DDPM (`TrainedPolicy::with_sampler`).
    pub ddim_steps: usize,
    /// The frame the network sees and writes in (`crate::obs::ObsFrame`);
    /// distilled students run in their teacher's. Older files: the table.
    #[serde(default)]
    pub frame: ObsFrame,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            task: "push-t".into(),
            unet: UnetConfig::default(),
            horizons: Horizons::default(),
            schedule: ScheduleSpec::default(),
            optim: OptimOptions::default(),
            ddim_steps: 8,
            frame: ObsFrame::Table,
        }
    }
}

impl TrainOptions {
    /// The recipe of the shipped few-shot policies (docs/results.md,
    /// "Practice from NDAP's hand-overs"): the U-Net [32, 64, 128] (1.2 M
    /// parameters, fast enough for issue 17's 1 ms chunk), 12 000 steps at
    /// batch 128 and lr 1e-3. `default()` stays the Diffusion Policy
    /// paper's (a wider net, lr 1e-4), which ten demonstrations do not
    /// repay (docs/results.md, "A wider network").
    pub fn few_shot() -> Self {
        Self {
            unet: UnetConfig {
                down_dims: vec![32, 64, 128],
                ..UnetConfig::default()
            },
            optim: OptimOptions {
                length: TrainLength::Steps(12_000),
                batch_size: 128,
                lr: 1e-3,
                ..OptimOptions::default()
            },
            ..Self::default()
        }
    }

    /// A configuration for CI and tests: a two-level U-Net of 16/32
    /// channels, 100 steps at batch 32 and a high learning rate — seconds
    /// on one core (a tiny net tolerates lr 3e-3; DP's 1e-4 suits 65 M
    /// parameters and hours of training).
    pub fn tiny() -> Self {
        Self {
            unet: UnetConfig {
                down_dims: vec![16, 32],
                step_embed_dim: 16,
                ..UnetConfig::default()
            },
            optim: OptimOptions {
                length: TrainLength::Steps(100),
                batch_size: 32,
                lr: 3e-3,
                warmup_steps: 10,
                ..OptimOptions::default()
            },
            ..Self::default()
        }
    }

    pub fn validate(&self) -> Result<(), PolicyError> {
        self.unet
            .validate()
            .map_err(|e| PolicyError::options("unet", e))?;
        if let Err((f, w)) = self.horizons.validate() {
            return Err(PolicyError::options(&format!("horizons.{f}"), w));
        }
        if self.unet.horizon != self.horizons.horizon
            || self.unet.action_dim != ACTION_DIM
            || self.unet.global_cond_dim != self.horizons.n_obs_steps * OBS_DIM
        {
            return Err(PolicyError::options(
                "unet",
                format!(
                    "horizon {}, action_dim {}, global_cond_dim {} must be {}, {ACTION_DIM}, {}",
                    self.unet.horizon,
                    self.unet.action_dim,
                    self.unet.global_cond_dim,
                    self.horizons.horizon,
                    self.horizons.n_obs_steps * OBS_DIM
                ),
            ));
        }
        if let Err((f, w)) = self.schedule.validate() {
            return Err(PolicyError::options(&format!("schedule.{f}"), w));
        }
        if self.ddim_steps == 0 || self.ddim_steps > self.schedule.train_steps {
            return Err(PolicyError::options(
                "ddim_steps",
                format!(
                    "{} is outside 1..={}",
                    self.ddim_steps, self.schedule.train_steps
                ),
            ));
        }
        self.optim.validate()
    }
}

/// How a run went (stored in the file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainSummary {
    pub steps: usize,
    pub windows: usize,
    /// Mean loss over the first and the last tenth of the steps.
    pub first_loss: f32,
    pub final_loss: f32,
    pub seconds: f64,
}

impl TrainSummary {
    pub(crate) fn from_losses(losses: &[f32], windows: usize, seconds: f64) -> Self {
        let k = (losses.len() / 10).max(1).min(losses.len().max(1));
        let mean = |s: &[f32]| {
            if s.is_empty() {
                f32::NAN
            } else {
                s.iter().sum::<f32>() / s.len() as f32
            }
        };
        Self {
            steps: losses.len(),
            windows,
            first_loss: mean(&losses[..k.min(losses.len())]),
            final_loss: mean(&losses[losses.len().saturating_sub(k)..]),
            seconds,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DistillOptions {
    /// Network evaluations of the final student (1 or 2 in practice).
    pub target_nfe: usize,
    /// DDIM steps of the teacher when it is not already a distilled
    /// student (a power-of-two multiple of `target_nfe`; DP's DDIM uses 8).
    pub teacher_ddim_steps: usize,
    /// What the students predict. `V` (the default) is what a 1-step
    /// student needs; `Epsilon` skips the re-parameterisation round and
    /// starts the first halving from the teacher itself.
    pub student_parameterisation: Parameterisation,
    /// Length of the ε→v re-parameterisation round (it re-learns the output
    /// head, so it needs more steps than a halving round).
    pub reparam_length: TrainLength,
    /// Optimiser settings of each round (`length` per halving round).
    pub optim: OptimOptions,
}

impl Default for DistillOptions {
    fn default() -> Self {
        Self {
            target_nfe: 2,
            teacher_ddim_steps: 8,
            student_parameterisation: Parameterisation::V,
            reparam_length: TrainLength::Steps(10_000),
            optim: OptimOptions {
                length: TrainLength::Steps(5_000),
                warmup_steps: 100,
                // The student starts from a trained network: no EMA warm-up
                // from scratch is needed, but averaging still smooths the end.
                ..OptimOptions::default()
            },
        }
    }
}

impl DistillOptions {
    /// CI-sized: 100 steps per halving round (400 to re-parameterise) at
    /// batch 32.
    pub fn tiny() -> Self {
        Self {
            reparam_length: TrainLength::Steps(400),
            optim: OptimOptions {
                length: TrainLength::Steps(100),
                batch_size: 32,
                lr: 1e-3,
                warmup_steps: 5,
                ..OptimOptions::default()
            },
            ..Self::default()
        }
    }
}

/// One round of distillation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoundRecord {
    pub teacher_timesteps: Vec<usize>,
    pub student_timesteps: Vec<usize>,
    pub summary: TrainSummary,
}

/// What made a distilled student (stored in its file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DistillRecord {
    pub options: DistillOptions,
    /// The sampler of the network distillation started from.
    pub teacher_sampler: SamplerSpec,
    pub rounds: Vec<RoundRecord>,
}

/// Where an imported network came from (stored in `PolicyMeta::imported`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImportRecord {
    /// `lerobot`.
    pub source: String,
    /// The checkpoint directory as given to the importer.
    pub checkpoint: String,
    /// SHA-256 of `model.safetensors`, hex.
    pub model_sha256: String,
    /// LeRobot's scheduler as configured (`DDPM` or `DDIM`).
    pub noise_scheduler_type: String,
    /// The checkpoint's `config.json`, verbatim.
    pub config_json: String,
}
