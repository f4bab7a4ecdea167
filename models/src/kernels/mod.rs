//! The one kernel set inference, MPPI and training share (temporary shim:
//! branch `kernels` replaces these files with the per-ISA kernels).

pub mod gemm;
pub mod isa;

pub use isa::Isa;
