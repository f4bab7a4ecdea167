//! `ndap efficiency`: data efficiency, the paper's Fig. 5. For each number
//! of demonstrations n: train a diffusion policy on the first n of one
//! demonstration set (nested subsets, the same training budget), then
//! evaluate `dp` and `ndap` with it on the same seeded episodes.
//!
//! Policies already trained in the output directory are reused, so an
//! interrupted run resumes where it stopped.

use anyhow::{Context, Result, bail};
use ndap_config::{Config, PlannerMethod};
use serde::Serialize;
use std::path::{Path, PathBuf};

use crate::eval::{EvalOptions, EvalSummary, MethodRun};
use crate::plots::{EfficiencyCurve, data_efficiency};
use crate::train;

#[derive(clap::Args, Debug)]
pub struct EfficiencyArgs {
    /// Demonstrations from `ndap collect demos` (at least the largest count).
    #[arg(long)]
    pub data: PathBuf,
    /// Numbers of demonstrations.
    #[arg(long, value_delimiter = ',', default_value = "3,5,10,30")]
    pub demos: Vec<usize>,
    #[arg(long, default_value = "push-t")]
    pub task: String,
    #[arg(long, default_value_t = 100)]
    pub episodes: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Initial states of the evaluation (as `ndap eval --region`).
    #[arg(long, default_value = "reference")]
    pub region: String,
    /// Training steps per policy (the same for every count).
    #[arg(long, default_value_t = 1500)]
    pub steps: usize,
    #[arg(long)]
    pub batch: Option<usize>,
    #[arg(long)]
    pub lr: Option<f64>,
    #[arg(long, value_delimiter = ',')]
    pub down_dims: Option<Vec<usize>>,
    /// The CI-sized network and schedule.
    #[arg(long)]
    pub tiny: bool,
    /// Augment each count's demonstrations as `ndap train dp --augment`
    /// does (`mirror`, `trim-pauses`); R stays the hull of the n expert starts.
    #[arg(long, value_delimiter = ',', value_parser = ndap_models::augment::Augmentation::parse)]
    pub augment: Vec<ndap_models::augment::Augmentation>,
    /// Width of each policy's state tube (scaled mm), as `ndap train dp
    /// --tube-margin-mm`: NDAP falls back to MPPI this far from every
    /// demonstrated block state. The shipped push-t policy uses 10
    /// (docs/results.md, "Falling back sooner").
    #[arg(long, default_value_t = train::DEFAULT_TUBE_MARGIN_MM)]
    pub tube_margin_mm: f64,
    /// The policies' frame, as `ndap train dp --frame`.
    #[arg(long, default_value = "table", value_parser = ndap_models::obs::ObsFrame::parse)]
    pub frame: ndap_models::obs::ObsFrame,
    /// Sampler for the policies (default: the file's own, DDPM for a teacher).
    #[arg(long)]
    pub sampler: Option<ndap_daemon::planning::SamplerChoice>,
    /// Episode length, s (default: task.max_seconds).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Dynamics weights for ndap (default: planner.dynamics_weights).
    #[arg(long)]
    pub dynamics: Option<String>,
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Policies, per-count eval JSON, efficiency.json and data_efficiency.svg.
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long)]
    pub config: Option<PathBuf>,
}

#[derive(Serialize)]
struct EfficiencyRow {
    demos: usize,
    policy: String,
    dp: EvalSummary,
    ndap: EvalSummary,
}

#[derive(Serialize)]
struct EfficiencyJson<'a> {
    command: String,
    demos_file: String,
    train_steps: usize,
    tube_margin_mm: f64,
    /// The augmentation every count was trained with (`mirror`, or none).
    augment: Vec<&'static str>,
    rows: &'a [EfficiencyRow],
}

