//! The noise schedule and the sampler update rules.
//!
//! The schedule is diffusers' `squaredcos_cap_v2` (Nichol & Dhariwal's
//! cosine schedule through `betas_for_alpha_bar`, betas capped at 0.999),
//! computed the way diffusers computes it: betas in f64 rounded to f32,
//! `alphas = 1 − betas` in f32, and the cumulative product accumulated in
//! f64 and rounded to f32 (torch's CPU `cumprod` accumulates float tensors
//! in double). That keeps `alphas_cumprod` bit-compatible with Diffusion
//! Policy's scheduler, so weights and samplers carry over.
//!
//! A sampler is a list of network timesteps, visited in order. Step `i`
//! goes from `timesteps[i]` to `timesteps[i + 1]`, and the last step to the
//! clean sample (ᾱ = 1, diffusers' `set_alpha_to_one`). Each step turns the
//! network output into an estimate of the clean sample x̂₀ (clipped to
//! [−1, 1] when `clip_sample`) and of the noise ε̂, then either takes the
//! deterministic DDIM step (η = 0) or the DDPM ancestral step. The update is
//! written once here, on plain slices, and used by the allocation-free
//! runtime sampler; `reference` writes the same rule in candle ops
//! as an independent check.

use serde::{Deserialize, Serialize};

/// How the betas are laid out over the training timesteps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BetaSchedule {
    /// diffusers' `squaredcos_cap_v2` (cosine ᾱ with offset s = 0.008).
    SquaredcosCapV2,
}

/// The forward process, as stored in a policy file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScheduleSpec {
    pub beta_schedule: BetaSchedule,
    /// Number of training timesteps T (Diffusion Policy: 100).
    pub train_steps: usize,
    /// Cap on each beta; the last beta of the cosine schedule would be 1.
    pub max_beta: f64,
}

impl Default for ScheduleSpec {
    fn default() -> Self {
        Self {
            beta_schedule: BetaSchedule::SquaredcosCapV2,
            train_steps: 100,
            max_beta: 0.999,
        }
    }
}

impl ScheduleSpec {
    /// The first bad field and why, if any.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        if self.train_steps < 2 || self.train_steps > 100_000 {
            return Err((
                "train_steps",
                format!("{} is outside 2..=100000", self.train_steps),
            ));
        }
        if !(self.max_beta > 0.0 && self.max_beta < 1.0) {
            return Err(("max_beta", format!("{} is outside (0, 1)", self.max_beta)));
        }
        Ok(())
    }
}

/// The schedule's numbers.
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseSchedule {
    pub spec: ScheduleSpec,
    pub betas: Vec<f32>,
    /// ᾱ_t for t = 0..T.
    pub alphas_cumprod: Vec<f32>,
}

