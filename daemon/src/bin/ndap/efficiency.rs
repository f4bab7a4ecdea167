//! `ndap efficiency`: data efficiency, the paper's Fig. 5. For each number
//! of demonstrations n: train a diffusion policy on the first n of one
//! demonstration set (nested subsets, the same training budget), then
//! evaluate `dp` and `ndap` with it on the same seeded episodes.
//!
//! Policies already trained in the output directory are reused, so an
//! interrupted run resumes where it stopped.

use anyhow::{Context, Result, bail};
use ndap_config::{Config, PlannerMethod};
use ndap_daemon::planning::SamplerChoice;
use serde::Serialize;
use std::path::{Path, PathBuf};

use crate::eval::{EvalOptions, EvalSummary, MethodRun};
use crate::plots::{EfficiencyCurve, data_efficiency};
use crate::train;

pub struct EfficiencyOptions {
    pub config: Config,
    pub demos_file: PathBuf,
    pub counts: Vec<usize>,
    pub episodes: usize,
    pub seed: u64,
    pub region: String,
    pub steps: usize,
    pub batch: Option<usize>,
    pub lr: Option<f64>,
    pub down_dims: Option<Vec<usize>>,
    pub tiny: bool,
    pub sampler: Option<SamplerChoice>,
    pub seconds: Option<f64>,
    pub threads: usize,
    pub out_dir: PathBuf,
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
    rows: &'a [EfficiencyRow],
}

pub fn efficiency(o: EfficiencyOptions) -> Result<()> {
    if o.counts.is_empty() || o.counts.contains(&0) {
        bail!("--demos: give counts ≥ 1, e.g. 1,3,5,10,30");
    }
    let available = train::load_set(&o.demos_file, "demos")?.episodes.len();
    if let Some(&n) = o.counts.iter().find(|&&n| n > available) {
        bail!(
            "--demos {n}: {} holds {available} demonstrations; collect more with \
             `ndap collect demos --n {n} --region config --out {}`",
            o.demos_file.display(),
            o.demos_file.display()
        );
    }
    crate::plots::ensure_dir(&o.out_dir)?;
    let mut rows = Vec::new();
    for &n in &o.counts {
        let policy = policy_path(&o.out_dir, n);
        if policy.exists() {
            eprintln!("== {n} demonstrations: reusing {}", policy.display());
        } else {
            eprintln!("== {n} demonstrations: training {}", policy.display());
            train::dp(&train::DpArgs {
                data: &o.demos_file,
                out: &policy,
                steps: Some(o.steps),
                epochs: None,
                batch: o.batch,
                lr: o.lr,
                seed: o.seed,
                tiny: o.tiny,
                down_dims: o.down_dims.clone(),
                region_margin_mm: 5.0,
                demos: Some(n),
            })
            .with_context(|| format!("training on {n} demonstrations"))?;
        }
        let mut config = o.config.clone();
        config.planner.policy_weights = policy.to_string_lossy().into_owned();
        let runs = crate::eval::eval(EvalOptions {
            config,
            methods: vec![PlannerMethod::Dp, PlannerMethod::Ndap],
            episodes: o.episodes,
            seed: o.seed + 1000,
            region: &o.region,
            threads: o.threads,
            json: Some(&o.out_dir.join(format!("eval_{n}demos.json"))),
            label: Some(format!("{n} demos")),
            sampler: o.sampler,
            watch_region: true,
            seconds: o.seconds,
            plot_dir: None,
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
        write_outputs(&o, &rows)?;
    }
    print_table(&rows);
    Ok(())
}

fn write_outputs(o: &EfficiencyOptions, rows: &[EfficiencyRow]) -> Result<()> {
    let json_path = o.out_dir.join("efficiency.json");
    let json = EfficiencyJson {
        command: std::env::args().collect::<Vec<_>>().join(" "),
        demos_file: o.demos_file.display().to_string(),
        train_steps: o.steps,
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
    let plot = o.out_dir.join("data_efficiency.svg");
    data_efficiency(
        &[curve("dp", |r| &r.dp), curve("ndap", |r| &r.ndap)],
        &format!(
            "{}: data efficiency ({} episodes each)",
            o.config.task.name.name(),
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

/// The policy file efficiency trains for `n` demonstrations in `dir`.
fn policy_path(dir: &Path, n: usize) -> PathBuf {
    dir.join(format!("dp_{n}demos.safetensors"))
}
