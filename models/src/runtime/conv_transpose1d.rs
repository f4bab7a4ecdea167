//! `ConvTranspose1d(C_in, C_out, 4, stride 2, padding 1)` on padded `[T][C]`
//! buffers: the ×2 upsampler of Diffusion Policy's and LeRobot's U-Net,
//! for inference only.
//!
//! A transposed convolution writes output row `o = 2·i − 1 + kk` from input
//! row `i` and tap `kk`. Split by the parity of `o` (polyphase form), each
//! half is an ordinary stride-1, kernel-2 convolution over the input:
//!
//! ```text
//! y[2m]     = x[m−1]·W₃ + x[m]·W₁      (A row m starts at input row m − 1)
//! y[2m + 1] = x[m]·W₂   + x[m+1]·W₀    (A row m starts at input row m)
//! ```
//!
//! with `Wₖ[ci][co] = w[ci][co][k]` (PyTorch's `[C_in][C_out][k]` layout) and
//! zero rows outside the input. So the layer is two packed GEMMs that read
//! the padded input in place (overlapping rows, as [`super::conv1d`]) and
//! write interleaved output rows (row stride `2·C_out`): the same kernels as
//! every other layer, on every ISA path, and no allocation per call.

use super::act::Act;
use crate::kernels::{Isa, PackedMatrix};

/// Kernel, stride and padding this layer implements.
pub const GEOMETRY: (usize, usize, usize) = crate::nn::unet::CONV_TRANSPOSE_GEOMETRY;

#[derive(Debug)]
pub struct ConvTranspose1d {
    c_in: usize,
    c_out: usize,
    t_in: usize,
    /// `[W₃; W₁]` and `[W₂; W₀]`, each `2·C_in × C_out`.
    even: PackedMatrix,
    odd: PackedMatrix,
    bias: Vec<f32>,
}

impl ConvTranspose1d {
    /// `weight` is PyTorch's `[c_in][c_out][4]`, row-major; inputs are
    /// always `t_in` long and outputs `2·t_in`.
    pub fn new(
        isa: Isa,
        c_in: usize,
        c_out: usize,
        t_in: usize,
        weight: &[f32],
        bias: &[f32],
    ) -> Self {
        let k = GEOMETRY.0;
        assert_eq!(
            weight.len(),
            c_in * c_out * k,
            "conv_transpose weight length"
        );
        assert_eq!(bias.len(), c_out, "conv_transpose bias length");
        assert!(t_in >= 1, "conv_transpose input length");
        let w = |ci: usize, co: usize, kk: usize| weight[(ci * c_out + co) * k + kk];
        // Row p of a phase's B multiplies input row (start + p / c_in), so the
        // earlier input row's tap comes first.
        let pack = |first: usize, second: usize| {
            PackedMatrix::pack(isa, 2 * c_in, c_out, |p, co| {
                let (tap, ci) = if p < c_in {
                    (first, p)
                } else {
                    (second, p - c_in)
                };
                w(ci, co, tap)
            })
        };
        Self {
            c_in,
            c_out,
            t_in,
            even: pack(3, 1),
            odd: pack(2, 0),
            bias: bias.to_vec(),
        }
    }

    pub fn t_out(&self) -> usize {
        2 * self.t_in
    }

    pub fn c_out(&self) -> usize {
        self.c_out
    }

    /// Multiply-accumulates per call (the zero taps of the padded rows are
    /// counted, as the GEMM does them).
    pub fn macs(&self) -> u64 {
        self.even.macs(self.t_in) + self.odd.macs(self.t_in)
    }

    /// `y` `[2·t_in][c_out]` ← conv_transpose(`x`) + bias.
    ///
    /// # Panics
    /// If `x` is not `[t_in][c_in]` with at least one zero row each side, or
    /// `y` is not `2·t_in·c_out` long.
    pub fn forward(&self, x: &Act, y: &mut [f32]) {
        assert!(
            x.c() == self.c_in && x.t() == self.t_in && x.pad() >= 1,
            "conv_transpose input is {}x{} (pad {}), layer wants {}x{} (pad ≥ 1)",
            x.t(),
            x.c(),
            x.pad(),
            self.t_in,
            self.c_in
        );
        assert_eq!(
            y.len(),
            self.t_out() * self.c_out,
            "conv_transpose output length"
        );
        let (ci, co) = (self.c_in, self.c_out);
        let padded = x.padded();
        // Input row r sits at padded row pad + r.
        let even_a = &padded[(x.pad() - 1) * ci..];
        let odd_a = &padded[x.pad() * ci..];
        let m = self.t_in;
        self.even
            .product(m, even_a, ci, 1, Some(&self.bias), false, y, 2 * co);
        self.odd.product(
            m,
            odd_a,
            ci,
            1,
            Some(&self.bias),
            false,
            &mut y[co..],
            2 * co,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// PyTorch's definition: `y[i·s − p + kk][co] += x[i][ci]·w[ci][co][kk]`.
    fn naive(x: &[f32], t: usize, ci: usize, co: usize, w: &[f32], b: &[f32]) -> Vec<f32> {
        let (k, s, p) = GEOMETRY;
        let t_out = (t - 1) * s + k - 2 * p;
        let mut y: Vec<f32> = (0..t_out * co).map(|i| b[i % co]).collect();
        for i in 0..t {
            for kk in 0..k {
                let o = (i * s + kk) as isize - p as isize;
                if o < 0 || o >= t_out as isize {
                    continue;
                }
                for c in 0..ci {
                    for d in 0..co {
                        y[o as usize * co + d] += x[i * ci + c] * w[(c * co + d) * k + kk];
                    }
                }
            }
        }
        y
    }

    #[test]
    fn matches_the_definition_on_every_isa() {
        for isa in Isa::available() {
            for &(t, ci, co) in &[(4, 8, 8), (8, 16, 16), (2, 32, 32), (1, 3, 5), (3, 7, 33)] {
                let x: Vec<f32> = (0..t * ci)
                    .map(|i| ((i * 29 % 23) as f32 - 11.0) * 0.1)
                    .collect();
                let w: Vec<f32> = (0..ci * co * 4)
                    .map(|i| ((i * 17 % 19) as f32 - 9.0) * 0.05)
                    .collect();
                let b: Vec<f32> = (0..co).map(|i| i as f32 * 0.1 - 0.3).collect();
                let layer = ConvTranspose1d::new(isa, ci, co, t, &w, &b);
                // Stale values in the pads must not leak in: set_shape zeroes them.
                let mut act = Act::new(2, 1024);
                act.set_shape(64, 4);
                act.interior_mut().fill(7.0);
                act.set_shape(t, ci);
                act.interior_mut().copy_from_slice(&x);
                let mut y = vec![f32::NAN; layer.t_out() * co];
                layer.forward(&act, &mut y);
                let want = naive(&x, t, ci, co, &w, &b);
                assert_eq!(y.len(), want.len());
                for (i, (a, b)) in y.iter().zip(&want).enumerate() {
                    assert!(
                        (a - b).abs() < 1e-4,
                        "{isa:?} t{t} {ci}->{co} at {i}: {a} vs {b}"
                    );
                }
            }
        }
    }
}
