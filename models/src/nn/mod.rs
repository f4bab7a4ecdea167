//! candle networks used for training and as the numerical reference for the
//! allocation-free [`crate::runtime`] kernels.
//!
//! - [`unet`]: Diffusion Policy's conditional 1-D U-Net (FiLM, GroupNorm,
//!   Mish), with a documented, deterministic variable naming so the runtime
//!   can load the same safetensors by name.
//! - [`conv1d`]: a 1-D convolution with correct gradients (candle 0.11.1's
//!   CPU conv1d backward is wrong for batches larger than one).
//! - [`mish`]: the overflow-safe Mish activation both sides share.

pub mod conv1d;
pub mod mish;
pub mod unet;

pub use mish::mish;
pub use unet::{ConditionalUnet1d, UnetConfig};
