//! A linear layer at batch 1 (`y = W·x + b`, `W` candle's `[out][in]`).
//!
//! This runs on the packed kernel of [`super::packed`] rather than
//! `gemm::sgemm_bt`: for a single row, a general GEMM's per-call packing of
//! the weight costs more than the product, while the pre-packed panels are
//! streamed exactly once.

use super::isa::Isa;
use super::packed::PackedB;

#[derive(Debug)]
pub struct Linear {
    w: PackedB,
}

impl Linear {
    /// `weight` `[out][in]` row-major.
    pub fn new(d_in: usize, d_out: usize, weight: &[f32], bias: &[f32]) -> Self {
        assert_eq!(weight.len(), d_out * d_in, "linear weight length");
        Self {
            w: PackedB::pack(d_in, d_out, 1, bias, |i, o| weight[o * d_in + i]),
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
    pub fn forward(&self, isa: Isa, x: &[f32], y: &mut [f32]) {
        assert!(
            x.len() == self.d_in() && y.len() == self.d_out(),
            "linear shapes"
        );
        self.w.gemm(isa, 1, x, 0, self.d_in(), y, self.d_out());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn computes_w_x_plus_b() {
        let w = [1.0, 2.0, 3.0, -1.0, 0.5, 0.0]; // [2][3]
        let l = Linear::new(3, 2, &w, &[0.25, -0.25]);
        let mut isas = vec![Isa::PORTABLE];
        if Isa::detect() != Isa::PORTABLE {
            isas.push(Isa::detect());
        }
        for isa in isas {
            let mut y = [0.0; 2];
            l.forward(isa, &[1.0, 1.0, 2.0], &mut y);
            assert_eq!(y, [9.25, -0.75]);
        }
    }
}
