//! Which kernel flavour the runtime uses, chosen once at construction.
//!
//! The network is tiny at batch 1 (tens of MFLOP, a few MB of weights), so it
//! is bound by streaming weights and by per-element work, not by a big GEMM.
//! The AVX-512 kernels read every weight exactly once per forward with the
//! accumulators in registers; the portable kernels run the same packed
//! layout in plain Rust, so every machine gets the same numbers (to rounding).

/// The flavours.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum IsaKind {
    /// x86-64 AVX-512F intrinsics.
    Avx512,
    /// Plain Rust on the same packed layout (any target).
    Portable,
}

/// A kernel flavour this CPU is known to support. The field is private so
/// the AVX-512 flavour can only come from [`Isa::detect`]: safe code can
/// never run AVX-512 instructions on a CPU without them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Isa(IsaKind);

impl Isa {
    /// The portable kernels (always available).
    pub const PORTABLE: Isa = Isa(IsaKind::Portable);

    /// The fastest flavour this CPU supports. Detection happens here, at
    /// construction, never on the real-time path.
    pub fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return Isa(IsaKind::Avx512);
            }
        }
        Isa::PORTABLE
    }

    pub fn kind(self) -> IsaKind {
        self.0
    }
}
