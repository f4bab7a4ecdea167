//! Which kernel flavour runs, chosen once at start-up (temporary shim).

/// The flavours.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum IsaKind {
    Avx512,
    Avx2Fma,
    Portable,
}

/// A flavour this CPU supports (only [`Isa::detect`] makes the SIMD ones).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Isa(IsaKind);

impl Isa {
    pub const PORTABLE: Isa = Isa(IsaKind::Portable);

    pub fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return Isa(IsaKind::Avx512);
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return Isa(IsaKind::Avx2Fma);
            }
        }
        Isa::PORTABLE
    }

    pub fn kind(self) -> IsaKind {
        self.0
    }

    pub fn name(self) -> &'static str {
        match self.0 {
            IsaKind::Avx512 => "avx512",
            IsaKind::Avx2Fma => "avx2+fma",
            IsaKind::Portable => "portable",
        }
    }
}
