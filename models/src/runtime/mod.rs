//! Allocation-free inference kernels. Every kernel writes into buffers its
//! caller owns; nothing here allocates after construction, so the planner
//! thread can run a network per 10 Hz tick without touching the heap.
//!
//! - [`gemm`]: row-major sgemm over `matrixmultiply` (general shapes).
//! - [`packed`]: GEMM against a right-hand side packed once (the weights),
//!   the workhorse of the small-batch layers below; [`isa`] picks AVX-512 or
//!   portable kernels at construction.
//! - [`act`], [`conv1d`], [`linear`], [`group_norm`], [`mish`], [`film`],
//!   [`upsample`], [`embedding`]: the U-Net's layers on `[T][C]` buffers.
//! - [`unet`]: [`UnetRuntime`], the conditional 1-D U-Net of
//!   [`crate::nn::unet`] on those kernels, loaded by candle variable name.

pub mod act;
pub mod conv1d;
pub mod embedding;
pub mod error;
pub mod film;
pub mod gemm;
pub mod group_norm;
pub mod isa;
pub mod linear;
pub mod mish;
pub mod packed;
pub mod unet;
pub mod upsample;

pub use error::RuntimeError;
pub use isa::Isa;
pub use unet::UnetRuntime;
