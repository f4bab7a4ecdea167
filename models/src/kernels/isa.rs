//! Which kernel flavour runs, chosen once at construction and never on the
//! real-time path.
//!
//! One `Isa` value serves every kernel of [`super`] (the GEMM, the packed
//! products of inference and MPPI, the per-element layers). The field is
//! private so an accelerated flavour can only come from [`Isa::detect`] or
//! [`Isa::forced`], which ask the CPU first: safe code can never run AVX2 or
//! AVX-512 instructions on a CPU without them.

/// The flavours.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
pub enum IsaKind {
    /// x86-64 AVX-512F intrinsics.
    Avx512,
    /// x86-64 AVX2 + FMA intrinsics (AMD Zen, Intel since Haswell).
    Avx2Fma,
    /// Plain Rust over fixed-width lane arrays, which the compiler
    /// vectorises for the target's baseline (SSE2 on x86-64, NEON on
    /// aarch64): the path every other CPU gets.
    Portable,
}

/// A kernel flavour this CPU is known to support.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
pub struct Isa(IsaKind);

impl Isa {
    /// The portable kernels (always available).
    pub const PORTABLE: Isa = Isa(IsaKind::Portable);

    /// The fastest flavour this CPU supports.
    pub fn detect() -> Self {
        [IsaKind::Avx512, IsaKind::Avx2Fma]
            .into_iter()
            .find_map(Isa::forced)
            .unwrap_or(Isa::PORTABLE)
    }

    /// `kind` if this CPU can run it, else `None`.
    pub fn forced(kind: IsaKind) -> Option<Self> {
        supported(kind).then_some(Isa(kind))
    }

    /// Every flavour this CPU can run, fastest first (tests and benches
    /// force each of them).
    pub fn available() -> Vec<Self> {
        [IsaKind::Avx512, IsaKind::Avx2Fma, IsaKind::Portable]
            .into_iter()
            .filter_map(Isa::forced)
            .collect()
    }

    pub fn kind(self) -> IsaKind {
        self.0
    }

    /// The name benches and start-up lines print.
    pub fn name(self) -> &'static str {
        match self.0 {
            IsaKind::Avx512 => "avx512f",
            IsaKind::Avx2Fma => "avx2+fma",
            IsaKind::Portable => "portable",
        }
    }
}

impl std::fmt::Display for Isa {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

fn supported(kind: IsaKind) -> bool {
    match kind {
        IsaKind::Portable => true,
        #[cfg(target_arch = "x86_64")]
        IsaKind::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
        #[cfg(target_arch = "x86_64")]
        IsaKind::Avx2Fma => {
            std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
        }
        #[cfg(not(target_arch = "x86_64"))]
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detect_is_the_first_available_and_portable_is_always_there() {
        let all = Isa::available();
        assert_eq!(all.first().copied(), Some(Isa::detect()));
        assert_eq!(all.last().copied(), Some(Isa::PORTABLE));
        for isa in all {
            assert_eq!(Isa::forced(isa.kind()), Some(isa));
        }
    }
}
