//! DART noise injection for demonstrations (Laskey et al., "DART: Noise
//! Injection for Robust Imitation Learning", CoRL 2017).
//!
//! A deterministic, near-optimal expert never visits the states a learned
//! policy drifts into, so its demonstrations hold no recovery. DART
//! perturbs the action the expert *executes* while the set records the
//! action the expert *intended*: the demonstrations then cover a tube of
//! states around the expert's path, each labelled with the expert's
//! correction back to it, and no extra expert episode is needed.
//!
//! The perturbation is a first-order autoregressive Gaussian in the table
//! plane (per axis `e ← ρ·e + σ·√(1 − ρ²)·n`), so its stationary standard
//! deviation is `σ` per axis and it drifts over a few ticks instead of
//! jittering every tick: the arm's ruckig smoothing would filter white
//! noise at 10 Hz almost away.

use crate::policy::noise::GaussianRng;

/// The largest per-axis standard deviation accepted, mm: beyond this the
/// pusher spends more time recovering than demonstrating.
pub const MAX_NOISE_MM: f64 = 30.0;
/// Tick-to-tick correlation of the perturbation.
pub const DEFAULT_RHO: f64 = 0.7;

/// A bad noise setting.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DartError {
    #[error("dart noise_mm = {0}: must be finite and in 0..={MAX_NOISE_MM} mm")]
    Noise(f64),
    #[error("dart rho = {0}: must be in 0..1 (0 = white noise)")]
    Rho(f64),
}

/// Checks a noise level, the one rule for the CLI, the config and a file's
/// metadata.
pub fn validate_noise_mm(noise_mm: f64) -> Result<(), DartError> {
    if noise_mm.is_finite() && (0.0..=MAX_NOISE_MM).contains(&noise_mm) {
        Ok(())
    } else {
        Err(DartError::Noise(noise_mm))
    }
}

/// The perturbation source of one demonstration episode.
#[derive(Debug, Clone)]
pub struct DartNoise {
    sigma_m: f64,
    rho: f64,
    seed: u64,
    rng: GaussianRng,
    state_m: [f64; 2],
}

impl DartNoise {
    /// `noise_mm` per axis (stationary standard deviation), correlation
    /// `rho` per 10 Hz tick, seeded.
    pub fn new(noise_mm: f64, rho: f64, seed: u64) -> Result<Self, DartError> {
        validate_noise_mm(noise_mm)?;
        if !(0.0..1.0).contains(&rho) {
            return Err(DartError::Rho(rho));
        }
        let mut n = Self {
            sigma_m: noise_mm * 1e-3,
            rho,
            seed,
            rng: GaussianRng::new(seed),
            state_m: [0.0; 2],
        };
        n.reset();
        Ok(n)
    }

    pub fn noise_mm(&self) -> f64 {
        self.sigma_m * 1e3
    }

    /// A new episode: the sequence restarts from the seed, drawn from the
    /// stationary distribution (no warm-up transient at tick 0).
    pub fn reset(&mut self) {
        self.rng.reseed(self.seed);
        for v in &mut self.state_m {
            *v = self.sigma_m * f64::from(self.rng.draw());
        }
    }

    /// The next tick's perturbation, metres.
    pub fn next_offset_m(&mut self) -> [f64; 2] {
        let k = self.sigma_m * (1.0 - self.rho * self.rho).sqrt();
        for v in &mut self.state_m {
            *v = self.rho * *v + k * f64::from(self.rng.draw());
        }
        self.state_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perturbation_has_the_set_deviation_and_correlation_and_is_seeded() {
        let mut n = DartNoise::new(8.0, 0.7, 5).unwrap();
        let xs: Vec<[f64; 2]> = (0..20_000).map(|_| n.next_offset_m()).collect();
        let m = xs.len() as f64;
        for axis in 0..2 {
            let mean = xs.iter().map(|v| v[axis]).sum::<f64>() / m;
            let var = xs.iter().map(|v| (v[axis] - mean).powi(2)).sum::<f64>() / m;
            let cov = xs
                .windows(2)
                .map(|w| (w[0][axis] - mean) * (w[1][axis] - mean))
                .sum::<f64>()
                / (m - 1.0);
            assert!((var.sqrt() * 1e3 - 8.0).abs() < 0.4, "sd {}", var.sqrt());
            assert!(
                (cov / var - 0.7).abs() < 0.03,
                "lag-1 correlation {}",
                cov / var
            );
        }
        n.reset();
        let again: Vec<[f64; 2]> = (0..5).map(|_| n.next_offset_m()).collect();
        assert_eq!(again[..], xs[..5]);
        let other: Vec<[f64; 2]> = {
            let mut o = DartNoise::new(8.0, 0.7, 6).unwrap();
            (0..5).map(|_| o.next_offset_m()).collect()
        };
        assert_ne!(other[..], xs[..5]);
    }

    #[test]
    fn bad_settings_are_refused_with_the_range() {
        for bad in [-1.0, 31.0, f64::NAN, f64::INFINITY] {
            let e = DartNoise::new(bad, 0.5, 0).unwrap_err().to_string();
            assert!(e.contains("noise_mm") && e.contains("30"), "{e}");
        }
        assert!(
            DartNoise::new(5.0, 1.0, 0)
                .unwrap_err()
                .to_string()
                .contains("rho")
        );
        assert_eq!(
            DartNoise::new(0.0, 0.0, 0).unwrap().next_offset_m(),
            [0.0, 0.0]
        );
    }
}
