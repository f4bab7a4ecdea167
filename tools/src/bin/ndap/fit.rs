//! `ndap eval-fit`: does a policy fit the data it was trained on?
//!
//! Two halves, both printed and written as JSON:
//! - open loop ([`ndap_models::policy::fit`]): the executed targets sampled
//!   on every training window against the demonstration's, next to the
//!   "stay" and "constant velocity" predictors;
//! - closed loop: the policy replays every demonstration from its recorded
//!   start on the lockstep rig; per demo, success and the first tick at
//!   which the pusher is more than [`LEAVE_PATH_MM`] from the demo's pusher
//!   at the same tick (timing) and from anywhere on the demo's pusher path
//!   (geometry).
//!
//! A policy that passes neither is under-fitted, whatever its evaluation
//! from new starts says; `ndap train dp` and `ndap train distill` print
//! this report when they finish.

use anyhow::{Context, Result};
use ndap_config::{Config, PlannerMethod};
use ndap_daemon::planning::{SamplerChoice, load_planner_with};
use ndap_models::data::{Trajectory, TrajectorySet};
use ndap_models::obs::TaskState;
use ndap_models::policy::TrainedPolicy;
use ndap_models::policy::fit::{OpenLoopFit, open_loop_fit};
use ndap_sim::episode::InitialState;
use ndap_tools::lockstep::{EpisodeBatch, EpisodeResult, run_parallel};
use serde::Serialize;
use std::path::Path;
use std::sync::atomic::AtomicBool;

/// How far the replay's pusher may be from the demonstration's before it
/// counts as having left the demo, mm.
pub const LEAVE_PATH_MM: f64 = 10.0;

/// One demonstration replayed by the policy.
#[derive(Debug, Clone, Serialize)]
pub struct Replay {
    pub episode: usize,
    pub seed: u64,
    pub success: bool,
    pub max_coverage: f64,
    pub demo_ticks: usize,
    /// First 10 Hz tick with the pusher > [`LEAVE_PATH_MM`] from the demo's
    /// pusher at the same tick; `None`: never (within the demo's length).
    pub leaves_demo_timing_tick: Option<usize>,
    /// First tick with the pusher > [`LEAVE_PATH_MM`] from every point of
    /// the demo's pusher path.
    pub leaves_demo_path_tick: Option<usize>,
}

#[derive(Debug, Clone, Serialize)]
pub struct FitReport {
    pub policy: String,
    pub data: String,
    pub open_loop: OpenLoopFit,
    pub replays: Vec<Replay>,
    pub replay_success_rate: f64,
}

impl FitReport {
    /// The fit criterion of the training recipe: median executed-target
    /// error ≤ 2 mm and every demonstration replayed successfully.
    pub fn fits(&self) -> bool {
        self.open_loop.policy.p50_mm <= 2.0 && self.replays.iter().all(|r| r.success)
    }
}

pub struct FitOptions<'a> {
    pub config: &'a Config,
    pub policy: &'a Path,
    pub data: &'a Path,
    pub sampler: Option<SamplerChoice>,
    pub threads: usize,
    pub seed: u64,
    pub json: Option<&'a Path>,
}

pub fn run(o: &FitOptions) -> Result<FitReport> {
    let policy = TrainedPolicy::load(o.policy)
        .with_context(|| format!("--policy {}", o.policy.display()))?;
    let data =
        TrajectorySet::load(o.data).with_context(|| format!("--data {}", o.data.display()))?;
    if data.meta.task != policy.meta.task {
        anyhow::bail!(
            "--data {}: task {:?}, but the policy {} was trained for {:?}",
            o.data.display(),
            data.meta.task,
            o.policy.display(),
            policy.meta.task
        );
    }
    let started = std::time::Instant::now();
    let open_loop = open_loop_fit(&policy, &data, o.seed)?;
    let open_secs = started.elapsed().as_secs_f64();

    let mut config = o.config.clone();
    config
        .select_task(&policy.meta.task)
        .map_err(|e| anyhow::anyhow!("policy task {:?}: {e}", policy.meta.task))?;
    config.planner.method = PlannerMethod::Dp;
    config.planner.policy_weights = ndap_config::cli_path(o.policy);
    let starts: Vec<(u64, InitialState)> = data
        .episodes
        .iter()
        .map(|ep| (ep.seed, initial_state_of(ep)))
        .collect();
    let sampler = o.sampler.as_ref();
    load_planner_with(&config, sampler).context("cannot load the policy")?;
    let stop = AtomicBool::new(false);
    let results = run_parallel(
        &EpisodeBatch::recorded(&config, &starts, o.threads),
        || load_planner_with(&config, sampler).expect("loaded once already"),
        &|_, _: &EpisodeResult| {},
        &stop,
    )?;
    let replays: Vec<Replay> = results
        .into_iter()
        .enumerate()
        .map(|(i, r)| {
            let r = r.expect("no episode is skipped without Ctrl-C");
            let got = r
                .trajectory
                .as_ref()
                .expect("recorded episodes carry their trajectory");
            let demo = &data.episodes[i];
            let (timing, path) = leave_ticks(demo, got);
            Replay {
                episode: i,
                seed: demo.seed,
                success: r.success,
                max_coverage: r.max_coverage,
                demo_ticks: demo.actions.len(),
                leaves_demo_timing_tick: timing,
                leaves_demo_path_tick: path,
            }
        })
        .collect();
    let n = replays.len().max(1) as f64;
    let report = FitReport {
        policy: o.policy.display().to_string(),
        data: o.data.display().to_string(),
        replay_success_rate: replays.iter().filter(|r| r.success).count() as f64 / n,
        open_loop,
        replays,
    };
    print_report(&report, open_secs, started.elapsed().as_secs_f64());
    if let Some(path) = o.json {
        std::fs::write(path, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("--json {}", path.display()))?;
    }
    Ok(report)
}

