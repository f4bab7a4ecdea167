//! Strided single-precision GEMM (temporary shim over `matrixmultiply`,
//! which allocates its packing buffer per call; branch `kernels` replaces it).

use super::Isa;

/// Reusable packing space (unused by the shim).
#[derive(Debug, Default)]
pub struct GemmScratch {}

impl GemmScratch {
    pub fn new() -> Self {
        Self {}
    }
}

/// `c[i*rsc + j] = alpha · Σ_p a[i*rsa + p*csa] · b[p*rsb + j*csb] + beta · c[i*rsc + j]`
/// for `i < m`, `j < n`; `beta == 0` overwrites.
///
/// # Panics
/// If a slice is shorter than its strides say.
#[allow(clippy::too_many_arguments)]
pub fn gemm(
    _isa: Isa,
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
    _scratch: &mut GemmScratch,
) {
    if m == 0 || n == 0 {
        return;
    }
    let last = |rows: usize, rs: usize, cols: usize, cs: usize| (rows - 1) * rs + (cols - 1) * cs;
    assert!(c.len() > last(m, rsc, n, 1), "gemm: c too short");
    if k == 0 {
        for i in 0..m {
            for v in &mut c[i * rsc..i * rsc + n] {
                *v = if beta == 0.0 { 0.0 } else { beta * *v };
            }
        }
        return;
    }
    assert!(a.len() > last(m, rsa, k, csa), "gemm: a too short");
    assert!(b.len() > last(k, rsb, n, csb), "gemm: b too short");
    // SAFETY: the asserts above bound every index the strides reach.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            alpha,
            a.as_ptr(),
            rsa as isize,
            csa as isize,
            b.as_ptr(),
            rsb as isize,
            csb as isize,
            beta,
            c.as_mut_ptr(),
            rsc as isize,
            1,
        );
    }
}
