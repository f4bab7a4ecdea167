//! candle networks used for training and as the numerical reference for the
//! allocation-free [`crate::runtime`] kernels.
//!
//! - [`unet`]: Diffusion Policy's conditional 1-D U-Net (FiLM, GroupNorm,
//!   Mish), with a documented, deterministic variable naming so the runtime
//!   can load the same safetensors by name.
//! - [`mish`]: the overflow-safe Mish activation both sides share.

pub mod mish;
pub mod unet;

pub use mish::mish;
pub use unet::{ConditionalUnet1d, UnetConfig};