impl NoiseSchedule {
    /// # Panics
    /// If `spec` does not validate (callers validate options and files first).
    pub fn new(spec: &ScheduleSpec) -> Self {
        if let Err((field, what)) = spec.validate() {
            panic!("invalid schedule: {field}: {what}");
        }
        let n = spec.train_steps;
        let alpha_bar = |t: f64| {
            ((t + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2)
                .cos()
                .powi(2)
        };
        let betas: Vec<f32> = (0..n)
            .map(|i| {
                let (t1, t2) = (i as f64 / n as f64, (i + 1) as f64 / n as f64);
                (1.0 - alpha_bar(t2) / alpha_bar(t1)).min(spec.max_beta) as f32
            })
            .collect();
        let mut acc = 1.0f64;
        let alphas_cumprod = betas
            .iter()
            .map(|&b| {
                acc *= f64::from(1.0f32 - b);
                acc as f32
            })
            .collect();
        Self {
            spec: spec.clone(),
            betas,
            alphas_cumprod,
        }
    }

    pub fn train_steps(&self) -> usize {
        self.spec.train_steps
    }

    /// ᾱ at timestep `t`, or 1 for the clean end (`None`).
    pub fn alpha_bar(&self, t: Option<usize>) -> f64 {
        t.map_or(1.0, |t| f64::from(self.alphas_cumprod[t]))
    }

    /// The coefficients of one step from `t` to `prev` (`None`: the clean end).
    /// `last` says whether this is the sampler's final step, which adds no
    /// noise in DDPM (diffusers adds noise only for t > 0).
    pub fn coef(&self, t: usize, prev: Option<usize>, last: bool) -> StepCoef {
        let ab_t = self.alpha_bar(Some(t));
        let ab_prev = self.alpha_bar(prev);
        // DDPM posterior q(x_prev | x_t, x₀), as diffusers' DDPMScheduler
        // with variance_type "fixed_small" (Diffusion Policy's setting).
        let current_alpha = ab_t / ab_prev;
        let current_beta = 1.0 - current_alpha;
        let variance = ((1.0 - ab_prev) / (1.0 - ab_t) * current_beta).max(1e-20);
        StepCoef {
            timestep: t as f32,
            sqrt_ab: ab_t.sqrt() as f32,
            sqrt_1m_ab: (1.0 - ab_t).sqrt() as f32,
            sqrt_ab_prev: ab_prev.sqrt() as f32,
            sqrt_1m_ab_prev: (1.0 - ab_prev).sqrt() as f32,
            ddpm_x0: (ab_prev.sqrt() * current_beta / (1.0 - ab_t)) as f32,
            ddpm_xt: (current_alpha.sqrt() * (1.0 - ab_prev) / (1.0 - ab_t)) as f32,
            ddpm_std: if last { 0.0 } else { variance.sqrt() as f32 },
        }
    }

    /// One coefficient set per step of `spec`.
    pub fn coefs(&self, spec: &SamplerSpec) -> Vec<StepCoef> {
        let ts = &spec.timesteps;
        (0..ts.len())
            .map(|i| self.coef(ts[i], ts.get(i + 1).copied(), i + 1 == ts.len()))
            .collect()
    }
}

/// Which update a sampler takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SamplerKind {
    /// DDPM ancestral sampling (stochastic; 100 steps for the teacher).
    Ddpm,
    /// Deterministic DDIM (η = 0) on a subset of the training timesteps.
    Ddim,
    /// A progressively distilled student: DDIM steps on its own few timesteps.
    Distilled,
}

/// What the network outputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Parameterisation {
    /// The noise ε (Diffusion Policy's teacher). x̂₀ = (z − σε̂)/α is badly
    /// conditioned where α → 0, so few-step students do not use it.
    Epsilon,
    /// v = α·ε − σ·x₀ (Salimans & Ho): x̂₀ = α·z − σ·v̂ stays well conditioned
    /// at every noise level, which a 1-step student needs.
    V,
}

/// A sampler as stored in a policy file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SamplerSpec {
    pub kind: SamplerKind,
    /// Network timesteps, visited in order (strictly decreasing).
    pub timesteps: Vec<usize>,
    pub parameterisation: Parameterisation,
    /// Clip x̂₀ to [−1, 1] (the data is normalised to that box).
    pub clip_sample: bool,
}

impl SamplerSpec {
    /// DDPM over every training timestep, T−1 down to 0.
    pub fn ddpm(train_steps: usize) -> Self {
        Self {
            kind: SamplerKind::Ddpm,
            timesteps: (0..train_steps).rev().collect(),
            parameterisation: Parameterisation::Epsilon,
            clip_sample: true,
        }
    }

    /// DDIM with `steps` steps and diffusers' "leading" spacing (Diffusion
    /// Policy's diffusers version): `i·⌊T/steps⌋` for i = steps−1 … 0, so
    /// 8 of 100 gives 84, 72, …, 12, 0. Starting below T−1 keeps the first
    /// x̂₀ = (z − σε̂)/α of an ε-network conditioned (α(84) ≈ 0.23, against
    /// α(99) ≈ 5·10⁻⁴).
    pub fn ddim(train_steps: usize, steps: usize) -> Self {
        let ratio = train_steps / steps.max(1);
        Self {
            kind: SamplerKind::Ddim,
            timesteps: (0..steps).rev().map(|i| i * ratio).collect(),
            parameterisation: Parameterisation::Epsilon,
            clip_sample: true,
        }
    }

