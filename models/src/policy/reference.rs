//! The candle sampler: batched, allocating, and the numerical reference for
//! the runtime sampler. Training and distillation use its pieces (the
//! forward process and the DDIM step on per-sample timesteps); the update
//! rule is written here in tensor ops, independently of
//! [`super::schedule::step_in_place`], so the parity test checks both.

use candle_core::{Device, Result, Tensor};

use super::noise::GaussianRng;
use super::schedule::{NoiseSchedule, Parameterisation, SamplerKind, SamplerSpec, StepCoef};
use crate::nn::unet::ConditionalUnet1d;

/// Per-sample step coefficients as `[B, 1, 1]` columns (and `[B]` timesteps).
pub struct CoefTensors {
    pub timestep: Tensor,
    pub sqrt_ab: Tensor,
    pub sqrt_1m_ab: Tensor,
    pub sqrt_ab_prev: Tensor,
    pub sqrt_1m_ab_prev: Tensor,
    pub ddpm_x0: Tensor,
    pub ddpm_xt: Tensor,
    pub ddpm_std: Tensor,
}

impl CoefTensors {
    pub fn new(coefs: &[StepCoef]) -> Result<Self> {
        let b = coefs.len();
        let col = |f: fn(&StepCoef) -> f32| {
            Tensor::from_vec(coefs.iter().map(f).collect(), (b, 1, 1), &Device::Cpu)
        };
        Ok(Self {
            timestep: Tensor::from_vec(
                coefs.iter().map(|c| c.timestep).collect(),
                b,
                &Device::Cpu,
            )?,
            sqrt_ab: col(|c| c.sqrt_ab)?,
            sqrt_1m_ab: col(|c| c.sqrt_1m_ab)?,
            sqrt_ab_prev: col(|c| c.sqrt_ab_prev)?,
            sqrt_1m_ab_prev: col(|c| c.sqrt_1m_ab_prev)?,
            ddpm_x0: col(|c| c.ddpm_x0)?,
            ddpm_xt: col(|c| c.ddpm_xt)?,
            ddpm_std: col(|c| c.ddpm_std)?,
        })
    }

    /// The same step for all `b` samples.
    pub fn repeat(c: &StepCoef, b: usize) -> Result<Self> {
        Self::new(&vec![*c; b])
    }
}

/// The forward process: z_t = α_t·x₀ + σ_t·ε.
pub fn diffuse(x0: &Tensor, eps: &Tensor, c: &CoefTensors) -> Result<Tensor> {
    x0.broadcast_mul(&c.sqrt_ab)? + eps.broadcast_mul(&c.sqrt_1m_ab)?
}

/// (x̂₀, ε̂) from a network output `m` at `z`; x̂₀ clipped when `clip`.
pub fn predict_x0_eps(
    z: &Tensor,
    m: &Tensor,
    c: &CoefTensors,
    param: Parameterisation,
    clip: bool,
) -> Result<(Tensor, Tensor)> {
    let (x0, eps) = match param {
        Parameterisation::Epsilon => (
            (z - m.broadcast_mul(&c.sqrt_1m_ab)?)?.broadcast_div(&c.sqrt_ab)?,
            m.clone(),
        ),
        Parameterisation::V => (
            (z.broadcast_mul(&c.sqrt_ab)? - m.broadcast_mul(&c.sqrt_1m_ab)?)?,
            (m.broadcast_mul(&c.sqrt_ab)? + z.broadcast_mul(&c.sqrt_1m_ab)?)?,
        ),
    };
    let x0 = if clip { x0.clamp(-1f32, 1f32)? } else { x0 };
    Ok((x0, eps))
}

/// The deterministic DDIM step (η = 0) to each sample's target.
pub fn ddim_step(
    z: &Tensor,
    m: &Tensor,
    c: &CoefTensors,
    param: Parameterisation,
    clip: bool,
) -> Result<Tensor> {
    let (x0, eps) = predict_x0_eps(z, m, c, param, clip)?;
    x0.broadcast_mul(&c.sqrt_ab_prev)? + eps.broadcast_mul(&c.sqrt_1m_ab_prev)?
}

