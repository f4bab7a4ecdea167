//! The diffusion policy: Diffusion Policy's low-dim Push-T recipe (a
//! conditional 1-D U-Net trained with a DDPM objective), its samplers,
//! progressive distillation to one or two network evaluations, the policy
//! file, and the real-time planner that runs it.
//!
//! - [`schedule`]: the noise schedule (squaredcos_cap_v2) and the per-step
//!   update rules shared by every sampler.
//! - [`normalizer`]: min/max scaling to [−1, 1].
//! - [`dataset`]: Diffusion Policy's sequence sampler over a trajectory set.
//! - [`noise`]: the seeded Gaussian source (ChaCha8 + Box–Muller, no allocation).
//! - [`ema`], [`lr`]: the weight average and learning-rate schedule of training.
//! - [`init`]: seeded, order-independent weight initialisation.
//! - [`recipe`]: how a policy was made (training, distillation and import
//!   options and summaries), as its file records them.
//! - [`train`]: DDPM training ([`train_dp`]).
//! - [`distill`]: progressive distillation ([`distill()`]).
//! - [`fit`]: the open-loop fit report (does the policy reproduce its own
//!   training windows?).
//! - [`reference`]: the candle (batched) sampler, the numerical reference.
//! - [`file`]: the policy file (weights plus metadata).
//! - [`synthetic`]: a demonstration set with a known answer, for tests and CI.
//! - [`sampler`]: the allocation-free sampler on [`crate::runtime::UnetRuntime`].
//! - [`planner`]: [`DiffusionPlanner`], the [`crate::planner::Planner`] behind `dp`.
//! - [`select`]: [`select::ChunkSelector`], choosing among N sampled chunks by
//!   rolling them through a dynamics model (`planner.policy_candidates`).

pub mod dataset;
pub mod distill;
pub mod ema;
pub mod file;
pub mod fit;
pub mod init;
pub mod lerobot;
pub mod lr;
pub mod noise;
pub mod normalizer;
pub mod planner;
pub mod recipe;
pub mod reference;
pub mod sampler;
pub mod schedule;
pub mod select;
pub mod synthetic;
pub mod train;

pub use distill::{DistillOptions, distill, distill_rounds};
pub use file::{PolicyMeta, TrainedPolicy};
pub use planner::DiffusionPlanner;
pub use sampler::RuntimeSampler;
pub use schedule::{NoiseSchedule, Parameterisation, SamplerKind, SamplerSpec, ScheduleSpec};
pub use train::{TrainLength, TrainOptions, train_dp};

/// Observation horizon: the policy sees the last two observations.
pub const N_OBS_STEPS: usize = 2;
/// Prediction horizon: the network denoises 16 actions.
pub const HORIZON: usize = 16;
/// Action horizon: 8 of the 16 are executed before replanning.
pub const N_ACTION_STEPS: usize = 8;

/// Everything that can go wrong building, training, loading or running a
/// policy. File errors name the file and the field (or tensor).
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: not a policy file ({what})")]
    Format { path: String, what: String },
    #[error("{path}: metadata field `{field}`: {what}")]
    Field {
        path: String,
        field: String,
        what: String,
    },
    #[error("{path}: tensor `{name}`: {what}")]
    Tensor {
        path: String,
        name: String,
        what: String,
    },
    #[error("option `{field}`: {what}")]
    Options { field: String, what: String },
    #[error("training data: {0}")]
    Data(String),
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("runtime: {0}")]
    Runtime(#[from] crate::runtime::RuntimeError),
    #[error("training engine: {0}")]
    Engine(#[from] crate::engine::EngineError),
}

impl PolicyError {
    pub(crate) fn options(field: &str, what: impl Into<String>) -> Self {
        Self::Options {
            field: field.into(),
            what: what.into(),
        }
    }
}