    /// Network evaluations per sample.
    pub fn nfe(&self) -> usize {
        self.timesteps.len()
    }

    /// The first bad field (relative to the sampler) and why, if any.
    pub fn validate(&self, train_steps: usize) -> Result<(), (&'static str, String)> {
        let ts = &self.timesteps;
        if ts.is_empty() {
            return Err(("timesteps", "empty".into()));
        }
        if let Some(&t) = ts.iter().find(|&&t| t >= train_steps) {
            return Err((
                "timesteps",
                format!("{t} is not below train_steps {train_steps}"),
            ));
        }
        if ts.windows(2).any(|w| w[1] >= w[0]) {
            return Err(("timesteps", format!("{ts:?} is not strictly decreasing")));
        }
        if self.kind == SamplerKind::Ddpm && self.parameterisation != Parameterisation::Epsilon {
            // Nothing in training produces a v-network sampled by DDPM; a file
            // that says so was edited or mixed up.
            return Err((
                "parameterisation",
                "a ddpm sampler runs an epsilon network".into(),
            ));
        }
        Ok(())
    }
}

/// The numbers of one sampler step (f32: what the runtime multiplies by).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepCoef {
    /// The timestep fed to the network.
    pub timestep: f32,
    /// α_t = √ᾱ_t and σ_t = √(1 − ᾱ_t).
    pub sqrt_ab: f32,
    pub sqrt_1m_ab: f32,
    /// α and σ at the step's target.
    pub sqrt_ab_prev: f32,
    pub sqrt_1m_ab_prev: f32,
    /// DDPM posterior mean: `ddpm_x0·x̂₀ + ddpm_xt·z_t`.
    pub ddpm_x0: f32,
    pub ddpm_xt: f32,
    /// DDPM posterior standard deviation (0 on the last step).
    pub ddpm_std: f32,
}

