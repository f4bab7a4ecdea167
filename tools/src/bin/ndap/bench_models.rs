//! `ndap bench inference` and `ndap bench mppi`: the models' hot paths on
//! one core, side by side with candle, printed as distributions and ratios
//! (same conventions as `ndap bench latency`: a table of p50/p99/p99.9/max,
//! `--json PATH`, `--plot PATH.svg` for the latency histogram).

use anyhow::{Context, Result};
use ndap_models::bench_inference::bench_unet;
use ndap_models::obs::TaskState;
use ndap_models::planner::{ActionChunk, PlanInput, Planner};
use ndap_models::policy::file::TrainedPolicy;
use ndap_models::policy::planner::DiffusionPlanner;
use ndap_rt::stats::Histogram;
use ndap_tools::bench::summary_json;
use serde::Serialize;
use serde_json::Value;
use std::path::Path;
use std::time::Instant;

/// Pins the calling thread — and every thread it starts later, such as
/// candle's worker pool, which inherits the mask — to the CPU it runs on.
pub fn pin_to_one_core() -> Option<u32> {
    // SAFETY: plain syscalls on the calling thread with a zeroed cpu_set_t.
    unsafe {
        let cpu = libc::sched_getcpu();
        if cpu < 0 {
            return None;
        }
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        libc::CPU_SET(cpu as usize, &mut set);
        (libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set) == 0)
            .then_some(cpu as u32)
    }
}

/// Samples (ns) as a histogram, for the figure.
fn histogram_of(ns: impl IntoIterator<Item = u64>) -> Histogram {
    let mut h = Histogram::new();
    for v in ns {
        h.record(v);
    }
    h
}

fn write_plot(path: Option<&Path>, title: &str, series: &[(String, Histogram)]) -> Result<()> {
    if let Some(p) = path {
        ndap_tools::bench::plot::latency_histograms(p, title, series)?;
        println!("wrote {}", p.display());
    }
    Ok(())
}

/// Same check as `ndap bench latency --plot`: the figure is SVG.
pub fn check_plot_path(path: Option<&Path>) -> Result<()> {
    if let Some(p) = path
        && p.extension().and_then(|e| e.to_str()) != Some("svg")
    {
        anyhow::bail!(
            "--plot {}: the figure is written as SVG; give a path ending in .svg",
            p.display()
        );
    }
    Ok(())
}

#[derive(Serialize)]
struct InferenceJson<'a> {
    policy: String,
    cpu: Option<u32>,
    sampler: &'a ndap_models::policy::schedule::SamplerSpec,
    network: ndap_models::bench_inference::InferenceReport,
    /// One replanning step of the planner (normalise, all network
    /// evaluations, unnormalise, write the chunk): the latency summary
    /// every bench command uses (count, p50_us, p99_us, p999_us, max_us).
    planner_step: Value,
}

pub fn inference(
    path: &Path,
    iters: usize,
    json: Option<&Path>,
    plot: Option<&Path>,
) -> Result<()> {
    check_plot_path(plot)?;
    let cpu = pin_to_one_core();
    let policy = TrainedPolicy::load(path)
        .with_context(|| format!("cannot load the policy {}", path.display()))?;
    let nfe = policy.meta.sampler.nfe();
    println!(
        "ndap bench inference: {} ({}-step {:?} sampler), on CPU {}",
        path.display(),
        nfe,
        policy.meta.sampler.kind,
        cpu.map_or("?".into(), |c| c.to_string())
    );
    let report = bench_unet(&policy.meta.unet, &policy.weights, nfe, iters)?;
    report.print_table();

    // The whole replanning step as the planner thread runs it.
    let mut planner = DiffusionPlanner::new(&policy, 0)?;
    let mut chunk = ActionChunk::default();
    let n_action = policy.meta.horizons.n_action_steps as u64;
    let mut samples = Vec::with_capacity(iters);
    for i in 0..iters as u64 {
        let state = TaskState {
            block: ndap_rt::task::Pose2::new(0.2 + 1e-4 * (i % 50) as f64, 0.3, 0.1),
            pusher_xy: [0.15, 0.2],
        };
        // Only ticks 0, n_action, 2·n_action, … sample; time those.
        let tick = i * n_action;
        let t0 = Instant::now();
        planner.step(&PlanInput { state, tick }, &mut chunk)?;
        samples.push(t0.elapsed().as_nanos() as u64);
    }
    let hist = histogram_of(samples.iter().copied());
    let step = hist.summary();
    println!(
        "planner step (sampler + normalisation, {nfe} NFE): p50 {:.0} µs, p99 {:.0} µs, p99.9 {:.0} µs, max {:.0} µs over {} replans",
        step.p50_ns as f64 / 1e3,
        step.p99_ns as f64 / 1e3,
        step.p999_ns as f64 / 1e3,
        step.max_ns as f64 / 1e3,
        step.count
    );
    write_plot(
        plot,
        &format!("ndap bench inference: planner step, {nfe} NFE"),
        &[("planner step".into(), hist)],
    )?;
    if let Some(p) = json {
        let out = InferenceJson {
            policy: path.display().to_string(),
            cpu,
            sampler: &policy.meta.sampler,
            network: report,
            planner_step: summary_json(&step),
        };
        std::fs::write(p, serde_json::to_string_pretty(&out)?)
            .with_context(|| format!("cannot write {}", p.display()))?;
        println!("wrote {}", p.display());
    }
    Ok(())
}

