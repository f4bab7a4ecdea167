//! Training throughput: the engine against the candle trainer on the same
//! network, per batch size and thread count, with the sgemm roof measured
//! in the same run (absolute numbers drift on a shared VM; ratios do not).
//!
//! One training step is forward + backward + AdamW (+ EMA for the engine).
//! FLOPs count the GEMMs only: 3× the forward's (forward, input gradient,
//! weight gradient).

use std::time::Instant;

use candle_core::{Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use serde::Serialize;

use super::params::ParamLayout;
use super::trainer::Trainer;
use super::{EngineError, Net};
use crate::kernels::Isa;
use crate::nn::unet::UnetConfig;
use crate::policy::init::new_unet;
use crate::policy::noise::GaussianRng;
use crate::policy::train::OptimOptions;

/// One measured setting.
#[derive(Debug, Clone, Serialize)]
pub struct TrainBenchRow {
    pub engine: &'static str,
    pub batch: usize,
    pub threads: usize,
    pub steps: usize,
    pub step_ms_p50: f64,
    pub step_ms_min: f64,
    pub samples_per_s: f64,
    pub gflops: f64,
    /// Against `threads ×` the single-core roof.
    pub fraction_of_roof: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct TrainBenchReport {
    pub cpu: String,
    pub isa: &'static str,
    pub unet: UnetConfig,
    pub n_params: usize,
    pub mflop_per_sample: f64,
    pub single_core_roof_gflops: f64,
    pub rows: Vec<TrainBenchRow>,
}

impl TrainBenchReport {
    /// Samples/s of the best row matching `engine` and `batch`.
    pub fn best(&self, engine: &str, batch: usize) -> Option<&TrainBenchRow> {
        self.rows
            .iter()
            .filter(|r| r.engine == engine && r.batch == batch)
            .max_by(|a, b| a.samples_per_s.total_cmp(&b.samples_per_s))
    }

    /// Hours for `epochs` passes over `windows` windows at the best rate of
    /// `engine` at `batch`.
    pub fn hours_for(&self, engine: &str, batch: usize, epochs: usize, windows: usize) -> f64 {
        self.best(engine, batch).map_or(f64::NAN, |r| {
            (epochs * windows) as f64 / r.samples_per_s / 3600.0
        })
    }
}

/// What to measure.
#[derive(Debug, Clone)]
pub struct TrainBenchOptions {
    pub unet: UnetConfig,
    pub batches: Vec<usize>,
    pub threads: Vec<usize>,
    /// Timed engine steps per setting (after one warm-up step).
    pub engine_steps: usize,
    /// Timed candle steps per batch (candle is slow; after one warm-up).
    pub candle_steps: usize,
    pub isa: Isa,
}

fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("model name"))
                .map(|v| v.trim_start_matches([' ', '\t', ':']).to_string())
        })
        .unwrap_or_else(|| "unknown".into())
}

struct RandomBatch {
    x: Vec<f32>,
    t: Vec<f32>,
    cond: Vec<f32>,
    eps: Vec<f32>,
}

impl RandomBatch {
    fn new(cfg: &UnetConfig, b: usize) -> Self {
        let mut g = GaussianRng::new(9);
        let s = cfg.horizon * cfg.action_dim;
        Self {
            x: g.vec(b * s),
            t: (0..b).map(|i| (i * 37 % 100) as f32).collect(),
            cond: g.vec(b * cfg.global_cond_dim),
            eps: g.vec(b * s),
        }
    }
}

fn row(
    engine: &'static str,
    batch: usize,
    threads: usize,
    mut ms: Vec<f64>,
    flop_per_sample: f64,
    roof: f64,
) -> TrainBenchRow {
    ms.sort_by(f64::total_cmp);
    let p50 = ms[ms.len() / 2];
    let sps = batch as f64 / (p50 / 1e3);
    let gflops = sps * flop_per_sample / 1e9;
    TrainBenchRow {
        engine,
        batch,
        threads,
        steps: ms.len(),
        step_ms_p50: p50,
        step_ms_min: ms[0],
        samples_per_s: sps,
        gflops,
        fraction_of_roof: gflops / (roof * threads as f64),
    }
}

