//! Row-major single-precision matrix products into caller-owned buffers,
//! on `matrixmultiply`'s packed SIMD kernels (nalgebra's backend).
//!
//! Not for the real-time path: `matrixmultiply` 0.3 allocates a packing
//! buffer on every call (measured: one allocation per product, see
//! `models/tests/dynamics_runtime.rs`). The runtime's networks use kernels
//! on weights packed once at load (`runtime::packed`, `dynamics::kernel`);
//! this module stays as the reference backend they are compared with, and
//! for the single-core roof the benchmarks measure.

/// `c[m×n] = alpha · a[m×k] · b[k×n] + beta · c`, all row-major and dense.
///
/// # Panics
/// If a slice is shorter than its shape says.
#[allow(clippy::too_many_arguments)]
pub fn sgemm(
    m: usize,
    k: usize,
    n: usize,
    alpha: f32,
    a: &[f32],
    b: &[f32],
    beta: f32,
    c: &mut [f32],
) {
    assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n);
    // B row-major: row stride n, column stride 1.
    row_major_a_c(m, k, n, alpha, a, (b, n, 1), beta, c);
}

/// `c[m×n] = a[m×k] · bᵀ` where `b` is stored `[n×k]` row-major: the layout
/// of a linear layer's weight (`out × in`, as candle and PyTorch store it).
#[allow(clippy::too_many_arguments)]
pub fn sgemm_bt(
    m: usize,
    k: usize,
    n: usize,
    alpha: f32,
    a: &[f32],
    b_nk: &[f32],
    beta: f32,
    c: &mut [f32],
) {
    assert!(a.len() >= m * k && b_nk.len() >= n * k && c.len() >= m * n);
    // bᵀ is read through swapped strides.
    row_major_a_c(m, k, n, alpha, a, (b_nk, 1, k), beta, c);
}

/// `matrixmultiply::sgemm` with `a` and `c` row-major and dense and `b`
/// read as `b[p·rsb + j·csb]`; the callers checked the lengths.
#[allow(clippy::too_many_arguments)]
fn row_major_a_c(
    m: usize,
    k: usize,
    n: usize,
    alpha: f32,
    a: &[f32],
    (b, rsb, csb): (&[f32], usize, usize),
    beta: f32,
    c: &mut [f32],
) {
    // SAFETY: the callers' asserts keep every access in bounds for these
    // strides (a and c: row stride = columns, column stride = 1; b: a
    // [k×n] or [n×k] array read by its own strides).
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            alpha,
            a.as_ptr(),
            k as isize,
            1,
            b.as_ptr(),
            rsb as isize,
            csb as isize,
            beta,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

/// The single-core roof the benchmarks quote their GFLOP/s against: the
/// best of ten 512³ products on this thread (after one warm-up), GFLOP/s.
pub fn single_core_roof_gflops() -> f64 {
    const N: usize = 512;
    let a: Vec<f32> = (0..N * N).map(|i| (i % 97) as f32 * 0.01).collect();
    let b: Vec<f32> = (0..N * N).map(|i| (i % 89) as f32 * 0.01).collect();
    let mut c = vec![0.0f32; N * N];
    sgemm(N, N, N, 1.0, &a, &b, 0.0, &mut c);
    let best = (0..10)
        .map(|_| {
            let t = std::time::Instant::now();
            sgemm(N, N, N, 1.0, &a, &b, 0.0, &mut c);
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min);
    std::hint::black_box(&c);
    2.0 * (N * N * N) as f64 / best / 1e9
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(m: usize, k: usize, n: usize, a: &[f32], b: &[f32]) -> Vec<f32> {
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                c[i * n + j] = (0..k).map(|p| a[i * k + p] * b[p * n + j]).sum();
            }
        }
        c
    }

    #[test]
    fn matches_the_naive_product_both_layouts() {
        let (m, k, n) = (5, 7, 3);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.11).cos()).collect();
        let want = naive(m, k, n, &a, &b);
        let mut c = vec![1.0; m * n];
        sgemm(m, k, n, 1.0, &a, &b, 0.0, &mut c);
        // bᵀ layout: transpose b into [n×k].
        let mut bt = vec![0.0; n * k];
        for p in 0..k {
            for j in 0..n {
                bt[j * k + p] = b[p * n + j];
            }
        }
        let mut c2 = vec![0.0; m * n];
        sgemm_bt(m, k, n, 1.0, &a, &bt, 0.0, &mut c2);
        for i in 0..m * n {
            assert!((c[i] - want[i]).abs() < 1e-5 && (c2[i] - want[i]).abs() < 1e-5);
        }
        // beta accumulates.
        sgemm(m, k, n, 1.0, &a, &b, 1.0, &mut c);
        assert!((c[0] - 2.0 * want[0]).abs() < 1e-5);
    }
}
