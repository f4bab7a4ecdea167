//! The training engine: the conditional 1-D U-Net's forward and a
//! hand-written backward on preallocated buffers, with AdamW, the cosine
//! schedule, the EMA and data parallelism over the cores.
//!
//! candle ([`crate::nn::unet`]) stays the reference definition; the
//! engine is checked against its autodiff parameter by parameter
//! (`models/tests/engine_parity.rs`). Matrix products go through
//! [`crate::kernels::gemm`], the kernel set inference and MPPI share.
//!
//! - [`ops`]: element-wise kernels (GroupNorm, Mish, FiLM, im2col, …).
//! - [`params`]: the flat parameter layout and its candle conversion.
//! - [`net`]: the op list, [`net::Workspace`], forward and backward.
//! - [`loss`]: the ε-MSE and its gradient.
//! - [`optim`]: AdamW and the EMA on the flat vector.
//! - [`pool`]: the worker threads (data parallel, one gradient sum) for any
//!   [`pool::ShardedLoss`]: the U-Net's ε-MSE here, the dynamics model's
//!   rollout loss in `models/src/dynamics/engine.rs`.
//! - [`trainer`]: the optimizer loop; [`dp`]: DP training on it;
//!   [`checkpoint`]: save and resume bit for bit.

pub mod bench;
pub mod checkpoint;
pub mod distill;
pub mod dp;
pub mod loss;
pub mod net;
pub mod ops;
pub mod optim;
pub mod params;
pub mod pool;
pub mod trainer;

pub use dp::{EngineRun, train_dp_engine};
pub use net::{Net, Workspace};
pub use params::ParamLayout;
pub use trainer::Trainer;

/// What the engine refuses, with the field or file it is about.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EngineError {
    #[error("{field}: {why}")]
    Shape { field: String, why: String },
    #[error("checkpoint {file}: {why}")]
    Checkpoint { file: String, why: String },
}

impl EngineError {
    pub fn shape(field: &str, why: String) -> Self {
        Self::Shape {
            field: field.into(),
            why,
        }
    }
}
