//! `C[m×n] = A[m×k] · B[k×n] + bias` with `B` packed once at construction.
//!
//! Why not `gemm::sgemm`: at batch 1 the U-Net's products have `m` = the
//! sequence length (4–16) and large `k·n` (weights up to 1.3 MB). A general
//! GEMM repacks `B` on every call, which reads the weights twice and writes
//! them once; here `B` is stored in the kernel's panel order, the tile keeps
//! all `m` rows in registers, and each weight is read exactly once.
//!
//! `A` is addressed as `a[a_off + r·lda + p]`: any row stride, unit column
//! stride. Rows may overlap (`lda < k`), which is how a convolution reads its
//! padded input without an im2col copy (see [`super::conv1d`]).
//!
//! Layout of the packed `B`: panels of `nr` columns; panel `j` holds
//! `B[p][j·nr .. j·nr+nr]` for `p = 0..k`, contiguously, zero-padded past `n`.

use super::isa::{Isa, IsaKind};

/// A `k×n` right-hand matrix in panel order, with its bias row. (Not
/// `Clone`: a copy would lose the 64-byte alignment of the panels.)
#[derive(Debug)]
pub struct PackedB {
    k: usize,
    n: usize,
    /// Panel width in f32 lanes: 16 · `nv`.
    nv: usize,
    /// Panels start at `data[off]`, 64-byte aligned so that every 16-lane
    /// load is one cache line.
    data: Vec<f32>,
    off: usize,
    bias: Vec<f32>,
}

/// Vectors (of 16 lanes) per panel for a product with `m` rows: the tile has
/// at most 16 accumulators of 16 lanes (half the AVX-512 register file), so
/// `m · nv ≤ 16` keeps every row of a short sequence in one pass.
pub fn panel_vectors_for_rows(m: usize) -> usize {
    if m >= 16 {
        1
    } else if m >= 8 {
        2
    } else {
        4
    }
}

impl PackedB {
    /// Packs `B` given element-wise by `get(p, j)` (`p < k`, `j < n`), for a
    /// product with `m` rows (which sets the panel width).
    pub fn pack(
        k: usize,
        n: usize,
        m: usize,
        bias: &[f32],
        get: impl Fn(usize, usize) -> f32,
    ) -> Self {
        assert_eq!(bias.len(), n, "bias length");
        let nv = panel_vectors_for_rows(m);
        let nr = 16 * nv;
        let panels = n.div_ceil(nr);
        let mut data = vec![0.0f32; panels * k * nr + 15];
        let off = data.as_ptr().align_offset(64).min(15);
        for jp in 0..panels {
            for p in 0..k {
                for jj in 0..nr {
                    let j = jp * nr + jj;
                    if j < n {
                        data[off + (jp * k + p) * nr + jj] = get(p, j);
                    }
                }
            }
        }
        Self {
            k,
            n,
            nv,
            data,
            off,
            bias: bias.to_vec(),
        }
    }

    /// The packed panels (without the alignment slack).
    fn panels(&self) -> &[f32] {
        &self.data[self.off..self.off + self.n.div_ceil(16 * self.nv) * self.k * 16 * self.nv]
    }

    pub fn k(&self) -> usize {
        self.k
    }

    pub fn n(&self) -> usize {
        self.n
    }

    /// Multiply-accumulates of one product with `m` rows.
    pub fn macs(&self, m: usize) -> u64 {
        (m * self.k * self.n) as u64
    }

    /// `c[r·ldc + j] = bias[j] + Σ_p a[a_off + r·lda + p] · B[p][j]` for
    /// `r < m`, `j < n`. Other elements of `c` are untouched.
    ///
    /// # Panics
    /// If `a` or `c` is too short for the strides given.
    #[allow(clippy::too_many_arguments)]
    pub fn gemm(
        &self,
        isa: Isa,
        m: usize,
        a: &[f32],
        a_off: usize,
        lda: usize,
        c: &mut [f32],
        ldc: usize,
    ) {
        if m == 0 || self.n == 0 {
            return;
        }
        assert!(a_off + (m - 1) * lda + self.k <= a.len(), "A too short");
        assert!(
            (m - 1) * ldc + self.n <= c.len() && ldc >= self.n,
            "C too short"
        );
        match isa.kind() {
            #[cfg(target_arch = "x86_64")]
            IsaKind::Avx512 => {
                // SAFETY: an AVX-512 `Isa` is only produced by `Isa::detect`
                // after the CPU reported AVX-512F; bounds asserted above.
                unsafe { avx512::gemm(self, m, a[a_off..].as_ptr(), lda, c.as_mut_ptr(), ldc) }
            }
            _ => portable::gemm(self, m, &a[a_off..], lda, c, ldc),
        }
    }
}