/// One sampler step in place: `z` (the sample at `c.timestep`) becomes the
/// sample at the step's target, from the network output `m`. `noise` is the
/// fresh Gaussian draw of a DDPM step (ignored by DDIM). No allocation.
#[inline]
pub fn step_in_place(
    c: &StepCoef,
    kind: SamplerKind,
    param: Parameterisation,
    clip: bool,
    z: &mut [f32],
    m: &[f32],
    noise: &[f32],
) {
    debug_assert_eq!(z.len(), m.len());
    let (a, s) = (c.sqrt_ab, c.sqrt_1m_ab);
    for (i, (zi, &mi)) in z.iter_mut().zip(m).enumerate() {
        let (mut x0, eps) = match param {
            Parameterisation::Epsilon => ((*zi - s * mi) / a, mi),
            Parameterisation::V => (a * *zi - s * mi, a * mi + s * *zi),
        };
        if clip {
            x0 = x0.clamp(-1.0, 1.0);
        }
        *zi = match kind {
            // diffusers' DDIMScheduler.step with eta = 0 and
            // use_clipped_model_output = False: ε̂ is the unclipped estimate.
            SamplerKind::Ddim | SamplerKind::Distilled => {
                c.sqrt_ab_prev * x0 + c.sqrt_1m_ab_prev * eps
            }
            SamplerKind::Ddpm => c.ddpm_x0 * x0 + c.ddpm_xt * *zi + c.ddpm_std * noise[i],
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alphas_cumprod_match_diffusers_squaredcos_cap_v2() {
        // Reference values: diffusers' betas_for_alpha_bar(100) (Python
        // float64, cast to float32), alphas = 1 - betas in float32, cumprod
        // accumulated in double and cast to float32, as torch does on CPU.
        // Computed with the stand-alone Python of diffusers' formula.
        let s = NoiseSchedule::new(&ScheduleSpec::default());
        let rel = |a: f32, b: f64| (f64::from(a) - b).abs() / b;
        for (t, want) in [
            (0, 0.999_368_727_207_183_8),
            (50, 0.478_264_570_236_206_05),
            (84, 0.053_659_230_470_657_35),
            (98, 2.428_572_042_845_189_6e-4),
            (99, 2.428_540_710_752_713_5e-7),
        ] {
            let got = s.alphas_cumprod[t];
            assert!(rel(got, want) < 1e-6, "t={t}: {got} vs {want}");
        }
        assert_eq!(s.betas[99], 0.999, "the last beta is capped");
        assert!((f64::from(s.betas[0]) - 6.312_815_821_729_6e-4).abs() < 1e-9);
        assert!(s.alphas_cumprod.windows(2).all(|w| w[1] < w[0]));
    }

    #[test]
    fn ddim_timesteps_use_leading_spacing() {
        assert_eq!(
            SamplerSpec::ddim(100, 8).timesteps,
            [84, 72, 60, 48, 36, 24, 12, 0]
        );
        assert_eq!(
            SamplerSpec::ddim(100, 10).timesteps,
            [90, 80, 70, 60, 50, 40, 30, 20, 10, 0]
        );
        let ddpm = SamplerSpec::ddpm(100);
        assert_eq!((ddpm.timesteps[0], ddpm.nfe()), (99, 100));
        assert!(ddpm.validate(100).is_ok());
        let mut bad = SamplerSpec::ddim(100, 8);
        bad.timesteps = vec![84, 84];
        assert_eq!(bad.validate(100).unwrap_err().0, "timesteps");
        bad.timesteps = vec![100];
        assert_eq!(bad.validate(100).unwrap_err().0, "timesteps");
    }

    #[test]
    fn a_perfect_network_is_recovered_by_each_update() {
        // With the exact ε (or v) for a known x₀, DDIM lands exactly on the
        // forward-process point at the target, and the last step on x₀.
        let s = NoiseSchedule::new(&ScheduleSpec::default());
        let x0 = [0.3f32, -0.7, 0.9];
        let eps = [1.2f32, -0.4, 0.1];
        for param in [Parameterisation::Epsilon, Parameterisation::V] {
            for (t, prev) in [(84, Some(72)), (36, Some(12)), (12, None)] {
                let c = s.coef(t, prev, prev.is_none());
                let mut z: Vec<f32> = (0..3)
                    .map(|i| c.sqrt_ab * x0[i] + c.sqrt_1m_ab * eps[i])
                    .collect();
                let m: Vec<f32> = (0..3)
                    .map(|i| match param {
                        Parameterisation::Epsilon => eps[i],
                        Parameterisation::V => c.sqrt_ab * eps[i] - c.sqrt_1m_ab * x0[i],
                    })
                    .collect();
                step_in_place(&c, SamplerKind::Ddim, param, true, &mut z, &m, &[]);
                for i in 0..3 {
                    let want = c.sqrt_ab_prev * x0[i] + c.sqrt_1m_ab_prev * eps[i];
                    assert!((z[i] - want).abs() < 1e-4, "{param:?} t={t}: {z:?}");
                }
            }
        }
    }

    #[test]
    fn the_ddpm_posterior_matches_its_closed_form() {
        let s = NoiseSchedule::new(&ScheduleSpec::default());
        let c = s.coef(50, Some(49), false);
        let (ab, abp) = (
            f64::from(s.alphas_cumprod[50]),
            f64::from(s.alphas_cumprod[49]),
        );
        let beta = f64::from(s.betas[50]);
        // Ho et al. eq. 7, with β_t from the ratio of the stored ᾱ.
        let beta_r = 1.0 - ab / abp;
        assert!((beta_r - beta).abs() < 1e-6);
        assert!((f64::from(c.ddpm_x0) - abp.sqrt() * beta_r / (1.0 - ab)).abs() < 1e-6);
        let var = (1.0 - abp) / (1.0 - ab) * beta_r;
        assert!((f64::from(c.ddpm_std) - var.sqrt()).abs() < 1e-6);
        assert_eq!(s.coef(0, None, true).ddpm_std, 0.0);
        // The step from t = 0 to the clean end returns x̂₀ itself.
        let last = s.coef(0, None, true);
        assert!((last.ddpm_x0 - 1.0).abs() < 1e-6 && last.ddpm_xt.abs() < 1e-6);
    }
}
