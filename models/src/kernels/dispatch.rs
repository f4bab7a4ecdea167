//! Which ISA's micro-kernel runs: enters the target-feature context of the
//! [`Isa`] found at construction and runs the work there, and tells the
//! panel width that ISA packs to. Kept apart from `tile` (the interface
//! the kernels implement), so the kernels depend on the interface and only
//! this module depends on the kernels.

use super::isa::{Isa, IsaKind};
use super::tile::{Micro, Work};

/// Runs `w` with `isa`'s micro-kernel, compiled for `isa`.
pub(crate) fn run<W: Work>(isa: Isa, w: W) {
    match isa.kind() {
        // SAFETY: an `Isa` of these kinds only exists after the CPU
        // reported the features (`Isa::detect` / `Isa::forced`).
        #[cfg(target_arch = "x86_64")]
        IsaKind::Avx512 => unsafe { super::x86::avx512::enter(w) },
        #[cfg(target_arch = "x86_64")]
        IsaKind::Avx2Fma => unsafe { super::x86::avx2::enter(w) },
        // SAFETY: portable code runs anywhere.
        _ => unsafe { w.run::<super::portable::Kernel>() },
    }
}

/// The panel width `isa`'s kernels pack `B` to.
pub(crate) fn nr(isa: Isa) -> usize {
    match isa.kind() {
        #[cfg(target_arch = "x86_64")]
        IsaKind::Avx512 => <super::x86::avx512::Kernel as Micro>::NR,
        #[cfg(target_arch = "x86_64")]
        IsaKind::Avx2Fma => <super::x86::avx2::Kernel as Micro>::NR,
        _ => <super::portable::Kernel as Micro>::NR,
    }
}
