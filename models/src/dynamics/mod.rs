//! The neural dynamics model: an MLP that predicts how one 10 Hz step of
//! the pusher moves the block (and the pusher itself), trained offline on
//! task-agnostic random interactions and rolled out by MPPI.
//!
//! - [`features`]: the block-frame (SE(2)-invariant) inputs and residual.
//! - [`norm`]: z-score statistics, stored with the weights.
//! - [`file`]: the safetensors file and its metadata checks.
//! - [`model`]: the candle model (training, numerical reference).
//! - [`train`]: AdamW on a 10-step open-loop rollout loss, on the training
//!   engine or on candle.
//! - [`engine`]: that loss's forward and hand-written backward for the
//!   engine's worker pool.
//! - [`kernel`]: the allocation-free packed linear layer.
//! - [`runtime`]: the batched forward pass on preallocated buffers.
//! - [`eval`]: held-out keypoint errors against a zero-motion baseline.

pub mod engine;
#[cfg(test)]
mod engine_parity;
pub mod eval;
pub mod features;
pub mod file;
pub mod kernel;
pub mod model;
pub mod norm;
pub mod runtime;
pub mod train;

pub use eval::{DynamicsReport, ErrorStats, evaluate};
pub use file::{DynamicsMeta, DynamicsSpec, DynamicsWeights};
pub use model::DynamicsModel;
pub use norm::Normaliser;
pub use runtime::{Backend, BatchDynamics, DynamicsRuntime};
pub use train::{TrainOptions, TrainSummary, train_dynamics, train_dynamics_on};

#[derive(Debug, thiserror::Error)]
pub enum DynamicsError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: not a dynamics model file ({what})")]
    Format { path: String, what: String },
    #[error("{path}: {field} is `{found}` but the caller expects `{expected}`")]
    Mismatch {
        path: String,
        field: String,
        found: String,
        expected: String,
    },
    #[error("training options: {0}")]
    Options(String),
    #[error("training data: {0}")]
    Data(String),
    #[error("training diverged at step {step} (loss {loss})")]
    Diverged { step: usize, loss: f64 },
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
}