/// The demonstration's first recorded state as a reset: block pose and
/// pusher, m.
fn initial_state_of(ep: &Trajectory) -> InitialState {
    let s = TaskState::from_row(&ep.states[0]);
    InitialState {
        block: s.block,
        pusher_xy: s.pusher_xy,
    }
}

/// First ticks at which the replay's pusher leaves the demo (same tick;
/// whole path), over the demo's length.
fn leave_ticks(demo: &Trajectory, got: &Trajectory) -> (Option<usize>, Option<usize>) {
    let pusher = |row: &[f32; 5]| [f64::from(row[3]), f64::from(row[4])];
    let demo_path: Vec<[f64; 2]> = demo.states.iter().map(pusher).collect();
    let d = |a: [f64; 2], b: [f64; 2]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
    let mut timing = None;
    let mut path = None;
    for (t, row) in got.states.iter().enumerate().take(demo_path.len()) {
        let p = pusher(row);
        if timing.is_none() && d(p, demo_path[t]) > LEAVE_PATH_MM {
            timing = Some(t);
        }
        if path.is_none() && distance_to_polyline(p, &demo_path) > LEAVE_PATH_MM {
            path = Some(t);
        }
    }
    (timing, path)
}

fn distance_to_polyline(p: [f64; 2], path: &[[f64; 2]]) -> f64 {
    if path.len() == 1 {
        return ((p[0] - path[0][0]).powi(2) + (p[1] - path[0][1]).powi(2)).sqrt();
    }
    path.windows(2)
        .map(|w| {
            let (a, b) = (w[0], w[1]);
            let ab = [b[0] - a[0], b[1] - a[1]];
            let len2 = ab[0] * ab[0] + ab[1] * ab[1];
            let t = if len2 > 0.0 {
                (((p[0] - a[0]) * ab[0] + (p[1] - a[1]) * ab[1]) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let q = [a[0] + t * ab[0], a[1] + t * ab[1]];
            ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt()
        })
        .fold(f64::INFINITY, f64::min)
}

fn print_report(r: &FitReport, open_secs: f64, secs: f64) {
    let o = &r.open_loop;
    let row = |name: &str, s: &ndap_models::policy::fit::ErrorStats| {
        println!(
            "  {name:<22} mean {:>6.2}  p50 {:>6.2}  p90 {:>6.2}  p99 {:>6.2} mm",
            s.mean_mm, s.p50_mm, s.p90_mm, s.p99_mm
        );
    };
    println!(
        "fit of {} on {} ({} windows, {} network evaluations per sample, {open_secs:.1} s):",
        r.policy, r.data, o.windows, o.nfe
    );
    row("policy, executed", &o.policy);
    row("policy, first step", &o.policy_first_step);
    row("stay", &o.stay);
    row("constant velocity", &o.constant_velocity);
    let tick = |t: Option<usize>| t.map_or("never".to_string(), |t| t.to_string());
    println!(
        "closed-loop replay from each demo's start: {}/{} succeed",
        r.replays.iter().filter(|x| x.success).count(),
        r.replays.len()
    );
    for x in &r.replays {
        println!(
            "  demo {:>2} (seed {:>5}, {:>3} ticks): {} max coverage {:.3}, leaves the demo (timing / path) at tick {} / {}",
            x.episode,
            x.seed,
            x.demo_ticks,
            if x.success { "success" } else { "failure" },
            x.max_coverage,
            tick(x.leaves_demo_timing_tick),
            tick(x.leaves_demo_path_tick)
        );
    }
    println!(
        "fit criterion (p50 ≤ 2 mm, every demo replays): {} ({secs:.1} s)",
        if r.fits() { "met" } else { "NOT met" }
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polyline_distance_is_to_the_nearest_segment() {
        let path = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]];
        assert!((distance_to_polyline([5.0, 3.0], &path) - 3.0).abs() < 1e-12);
        assert!((distance_to_polyline([13.0, 5.0], &path) - 3.0).abs() < 1e-12);
        assert!((distance_to_polyline([-4.0, 3.0], &path) - 5.0).abs() < 1e-12);
        assert!((distance_to_polyline([1.0, 1.0], &[[0.0, 0.0]]) - 2f64.sqrt()).abs() < 1e-12);
    }
}
