//! `ndap bench mppi`: how fast MPPI replans on this machine, and how close
//! its rollouts come to the machine's own single-core roof, measured in the
//! same call (a 512³ sgemm through matrixmultiply, the kernel nalgebra
//! uses). The same rollout through candle's batched ops runs alongside, as
//! the "just use the training framework" reference.
//!
//! Timing depends on the machine and its load, so this reports numbers and
//! ratios; it asserts nothing.

use std::time::Instant;

use candle_core::{Device, Tensor};
use ndap_config::MppiConfig;
use ndap_rt::task::pusht::GOAL_POSE;
use serde::Serialize;

use super::{Mppi, MppiError, RegionGoal};
use crate::dynamics::{Backend, BatchDynamics, DynamicsModel, DynamicsRuntime, DynamicsWeights};
use crate::kernels::Isa;
use crate::obs::{ACTION_DIM, STATE_DIM};

/// Percentiles of a set of durations, ms.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Latency {
    pub n: usize,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub p999_ms: f64,
    pub max_ms: f64,
}

impl Latency {
    fn of(mut v: Vec<f64>) -> Self {
        v.sort_by(f64::total_cmp);
        let pick = |q: f64| v[((v.len() as f64 * q).ceil() as usize).clamp(1, v.len()) - 1];
        Self {
            n: v.len(),
            p50_ms: pick(0.5),
            p99_ms: pick(0.99),
            p999_ms: pick(0.999),
            max_ms: *v.last().unwrap_or(&f64::NAN),
        }
    }
}

/// A latency on one kernel path.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PathLatency {
    pub isa: String,
    pub latency: Latency,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MppiBenchReport {
    pub samples: usize,
    pub horizon: usize,
    pub iterations: usize,
    pub layer_sizes: Vec<usize>,
    /// Instruction set of the packed kernel (the one `Isa::detect` picks,
    /// which the planner runs).
    pub isa: String,
    /// The same packed rollout forced onto every other kernel path this CPU
    /// runs (so a slow dispatch shows up next to the chosen one).
    pub rollout_other_paths: Vec<PathLatency>,
    /// Full replans (noise, bounds, rollouts, costs, update), closed loop
    /// on the model's own predictions.
    pub replan: Latency,
    pub sample_steps_per_replan: u64,
    /// Sample-steps per millisecond at the p50 replan latency.
    pub sample_steps_per_ms: f64,
    /// Model FLOPs in one replan's rollouts (2 × MACs × sample-steps).
    pub model_gflop_per_replan: f64,
    /// One iteration's rollout alone (K samples × H steps through the
    /// model, packed kernels).
    pub rollout: Latency,
    pub rollout_gflops: f64,
    /// Model FLOPs over the whole replan's p50 time.
    pub replan_gflops: f64,
    /// The roof: best of 10 single-threaded 512³ sgemms (matrixmultiply).
    pub peak_gflops: f64,
    pub rollout_fraction_of_peak: f64,
    /// The same rollout through `runtime::gemm::sgemm_bt` (matrixmultiply,
    /// which allocates per call) and through candle's batched ops.
    pub rollout_matrixmultiply: Latency,
    pub rollout_candle: Latency,
    pub candle_threads: usize,
    /// candle p50 / packed p50.
    pub candle_over_packed: f64,
    /// The faster of matrixmultiply and candle, p50, over the packed p50
    /// (≥ 1 means the chosen path beats every alternative).
    pub best_alternative_over_packed: f64,
    /// Every replan's latency, ms, in run order (for the histogram figure).
    #[serde(skip)]
    pub replan_samples_ms: Vec<f64>,
    /// Replans into the support region R (NDAP's MPPI mode, the cost ndapd
    /// runs outside R), when the bench was given one.
    pub replan_into_region: Option<Latency>,
}

