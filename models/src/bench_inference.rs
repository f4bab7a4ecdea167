//! Inference latency of the diffusion U-Net: the allocation-free runtime
//! against candle's forward, same weights, batch 1, on the calling thread.
//!
//! A "chunk" is what the planner pays per 10 Hz tick for the network alone:
//! `nfe` forwards, each fed the previous output (as a sampler would), and
//! nothing else (the sampler's own arithmetic is measured by its owner).
//! Achieved GFLOP/s is quoted against a single-thread sgemm roof measured in
//! the same call, because absolute numbers on a shared VM drift.

use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};

use crate::nn::{ConditionalUnet1d, UnetConfig};
use crate::runtime::{Isa, RuntimeError, UnetRuntime};

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error("building the runtime network: {0}")]
    Runtime(#[from] RuntimeError),
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("bench parameters: {0}")]
    Params(String),
}

/// Latency distribution of one chunk, in microseconds.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Latency {
    pub count: usize,
    pub p50_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub mean_us: f64,
    pub max_us: f64,
}

impl Latency {
    fn from_samples(mut ns: Vec<u64>) -> Self {
        ns.sort_unstable();
        let q = |p: f64| ns[((ns.len() - 1) as f64 * p).round() as usize] as f64 / 1e3;
        Self {
            count: ns.len(),
            p50_us: q(0.5),
            p99_us: q(0.99),
            p999_us: q(0.999),
            mean_us: ns.iter().sum::<u64>() as f64 / ns.len() as f64 / 1e3,
            max_us: *ns.last().expect("non-empty") as f64 / 1e3,
        }
    }
}

/// The runtime's chunk latency on one kernel path.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PathLatency {
    pub isa: Isa,
    pub latency: Latency,
    pub gflops: f64,
}

/// Result of [`bench_unet`].
#[derive(Debug, Clone, serde::Serialize)]
pub struct InferenceReport {
    pub config: UnetConfig,
    pub n_params: usize,
    pub isa: Isa,
    pub nfe: usize,
    pub iters: usize,
    pub flops_per_forward: u64,
    pub flops_per_chunk: u64,
    /// Per chunk (`nfe` forwards) on the runtime, on the kernel path
    /// `Isa::detect` picks (`isa`).
    pub runtime: Latency,
    /// The runtime forced onto every other path this CPU runs.
    pub other_paths: Vec<PathLatency>,
    /// Per chunk on candle (batch 1, same weights).
    pub candle: Latency,
    /// candle p50 / runtime p50.
    pub speedup_p50: f64,
    /// candle p99 / runtime p99.
    pub speedup_p99: f64,
    /// FLOPs per chunk / runtime p50.
    pub runtime_gflops: f64,
    pub candle_gflops: f64,
    /// Single-thread 512³ `matrixmultiply` sgemm, best of a few, this call.
    pub roof_gflops: f64,
    /// `runtime_gflops / roof_gflops`.
    pub runtime_fraction_of_roof: f64,
}

impl InferenceReport {
    pub fn print_table(&self) {
        let c = &self.config;
        println!(
            "U-Net down_dims {:?} horizon {} k {} cond {} ({} params), {} kernels, nfe {}, {} chunks",
            c.down_dims,
            c.horizon,
            c.kernel_size,
            c.global_cond_dim,
            self.n_params,
            self.isa,
            self.nfe,
            self.iters
        );
        println!(
            "{:<28} {:>10} {:>10} {:>10} {:>10} {:>10} {:>9}",
            "per chunk", "p50 µs", "p99 µs", "p99.9 µs", "mean µs", "max µs", "GFLOP/s"
        );
        let rows = [(
            format!("runtime {} (chosen)", self.isa),
            &self.runtime,
            self.runtime_gflops,
        )]
        .into_iter()
        .chain(
            self.other_paths
                .iter()
                .map(|p| (format!("runtime {}", p.isa), &p.latency, p.gflops)),
        )
        .chain([("candle".to_string(), &self.candle, self.candle_gflops)]);
        for (name, l, g) in rows {
            println!(
                "{:<28} {:>10.1} {:>10.1} {:>10.1} {:>10.1} {:>10.1} {:>9.2}",
                name, l.p50_us, l.p99_us, l.p999_us, l.mean_us, l.max_us, g
            );
        }
        println!(
            "speedup p50 {:.1}x, p99 {:.1}x; {:.2} MFLOP/chunk; runtime at {:.1}% of the {:.1} GFLOP/s sgemm roof",
            self.speedup_p50,
            self.speedup_p99,
            self.flops_per_chunk as f64 / 1e6,
            100.0 * self.runtime_fraction_of_roof,
            self.roof_gflops
        );
    }
}

