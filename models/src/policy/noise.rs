//! Seeded standard-normal noise: ChaCha8 with the Box–Muller transform.
//!
//! One source for training, the candle reference sampler and the runtime
//! sampler, so "the same noise" means the same numbers in the same order.
//! It lives on the stack and never allocates, so the planner can draw from
//! it on the real-time path.

use rand::RngCore;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// A seed for one episode's noise stream from a planner's base seed and the
/// episode's seed (splitmix64 of their mix): nearby episode seeds give
/// unrelated streams, and the same pair always gives the same one.
pub fn episode_seed(base: u64, episode: u64) -> u64 {
    let mut z = base ^ episode.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[derive(Debug, Clone)]
pub struct GaussianRng {
    rng: ChaCha8Rng,
    /// Box–Muller makes two values per draw; the second waits here.
    spare: Option<f32>,
}

impl GaussianRng {
    pub fn new(seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            spare: None,
        }
    }

    /// Back to the state `new(seed)` gives.
    pub fn reseed(&mut self, seed: u64) {
        *self = Self::new(seed);
    }

    /// The underlying uniform source (batch order, timesteps).
    pub fn uniform(&mut self) -> &mut ChaCha8Rng {
        &mut self.rng
    }

    /// One standard-normal value.
    pub fn draw(&mut self) -> f32 {
        if let Some(v) = self.spare.take() {
            return v;
        }
        // u1 in (0, 1] so ln(u1) is finite; u2 in [0, 1). 53-bit uniforms in
        // f64 keep the tails right before rounding to f32.
        let u1 = ((self.rng.next_u64() >> 11) + 1) as f64 * (1.0 / (1u64 << 53) as f64);
        let u2 = (self.rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
        self.spare = Some((r * s) as f32);
        (r * c) as f32
    }

    /// Everything needed to continue this exact stream later.
    pub fn state(&self) -> RngState {
        RngState {
            seed: self.rng.get_seed(),
            stream: self.rng.get_stream(),
            word_pos: self.rng.get_word_pos().to_string(),
            spare: self.spare,
        }
    }

    /// The generator [`GaussianRng::state`] described.
    pub fn from_state(s: &RngState) -> Result<Self, String> {
        let pos: u128 = s
            .word_pos
            .parse()
            .map_err(|e| format!("rng word_pos `{}`: {e}", s.word_pos))?;
        let mut rng = ChaCha8Rng::from_seed(s.seed);
        rng.set_stream(s.stream);
        rng.set_word_pos(pos);
        Ok(Self {
            rng,
            spare: s.spare,
        })
    }

    /// Fills `out` with standard-normal values.
    pub fn fill(&mut self, out: &mut [f32]) {
        for v in out {
            *v = self.draw();
        }
    }

    /// `n` standard-normal values (training; allocates).
    pub fn vec(&mut self, n: usize) -> Vec<f32> {
        let mut v = vec![0.0; n];
        self.fill(&mut v);
        v
    }
}

/// A [`GaussianRng`]'s position in its stream (for checkpoints).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RngState {
    pub seed: [u8; 32],
    pub stream: u64,
    /// ChaCha's 128-bit word position, in decimal.
    pub word_pos: String,
    pub spare: Option<f32>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_restored_state_continues_the_same_stream() {
        let mut a = GaussianRng::new(5);
        a.draw();
        a.uniform().next_u32();
        let mut b = GaussianRng::from_state(&a.state()).unwrap();
        assert_eq!(a.vec(7), b.vec(7));
        assert_eq!(a.uniform().next_u64(), b.uniform().next_u64());
    }

    #[test]
    fn draws_are_seeded_and_standard_normal() {
        let a = GaussianRng::new(7).vec(20_001);
        assert_eq!(a, GaussianRng::new(7).vec(20_001));
        assert_ne!(a[..10], GaussianRng::new(8).vec(10)[..]);
        let n = a.len() as f64;
        let mean = a.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
        let var = a
            .iter()
            .map(|&v| (f64::from(v) - mean).powi(2))
            .sum::<f64>()
            / n;
        // 20k draws: the mean's standard error is 0.007, the variance's 0.01.
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((var - 1.0).abs() < 0.05, "variance {var}");
        let tail = a.iter().filter(|v| v.abs() > 1.96).count() as f64 / n;
        assert!((tail - 0.05).abs() < 0.01, "two-sided 5% tail {tail}");
        let mut r = GaussianRng::new(7);
        r.draw();
        r.reseed(7);
        assert_eq!(r.draw(), a[0]);
    }
}