/// MPPI replans with the config's `[mppi]` on the dynamics model at `path`.
pub fn mppi(
    config: &ndap_config::Config,
    path: &Path,
    iters: usize,
    episodes: usize,
    json: Option<&Path>,
    plot: Option<&Path>,
) -> Result<()> {
    use ndap_models::dynamics::file::{DynamicsSpec, DynamicsWeights};
    check_plot_path(plot)?;
    let cpu = pin_to_one_core();
    let model = DynamicsWeights::load(path, &DynamicsSpec::current())
        .with_context(|| format!("cannot load the dynamics model {}", path.display()))?;
    let m = &config.mppi;
    println!(
        "ndap bench mppi: {} samples × {} steps × {} iterations on {}, CPU {}",
        m.samples,
        m.horizon_steps,
        m.iterations,
        path.display(),
        cpu.map_or("?".into(), |c| c.to_string())
    );
    // NDAP's MPPI plans into the configured policy's support region: time
    // that cost too, as ndapd runs it outside R.
    let policy = ndap_daemon::planning::WeightsFile::policy(config);
    let region = match ndap_daemon::planning::load_region(&policy)
        .map_err(|e| e.to_string())
        .and_then(|r| ndap_models::mppi::RegionGoal::new(r).map_err(|e| e.to_string()))
    {
        Ok(goal) => {
            println!("replans into R: the support region of {policy}");
            Some(goal)
        }
        Err(why) => {
            println!("replans into R: not timed ({why})");
            None
        }
    };
    let report = ndap_models::mppi::bench_mppi(m, &model, region.as_ref(), iters)?;
    report.print_table();
    write_plot(
        plot,
        &format!(
            "ndap bench mppi: replan, K={} H={} x{}",
            m.samples, m.horizon_steps, m.iterations
        ),
        &[(
            "replan".into(),
            histogram_of(report.replan_samples_ms.iter().map(|ms| (ms * 1e6) as u64)),
        )],
    )?;
    let rig = rig_planner_times(config, path, episodes)?;
    if let (Some(t), Some(bench)) = (&rig, &report.replan_into_region) {
        if let Some(m) = t.cpu_mppi {
            println!(
                "NDAP's MPPI steps on real episodes (CPU time) p99 {:.2} ms = {:.2}× the bench's replan into R p99 {:.2} ms",
                m.p99_ms,
                m.p99_ms / bench.p99_ms,
                bench.p99_ms
            );
        }
        if let Some(all) = t.wall {
            println!(
                "ndapd's `planner latency` p99 compares with the rig's wall time p99 {:.2} ms (same steps, no daemon)",
                all.p99_ms
            );
        }
    }
    if let Some(p) = json {
        let mut value = serde_json::to_value(&report)?;
        value["rig_planner_times"] = serde_json::to_value(rig)?;
        std::fs::write(p, serde_json::to_string_pretty(&value)?)
            .with_context(|| format!("cannot write {}", p.display()))?;
        println!("wrote {}", p.display());
    }
    Ok(())
}

/// `--episodes N`: N NDAP episodes of the lockstep rig on this (pinned)
/// thread, from the full reset distribution (seeds 1000…), with the
/// bench's dynamics: the planner's steps on the states ndapd's planner
/// sees, timed as ndapd times them, beside the synthetic loops above (which
/// start 180 mm from R), so ndapd's `planner latency` has a reference of
/// the same work (docs/performance.md, "The daemon's planner against the
/// rig's").
fn rig_planner_times(
    config: &ndap_config::Config,
    dynamics: &Path,
    episodes: usize,
) -> Result<Option<crate::eval::PlannerTimesSummary>> {
    if episodes == 0 {
        return Ok(None);
    }
    let mut config = config.clone();
    config.planner.dynamics_weights = std::path::absolute(dynamics)?.display().to_string();
    println!("\nNDAP on the lockstep rig: {episodes} episodes, seeds 1000…, one thread");
    let runs = crate::eval::eval(crate::eval::EvalOptions {
        episodes,
        label: Some("rig".into()),
        ..crate::eval::EvalOptions::new(config, vec![ndap_config::PlannerMethod::Ndap], "reference")
    })?;
    Ok(runs.first().and_then(|r| r.summary.planner_times))
}