impl MppiBenchReport {
    pub fn print_table(&self) {
        println!(
            "MPPI K={} H={} iterations={} on MLP {:?} ({})",
            self.samples, self.horizon, self.iterations, self.layer_sizes, self.isa
        );
        println!(
            "{:<40} {:>6} {:>10} {:>10} {:>10} {:>10}",
            "", "n", "p50 ms", "p99 ms", "p99.9 ms", "max ms"
        );
        let chosen = format!("rollout K×H, packed {} (chosen)", self.isa);
        let others: Vec<(String, &Latency)> = self
            .rollout_other_paths
            .iter()
            .map(|p| (format!("rollout K×H, packed {}", p.isa), &p.latency))
            .collect();
        let rows = [("replan toward the goal".to_string(), &self.replan)]
            .into_iter()
            .chain(
                self.replan_into_region
                    .as_ref()
                    .map(|l| ("replan into R (NDAP's MPPI)".to_string(), l)),
            )
            .chain([(chosen, &self.rollout)])
            .chain(others)
            .chain([
                (
                    "rollout K×H, matrixmultiply".into(),
                    &self.rollout_matrixmultiply,
                ),
                ("rollout K×H, candle".into(), &self.rollout_candle),
            ]);
        for (name, l) in rows {
            println!(
                "{:<40} {:>6} {:>10.3} {:>10.3} {:>10.3} {:>10.3}",
                name, l.n, l.p50_ms, l.p99_ms, l.p999_ms, l.max_ms
            );
        }
        println!(
            "sample-steps/replan {}   sample-steps/ms {:.0}   model GFLOP/replan {:.3}",
            self.sample_steps_per_replan, self.sample_steps_per_ms, self.model_gflop_per_replan
        );
        println!(
            "rollout {:.1} GFLOP/s = {:.0} % of the measured roof {:.1} GFLOP/s (512³ sgemm); \
             whole replan {:.1} GFLOP/s",
            self.rollout_gflops,
            100.0 * self.rollout_fraction_of_peak,
            self.peak_gflops,
            self.replan_gflops
        );
        println!(
            "candle ({} threads) is {:.1}× the packed rollout's p50; the best alternative is {:.2}× it",
            self.candle_threads, self.candle_over_packed, self.best_alternative_over_packed
        );
    }
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Single-core sgemm roof, GFLOP/s: best of 10 products of 512³.
pub fn measure_peak_gflops() -> f64 {
    crate::runtime::gemm::single_core_roof_gflops()
}

/// A plausible batch: block near the middle, pushers and targets around it.
fn scene(k: usize, h: usize) -> (Vec<[f32; STATE_DIM]>, Vec<[f32; ACTION_DIM]>) {
    let states = (0..k)
        .map(|j| {
            let f = j as f32 / k as f32;
            [200.0, 300.0, 0.3, 150.0 + 100.0 * f, 200.0 + 40.0 * f]
        })
        .collect();
    let actions = (0..h * k)
        .map(|i| {
            let f = (i % k) as f32 / k as f32;
            let t = (i / k) as f32;
            [160.0 + 100.0 * f + 5.0 * t, 210.0 + 40.0 * f + 3.0 * t]
        })
        .collect();
    (states, actions)
}

fn time_rollout(
    rt: &mut DynamicsRuntime,
    s0: &[[f32; STATE_DIM]],
    acts: &[[f32; ACTION_DIM]],
    reps: usize,
) -> Latency {
    let (k, h) = (s0.len(), acts.len() / s0.len());
    let mut cur = s0.to_vec();
    let mut next = s0.to_vec();
    let mut v = Vec::with_capacity(reps);
    for rep in 0..=reps {
        cur.copy_from_slice(s0);
        let t = Instant::now();
        for step in 0..h {
            rt.step_batch(&cur, &acts[step * k..(step + 1) * k], &mut next);
            std::mem::swap(&mut cur, &mut next);
        }
        if rep > 0 {
            v.push(ms(t));
        }
    }
    std::hint::black_box(&cur);
    Latency::of(v)
}

fn time_candle_rollout(
    w: &DynamicsWeights,
    s0: &[[f32; STATE_DIM]],
    acts: &[[f32; ACTION_DIM]],
    reps: usize,
) -> Result<Latency, candle_core::Error> {
    let dev = Device::Cpu;
    let model = DynamicsModel::from_weights(w, &dev)?;
    let (k, h) = (s0.len(), acts.len() / s0.len());
    let s = Tensor::from_slice(s0.as_flattened(), (k, STATE_DIM), &dev)?;
    let a: Vec<Tensor> = (0..h)
        .map(|t| {
            Tensor::from_slice(
                acts[t * k..(t + 1) * k].as_flattened(),
                (k, ACTION_DIM),
                &dev,
            )
        })
        .collect::<Result<_, _>>()?;
    let mut v = Vec::with_capacity(reps);
    for rep in 0..=reps {
        let t = Instant::now();
        let mut cur = s.clone();
        for at in &a {
            cur = model.step(&cur, at)?;
        }
        std::hint::black_box(cur.to_vec2::<f32>()?);
        if rep > 0 {
            v.push(ms(t));
        }
    }
    Ok(Latency::of(v))
}

/// Benchmarks MPPI with `cfg` on `model`: `iters` closed-loop replans
/// toward the goal (and as many into `region`, if given) plus the rollout
/// comparisons. Runs on the calling thread (one core for the
/// packed and matrixmultiply paths; candle may use its thread pool, whose
/// size is reported).
pub fn bench_mppi(
    cfg: &MppiConfig,
    model: &DynamicsWeights,
    region: Option<&RegionGoal>,
    iters: usize,
) -> Result<MppiBenchReport, MppiError> {
    let iters = iters.max(2);
    let k = cfg.samples as usize;
    let mut mppi = Mppi::new(cfg, DynamicsRuntime::new(model, k))?;
    let (h, n_it) = (mppi.horizon(), mppi.iterations());
    let peak = measure_peak_gflops();

    // Closed loop on the model's own prediction of the first action, so
    // the warm start sees the plan it would see on a robot.
    let goal = [
        (GOAL_POSE.x * 1e3) as f32,
        (GOAL_POSE.y * 1e3) as f32,
        GOAL_POSE.theta as f32,
    ];
    let lat = closed_loop(
        &mut mppi,
        model,
        iters,
        TOWARD_GOAL_START,
        |m, s| m.replan(s, &goal).map(|plan| plan[0]),
        |_| false,
    )?;
    // NDAP's MPPI mode: the same loop into R, the cost ndapd's planner
    // runs while the block is outside R (distance to the hull by
    // Frank–Wolfe per sample step, the s_R tie-breaker, the pusher's
    // terminal placement). Restarted whenever the block gets in.
    let into_region = match region {
        Some(goal) => {
            let inside = |s: &[f32; STATE_DIM]| {
                let pose = ndap_rt::task::Pose2::new(
                    f64::from(s[0]) * 1e-3,
                    f64::from(s[1]) * 1e-3,
                    f64::from(s[2]),
                );
                goal.region().contains(&pose, 0.0)
            };
            mppi.reset();
            Some(closed_loop(
                &mut mppi,
                model,
                iters,
                INTO_REGION_START,
                |m, s| m.replan_into(s, goal).map(|plan| plan[0]),
                inside,
            )?)
        }
        None => None,
    };
    let replan_samples_ms = lat.clone();
    let replan = Latency::of(lat);
    let replan_into_region = into_region.map(Latency::of);

    let (s0, acts) = scene(k, h);
    let reps = iters.clamp(10, 200);
    let mut packed = DynamicsRuntime::new(model, k);
    let rollout = time_rollout(&mut packed, &s0, &acts, reps);
    let rollout_other_paths = Isa::available()
        .into_iter()
        .filter(|&isa| isa != packed.isa())
        .map(|isa| PathLatency {
            isa: isa.name().into(),
            latency: time_rollout(
                &mut DynamicsRuntime::with_isa(model, k, isa),
                &s0,
                &acts,
                reps,
            ),
        })
        .collect();
    let mut mm = DynamicsRuntime::with_backend(model, k, Backend::Matrixmultiply);
    let rollout_mm = time_rollout(&mut mm, &s0, &acts, reps);
    let rollout_candle =
        time_candle_rollout(model, &s0, &acts, reps.min(50)).map_err(|e| MppiError::Config {
            field: "candle",
            why: e.to_string(),
        })?;

    let flops_step = packed.flops_per_sample_step() as f64;
    let steps_replan = mppi.sample_steps_per_replan();
    let gflop_replan = flops_step * steps_replan as f64 / 1e9;
    let gflop_rollout = flops_step * (k * h) as f64 / 1e9;
    let rollout_gflops = gflop_rollout / (rollout.p50_ms * 1e-3);
    Ok(MppiBenchReport {
        samples: k,
        horizon: h,
        iterations: n_it,
        layer_sizes: model.meta.layer_sizes.clone(),
        isa: packed.isa_name().into(),
        rollout_other_paths,
        replan,
        sample_steps_per_replan: steps_replan,
        sample_steps_per_ms: steps_replan as f64 / replan.p50_ms,
        model_gflop_per_replan: gflop_replan,
        rollout,
        rollout_gflops,
        replan_gflops: gflop_replan / (replan.p50_ms * 1e-3),
        peak_gflops: peak,
        rollout_fraction_of_peak: rollout_gflops / peak,
        rollout_matrixmultiply: rollout_mm,
        rollout_candle,
        candle_threads: candle_core::utils::get_num_threads(),
        candle_over_packed: rollout_candle.p50_ms / rollout.p50_ms,
        best_alternative_over_packed: rollout_mm.p50_ms.min(rollout_candle.p50_ms) / rollout.p50_ms,
        replan_samples_ms,
        replan_into_region,
    })
}

/// Where the closed loop toward the goal starts (and restarts): block near
/// the middle, pusher below left of it.
const TOWARD_GOAL_START: [f32; STATE_DIM] = [200.0, 300.0, 0.3, 150.0, 200.0];
/// Where the loop into R starts: push-t's block right of and below its
/// few-shot region, turned about 70°, the pusher beyond it.
const INTO_REGION_START: [f32; STATE_DIM] = [330.0, 180.0, 1.2, 400.0, 110.0];

/// `iters` replans (after one untimed warm-up), each followed by the
/// model's own prediction of the plan's first action (`replan` returns
/// it); starts over from
/// `start` when `done` or when the block leaves the table. Returns each
/// replan's latency, ms.
fn closed_loop(
    mppi: &mut Mppi<DynamicsRuntime>,
    model: &DynamicsWeights,
    iters: usize,
    start: [f32; STATE_DIM],
    mut replan: impl FnMut(
        &mut Mppi<DynamicsRuntime>,
        &[f32; STATE_DIM],
    ) -> Result<[f32; ACTION_DIM], MppiError>,
    done: impl Fn(&[f32; STATE_DIM]) -> bool,
) -> Result<Vec<f64>, MppiError> {
    let mut world = DynamicsRuntime::new(model, 1);
    let mut state = start;
    let mut lat = Vec::with_capacity(iters);
    for i in 0..=iters {
        let t = Instant::now();
        let first = match replan(mppi, &state) {
            Ok(first) => first,
            Err(MppiError::NonFinite) => [state[3], state[4]],
            Err(e) => return Err(e),
        };
        if i > 0 {
            lat.push(ms(t));
        }
        let mut next = [state];
        world.step_batch(&[state], &[first], &mut next);
        state = next[0];
        // An untrained or poor model can fling the block away; off the
        // table the numbers (and `sin_cos` of huge angles) stop being
        // representative, so start over.
        let on_table = state[..2]
            .iter()
            .chain(&state[3..])
            .all(|v| (0.0..=512.0).contains(v));
        if !(on_table && state[2].abs() < 50.0) || done(&state) {
            state = start;
        }
    }
    Ok(lat)
}
