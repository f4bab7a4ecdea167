//! A linear layer at batch 1 (`y = W·x + b`, `W` candle's `[out][in]`).
//!
//! This runs on [`PackedMatrix`] rather than a general GEMM: for a single
//! row, per-call packing of the weight costs more than the product, while
//! the pre-packed panels are streamed exactly once.

use crate::kernels::{Isa, PackedMatrix};

#[derive(Debug)]
pub struct Linear {
    w: PackedMatrix,
    bias: Vec<f32>,
}

impl Linear {
    /// `weight` `[out][in]` row-major, packed for `isa`'s kernels.
    pub fn new(isa: Isa, d_in: usize, d_out: usize, weight: &[f32], bias: &[f32]) -> Self {
        assert_eq!(weight.len(), d_out * d_in, "linear weight length");
        assert_eq!(bias.len(), d_out, "linear bias length");
        Self {
            w: PackedMatrix::from_transposed(isa, d_in, d_out, weight),
            bias: bias.to_vec(),
        }
    }

    pub fn d_in(&self) -> usize {
        self.w.k()
    }

    pub fn d_out(&self) -> usize {
        self.w.n()
    }

    pub fn macs(&self) -> u64 {
        self.w.macs(1)
    }

    /// `y` `[out]` ← `W·x + b`.
    pub fn forward(&self, x: &[f32], y: &mut [f32]) {
        assert!(
            x.len() == self.d_in() && y.len() == self.d_out(),
            "linear shapes"
        );
        self.w.product(
            1,
            x,
            self.d_in(),
            1,
            Some(&self.bias),
            false,
            y,
            self.d_out(),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn computes_w_x_plus_b() {
        let w = [1.0, 2.0, 3.0, -1.0, 0.5, 0.0]; // [2][3]
        for isa in Isa::available() {
            let l = Linear::new(isa, 3, 2, &w, &[0.25, -0.25]);
            let mut y = [0.0; 2];
            l.forward(&[1.0, 1.0, 2.0], &mut y);
            assert_eq!(y, [9.25, -0.75]);
        }
    }
}
