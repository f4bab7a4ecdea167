//! The register-blocked micro-kernel interface every ISA implements and
//! the loop that walks it over a block of `C` (`dispatch` enters one ISA's
//! target-feature context and runs it there).
//!
//! A micro-kernel computes one tile of at most `MR × NR` outputs,
//! `Σ_p A[r][p]·B[p][j]`, from
//! - `A` read as `a[r·rsa + p·csa]`: either a panel packed by
//!   `pack::pack_a` (`rsa = 1`, `csa = MR`, the `PACKED` variant the
//!   compiler sees as constants) or a caller's matrix in place (inference and
//!   MPPI, where `A` is small and changes every call);
//! - `B` as one packed panel `b[p·NR + j]`, zero past the last column.
//!
//! Row tails run a kernel instantiated for exactly that many rows (const
//! generic), so no row past `m` is ever read; column tails compute the full
//! (zero-padded) panel width into a stack tile and write back only the
//! columns that exist, through [`write_edge`].

/// How a tile's sums become outputs:
/// `c = act(alpha·Σ + beta·c + bias)`, with `beta == 0` meaning overwrite
/// (an old NaN in `c` is not propagated) and `act` the identity or ReLU
/// (NaN-preserving, so MPPI still sees a diverged sample).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Epilogue {
    pub alpha: f32,
    pub beta: f32,
    /// Points at `bias[j0]` of the tile's first column, or null.
    pub bias: *const f32,
    pub relu: bool,
}

/// What one tile works on: `cols ≤ NR` columns of `c` (row stride `rsc`)
/// from `k` steps of `a` (`a[r·rsa + p·csa]`) and the panel `b`
/// (`b[p·NR + j]`).
#[derive(Clone, Copy, Debug)]
pub(crate) struct TileArgs {
    pub cols: usize,
    pub k: usize,
    pub a: *const f32,
    pub rsa: usize,
    pub csa: usize,
    pub b: *const f32,
    pub c: *mut f32,
    pub rsc: usize,
    pub ep: Epilogue,
}

/// One ISA's micro-kernel.
pub(crate) trait Micro {
    /// Rows per tile.
    const MR: usize;
    /// Columns per tile (the packed panel width).
    const NR: usize;

    /// One tile of `rows ≤ MR` rows.
    ///
    /// # Safety
    /// The CPU must support the kernel's ISA (it runs inside
    /// [`dispatch`]); `t.a` must be readable at `r·rsa + p·csa` for
    /// `r < rows`, `p < k` (read as `rsa = 1`, `csa = MR` when `packed`),
    /// `t.b` at `p·NR + j` for `p < k`, `j < NR`, `t.c` writable at
    /// `r·rsc + j` for `r < rows`, `j < cols`, and `t.ep.bias` (if not null)
    /// readable for `cols`.
    unsafe fn tile(packed: bool, rows: usize, t: &TileArgs);
}

/// Where a block's `A` comes from.
#[derive(Clone, Copy)]
pub(crate) enum ASource {
    /// Panels of `MR` rows packed for `k` steps: panel `i` at `a + i·MR·k`.
    Packed(*const f32),
    /// The caller's matrix, `a[r·rsa + p·csa]`.
    Strided {
        a: *const f32,
        rsa: usize,
        csa: usize,
    },
}

/// `C[m×n] (row stride rsc) = ep(A[m×k] · B)` where `B`'s panel `j` starts
/// at `b + j·b_panel_stride`. Panels outermost: one `k × NR` panel of `B`
/// stays in L1 while every row tile of `A` streams past it.
///
/// # Safety
/// As [`Micro::tile`] for every tile of the block; `ep.bias`, if not null,
/// points at `n` readable floats.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn block<K: Micro>(
    m: usize,
    n: usize,
    k: usize,
    a: ASource,
    b: *const f32,
    b_panel_stride: usize,
    c: *mut f32,
    rsc: usize,
    ep: &Epilogue,
) {
    for jp in 0..n.div_ceil(K::NR) {
        let j0 = jp * K::NR;
        let cols = (n - j0).min(K::NR);
        let ep = Epilogue {
            bias: if ep.bias.is_null() {
                ep.bias
            } else {
                ep.bias.wrapping_add(j0)
            },
            ..*ep
        };
        // SAFETY: the caller's bounds cover every tile addressed here.
        unsafe {
            let mut t = TileArgs {
                cols,
                k,
                a: std::ptr::null(),
                rsa: 1,
                csa: K::MR,
                b: b.add(jp * b_panel_stride),
                c,
                rsc,
                ep,
            };
            let mut i0 = 0;
            while i0 < m {
                let rows = (m - i0).min(K::MR);
                t.c = c.add(i0 * rsc + j0);
                let packed = match a {
                    ASource::Packed(ap) => {
                        t.a = ap.add(i0 * k);
                        true
                    }
                    ASource::Strided { a, rsa, csa } => {
                        (t.a, t.rsa, t.csa) = (a.add(i0 * rsa), rsa, csa);
                        false
                    }
                };
                K::tile(packed, rows, &t);
                i0 += rows;
            }
        }
    }
}

/// The scalar write-back of a tile whose sums sit in `acc` (row stride
/// `ld`): used for column tails by every ISA, so edge tiles follow exactly
/// the rules of [`Epilogue`].
///
/// # Safety
/// `c` writable (and readable if `beta != 0`) at `r·rsc + j` for `r < rows`,
/// `j < cols`; `ep.bias` readable for `cols` if not null.
#[inline(always)]
pub(crate) unsafe fn write_edge(
    acc: &[f32],
    ld: usize,
    rows: usize,
    cols: usize,
    c: *mut f32,
    rsc: usize,
    ep: &Epilogue,
) {
    for r in 0..rows {
        for j in 0..cols {
            // SAFETY: per the contract above.
            unsafe {
                let dst = c.add(r * rsc + j);
                let mut v = ep.alpha * acc[r * ld + j];
                if ep.beta != 0.0 {
                    v += ep.beta * *dst;
                }
                if !ep.bias.is_null() {
                    v += *ep.bias.add(j);
                }
                // Not `f32::max`, which would turn NaN into 0.
                if ep.relu && v < 0.0 {
                    v = 0.0;
                }
                *dst = v;
            }
        }
    }
}

/// Work that runs inside one ISA's target-feature context: `run::<K>` is
/// inlined into a function compiled for `K`'s instructions.
pub(crate) trait Work {
    /// # Safety
    /// The CPU must support `K`'s ISA.
    unsafe fn run<K: Micro>(self);
}

/// Expands a run-time row count `1..=MR` into the const-generic kernel
/// `$f::<R, PACKED>`.
macro_rules! rows_dispatch {
    ($f:ident, $packed:expr, $rows:expr, [$($r:literal),*], $args:tt) => {
        match ($rows, $packed) {
            $( ($r, true) => $f::<$r, true> $args, ($r, false) => $f::<$r, false> $args, )*
            _ => unreachable!("a tile has 1..=MR rows"),
        }
    };
}
pub(crate) use rows_dispatch;
