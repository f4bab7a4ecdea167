//! General single-precision GEMM, Goto/BLIS style, allocation-free:
//! `B` is packed in `KC × NC` blocks of `NR`-wide panels and `A` in
//! `MC × KC` blocks of `MR`-row panels into a [`GemmScratch`] sized once;
//! the ISA's micro-kernel ([`super::tile::Micro`]) sweeps each block.
//! Single-threaded: a caller that parallelises gives each thread its own
//! scratch.

use super::dispatch;
use super::isa::Isa;
use super::pack::{Panels, pack_a, pack_b};
use super::tile::{self, ASource, Epilogue, Micro, Work};

/// Steps of `k` per block: a `KC × NR` panel of `B` (16–32 KB) sits in L1.
const KC: usize = 256;
/// Rows of `A` per block (a multiple of every ISA's `MR`: 4, 6, 8): the
/// packed `MC × KC` block (96 KB) sits in L2.
const MC: usize = 96;
/// Columns of `B` per block (a multiple of every `NR`: 8, 16, 32).
const NC: usize = 1024;

/// Packing buffers, sized once for the blocking (fixed MC×KC and KC×NC panels); `gemm` never allocates.
pub struct GemmScratch {
    a: Panels,
    b: Panels,
}

impl GemmScratch {
    pub fn new() -> Self {
        Self {
            a: Panels::zeroed(MC * KC),
            b: Panels::zeroed(KC * NC),
        }
    }
}

impl Default for GemmScratch {
    fn default() -> Self {
        Self::new()
    }
}

impl std::fmt::Debug for GemmScratch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "GemmScratch({} + {} floats)", self.a.len(), self.b.len())
    }
}

/// c[i*rsc + j] = alpha * Σ_p a[i*rsa + p*csa] * b[p*rsb + j*csb] + beta * c[i*rsc + j]   (i<m, j<n)
/// beta == 0 overwrites c (NaN in c is not propagated). Panics if a slice is too short.
#[allow(clippy::too_many_arguments)]
pub fn gemm(
    isa: Isa,
    m: usize,
    n: usize,
    k: usize,
    alpha: f32,
    a: &[f32],
    rsa: usize,
    csa: usize,
    b: &[f32],
    rsb: usize,
    csb: usize,
    beta: f32,
    c: &mut [f32],
    rsc: usize,
    scratch: &mut GemmScratch,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(
        (m - 1) * rsc + n <= c.len(),
        "gemm: C has {} floats, {m}x{n} at row stride {rsc} needs {}",
        c.len(),
        (m - 1) * rsc + n
    );
    if k == 0 {
        // Σ over nothing: only the beta term remains.
        for i in 0..m {
            for x in &mut c[i * rsc..i * rsc + n] {
                *x = if beta == 0.0 { 0.0 } else { beta * *x };
            }
        }
        return;
    }
    assert!(
        (m - 1) * rsa + (k - 1) * csa < a.len(),
        "gemm: A has {} floats, {m}x{k} at strides ({rsa}, {csa}) needs {}",
        a.len(),
        (m - 1) * rsa + (k - 1) * csa + 1
    );
    assert!(
        (k - 1) * rsb + (n - 1) * csb < b.len(),
        "gemm: B has {} floats, {k}x{n} at strides ({rsb}, {csb}) needs {}",
        b.len(),
        (k - 1) * rsb + (n - 1) * csb + 1
    );
    dispatch::run(
        isa,
        GemmWork {
            m,
            n,
            k,
            a: a.as_ptr(),
            rsa,
            csa,
            b: b.as_ptr(),
            rsb,
            csb,
            c: c.as_mut_ptr(),
            rsc,
            alpha,
            beta,
            scratch,
        },
    );
}

struct GemmWork<'a> {
    m: usize,
    n: usize,
    k: usize,
    a: *const f32,
    rsa: usize,
    csa: usize,
    b: *const f32,
    rsb: usize,
    csb: usize,
    c: *mut f32,
    rsc: usize,
    alpha: f32,
    beta: f32,
    scratch: &'a mut GemmScratch,
}