/// Measures `iters` chunks of `nfe` forwards on the runtime and on candle,
/// after a short warm-up, with the weights in `vm` (which must hold the
/// variables of a [`ConditionalUnet1d`] for `cfg`).
pub fn bench_unet(
    cfg: &UnetConfig,
    vm: &VarMap,
    nfe: usize,
    iters: usize,
) -> Result<InferenceReport, BenchError> {
    if nfe == 0 || iters == 0 {
        return Err(BenchError::Params(format!(
            "nfe = {nfe} and iters = {iters} must be > 0"
        )));
    }
    let isa = Isa::detect();
    let mut rt = UnetRuntime::from_varmap_isa(cfg, vm, isa)?;
    let model = ConditionalUnet1d::new(VarBuilder::from_varmap(vm, DType::F32, &Device::Cpu), cfg)?;
    let n = cfg.horizon * cfg.action_dim;
    let x0: Vec<f32> = (0..n).map(|i| (i as f32 * 0.37).sin()).collect();
    let cond: Vec<f32> = (0..cfg.global_cond_dim)
        .map(|i| (i as f32 * 0.11).cos())
        .collect();
    // Timesteps spread like a few-step sampler's.
    let ts: Vec<f32> = (0..nfe)
        .map(|i| 99.0 * (nfe - i) as f32 / nfe as f32)
        .collect();
    let warm = (iters / 10).clamp(2, 20);

    let rt_ns = time_runtime(&mut rt, &x0, &ts, &cond, warm, iters);
    let mut other_ns = Vec::new();
    for other in Isa::available().into_iter().filter(|&o| o != isa) {
        let mut r = UnetRuntime::from_varmap_isa(cfg, vm, other)?;
        other_ns.push((other, time_runtime(&mut r, &x0, &ts, &cond, warm, iters)));
    }

    // candle, batch 1, same inputs.
    let dev = Device::Cpu;
    let cond_t = Tensor::from_slice(&cond, (1, cfg.global_cond_dim), &dev)?;
    let t_ts: Vec<Tensor> = ts
        .iter()
        .map(|&t| Tensor::from_slice(&[t], 1, &dev))
        .collect::<Result<_, _>>()?;
    let x0_t = Tensor::from_slice(&x0, (1, cfg.horizon, cfg.action_dim), &dev)?;
    let run_candle = || -> candle_core::Result<Tensor> {
        let mut x = x0_t.clone();
        for t in &t_ts {
            x = model.forward(&x, t, &cond_t)?;
        }
        Ok(x)
    };
    for _ in 0..warm {
        run_candle()?;
    }
    let mut candle_ns = Vec::with_capacity(iters);
    for _ in 0..iters {
        let t0 = Instant::now();
        let out = run_candle()?;
        candle_ns.push(t0.elapsed().as_nanos() as u64);
        std::hint::black_box(out);
    }

    let flops_per_forward = rt.flops_per_forward();
    let flops_per_chunk = flops_per_forward * nfe as u64;
    let runtime = Latency::from_samples(rt_ns);
    let candle = Latency::from_samples(candle_ns);
    let gflops = |us: f64| flops_per_chunk as f64 / (us * 1e3);
    let roof_gflops = sgemm_roof_gflops();
    let runtime_gflops = gflops(runtime.p50_us);
    let other_paths = other_ns
        .into_iter()
        .map(|(isa, ns)| {
            let latency = Latency::from_samples(ns);
            PathLatency {
                isa,
                gflops: gflops(latency.p50_us),
                latency,
            }
        })
        .collect();
    Ok(InferenceReport {
        config: cfg.clone(),
        n_params: cfg.n_params(),
        isa: rt.isa(),
        nfe,
        iters,
        flops_per_forward,
        flops_per_chunk,
        speedup_p50: candle.p50_us / runtime.p50_us,
        speedup_p99: candle.p99_us / runtime.p99_us,
        runtime_gflops,
        candle_gflops: gflops(candle.p50_us),
        roof_gflops,
        runtime_fraction_of_roof: runtime_gflops / roof_gflops,
        runtime,
        other_paths,
        candle,
    })
}

