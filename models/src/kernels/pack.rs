//! Packing into the micro-kernels' panel order, and [`PackedMatrix`]: a
//! right-hand side packed once (a layer's weights) for products with any
//! number of rows.
//!
//! Panel layout (`B` side): panel `j` holds `B[p][j·NR .. j·NR + NR]` for
//! every `p`, contiguously, zero past the last column, so a micro-kernel
//! reads one `NR`-float row of it per step. `A` side: panel `i` holds
//! `A[i·MR + r][p]` at `p·MR + r` (rows past `m` are never read).

use super::dispatch;
use super::isa::Isa;
use super::tile::{self, ASource, Epilogue, Micro, Work};

/// 64-byte-aligned storage for panels (one cache line per 16 floats).
#[derive(Clone, Copy, Default)]
#[repr(C, align(64))]
struct Line([f32; 16]);

/// An aligned, zeroed float buffer that is never resized.
pub(crate) struct Panels(Vec<Line>);

impl Panels {
    pub(crate) fn zeroed(floats: usize) -> Self {
        Self(vec![Line::default(); floats.div_ceil(16)])
    }

    pub(crate) fn len(&self) -> usize {
        self.0.len() * 16
    }

    pub(crate) fn as_ptr(&self) -> *const f32 {
        self.0.as_ptr().cast()
    }

    pub(crate) fn as_mut_ptr(&mut self) -> *mut f32 {
        self.0.as_mut_ptr().cast()
    }
}

/// Packs rows `0..m`, steps `0..k` of `a[r·rsa + p·csa]` into `MR`-row
/// panels at `dst` (`m.div_ceil(MR)·MR·k` floats).
///
/// # Safety
/// `a` readable at every `r·rsa + p·csa`; `dst` writable for the size above.
#[inline(always)]
pub(crate) unsafe fn pack_a(
    mr: usize,
    m: usize,
    k: usize,
    a: *const f32,
    rsa: usize,
    csa: usize,
    dst: *mut f32,
) {
    let mut i0 = 0;
    while i0 < m {
        let rows = (m - i0).min(mr);
        // SAFETY: per the contract above.
        unsafe {
            let panel = dst.add(i0 * k);
            for r in 0..rows {
                let src = a.add((i0 + r) * rsa);
                for p in 0..k {
                    *panel.add(p * mr + r) = *src.add(p * csa);
                }
            }
        }
        i0 += rows;
    }
}

/// Packs columns `0..n`, steps `0..k` of `b[p·rsb + j·csb]` into `NR`-wide
/// panels at `dst`, panel `j` at `dst + j·panel_stride` (≥ `k·NR`), zero
/// past `n`.
///
/// # Safety
/// `b` readable at every `p·rsb + j·csb`; `dst` writable for every panel.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn pack_b(
    nr: usize,
    k: usize,
    n: usize,
    b: *const f32,
    rsb: usize,
    csb: usize,
    dst: *mut f32,
    panel_stride: usize,
) {
    for jp in 0..n.div_ceil(nr) {
        let j0 = jp * nr;
        let cols = (n - j0).min(nr);
        // SAFETY: per the contract above.
        unsafe {
            let panel = dst.add(jp * panel_stride);
            for p in 0..k {
                let row = panel.add(p * nr);
                let src = b.add(p * rsb + j0 * csb);
                if csb == 1 {
                    std::ptr::copy_nonoverlapping(src, row, cols);
                } else {
                    for j in 0..cols {
                        *row.add(j) = *src.add(j * csb);
                    }
                }
                for j in cols..nr {
                    *row.add(j) = 0.0;
                }
            }
        }
    }
}

/// A `k × n` right-hand side packed once in one ISA's panel order, for
/// products with any number of rows that never pack it again and never
/// allocate: inference (rows = time steps, 4–16 at batch 1) and MPPI
/// (rows = samples, 256).
pub struct PackedMatrix {
    isa: Isa,
    k: usize,
    n: usize,
    nr: usize,
    data: Panels,
}

impl std::fmt::Debug for PackedMatrix {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PackedMatrix")
            .field("isa", &self.isa)
            .field("k", &self.k)
            .field("n", &self.n)
            .finish_non_exhaustive()
    }
}

/// The start-up line for a network whose layer `widths` are not whole
/// panels of `isa`'s kernels: those layers still run on the fast path, the
/// last panel of each as an edge tile (computed in full, written back
/// column by column), which costs up to a panel of wasted lanes.
pub fn edge_tile_note(isa: Isa, what: &str, widths: &[usize]) -> Option<String> {
    let nr = dispatch::nr(isa);
    let odd: Vec<usize> = widths.iter().copied().filter(|w| w % nr != 0).collect();
    (!odd.is_empty()).then(|| {
        format!(
            "{what}: widths {odd:?} are not multiples of the {isa} panel width {nr}; \
             they run with edge tiles (same results, some lanes idle)"
        )
    })
}

