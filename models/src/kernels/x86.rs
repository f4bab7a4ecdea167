//! The x86-64 micro-kernels, AVX2+FMA and AVX-512F, from one source: a
//! tile of `R ≤ MR` rows × `NR` columns kept in `R × 2` vector
//! accumulators, two panel loads and `R` broadcasts per step of `k`.
//!
//! - AVX2+FMA: 6 × 16, twelve 8-lane accumulators (15 of the 16 ymm
//!   registers with the two panel vectors and the broadcast); FMA-bound on
//!   Zen and Haswell+, which issue two FMAs and two loads per cycle.
//! - AVX-512F: 8 × 32, sixteen 16-lane accumulators (19 of 32 zmm); 16 FMAs
//!   against 10 loads per step.

use super::tile::{Epilogue, Micro, TileArgs, Work, rows_dispatch, write_edge};

/// Generates one ISA's kernel module from its vector type and intrinsics.
macro_rules! simd_kernel {
    (
        $module:ident, $feature:literal, mr = $mr:literal, nr = $nr:literal,
        rows = [$($r:literal),*], $vec:ty, lanes = $lanes:literal,
        $load:ident, $store:ident, $set1:ident, $zero:ident,
        $fmadd:ident, $mul:ident, $add:ident, $max:ident
    ) => {
        pub(crate) mod $module {
            use super::*;
            use std::arch::x86_64::*;

            pub(crate) struct Kernel;

            const MR: usize = $mr;
            const NR: usize = $nr;
            const LANES: usize = $lanes;

            /// # Safety
            /// The CPU must support the module's features.
            #[target_feature(enable = $feature)]
            pub(crate) unsafe fn enter<W: Work>(w: W) {
                // SAFETY: the features are enabled for this function.
                unsafe { w.run::<Kernel>() }
            }

            impl Micro for Kernel {
                const MR: usize = MR;
                const NR: usize = NR;

                #[inline(always)]
                unsafe fn tile(packed: bool, rows: usize, t: &TileArgs) {
                    // SAFETY: forwarded (see `Micro::tile`).
                    unsafe { rows_dispatch!(tile, packed, rows, [$($r),*], (t)) }
                }
            }

            #[target_feature(enable = $feature)]
            #[inline]
            unsafe fn tile<const R: usize, const PACKED: bool>(t: &TileArgs) {
                let (rsa, csa) = if PACKED { (1, MR) } else { (t.rsa, t.csa) };
                let ep: &Epilogue = &t.ep;
                // SAFETY: every offset stays inside the bounds `Micro::tile`
                // demands.
                unsafe {
                    let mut acc = [[$zero(); 2]; R];
                    let (mut ap, mut bp) = (t.a, t.b);
                    for _ in 0..t.k {
                        let b0 = $load(bp);
                        let b1 = $load(bp.add(LANES));
                        for (r, row) in acc.iter_mut().enumerate() {
                            let av = $set1(*ap.add(r * rsa));
                            row[0] = $fmadd(av, b0, row[0]);
                            row[1] = $fmadd(av, b1, row[1]);
                        }
                        ap = ap.add(csa);
                        bp = bp.add(NR);
                    }
                    if t.cols == NR {
                        let alpha = $set1(ep.alpha);
                        let beta = $set1(ep.beta);
                        for (r, row) in acc.iter().enumerate() {
                            for (h, &s) in row.iter().enumerate() {
                                let dst = t.c.add(r * t.rsc + LANES * h);
                                let mut v = $mul(alpha, s);
                                if ep.beta != 0.0 {
                                    v = $fmadd(beta, $load(dst), v);
                                }
                                if !ep.bias.is_null() {
                                    v = $add(v, $load(ep.bias.add(LANES * h)));
                                }
                                if ep.relu {
                                    // max(0, v) in this order returns v when
                                    // it is NaN.
                                    v = $max($zero(), v);
                                }
                                $store(dst, v);
                            }
                        }
                    } else {
                        let mut buf = [0.0f32; MR * NR];
                        for (r, row) in acc.iter().enumerate() {
                            for (h, &s) in row.iter().enumerate() {
                                $store(buf.as_mut_ptr().add(r * NR + LANES * h), s);
                            }
                        }
                        write_edge(&buf, NR, R, t.cols, t.c, t.rsc, ep);
                    }
                }
            }
        }
    };
}

simd_kernel!(
    avx2,
    "avx2,fma",
    mr = 6,
    nr = 16,
    rows = [1, 2, 3, 4, 5, 6],
    __m256,
    lanes = 8,
    _mm256_loadu_ps,
    _mm256_storeu_ps,
    _mm256_set1_ps,
    _mm256_setzero_ps,
    _mm256_fmadd_ps,
    _mm256_mul_ps,
    _mm256_add_ps,
    _mm256_max_ps
);

simd_kernel!(
    avx512,
    "avx512f",
    mr = 8,
    nr = 32,
    rows = [1, 2, 3, 4, 5, 6, 7, 8],
    __m512,
    lanes = 16,
    _mm512_loadu_ps,
    _mm512_storeu_ps,
    _mm512_set1_ps,
    _mm512_setzero_ps,
    _mm512_fmadd_ps,
    _mm512_mul_ps,
    _mm512_add_ps,
    _mm512_max_ps
);