fn engine_steps(
    cfg: &UnetConfig,
    batch: usize,
    threads: usize,
    steps: usize,
    isa: Isa,
) -> Result<Vec<f64>, EngineError> {
    let (_, vm) = new_unet(cfg, 0).map_err(|e| EngineError::shape("unet", e.to_string()))?;
    let flat = ParamLayout::new(cfg)
        .from_varmap(&vm)
        .map_err(|e| EngineError::shape("unet", e))?;
    let o = OptimOptions {
        batch_size: batch,
        ..OptimOptions::default()
    };
    let mut tr = Trainer::new(cfg, flat, &o, steps + 1, threads, isa)?;
    let data = RandomBatch::new(cfg, batch);
    let mut out = Vec::with_capacity(steps);
    for k in 0..=steps {
        let t0 = Instant::now();
        tr.step(|b| {
            b.sample.copy_from_slice(&data.x);
            b.target.copy_from_slice(&data.eps);
            b.cond.copy_from_slice(&data.cond);
            b.timestep.copy_from_slice(&data.t);
            b.len = batch;
        })?;
        if k > 0 {
            out.push(t0.elapsed().as_secs_f64() * 1e3);
        }
    }
    Ok(out)
}

fn candle_steps(cfg: &UnetConfig, batch: usize, steps: usize) -> candle_core::Result<Vec<f64>> {
    let (net, vm) = new_unet(cfg, 0)?;
    let mut opt = AdamW::new(
        vm.all_vars(),
        ParamsAdamW {
            lr: 1e-4,
            beta1: 0.95,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 1e-6,
        },
    )?;
    let d = RandomBatch::new(cfg, batch);
    let dev = Device::Cpu;
    let shape = (batch, cfg.horizon, cfg.action_dim);
    let x = Tensor::from_vec(d.x, shape, &dev)?;
    let eps = Tensor::from_vec(d.eps, shape, &dev)?;
    let t = Tensor::from_vec(d.t, batch, &dev)?;
    let c = Tensor::from_vec(d.cond, (batch, cfg.global_cond_dim), &dev)?;
    let mut out = Vec::with_capacity(steps);
    for k in 0..=steps {
        let t0 = Instant::now();
        let loss = (net.forward(&x, &t, &c)? - &eps)?.sqr()?.mean_all()?;
        opt.backward_step(&loss)?;
        if k > 0 {
            out.push(t0.elapsed().as_secs_f64() * 1e3);
        }
    }
    Ok(out)
}

/// Runs every setting of `o`.
pub fn bench_train(o: &TrainBenchOptions) -> Result<TrainBenchReport, EngineError> {
    let net = Net::new(&o.unet)?;
    let flop = 3.0 * net.forward_flops_per_sample();
    let roof = crate::runtime::gemm::single_core_roof_gflops();
    let mut rows = Vec::new();
    for &batch in &o.batches {
        for &threads in &o.threads {
            let ms = engine_steps(&o.unet, batch, threads, o.engine_steps, o.isa)?;
            rows.push(row("engine", batch, threads, ms, flop, roof));
        }
        if o.candle_steps > 0 {
            let ms = candle_steps(&o.unet, batch, o.candle_steps)
                .map_err(|e| EngineError::shape("candle", e.to_string()))?;
            let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
            rows.push(row("candle", batch, threads, ms, flop, roof));
        }
    }
    Ok(TrainBenchReport {
        cpu: cpu_model(),
        isa: o.isa.name(),
        unet: o.unet.clone(),
        n_params: o.unet.n_params(),
        mflop_per_sample: flop / 1e6,
        single_core_roof_gflops: roof,
        rows,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tiny_bench_reports_every_setting_consistently() {
        let o = TrainBenchOptions {
            unet: UnetConfig {
                down_dims: vec![8, 16],
                n_groups: 4,
                step_embed_dim: 8,
                ..UnetConfig::default()
            },
            batches: vec![4],
            threads: vec![1, 2],
            engine_steps: 2,
            candle_steps: 1,
            isa: Isa::detect(),
        };
        let r = bench_train(&o).unwrap();
        assert_eq!(r.rows.len(), 3);
        for row in &r.rows {
            assert!(row.samples_per_s > 0.0 && row.gflops > 0.0, "{row:?}");
            let sps = row.batch as f64 / (row.step_ms_p50 / 1e3);
            assert!((sps - row.samples_per_s).abs() < 1e-6 * sps);
        }
        assert!(r.best("engine", 4).is_some() && r.best("candle", 4).is_some());
        assert!(r.hours_for("engine", 4, 3000, 464).is_finite());
    }
}
