//! Diffusion Policy's sinusoidal timestep embedding, `[sin(t·fᵢ), cos(t·fᵢ)]`
//! with `fᵢ = exp(−i·ln(10⁴)/(d/2 − 1))`. The frequencies come from the same
//! function the candle model uses, and the products are formed in f32 as
//! candle does, so both see identical arguments to sin/cos.

use crate::nn::unet::sinusoidal_freqs;

#[derive(Debug, Clone)]
pub struct SinusoidalEmbedding {
    freqs: Vec<f32>,
}

impl SinusoidalEmbedding {
    /// `dim` must be even and ≥ 4 (checked by `UnetConfig::validate`).
    pub fn new(dim: usize) -> Self {
        Self {
            freqs: sinusoidal_freqs(dim),
        }
    }

    pub fn dim(&self) -> usize {
        2 * self.freqs.len()
    }

    /// Writes the `dim` values for timestep `t` into `out`.
    pub fn write(&self, t: f32, out: &mut [f32]) {
        let h = self.freqs.len();
        assert_eq!(out.len(), 2 * h, "embedding output length");
        let (sin, cos) = out.split_at_mut(h);
        for ((s, c), &f) in sin.iter_mut().zip(cos.iter_mut()).zip(&self.freqs) {
            let a = t * f;
            *s = a.sin();
            *c = a.cos();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_frequency_is_one_and_last_is_one_over_ten_thousand() {
        let e = SinusoidalEmbedding::new(8);
        let mut out = vec![0.0; 8];
        e.write(2.0, &mut out);
        assert!((out[0] - 2f32.sin()).abs() < 1e-6 && (out[4] - 2f32.cos()).abs() < 1e-6);
        assert!((out[3] - (2e-4f32).sin()).abs() < 1e-7);
    }
}