/// Rows of `A` per block: the block's `k`-long rows stay in L2 while every
/// panel of `B` passes.
const PRODUCT_MC: usize = 96;

impl PackedMatrix {
    /// Packs `B` given element-wise by `get(p, j)` (`p < k`, `j < n`) for
    /// `isa`'s kernels.
    pub fn pack(isa: Isa, k: usize, n: usize, get: impl Fn(usize, usize) -> f32) -> Self {
        let nr = dispatch::nr(isa);
        let panels = n.div_ceil(nr);
        let mut data = Panels::zeroed(panels * k * nr);
        let ptr = data.as_mut_ptr();
        for jp in 0..panels {
            for p in 0..k {
                for jj in 0..nr.min(n - jp * nr) {
                    // SAFETY: (jp·k + p)·nr + jj < panels·k·nr = data's size.
                    unsafe { *ptr.add((jp * k + p) * nr + jj) = get(p, jp * nr + jj) };
                }
            }
        }
        Self {
            isa,
            k,
            n,
            nr,
            data,
        }
    }

    /// Packs a row-major `k × n` matrix.
    pub fn from_row_major(isa: Isa, k: usize, n: usize, b: &[f32]) -> Self {
        assert_eq!(b.len(), k * n, "PackedMatrix: B length");
        Self::pack(isa, k, n, |p, j| b[p * n + j])
    }

    /// Packs the transpose of a row-major `n × k` matrix: a linear layer's
    /// `[out][in]` weight as candle and PyTorch store it.
    pub fn from_transposed(isa: Isa, k: usize, n: usize, w_nk: &[f32]) -> Self {
        assert_eq!(w_nk.len(), k * n, "PackedMatrix: weight length");
        Self::pack(isa, k, n, |p, j| w_nk[j * k + p])
    }

    pub fn isa(&self) -> Isa {
        self.isa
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

    /// `c[i·rsc + j] = act(Σ_p a[i·rsa + p·csa] · B[p][j] + bias[j])` for
    /// `i < m`, `j < n` (`act` = ReLU if `relu`, NaN-preserving; identity
    /// otherwise). Other elements of `c` are untouched. Rows of `a` may
    /// overlap (`rsa < k`), which is how a convolution reads its padded
    /// input in place.
    ///
    /// # Panics
    /// If `a`, `c` or `bias` is too short for the shape and strides.
    #[allow(clippy::too_many_arguments)]
    pub fn product(
        &self,
        m: usize,
        a: &[f32],
        rsa: usize,
        csa: usize,
        bias: Option<&[f32]>,
        relu: bool,
        c: &mut [f32],
        rsc: usize,
    ) {
        if m == 0 || self.n == 0 {
            return;
        }
        if self.k > 0 {
            assert!(
                (m - 1) * rsa + (self.k - 1) * csa < a.len(),
                "PackedMatrix::product: A too short ({} floats for {m}x{} at strides {rsa},{csa})",
                a.len(),
                self.k
            );
        }
        assert!(
            (m - 1) * rsc + self.n <= c.len(),
            "PackedMatrix::product: C too short"
        );
        if let Some(b) = bias {
            assert!(b.len() >= self.n, "PackedMatrix::product: bias too short");
        }
        let ep = Epilogue {
            alpha: 1.0,
            beta: 0.0,
            bias: bias.map_or(std::ptr::null(), <[f32]>::as_ptr),
            relu,
        };
        dispatch::run(
            self.isa,
            ProductWork {
                b: self,
                m,
                a: a.as_ptr(),
                rsa,
                csa,
                c: c.as_mut_ptr(),
                rsc,
                ep,
            },
        );
    }
}

struct ProductWork<'a> {
    b: &'a PackedMatrix,
    m: usize,
    a: *const f32,
    rsa: usize,
    csa: usize,
    c: *mut f32,
    rsc: usize,
    ep: Epilogue,
}

