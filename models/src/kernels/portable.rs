//! The portable micro-kernel: plain Rust over fixed-width lane arrays
//! (`[f32; NR]` accumulators per row, no intrinsics), which LLVM keeps in
//! vector registers for whatever the target's baseline is. The tile is
//! sized to the baseline's register file: 4 × 8 on x86-64 (SSE2's sixteen
//! 4-lane registers: 8 accumulators, 2 panel vectors, a broadcast) and
//! 6 × 16 on aarch64 (NEON's thirty-two: 24 accumulators, 4 panel vectors).

use super::tile::{Micro, TileArgs, rows_dispatch, write_edge};

/// The portable kernel for a given tile shape.
pub(crate) struct Tile<const MR: usize, const NR: usize>;

/// The shape this target builds.
#[cfg(target_arch = "aarch64")]
pub(crate) type Kernel = Tile<6, 16>;
#[cfg(not(target_arch = "aarch64"))]
pub(crate) type Kernel = Tile<4, 8>;

/// `a·b + c`, fused where the baseline has FMA (aarch64) and as a multiply
/// and an add elsewhere: `f32::mul_add` without hardware FMA is a libm call.
#[inline(always)]
fn madd(a: f32, b: f32, c: f32) -> f32 {
    #[cfg(any(target_arch = "aarch64", target_feature = "fma"))]
    {
        a.mul_add(b, c)
    }
    #[cfg(not(any(target_arch = "aarch64", target_feature = "fma")))]
    {
        a * b + c
    }
}

impl<const MR: usize, const NR: usize> Micro for Tile<MR, NR> {
    const MR: usize = MR;
    const NR: usize = NR;

    #[inline(always)]
    unsafe fn tile(packed: bool, rows: usize, t: &TileArgs) {
        assert!(rows <= MR && MR <= 8 && (NR == 8 || NR == 16), "tile shape");
        // Constant strides where they are known (a packed panel; a
        // row-major matrix read in place), so LLVM vectorises across the
        // panel's lanes instead of along `k`.
        let mut t = *t;
        (t.rsa, t.csa) = if packed { (1, MR) } else { (t.rsa, t.csa) };
        // SAFETY: forwarded (see `Micro::tile`).
        unsafe {
            match (NR, packed || t.csa != 1) {
                (8, true) => rows_dispatch!(
                    lanes,
                    packed,
                    rows,
                    [1, 2, 3, 4, 5, 6, 7, 8],
                    (&t, t.rsa, t.csa)
                ),
                (8, false) => rows_dispatch!(
                    lanes,
                    packed,
                    rows,
                    [1, 2, 3, 4, 5, 6, 7, 8],
                    (&t, t.rsa, 1)
                ),
                (_, true) => rows_dispatch!(
                    lanes16,
                    packed,
                    rows,
                    [1, 2, 3, 4, 5, 6, 7, 8],
                    (&t, t.rsa, t.csa)
                ),
                (_, false) => rows_dispatch!(
                    lanes16,
                    packed,
                    rows,
                    [1, 2, 3, 4, 5, 6, 7, 8],
                    (&t, t.rsa, 1)
                ),
            }
        }
    }
}

/// `lanes` for 16-wide panels.
#[inline(always)]
unsafe fn lanes16<const R: usize, const PACKED: bool>(t: &TileArgs, rsa: usize, csa: usize) {
    // SAFETY: forwarded.
    unsafe { tile_of::<R, 16>(t, rsa, csa) }
}

/// `lanes` for 8-wide panels.
#[inline(always)]
unsafe fn lanes<const R: usize, const PACKED: bool>(t: &TileArgs, rsa: usize, csa: usize) {
    // SAFETY: forwarded.
    unsafe { tile_of::<R, 8>(t, rsa, csa) }
}

/// A tile of exactly `R` rows (a const, so the accumulators are registers,
/// not a stack array indexed at run time) and `NR` lanes.
#[inline(always)]
unsafe fn tile_of<const R: usize, const NR: usize>(t: &TileArgs, rsa: usize, csa: usize) {
    let mut acc = [[0.0f32; NR]; R];
    // SAFETY: offsets stay inside the bounds `Micro::tile` demands.
    unsafe {
        let (mut ap, mut bp) = (t.a, t.b);
        for _ in 0..t.k {
            // Copies first, so the multiply-adds below are a fixed R × NR
            // block on locals that the SLP vectoriser turns into lanes.
            let bv: [f32; NR] = *(bp as *const [f32; NR]);
            let av: [f32; R] = std::array::from_fn(|r| *ap.add(r * rsa));
            for (row, &x) in acc.iter_mut().zip(&av) {
                for (y, &w) in row.iter_mut().zip(&bv) {
                    *y = madd(x, w, *y);
                }
            }
            ap = ap.add(csa);
            bp = bp.add(NR);
        }
        // Full tiles pass `NR` as a constant so the write-back vectorises.
        if t.cols == NR {
            write_edge(acc.as_flattened(), NR, R, NR, t.c, t.rsc, &t.ep);
        } else {
            write_edge(acc.as_flattened(), NR, R, t.cols, t.c, t.rsc, &t.ep);
        }
    }
}
