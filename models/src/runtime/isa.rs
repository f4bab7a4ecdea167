//! Which kernel flavour the runtime uses, chosen once at construction.
//!
//! The network is tiny at batch 1 (tens of MFLOP, a few MB of weights), so it
//! is bound by streaming weights and by per-element work, not by a big GEMM.
//! The AVX-512 kernels read every weight exactly once per forward with the
//! accumulators in registers; the portable kernels run the same packed
//! layout in plain Rust, so every machine gets the same numbers (to rounding).

/// Instruction-set flavour of the runtime kernels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Isa {
    /// x86-64 AVX-512F intrinsics (detected at run time).
    Avx512,
    /// Plain Rust on the same packed layout (any target).
    Portable,
}

impl Isa {
    /// The fastest flavour this CPU supports. Detection happens here, at
    /// construction, never on the real-time path.
    pub fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return Isa::Avx512;
            }
        }
        Isa::Portable
    }
}
