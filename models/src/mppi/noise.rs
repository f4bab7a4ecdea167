//! Sampling noise for MPPI: standard normals from a seeded ChaCha stream,
//! shaped into time-correlated AR(1) sequences.
//!
//! Independent noise per step makes a jittery action sequence whose
//! average barely moves (steps cancel out), and the smoothness cost then
//! rejects most samples. AR(1) noise, `ε_t = ρ ε_{t−1} + σ √(1 − ρ²) z_t`,
//! keeps each step's spread at σ (stationary variance σ²) while consecutive
//! steps agree, so samples explore *directions* of motion rather than
//! vibrations.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Standard normal draws by the Box–Muller transform (rand_distr is not a
/// dependency), two per pair of uniforms. No allocation.
#[derive(Debug, Clone)]
pub struct Gaussian {
    rng: ChaCha8Rng,
    spare: Option<f32>,
}

impl Gaussian {
    pub fn new(seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            spare: None,
        }
    }

    #[inline]
    pub fn sample(&mut self) -> f32 {
        if let Some(z) = self.spare.take() {
            return z;
        }
        // u1 in (0, 1] so the logarithm is finite.
        let u1 = 1.0 - self.rng.random::<f32>();
        let u2 = self.rng.random::<f32>();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (core::f32::consts::TAU * u2).sin_cos();
        self.spare = Some(r * s);
        r * c
    }
}

/// Fills `out` (`[h][k]` planar noise vectors, step-major) with `k`
/// independent AR(1) sequences of `h` steps, per axis.
///
/// # Panics
/// If `out` is shorter than `h · k`.
pub fn fill_ar1(g: &mut Gaussian, sigma: f32, rho: f32, h: usize, k: usize, out: &mut [[f32; 2]]) {
    assert!(out.len() >= h * k);
    let innov = sigma * (1.0 - rho * rho).max(0.0).sqrt();
    for e in out.iter_mut().take(k) {
        *e = [sigma * g.sample(), sigma * g.sample()];
    }
    for t in 1..h {
        for j in 0..k {
            let prev = out[(t - 1) * k + j];
            out[t * k + j] = [
                rho * prev[0] + innov * g.sample(),
                rho * prev[1] + innov * g.sample(),
            ];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ar1_noise_has_the_configured_spread_and_correlation() {
        let (h, k) = (8, 4000);
        let mut out = vec![[0.0; 2]; h * k];
        let mut g = Gaussian::new(7);
        fill_ar1(&mut g, 10.0, 0.6, h, k, &mut out);
        for t in [0, h - 1] {
            let var: f64 = (0..k)
                .map(|j| f64::from(out[t * k + j][0]).powi(2))
                .sum::<f64>()
                / k as f64;
            assert!(
                (var.sqrt() - 10.0).abs() < 0.5,
                "step {t}: σ {}",
                var.sqrt()
            );
        }
        let cov: f64 = (0..k)
            .map(|j| f64::from(out[3 * k + j][1]) * f64::from(out[4 * k + j][1]))
            .sum::<f64>()
            / k as f64;
        let rho = cov / 100.0;
        assert!((rho - 0.6).abs() < 0.05, "lag-1 correlation {rho}");
        // Same seed, same stream; another seed, another.
        let mut again = vec![[0.0; 2]; h * k];
        fill_ar1(&mut Gaussian::new(7), 10.0, 0.6, h, k, &mut again);
        assert_eq!(out, again);
        fill_ar1(&mut Gaussian::new(8), 10.0, 0.6, h, k, &mut again);
        assert_ne!(out, again);
    }
}
