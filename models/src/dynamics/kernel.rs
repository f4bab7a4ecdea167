//! An allocation-free linear layer, `y = act(x · Wᵀ + b)`, for the batched
//! dynamics forward pass: a thin layer over [`crate::kernels::PackedMatrix`].
//!
//! # Why not `runtime::gemm`
//! `matrixmultiply::sgemm` (behind `runtime::gemm::sgemm_bt`) allocates its
//! packing buffer on **every call** (`make_packing_buffer` → `Alloc::new`,
//! matrixmultiply 0.3.11 `src/gemm.rs`); only the small mask buffer is
//! thread-local. One rollout step is three gemms, so an MPPI replan would
//! allocate 72 times. The real-time rules forbid that, so the weights are
//! packed once, at construction, and the product reads `x` in place into
//! caller-owned buffers. `runtime::gemm` is still available as a backend
//! (`runtime::Backend::Matrixmultiply`) for comparison.
//!
//! # Layout
//! Rows of `y` have a stride of at least `out` rounded up to [`NR`] floats
//! (so rows start on a cache line); only the `out` real columns are
//! written, and the next layer never reads the padding.

use crate::kernels::{Isa, PackedMatrix};

/// Row-stride granule of the activations (one cache line of f32).
pub const NR: usize = 16;

/// `out` rounded up to whole cache lines: the row stride `y` needs.
pub const fn padded(out: usize) -> usize {
    out.div_ceil(NR) * NR
}

/// A linear layer packed for [`PackedLinear::forward`].
#[derive(Debug)]
pub struct PackedLinear {
    w: PackedMatrix,
    b: Vec<f32>,
}

impl PackedLinear {
    /// Packs `weight` (`[out × in]`, row-major) and `bias` (`[out]`) for
    /// the fastest kernels this CPU runs.
    ///
    /// # Panics
    /// If the slices do not have those lengths.
    pub fn new(in_dim: usize, out_dim: usize, weight: &[f32], bias: &[f32]) -> Self {
        Self::with_isa(Isa::detect(), in_dim, out_dim, weight, bias)
    }

    /// As [`Self::new`] on `isa`'s kernels (tests force each one).
    pub fn with_isa(isa: Isa, in_dim: usize, out_dim: usize, weight: &[f32], bias: &[f32]) -> Self {
        assert!(weight.len() == in_dim * out_dim && bias.len() == out_dim);
        Self {
            w: PackedMatrix::from_transposed(isa, in_dim, out_dim, weight),
            b: bias.to_vec(),
        }
    }

    pub fn in_dim(&self) -> usize {
        self.w.k()
    }

    pub fn out_dim(&self) -> usize {
        self.w.n()
    }

    pub fn isa(&self) -> Isa {
        self.w.isa()
    }

    /// `y[i][..out] = act(x[i][..in] · Wᵀ + b)` for rows `i < m`; `x` has
    /// row stride `ldx ≥ in`, `y` row stride `ldy ≥ padded(out)`. `relu`
    /// selects the activation (identity otherwise; ReLU keeps NaN so MPPI
    /// can see a diverged sample). Never allocates.
    ///
    /// # Panics
    /// If a stride is too small or a buffer too short for `m` rows.
    pub fn forward(&self, m: usize, x: &[f32], ldx: usize, y: &mut [f32], ldy: usize, relu: bool) {
        assert!(ldx >= self.in_dim() && ldy >= padded(self.out_dim()));
        self.w.product(m, x, ldx, 1, Some(&self.b), relu, y, ldy);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reference(m: usize, n_in: usize, n_out: usize, x: &[f32], w: &[f32], b: &[f32]) -> Vec<f32> {
        let mut y = vec![0.0; m * n_out];
        for i in 0..m {
            for o in 0..n_out {
                let s: f64 = (0..n_in)
                    .map(|k| f64::from(x[i * n_in + k]) * f64::from(w[o * n_in + k]))
                    .sum();
                y[i * n_out + o] = (s + f64::from(b[o])) as f32;
            }
        }
        y
    }

    fn check(m: usize, n_in: usize, n_out: usize, relu: bool, isa: Isa) {
        let x: Vec<f32> = (0..m * n_in).map(|i| (i as f32 * 0.37).sin()).collect();
        let w: Vec<f32> = (0..n_out * n_in)
            .map(|i| (i as f32 * 0.11).cos() * 0.3)
            .collect();
        let b: Vec<f32> = (0..n_out).map(|i| i as f32 * 0.01 - 0.2).collect();
        let layer = PackedLinear::with_isa(isa, n_in, n_out, &w, &b);
        let ldy = padded(n_out) + 16;
        let mut y = vec![f32::NAN; m * ldy];
        layer.forward(m, &x, n_in, &mut y, ldy, relu);
        let want = reference(m, n_in, n_out, &x, &w, &b);
        for i in 0..m {
            for o in 0..n_out {
                let got = y[i * ldy + o];
                let v = want[i * n_out + o];
                let want = if relu && v < 0.0 { 0.0 } else { v };
                assert!(
                    (got - want).abs() <= 1e-4 * (1.0 + want.abs()),
                    "{isa:?} m={m} in={n_in} out={n_out} [{i},{o}]: {got} vs {want}"
                );
            }
            // Past the real columns, untouched.
            assert!(y[i * ldy + n_out..(i + 1) * ldy].iter().all(|v| v.is_nan()));
        }
    }

    #[test]
    fn matches_a_reference_product_on_every_path_and_tail() {
        for isa in Isa::available() {
            for (m, n_in, n_out) in [
                (1, 6, 5),
                (13, 6, 40),
                (8, 33, 32),
                (21, 64, 48),
                (64, 256, 256),
            ] {
                check(m, n_in, n_out, false, isa);
                check(m, n_in, n_out, true, isa);
            }
        }
    }
}