pub fn run(o: EfficiencyArgs) -> Result<()> {
    let mut config = crate::load_config(o.config.as_deref())?;
    if let Some(d) = &o.dynamics {
        config.planner.dynamics_weights = ndap_config::cli_path(d);
    }
    crate::collect::select_task(&o.task, &mut config)?;
    if o.episodes == 0 || o.steps == 0 {
        bail!("--episodes and --steps must be ≥ 1");
    }
    if o.demos.is_empty() {
        bail!("--demos: give counts ≥ 3, e.g. 3,5,10,30");
    }
    if let Some(&n) = o.demos.iter().find(|&&n| n < 3) {
        // NDAP plans into R, the hull of the demos' starts in (x, y, θ):
        // fewer than 3 starts leave it without an inside (docs/planner.md).
        bail!(
            "--demos {n}: NDAP plans into R, the hull of the demonstrations' starts, \
             which needs at least 3 of them (x, y, θ); give counts ≥ 3, e.g. 3,5,10,30"
        );
    }
    let available = train::load_set(&o.data, "demos")?.episodes.len();
    if let Some(&n) = o.demos.iter().find(|&&n| n > available) {
        bail!(
            "--demos {n}: {} holds {available} demonstrations; collect more with \
             `ndap collect demos --n {n} --region config --out {}`",
            o.data.display(),
            o.data.display()
        );
    }
    crate::plots::ensure_dir(&o.out)?;
    let mut rows = Vec::new();
    for &n in &o.demos {
        let policy = policy_path(&o.out, n);
        if policy.exists() {
            check_reused_tube(&policy, o.tube_margin_mm)?;
            eprintln!("== {n} demonstrations: reusing {}", policy.display());
        } else {
            eprintln!("== {n} demonstrations: training {}", policy.display());
            train::dp(&train::DpArgs {
                data: &o.data,
                out: &policy,
                steps: Some(o.steps),
                epochs: None,
                batch: o.batch,
                lr: o.lr,
                seed: o.seed,
                tiny: o.tiny,
                down_dims: o.down_dims.clone(),
                region_margin_mm: 5.0,
                tube_margin_mm: o.tube_margin_mm,
                demos: Some(n),
                augment: o.augment.clone(),
                practice: &[],
                frame: o.frame,
                engine: train::EngineArgs::default(),
            })
            .with_context(|| format!("training on {n} demonstrations"))?;
        }
        let mut with_policy = config.clone();
        with_policy.planner.policy_weights = ndap_config::cli_path(&policy);
        let runs = crate::eval::eval(EvalOptions {
            episodes: o.episodes,
            seed: o.seed + 1000,
            threads: o.threads,
            json: Some(&o.out.join(format!("eval_{n}demos.json"))),
            label: Some(format!("{n} demos")),
            sampler: o.sampler,
            watch_region: true,
            seconds: o.seconds,
            ..EvalOptions::new(
                with_policy,
                vec![PlannerMethod::Dp, PlannerMethod::Ndap],
                &o.region,
            )
        })?;
        let [dp, ndap]: [MethodRun; 2] = runs
            .try_into()
            .map_err(|_| anyhow::anyhow!("evaluation interrupted"))?;
        rows.push(EfficiencyRow {
            demos: n,
            policy: policy.display().to_string(),
            dp: dp.summary,
            ndap: ndap.summary,
        });
        // Written after every count, so an interrupted run keeps its rows.
        write_outputs(&o, &config, &rows)?;
    }
    print_table(&rows);
    Ok(())
}

fn write_outputs(o: &EfficiencyArgs, config: &Config, rows: &[EfficiencyRow]) -> Result<()> {
    let json_path = o.out.join("efficiency.json");
    let json = EfficiencyJson {
        command: std::env::args().collect::<Vec<_>>().join(" "),
        demos_file: o.data.display().to_string(),
        train_steps: o.steps,
        tube_margin_mm: o.tube_margin_mm,
        augment: o.augment.iter().map(|a| a.name()).collect(),
        rows,
    };
    std::fs::write(&json_path, serde_json::to_string_pretty(&json)?)
        .with_context(|| format!("cannot write {}", json_path.display()))?;
    let curve = |method: &'static str, pick: fn(&EfficiencyRow) -> &EvalSummary| EfficiencyCurve {
        method,
        points: rows
            .iter()
            .map(|r| (r.demos, pick(r).success_rate, pick(r).mean_max_coverage))
            .collect(),
    };
    let plot = o.out.join("data_efficiency.svg");
    data_efficiency(
        &[curve("dp", |r| &r.dp), curve("ndap", |r| &r.ndap)],
        &format!(
            "{}: data efficiency ({} episodes each)",
            config.task.name.name(),
            o.episodes
        ),
        &plot,
    )?;
    println!("wrote {} and {}", json_path.display(), plot.display());
    Ok(())
}

fn print_table(rows: &[EfficiencyRow]) {
    println!(
        "\n{:>6} {:>11} {:>13} {:>11} {:>13} {:>10}",
        "demos", "dp success", "dp max cov", "ndap succ.", "ndap max cov", "ndap in R"
    );
    for r in rows {
        println!(
            "{:>6} {:>11.3} {:>13.3} {:>11.3} {:>13.3} {:>10}",
            r.demos,
            r.dp.success_rate,
            r.dp.mean_max_coverage,
            r.ndap.success_rate,
            r.ndap.mean_max_coverage,
            r.ndap
                .entered_region_rate
                .map_or("-".into(), |x| format!("{x:.3}"))
        );
    }
}

/// A policy left in the output directory by an earlier run is reused only
/// if its state tube is the one asked for: NDAP's fallback depends on it.
fn check_reused_tube(policy: &Path, margin_mm: f64) -> Result<()> {
    let file = ndap_models::policy::file::TrainedPolicy::load(policy)
        .with_context(|| format!("cannot reuse {}", policy.display()))?;
    let stored = file
        .meta
        .state_tube
        .as_deref()
        .map(serde_json::from_str::<ndap_models::tube::StateTube>)
        .transpose()
        .with_context(|| format!("{}: unreadable state_tube", policy.display()))?
        .map(|t| t.margin_mm);
    if stored.is_some_and(|m| (m - margin_mm).abs() > 1e-9) || stored.is_none() {
        bail!(
            "{}: trained with a state tube of {} mm, not --tube-margin-mm {margin_mm}; \
             remove it (or the output directory) to retrain, or pass the margin it was trained with",
            policy.display(),
            stored.map_or("no".into(), |m| format!("{m}"))
        );
    }
    Ok(())
}

/// The policy file efficiency trains for `n` demonstrations in `dir`.
fn policy_path(dir: &Path, n: usize) -> PathBuf {
    dir.join(format!("dp_{n}demos.safetensors"))
}