impl Work for GemmWork<'_> {
    #[inline(always)]
    unsafe fn run<K: Micro>(self) {
        let (ap_buf, bp_buf) = (self.scratch.a.as_mut_ptr(), self.scratch.b.as_mut_ptr());
        // SAFETY: `gemm` checked that every (i, p) of A, (p, j) of B and
        // (i, j) of C is inside its slice; the blocks below stay inside
        // those ranges and inside the scratch (MC·KC and KC·NC floats).
        unsafe {
            for jc in (0..self.n).step_by(NC) {
                let nc = (self.n - jc).min(NC);
                for pc in (0..self.k).step_by(KC) {
                    let kc = (self.k - pc).min(KC);
                    pack_b(
                        K::NR,
                        kc,
                        nc,
                        self.b.add(pc * self.rsb + jc * self.csb),
                        self.rsb,
                        self.csb,
                        bp_buf,
                        kc * K::NR,
                    );
                    // Later k-blocks add to what the first one wrote.
                    let ep = Epilogue {
                        alpha: self.alpha,
                        beta: if pc == 0 { self.beta } else { 1.0 },
                        bias: std::ptr::null(),
                        relu: false,
                    };
                    for ic in (0..self.m).step_by(MC) {
                        let mc = (self.m - ic).min(MC);
                        pack_a(
                            K::MR,
                            mc,
                            kc,
                            self.a.add(ic * self.rsa + pc * self.csa),
                            self.rsa,
                            self.csa,
                            ap_buf,
                        );
                        tile::block::<K>(
                            mc,
                            nc,
                            kc,
                            ASource::Packed(ap_buf),
                            bp_buf,
                            kc * K::NR,
                            self.c.add(ic * self.rsc + jc),
                            self.rsc,
                            &ep,
                        );
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A matrix embedded in NaN: every element the product must not read
    /// (stride gaps, the tail past the last element) is NaN, so a read out
    /// of bounds shows up as NaN in the result.
    fn embedded(rows: usize, cols: usize, rs: usize, cs: usize, seed: usize) -> Vec<f32> {
        let len = (rows - 1) * rs + (cols - 1) * cs + 1;
        let mut v = vec![f32::NAN; len + 37];
        for i in 0..rows {
            for j in 0..cols {
                v[i * rs + j * cs] = (((i * 31 + j * 17 + seed) % 23) as f32 - 11.0) / 7.0;
            }
        }
        v.truncate(len); // the slice ends exactly at the last element
        v
    }

    #[allow(clippy::too_many_arguments)]
    fn check(isa: Isa, m: usize, n: usize, k: usize, ta: bool, tb: bool, alpha: f32, beta: f32) {
        let (rsa, csa) = if ta { (1, m + 2) } else { (k + 3, 1) };
        let (rsb, csb) = if tb { (1, k + 1) } else { (n + 5, 1) };
        let a = embedded(m, k, rsa, csa, 1);
        let b = embedded(k, n, rsb, csb, 2);
        let rsc = n + 4;
        let mut c = vec![f32::NAN; (m - 1) * rsc + n + 4];
        let c0 = |i: usize, j: usize| ((i * 7 + j) % 5) as f32 - 2.0;
        for i in 0..m {
            for j in 0..n {
                c[i * rsc + j] = if beta == 0.0 { f32::NAN } else { c0(i, j) };
            }
        }
        let mut s = GemmScratch::new();
        gemm(
            isa, m, n, k, alpha, &a, rsa, csa, &b, rsb, csb, beta, &mut c, rsc, &mut s,
        );
        for i in 0..m {
            for j in 0..n {
                let dot: f64 = (0..k)
                    .map(|p| f64::from(a[i * rsa + p * csa]) * f64::from(b[p * rsb + j * csb]))
                    .sum();
                let old = if beta == 0.0 {
                    0.0
                } else {
                    f64::from(c0(i, j))
                };
                let want = f64::from(alpha) * dot + f64::from(beta) * old;
                let got = f64::from(c[i * rsc + j]);
                let scale: f64 = 1.0
                    + (0..k)
                        .map(|p| f64::from(a[i * rsa + p * csa]).abs())
                        .sum::<f64>();
                assert!(
                    (got - want).abs() <= 1e-5 * scale * (1.0 + f64::from(alpha.abs())),
                    "{isa} m{m} n{n} k{k} ta{ta} tb{tb} a{alpha} b{beta} [{i},{j}]: {got} vs {want}"
                );
            }
            for j in n..rsc.min(c.len() - i * rsc) {
                assert!(
                    c[i * rsc + j].is_nan(),
                    "{isa}: wrote C[{i}][{j}] past n={n}"
                );
            }
        }
    }

    #[test]
    fn every_isa_matches_the_naive_product_on_odd_shapes_and_strides() {
        for isa in Isa::available() {
            for m in [1, 2, 3, 5, 6, 7, 8, 9, 13, 17, 33, 97] {
                for (n, k) in [
                    (1, 1),
                    (3, 7),
                    (8, 5),
                    (15, 17),
                    (16, 16),
                    (17, 31),
                    (33, 2),
                    (40, 80),
                ] {
                    check(isa, m, n, k, false, false, 1.0, 0.0);
                }
            }
            // Transposed operands, alpha/beta, and blocks past KC, MC and NC.
            for (m, n, k) in [(7, 9, 11), (130, 33, 300), (5, 1100, 9), (100, 40, 513)] {
                for (ta, tb) in [(false, true), (true, false), (true, true)] {
                    check(isa, m, n, k, ta, tb, 1.0, 0.0);
                }
                check(isa, m, n, k, false, false, -0.5, 1.0);
                check(isa, m, n, k, false, false, 2.0, -0.25);
            }
        }
    }

    #[test]
    fn every_isa_agrees_with_the_portable_path_within_1e_4() {
        let (m, n, k) = (67, 45, 300);
        let a = embedded(m, k, k, 1, 3);
        let b = embedded(k, n, n, 1, 4);
        let run = |isa: Isa| {
            let mut c = vec![0.0; m * n];
            gemm(
                isa,
                m,
                n,
                k,
                1.0,
                &a,
                k,
                1,
                &b,
                n,
                1,
                0.0,
                &mut c,
                n,
                &mut GemmScratch::new(),
            );
            c
        };
        let want = run(Isa::PORTABLE);
        for isa in Isa::available() {
            let got = run(isa);
            let worst = got
                .iter()
                .zip(&want)
                .map(|(g, w)| (g - w).abs() / (1.0 + w.abs()))
                .fold(0.0f32, f32::max);
            assert!(worst <= 1e-4, "{isa}: relative error {worst}");
        }
    }

    /// The aarch64 portable tile (6 × 16) is built and checked here too,
    /// so a NEON build runs a shape this x86 test suite has exercised.
    #[test]
    fn the_aarch64_portable_tile_shape_matches_the_naive_product() {
        for (m, n, k) in [(1, 1, 1), (7, 17, 5), (13, 33, 257), (100, 20, 40)] {
            let a = embedded(m, k, k + 1, 1, 5);
            let b = embedded(k, n, 1, k + 2, 6);
            let mut c = vec![f32::NAN; m * n];
            let mut scratch = GemmScratch::new();
            let work = GemmWork {
                m,
                n,
                k,
                a: a.as_ptr(),
                rsa: k + 1,
                csa: 1,
                b: b.as_ptr(),
                rsb: 1,
                csb: k + 2,
                c: c.as_mut_ptr(),
                rsc: n,
                alpha: 1.0,
                beta: 0.0,
                scratch: &mut scratch,
            };
            // SAFETY: portable code; the buffers are sized for the strides.
            unsafe { work.run::<crate::kernels::portable::Tile<6, 16>>() };
            for i in 0..m {
                for j in 0..n {
                    let want: f32 = (0..k)
                        .map(|p| a[i * (k + 1) + p] * b[j * (k + 2) + p])
                        .sum();
                    assert!(
                        (c[i * n + j] - want).abs() <= 1e-4 * (1.0 + want.abs()),
                        "[{i},{j}]"
                    );
                }
            }
        }
    }

    #[test]
    fn k_zero_leaves_beta_times_c_and_beta_zero_clears_nan() {
        for isa in Isa::available() {
            let mut s = GemmScratch::new();
            let mut c = vec![f32::NAN, 2.0, f32::NAN, 4.0];
            gemm(
                isa,
                2,
                2,
                0,
                1.0,
                &[],
                1,
                1,
                &[],
                1,
                1,
                0.5,
                &mut c,
                2,
                &mut s,
            );
            assert!(c[0].is_nan() && c[1] == 1.0 && c[3] == 2.0, "{isa}: {c:?}");
            gemm(
                isa,
                2,
                2,
                0,
                1.0,
                &[],
                1,
                1,
                &[],
                1,
                1,
                0.0,
                &mut c,
                2,
                &mut s,
            );
            assert_eq!(c, [0.0; 4]);
        }
    }

    #[test]
    #[should_panic(expected = "gemm: B has")]
    fn a_short_slice_panics_with_the_operand_named() {
        let mut s = GemmScratch::new();
        let mut c = [0.0; 4];
        gemm(
            Isa::PORTABLE,
            2,
            2,
            2,
            1.0,
            &[0.0; 4],
            2,
            1,
            &[0.0; 3],
            2,
            1,
            0.0,
            &mut c,
            2,
            &mut s,
        );
    }
}
