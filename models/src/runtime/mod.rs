//! Allocation-free inference kernels. Every kernel writes into buffers its
//! caller owns; nothing here allocates after construction, so the planner
//! thread can run a network per 10 Hz tick without touching the heap.
//!
//! - [`gemm`]: row-major sgemm over `matrixmultiply`, the reference the
//!   benchmarks compare against, and the single-core roof.
//! - The products run on [`crate::kernels`] (weights packed once at load as
//!   [`crate::kernels::PackedMatrix`]); [`Isa`] picks AVX-512, AVX2+FMA or
//!   portable kernels at construction.
//! - [`act`], [`conv1d`], [`linear`], [`group_norm`], [`mish`], [`film`],
//!   [`upsample`], [`conv_transpose1d`], [`embedding`]: the U-Net's layers
//!   on `[T][C]` buffers.
//! - [`unet`]: [`UnetRuntime`], the conditional 1-D U-Net of
//!   [`crate::nn::unet`] on those kernels, loaded by candle variable name.

pub mod act;
pub mod conv1d;
pub mod conv_transpose1d;
pub mod embedding;
pub mod error;
pub mod film;
pub mod gemm;
pub mod group_norm;
pub mod linear;
pub mod mish;
pub mod unet;
pub mod upsample;

pub use crate::kernels::{Isa, IsaKind};
pub use error::RuntimeError;
pub use unet::UnetRuntime;