/// Splits `m` rows into tiles of the largest allowed height (≤ 16/nv).
#[inline(always)]
fn next_tile(rem: usize, nv: usize) -> usize {
    let cap = 16 / nv;
    [16, 8, 4, 2, 1]
        .into_iter()
        .find(|&h| h <= cap && h <= rem)
        .expect("rem > 0")
}

mod portable {
    use super::{PackedB, next_tile};

    pub(super) fn gemm(b: &PackedB, m: usize, a: &[f32], lda: usize, c: &mut [f32], ldc: usize) {
        let mut r0 = 0;
        while r0 < m {
            let h = next_tile(m - r0, b.nv);
            match (h, b.nv) {
                (16, _) => tiles::<16>(b, r0, a, lda, c, ldc),
                (8, _) => tiles::<8>(b, r0, a, lda, c, ldc),
                (4, _) => tiles::<4>(b, r0, a, lda, c, ldc),
                (2, _) => tiles::<2>(b, r0, a, lda, c, ldc),
                _ => tiles::<1>(b, r0, a, lda, c, ldc),
            }
            r0 += h;
        }
    }

    /// All panels for rows `r0..r0+MR`.
    fn tiles<const MR: usize>(
        b: &PackedB,
        r0: usize,
        a: &[f32],
        lda: usize,
        c: &mut [f32],
        ldc: usize,
    ) {
        let nr = 16 * b.nv;
        let k = b.k;
        for (jp, panel) in b.panels().chunks_exact(k * nr).enumerate() {
            let mut acc = [[0.0f32; 64]; MR];
            for p in 0..k {
                let bp = &panel[p * nr..p * nr + nr];
                for (r, row) in acc.iter_mut().enumerate() {
                    let av = a[(r0 + r) * lda + p];
                    for (x, &bv) in row[..nr].iter_mut().zip(bp) {
                        *x += av * bv;
                    }
                }
            }
            let j0 = jp * nr;
            let w = nr.min(b.n - j0);
            for (r, row) in acc.iter().enumerate() {
                let dst = &mut c[(r0 + r) * ldc + j0..(r0 + r) * ldc + j0 + w];
                for ((d, &x), &bb) in dst.iter_mut().zip(&row[..w]).zip(&b.bias[j0..j0 + w]) {
                    *d = x + bb;
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::{PackedB, next_tile};
    use std::arch::x86_64::*;

    /// How far ahead of the current weight row to prefetch, in floats.
    const PREFETCH_FLOATS: usize = 512;

    /// # Safety
    /// AVX-512F must be available; `a` must cover `(m-1)·lda + k` floats and
    /// `c` must cover `(m-1)·ldc + n`.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn gemm(
        b: &PackedB,
        m: usize,
        a: *const f32,
        lda: usize,
        c: *mut f32,
        ldc: usize,
    ) {
        let mut r0 = 0;
        while r0 < m {
            let h = next_tile(m - r0, b.nv);
            // SAFETY: rows r0..r0+h are within m; caller's bounds hold.
            unsafe {
                let (a, c) = (a.add(r0 * lda), c.add(r0 * ldc));
                match (h, b.nv) {
                    (16, 1) => panels::<16, 1>(b, a, lda, c, ldc),
                    (8, 1) => panels::<8, 1>(b, a, lda, c, ldc),
                    (4, 1) => panels::<4, 1>(b, a, lda, c, ldc),
                    (2, 1) => panels::<2, 1>(b, a, lda, c, ldc),
                    (1, 1) => panels::<1, 1>(b, a, lda, c, ldc),
                    (8, 2) => panels::<8, 2>(b, a, lda, c, ldc),
                    (4, 2) => panels::<4, 2>(b, a, lda, c, ldc),
                    (2, 2) => panels::<2, 2>(b, a, lda, c, ldc),
                    (1, 2) => panels::<1, 2>(b, a, lda, c, ldc),
                    (4, _) => panels::<4, 4>(b, a, lda, c, ldc),
                    (2, _) => panels::<2, 4>(b, a, lda, c, ldc),
                    _ => panels::<1, 4>(b, a, lda, c, ldc),
                }
            }
            r0 += h;
        }
    }

    /// Every panel for one tile of `MR` rows; `NV` vectors of 16 per panel.
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn panels<const MR: usize, const NV: usize>(
        b: &PackedB,
        a: *const f32,
        lda: usize,
        c: *mut f32,
        ldc: usize,
    ) {
        let nr = 16 * NV;
        let k = b.k;
        let panels = b.n.div_ceil(nr);
        let bias = b.bias.as_ptr();
        for jp in 0..panels {
            // SAFETY: the panel is k·nr floats inside `b.data`; A and C
            // offsets stay within the caller's asserted bounds; masked
            // loads/stores touch only columns < n.
            unsafe {
                let mut bp = b.panels().as_ptr().add(jp * k * nr);
                let mut acc = [[_mm512_setzero_ps(); NV]; MR];
                let mut ap = a;
                for _ in 0..k {
                    // Weights stream from L3/DRAM once per forward: ask for
                    // lines 2 KB ahead so more misses are in flight than the
                    // hardware prefetcher alone keeps (it stops at 4 KB
                    // pages). On the build machine this was ~9% faster than
                    // no software prefetch; T0 at 2 KB beat 1–16 KB and T1/T2.
                    for v in 0..NV {
                        _mm_prefetch::<_MM_HINT_T0>(
                            bp.wrapping_add(PREFETCH_FLOATS + 16 * v) as *const i8
                        );
                    }
                    let mut bv = [_mm512_setzero_ps(); NV];
                    for (v, x) in bv.iter_mut().enumerate() {
                        *x = _mm512_loadu_ps(bp.add(16 * v));
                    }
                    for (r, row) in acc.iter_mut().enumerate() {
                        let av = _mm512_set1_ps(*ap.add(r * lda));
                        for (x, &bb) in row.iter_mut().zip(&bv) {
                            *x = _mm512_fmadd_ps(av, bb, *x);
                        }
                    }
                    bp = bp.add(nr);
                    ap = ap.add(1);
                }
                for v in 0..NV {
                    let j0 = jp * nr + 16 * v;
                    if j0 >= b.n {
                        break;
                    }
                    let w = (b.n - j0).min(16);
                    let mask: __mmask16 = if w == 16 { 0xffff } else { (1u16 << w) - 1 };
                    let bb = _mm512_maskz_loadu_ps(mask, bias.add(j0));
                    for (r, row) in acc.iter().enumerate() {
                        let out = _mm512_add_ps(row[v], bb);
                        _mm512_mask_storeu_ps(c.add(r * ldc + j0), mask, out);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(isa: Isa, m: usize, k: usize, n: usize, lda: usize, a_off: usize) {
        let a: Vec<f32> = (0..a_off + m * lda + k)
            .map(|i| ((i * 7 % 13) as f32 - 6.0) * 0.1)
            .collect();
        let bm = |p: usize, j: usize| ((p * 3 + j * 5) % 11) as f32 * 0.1 - 0.5;
        let bias: Vec<f32> = (0..n).map(|j| j as f32 * 0.01).collect();
        let pb = PackedB::pack(k, n, m, &bias, bm);
        let ldc = n + 3;
        let mut c = vec![f32::NAN; m * ldc];
        pb.gemm(isa, m, &a, a_off, lda, &mut c, ldc);
        for r in 0..m {
            for j in 0..n {
                let want: f32 = bias[j]
                    + (0..k)
                        .map(|p| a[a_off + r * lda + p] * bm(p, j))
                        .sum::<f32>();
                let got = c[r * ldc + j];
                assert!(
                    (got - want).abs() < 1e-4 * (1.0 + want.abs()),
                    "{isa:?} m{m} k{k} n{n} [{r},{j}] {got} vs {want}"
                );
            }
            for j in n..ldc {
                assert!(c[r * ldc + j].is_nan(), "wrote past n");
            }
        }
    }

    #[test]
    fn matches_naive_for_every_tile_shape_and_overlapping_rows() {
        let mut isas = vec![Isa::PORTABLE];
        if Isa::detect() != Isa::PORTABLE {
            isas.push(Isa::detect());
        }
        for isa in isas {
            for m in [1, 2, 3, 4, 5, 7, 8, 12, 16, 19, 33] {
                for (k, n) in [(1, 1), (5, 2), (40, 17), (64, 64), (33, 100), (10, 130)] {
                    check(isa, m, k, n, k, 0);
                    // Overlapping (Toeplitz) rows as a stride-1 conv reads them.
                    check(isa, m, k, n, k.div_ceil(3).max(1), 2);
                }
            }
        }
    }
}