/// The DDPM ancestral step with the fresh draw `noise`.
pub fn ddpm_step(
    z: &Tensor,
    m: &Tensor,
    c: &CoefTensors,
    param: Parameterisation,
    clip: bool,
    noise: &Tensor,
) -> Result<Tensor> {
    let (x0, _) = predict_x0_eps(z, m, c, param, clip)?;
    let mean = (x0.broadcast_mul(&c.ddpm_x0)? + z.broadcast_mul(&c.ddpm_xt)?)?;
    mean + noise.broadcast_mul(&c.ddpm_std)?
}

/// Samples `[B, horizon, action_dim]` (normalised) for `cond` `[B, G]`
/// (normalised). Noise order, shared with the runtime sampler: the initial
/// sample (row-major over the batch), then one draw per DDPM step that adds
/// noise, after that step's network evaluation.
pub fn sample(
    net: &ConditionalUnet1d,
    schedule: &NoiseSchedule,
    spec: &SamplerSpec,
    cond: &Tensor,
    rng: &mut GaussianRng,
) -> Result<Tensor> {
    let cfg = net.config();
    let b = cond.dim(0)?;
    let shape = (b, cfg.horizon, cfg.action_dim);
    let n = b * cfg.horizon * cfg.action_dim;
    let mut z = Tensor::from_vec(rng.vec(n), shape, &Device::Cpu)?;
    for c in schedule.coefs(spec) {
        let ct = CoefTensors::repeat(&c, b)?;
        // `detach`: with trainable weights (a VarMap's variables) every op
        // records its inputs, so without it the returned sample would keep
        // the graph of every step alive (a DDPM-100 sample at batch 464
        // grew to 23 GB). Sampling never backpropagates.
        let m = net.forward(&z, &ct.timestep, cond)?.detach();
        z = match spec.kind {
            SamplerKind::Ddim | SamplerKind::Distilled => {
                ddim_step(&z, &m, &ct, spec.parameterisation, spec.clip_sample)?
            }
            SamplerKind::Ddpm => {
                let noise = if c.ddpm_std > 0.0 {
                    Tensor::from_vec(rng.vec(n), shape, &Device::Cpu)?
                } else {
                    z.zeros_like()?
                };
                ddpm_step(&z, &m, &ct, spec.parameterisation, spec.clip_sample, &noise)?
            }
        }
        .detach();
    }
    Ok(z)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::schedule::{ScheduleSpec, step_in_place};

    #[test]
    fn tensor_and_slice_updates_agree() {
        let s = NoiseSchedule::new(&ScheduleSpec::default());
        let mut g = GaussianRng::new(3);
        let (z, m, noise) = (g.vec(8), g.vec(8), g.vec(8));
        let t = |v: &[f32]| Tensor::from_vec(v.to_vec(), (1, 4, 2), &Device::Cpu).unwrap();
        for param in [Parameterisation::Epsilon, Parameterisation::V] {
            for kind in [SamplerKind::Ddim, SamplerKind::Ddpm] {
                let c = s.coef(60, Some(48), false);
                let ct = CoefTensors::repeat(&c, 1).unwrap();
                let want = match kind {
                    SamplerKind::Ddpm => ddpm_step(&t(&z), &t(&m), &ct, param, true, &t(&noise)),
                    _ => ddim_step(&t(&z), &t(&m), &ct, param, true),
                }
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
                let mut got = z.clone();
                step_in_place(&c, kind, param, true, &mut got, &m, &noise);
                for (a, b) in got.iter().zip(&want) {
                    assert!(
                        (a - b).abs() < 1e-5,
                        "{param:?} {kind:?}: {got:?} vs {want:?}"
                    );
                }
            }
        }
    }
}
