//! The one kernel set behind inference, MPPI rollouts and training.
//!
//! - [`isa`]: [`Isa`], the instruction-set flavour, detected or forced once
//!   at construction.
//! - [`gemm`]: a general, packed, allocation-free sgemm ([`gemm::gemm`] on a
//!   [`GemmScratch`]) — training's batch-major products.
//! - [`PackedMatrix`]: a right-hand side (weights) packed once, multiplied
//!   by any number of rows read in place — the U-Net runtime at batch 1 and
//!   the MPPI dynamics at 256 samples.
//!
//! Both run the same per-ISA micro-kernels (`x86` for AVX-512 and AVX2+FMA,
//! `portable`)
//! through `tile`, which walks them over a block; `dispatch` enters the
//! ISA's target-feature context.

mod dispatch;
pub mod gemm;
pub mod isa;
mod pack;
mod portable;
mod tile;
#[cfg(target_arch = "x86_64")]
mod x86;

pub use gemm::{GemmScratch, gemm};
pub use isa::{Isa, IsaKind};
pub use pack::{PackedMatrix, edge_tile_note};
