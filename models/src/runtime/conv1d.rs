//! 1-D convolution on padded `[T][C]` buffers, as one packed GEMM.
//!
//! With `x` time-major and padded by `P ≥ pad` zero rows, output row `t`
//! of a stride-`s` kernel-`k` convolution is
//! `Σ_{kk, ci} x[s·t + kk − pad][ci] · w[co][ci][kk]`, and the inputs it needs
//! are the `k·C_in` consecutive floats starting at time row `s·t − pad`. So
//! the convolution is `A·B` with `A[t][kk·C_in + ci]` read in place from the
//! buffer (row stride `s·C_in`, rows overlapping) and `B[kk·C_in + ci][co]`
//! packed once from candle's `[C_out][C_in][k]` weight.

use super::act::Act;
use crate::kernels::{Isa, PackedMatrix};

#[derive(Debug)]
pub struct Conv1d {
    c_in: usize,
    c_out: usize,
    k: usize,
    stride: usize,
    pad: usize,
    t_in: usize,
    t_out: usize,
    w: PackedMatrix,
    bias: Vec<f32>,
}

impl Conv1d {
    /// `weight` is candle/PyTorch's `[c_out][c_in][k]`, row-major, packed
    /// for `isa`'s kernels; the layer always sees inputs of length `t_in`
    /// (fixed by the network shape).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        isa: Isa,
        c_in: usize,
        c_out: usize,
        k: usize,
        stride: usize,
        pad: usize,
        t_in: usize,
        weight: &[f32],
        bias: &[f32],
    ) -> Self {
        assert_eq!(weight.len(), c_out * c_in * k, "conv weight length");
        assert!(stride >= 1 && t_in + 2 * pad >= k, "conv geometry");
        let t_out = (t_in + 2 * pad - k) / stride + 1;
        assert_eq!(bias.len(), c_out, "conv bias length");
        let w = PackedMatrix::pack(isa, k * c_in, c_out, |p, co| {
            let (kk, ci) = (p / c_in, p % c_in);
            weight[(co * c_in + ci) * k + kk]
        });
        Self {
            c_in,
            c_out,
            k,
            stride,
            pad,
            t_in,
            t_out,
            w,
            bias: bias.to_vec(),
        }
    }

    pub fn t_out(&self) -> usize {
        self.t_out
    }

    pub fn c_out(&self) -> usize {
        self.c_out
    }

    /// Multiply-accumulates per call.
    pub fn macs(&self) -> u64 {
        self.w.macs(self.t_out)
    }

    /// `y` `[t_out][c_out]` ← conv(`x`) + bias.
    ///
    /// # Panics
    /// If `x` is not `[t_in][c_in]` with at least `pad` zero rows, or `y` is
    /// not `t_out·c_out` long.
    pub fn forward(&self, x: &Act, y: &mut [f32]) {
        assert!(
            x.c() == self.c_in && x.t() == self.t_in && x.pad() >= self.pad,
            "conv input is {}x{} (pad {}), layer wants {}x{} (pad {})",
            x.t(),
            x.c(),
            x.pad(),
            self.t_in,
            self.c_in,
            self.pad
        );
        assert_eq!(y.len(), self.t_out * self.c_out, "conv output length");
        let a_off = (x.pad() - self.pad) * self.c_in;
        let lda = self.stride * self.c_in;
        debug_assert_eq!(self.w.k(), self.k * self.c_in);
        // Rows of A overlap (stride `lda` < `k·c_in`): the padded input is
        // read in place, no im2col copy.
        let a = &x.padded()[a_off..];
        self.w.product(
            self.t_out,
            a,
            lda,
            1,
            Some(&self.bias),
            false,
            y,
            self.c_out,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// PyTorch semantics, straight from the definition.
    #[allow(clippy::too_many_arguments)]
    fn naive(
        x: &[f32],
        t: usize,
        ci: usize,
        co: usize,
        k: usize,
        s: usize,
        pad: usize,
        w: &[f32],
        b: &[f32],
    ) -> Vec<f32> {
        let t_out = (t + 2 * pad - k) / s + 1;
        let mut y = vec![0.0; t_out * co];
        for to in 0..t_out {
            for o in 0..co {
                let mut acc = b[o];
                for kk in 0..k {
                    let ti = (to * s + kk) as isize - pad as isize;
                    if ti < 0 || ti >= t as isize {
                        continue;
                    }
                    for i in 0..ci {
                        acc += x[ti as usize * ci + i] * w[(o * ci + i) * k + kk];
                    }
                }
                y[to * co + o] = acc;
            }
        }
        y
    }

    #[test]
    fn matches_the_definition_for_stride_one_and_two() {
        for isa in Isa::available() {
            for &(t, ci, co, k, s, pad) in &[
                (16, 3, 20, 5, 1, 2),
                (8, 16, 16, 3, 2, 1),
                (4, 7, 33, 3, 1, 1),
                (16, 5, 2, 1, 1, 0),
                (6, 4, 4, 5, 1, 2),
            ] {
                let x: Vec<f32> = (0..t * ci)
                    .map(|i| ((i * 29 % 23) as f32 - 11.0) * 0.1)
                    .collect();
                let w: Vec<f32> = (0..co * ci * k)
                    .map(|i| ((i * 17 % 19) as f32 - 9.0) * 0.05)
                    .collect();
                let b: Vec<f32> = (0..co).map(|i| i as f32 * 0.1).collect();
                let conv = Conv1d::new(isa, ci, co, k, s, pad, t, &w, &b);
                let mut act = Act::new(2, 1024);
                act.set_shape(t, ci);
                act.interior_mut().copy_from_slice(&x);
                let mut y = vec![0.0; conv.t_out() * co];
                conv.forward(&act, &mut y);
                let want = naive(&x, t, ci, co, k, s, pad, &w, &b);
                for (a, b) in y.iter().zip(&want) {
                    assert!(
                        (a - b).abs() < 1e-4,
                        "{isa:?} {t} {ci} {co} {k} {s}: {a} vs {b}"
                    );
                }
            }
        }
    }
}