impl Work for ProductWork<'_> {
    #[inline(always)]
    unsafe fn run<K: Micro>(self) {
        let b = self.b;
        debug_assert_eq!(K::NR, b.nr, "packed for another ISA");
        let mut i0 = 0;
        while i0 < self.m {
            let rows = (self.m - i0).min(PRODUCT_MC);
            // SAFETY: `product` checked every row, column and panel bound.
            unsafe {
                tile::block::<K>(
                    rows,
                    b.n,
                    b.k,
                    ASource::Strided {
                        a: self.a.add(i0 * self.rsa),
                        rsa: self.rsa,
                        csa: self.csa,
                    },
                    b.data.as_ptr(),
                    b.k * b.nr,
                    self.c.add(i0 * self.rsc),
                    self.rsc,
                    &self.ep,
                );
            }
            i0 += rows;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `m` rows at stride `rsa` (overlapping when `rsa < k`), NaN in every
    /// gap and nothing past the last element, so an out-of-bounds read
    /// shows up as NaN.
    fn rows(m: usize, k: usize, rsa: usize) -> Vec<f32> {
        let len = (m - 1) * rsa + k;
        let mut v = vec![f32::NAN; len];
        for i in 0..m {
            for p in 0..k {
                v[i * rsa + p] = (((i * rsa + p) * 13 % 29) as f32 - 14.0) / 9.0;
            }
        }
        v
    }

    fn check(isa: Isa, m: usize, k: usize, n: usize, rsa: usize, relu: bool) {
        let a = rows(m, k, rsa);
        let w = |p: usize, j: usize| (((p * 7 + j * 3) % 17) as f32 - 8.0) / 11.0;
        let bias: Vec<f32> = (0..n).map(|j| j as f32 * 0.03 - 0.4).collect();
        let b = PackedMatrix::pack(isa, k, n, w);
        let rsc = n + 3;
        let mut c = vec![f32::NAN; (m - 1) * rsc + n + 3];
        b.product(m, &a, rsa, 1, Some(&bias), relu, &mut c, rsc);
        for i in 0..m {
            for j in 0..n {
                let s: f64 = (0..k)
                    .map(|p| f64::from(a[i * rsa + p]) * f64::from(w(p, j)))
                    .sum::<f64>()
                    + f64::from(bias[j]);
                let want = if relu && s < 0.0 { 0.0 } else { s };
                let got = f64::from(c[i * rsc + j]);
                assert!(
                    (got - want).abs() <= 1e-4 * (1.0 + want.abs()),
                    "{isa} m{m} k{k} n{n} rsa{rsa} relu{relu} [{i},{j}]: {got} vs {want}"
                );
            }
            for j in n..n + 3 {
                assert!(c[i * rsc + j].is_nan(), "{isa}: wrote past column {n}");
            }
        }
    }

    #[test]
    fn every_isa_matches_the_naive_product_on_odd_shapes_and_overlapping_rows() {
        for isa in Isa::available() {
            for m in (1..=33).chain([97, 256]) {
                for (k, n) in [
                    (1, 1),
                    (5, 2),
                    (6, 7),
                    (40, 17),
                    (64, 64),
                    (33, 100),
                    (10, 130),
                ] {
                    check(isa, m, k, n, k, m % 2 == 0);
                    // Overlapping (Toeplitz) rows as a stride-1 conv reads them.
                    check(isa, m, k, n, k.div_ceil(3), false);
                }
            }
        }
    }

    #[test]
    fn the_edge_tile_note_names_only_widths_off_the_panel_grid() {
        for isa in Isa::available() {
            let nr = dispatch::nr(isa);
            assert_eq!(edge_tile_note(isa, "x", &[nr, 4 * nr]), None);
            let note = edge_tile_note(isa, "dynamics MLP", &[nr, nr + 3]).unwrap();
            assert!(
                note.contains(&format!("[{}]", nr + 3)) && note.contains(isa.name()),
                "{note}"
            );
        }
    }

    #[test]
    fn relu_keeps_nan_and_k_zero_gives_the_bias() {
        for isa in Isa::available() {
            let b = PackedMatrix::pack(isa, 2, 3, |_, _| 1.0);
            let mut c = [0.0; 3];
            b.product(1, &[f32::NAN, 1.0], 2, 1, None, true, &mut c, 3);
            assert!(c.iter().all(|v| v.is_nan()), "{isa}: {c:?}");
            b.product(1, &[-1.0, -1.0], 2, 1, None, true, &mut c, 3);
            assert_eq!(c, [0.0; 3]);
            let empty = PackedMatrix::pack(isa, 0, 3, |_, _| 0.0);
            let mut c = [0.0; 6];
            empty.product(2, &[], 0, 1, Some(&[1.0, 2.0, 3.0]), false, &mut c, 3);
            assert_eq!(c, [1.0, 2.0, 3.0, 1.0, 2.0, 3.0]);
        }
    }
}
