//! The real-time sampler: a policy file's sampler on
//! [`UnetRuntime`], with every buffer allocated at construction.
//!
//! It follows [`super::reference::sample`] exactly (same update rule, same
//! noise order), so a chunk from here equals the candle reference's on the
//! same seed up to float rounding; `tests/policy_runtime.rs` checks that.

use std::time::Instant;

use serde::Serialize;

use super::PolicyError;
use super::file::{PolicyMeta, TrainedPolicy};
use super::noise::GaussianRng;
use super::schedule::{NoiseSchedule, SamplerKind, SamplerSpec, StepCoef, step_in_place};
use crate::runtime::UnetRuntime;

pub struct RuntimeSampler {
    net: UnetRuntime,
    spec: SamplerSpec,
    coefs: Vec<StepCoef>,
    /// The sample being denoised, the network output, a DDPM noise draw.
    z: Vec<f32>,
    m: Vec<f32>,
    noise: Vec<f32>,
    cond_dim: usize,
}

impl RuntimeSampler {
    /// The policy's network and sampler.
    pub fn new(policy: &TrainedPolicy) -> Result<Self, PolicyError> {
        let net = UnetRuntime::from_varmap(&policy.meta.unet, &policy.weights)?;
        Ok(Self::from_runtime(net, &policy.meta))
    }

    /// Over an existing runtime built for `meta.unet`.
    pub fn from_runtime(net: UnetRuntime, meta: &PolicyMeta) -> Self {
        let n = meta.unet.horizon * meta.unet.action_dim;
        let schedule = NoiseSchedule::new(&meta.schedule);
        Self {
            net,
            coefs: schedule.coefs(&meta.sampler),
            spec: meta.sampler.clone(),
            z: vec![0.0; n],
            m: vec![0.0; n],
            noise: vec![0.0; n],
            cond_dim: meta.unet.global_cond_dim,
        }
    }

    pub fn spec(&self) -> &SamplerSpec {
        &self.spec
    }

    /// Network evaluations per chunk.
    pub fn nfe(&self) -> usize {
        self.coefs.len()
    }

    /// FLOPs of the network evaluations of one chunk.
    pub fn flops_per_chunk(&self) -> u64 {
        self.net.flops_per_forward() * self.nfe() as u64
    }

    /// Length of `out` in [`Self::sample`]: horizon × action_dim.
    pub fn sample_len(&self) -> usize {
        self.z.len()
    }

    /// Samples one normalised action sequence `[horizon][action_dim]` into
    /// `out` for the normalised conditioning `cond`, drawing noise from
    /// `rng`. No allocation.
    ///
    /// # Panics
    /// If `cond` or `out` has the wrong length.
    pub fn sample(&mut self, cond: &[f32], rng: &mut GaussianRng, out: &mut [f32]) {
        assert_eq!(cond.len(), self.cond_dim, "cond length");
        assert_eq!(out.len(), self.z.len(), "output length");
        rng.fill(&mut self.z);
        let (kind, param, clip) = (
            self.spec.kind,
            self.spec.parameterisation,
            self.spec.clip_sample,
        );
        for c in &self.coefs {
            self.net.forward(&self.z, c.timestep, cond, &mut self.m);
            if kind == SamplerKind::Ddpm && c.ddpm_std > 0.0 {
                rng.fill(&mut self.noise);
            }
            step_in_place(c, kind, param, clip, &mut self.z, &self.m, &self.noise);
        }
        out.copy_from_slice(&self.z);
    }
}

/// Latency of one chunk (all of its network evaluations and updates).
#[derive(Debug, Clone, Serialize)]
pub struct SamplerLatency {
    pub kind: SamplerKind,
    pub nfe: usize,
    pub iters: usize,
    pub p50_us: f64,
    pub p99_us: f64,
    pub mean_us: f64,
    pub flops_per_chunk: u64,
}

/// Times `iters` chunks on the calling thread (after one warm-up chunk).
pub fn measure_latency(s: &mut RuntimeSampler, iters: usize) -> SamplerLatency {
    let cond = vec![0.1f32; s.cond_dim];
    let mut out = vec![0.0f32; s.sample_len()];
    let mut rng = GaussianRng::new(0);
    s.sample(&cond, &mut rng, &mut out);
    let mut us: Vec<f64> = (0..iters.max(1))
        .map(|_| {
            let t = Instant::now();
            s.sample(&cond, &mut rng, &mut out);
            t.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    us.sort_by(f64::total_cmp);
    let q = |p: f64| us[((us.len() - 1) as f64 * p).round() as usize];
    SamplerLatency {
        kind: s.spec.kind,
        nfe: s.nfe(),
        iters: us.len(),
        p50_us: q(0.5),
        p99_us: q(0.99),
        mean_us: us.iter().sum::<f64>() / us.len() as f64,
        flops_per_chunk: s.flops_per_chunk(),
    }
}