/// Chunk latencies (ns) of `iters` chunks on `rt`, after `warm` untimed
/// ones; each chunk starts from `x0` and feeds every output back in.
fn time_runtime(
    rt: &mut UnetRuntime,
    x0: &[f32],
    ts: &[f32],
    cond: &[f32],
    warm: usize,
    iters: usize,
) -> Vec<u64> {
    let (mut x, mut y) = (x0.to_vec(), vec![0.0f32; x0.len()]);
    let mut chunk = |x: &mut Vec<f32>, y: &mut Vec<f32>| {
        for &t in ts {
            rt.forward(x, t, cond, y);
            std::mem::swap(x, y);
        }
    };
    for _ in 0..warm {
        chunk(&mut x, &mut y);
    }
    let mut ns = Vec::with_capacity(iters);
    for _ in 0..iters {
        x.copy_from_slice(x0);
        let t0 = Instant::now();
        chunk(&mut x, &mut y);
        ns.push(t0.elapsed().as_nanos() as u64);
    }
    std::hint::black_box(&x);
    ns
}

/// The one-core compute roof the benchmarks quote (`docs/performance.md`): 512³ sgemm on `matrixmultiply`,
/// best of 5 after a warm-up.
pub fn sgemm_roof_gflops() -> f64 {
    crate::runtime::gemm::single_core_roof_gflops()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn report_is_consistent_on_a_tiny_network() {
        let cfg = UnetConfig {
            down_dims: vec![16, 32],
            horizon: 8,
            ..UnetConfig::default()
        };
        let vm = VarMap::new();
        let _ = crate::nn::unet::new_f32_cpu(&cfg, &vm).unwrap();
        let r = bench_unet(&cfg, &vm, 2, 20).unwrap();
        assert_eq!(r.flops_per_chunk, 2 * r.flops_per_forward);
        assert!(r.runtime.p50_us > 0.0 && r.runtime.p50_us <= r.runtime.p99_us);
        assert!(r.runtime.p99_us <= r.runtime.max_us && r.candle.p50_us > 0.0);
        assert!((r.speedup_p50 - r.candle.p50_us / r.runtime.p50_us).abs() < 1e-9);
        let json = serde_json::to_string(&r).unwrap();
        assert!(json.contains("\"speedup_p50\""));
        assert!(bench_unet(&cfg, &vm, 0, 10).is_err());
    }

    /// The numbers for the report: default config, nfe 1, 2, 8.
    /// `cargo test --release -p ndap-models --lib bench_inference -- --ignored --nocapture`
    #[test]
    #[ignore = "timing run (~10 s); prints the latency tables"]
    fn default_config_latency_tables() {
        let cfg = UnetConfig::default();
        let vm = VarMap::new();
        let _ = crate::nn::unet::new_f32_cpu(&cfg, &vm).unwrap();
        for nfe in [1, 2, 8] {
            let r = bench_unet(&cfg, &vm, nfe, 300).unwrap();
            r.print_table();
            println!("{}", serde_json::to_string(&r).unwrap());
            println!();
        }
    }
}
