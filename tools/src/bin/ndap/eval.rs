//! `ndap eval`: seeded lockstep episodes of one or more methods on the
//! in-process rig, both cores, per-episode JSON, a summary table and SVG
//! figures. Ctrl-C stops taking new episodes; the ones already finished are
//! still written.

use anyhow::{Context, Result, bail};
use ndap_config::perturb::{EpisodeOutcome, PerturbSpec};
use ndap_config::{Config, PlannerMethod};
use ndap_daemon::planning::{Model, SamplerChoice, WeightsFile, load_planner_on, load_region};
use ndap_models::dynamics::BatchDynamics;
use ndap_models::planner::Planner;
use ndap_rt::task::pusht::SUCCESS_COVERAGE;
use ndap_tools::lockstep::{
    ChunkDelay, EpisodeBatch, EpisodeResult, McapEpisodes, PlannerTimes, run_parallel,
};
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::starts::{describe_reset, initial_states, parse_region, support_initial_states};
pub use crate::summary::{EvalSummary, PlannerTimesSummary, SupportDraws};

pub struct EvalOptions<'a> {
    pub config: Config,
    pub methods: Vec<PlannerMethod>,
    pub episodes: usize,
    pub seed: u64,
    pub region: &'a str,
    pub threads: usize,
    pub json: Option<&'a Path>,
    pub label: Option<String>,
    pub sampler: Option<SamplerChoice>,
    /// Watch the policy's support region: report when the block enters it.
    pub watch_region: bool,
    /// Episode length override, s.
    pub seconds: Option<f64>,
    /// Write the figures (success by method, initial-pose maps) here.
    pub plot_dir: Option<&'a Path>,
    /// MPPI plans on the simulator's own physics (`--dynamics oracle`).
    pub oracle: bool,
    /// End each episode when the block enters R (reach-R runs).
    pub stop_in_region: bool,
    /// Draw each episode's physics from these ranges (robustness).
    pub perturb: Option<PerturbSpec>,
    /// Write one MCAP per episode here (`<label>-seed<seed>.mcap`).
    pub record_mcap: Option<&'a Path>,
    /// Hand each chunk to the controller this many ms after its planner
    /// step (`--chunk-delay-ms`: a live planner's latency, in lockstep):
    /// `D`, or `mppi=D1,policy=D2`.
    pub chunk_delay_ms: &'a str,
}

impl<'a> EvalOptions<'a> {
    /// `methods` on `config` from the `region` reset, with every other
    /// option as `ndap eval` defaults it: 100 episodes from seed 1000 on
    /// one thread, nothing watched, written or perturbed.
    pub fn new(config: Config, methods: Vec<PlannerMethod>, region: &'a str) -> Self {
        Self {
            config,
            methods,
            episodes: 100,
            seed: 1000,
            region,
            threads: 1,
            json: None,
            label: None,
            sampler: None,
            watch_region: false,
            seconds: None,
            plot_dir: None,
            oracle: false,
            stop_in_region: false,
            perturb: None,
            record_mcap: None,
            chunk_delay_ms: "0",
        }
    }
}

/// `--chunk-delay-ms` (`D` for every chunk, or `mppi=D1,policy=D2`, a
/// missing mode at 0) in servo cycles; each delay is refused unless
/// shorter than one planner period (a later chunk would miss its own first
/// step entirely).
fn parse_chunk_delay(config: &Config, spec: &str) -> Result<ChunkDelay> {
    let servo_hz = u64::from(config.servo_loop.rate_hz);
    let period = servo_hz / u64::from(config.planner.rate_hz.max(1));
    let cycles = |text: &str| -> Result<u64> {
        let ms: u32 = text.trim().parse().with_context(|| {
            format!("--chunk-delay-ms {spec}: {text:?} is not a whole number of ms (valid: D or mppi=D1,policy=D2)")
        })?;
        let cycles = u64::from(ms) * servo_hz / 1000;
        if cycles >= period {
            bail!(
                "--chunk-delay-ms {spec}: valid delays are shorter than one planner period ({} ms at planner.rate_hz = {})",
                1000 / config.planner.rate_hz.max(1),
                config.planner.rate_hz
            );
        }
        Ok(cycles)
    };
    if !spec.contains('=') {
        return Ok(ChunkDelay::uniform(cycles(spec)?));
    }
    let mut delay = ChunkDelay::default();
    for part in spec.split(',') {
        match part.split_once('=').map(|(k, v)| (k.trim(), v)) {
            Some(("mppi", v)) => delay.mppi_cycles = cycles(v)?,
            Some(("policy", v)) => delay.policy_cycles = cycles(v)?,
            _ => bail!(
                "--chunk-delay-ms {spec}: {part:?} is not mppi=D or policy=D (valid: D or mppi=D1,policy=D2)"
            ),
        }
    }
    Ok(delay)
}

/// One method's results: the JSON of `ndap eval --json` for one method, and
/// an element of `runs` for several.
#[derive(Serialize, Deserialize)]
pub struct MethodRun {
    pub summary: EvalSummary,
    pub episodes: Vec<EpisodeResult>,
}

#[derive(Serialize)]
struct OneMethodJson<'a> {
    summary: &'a EvalSummary,
    command: &'a str,
    episodes: &'a [EpisodeResult],
}

#[derive(Serialize)]
struct MethodsJson<'a> {
    command: &'a str,
    runs: &'a [MethodRun],
}

static INTERRUPTED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_sigint(_: libc::c_int) {
    INTERRUPTED.store(true, Ordering::SeqCst);
}

/// Every method of `o`, one after the other on the same seeds, then the
/// combined table, the JSON and the figures.
pub fn eval(o: EvalOptions) -> Result<Vec<MethodRun>> {
    // A bad flag is refused before any planner is loaded.
    let chunk_delay = parse_chunk_delay(&o.config, o.chunk_delay_ms)?;
    let mut runs = Vec::new();
    for &method in &o.methods {
        if INTERRUPTED.load(Ordering::SeqCst) {
            break;
        }
        if o.methods.len() > 1 {
            eprintln!("== {}", method.name());
        }
        runs.push(eval_one(&o, method, chunk_delay)?);
    }
    let summaries: Vec<EvalSummary> = runs.iter().map(|r| r.summary.clone()).collect();
    print_summary(&summaries);
    let command = std::env::args().collect::<Vec<_>>().join(" ");
    if let Some(path) = o.json {
        let text = match runs.as_slice() {
            [one] => serde_json::to_string_pretty(&OneMethodJson {
                summary: &one.summary,
                command: &command,
                episodes: &one.episodes,
            })?,
            _ => serde_json::to_string_pretty(&MethodsJson {
                command: &command,
                runs: &runs,
            })?,
        };
        std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    if let Some(dir) = o.plot_dir {
        let region = load_region(&WeightsFile::policy(&o.config)).ok();
        write_figures(&runs, region.as_ref(), o.config.task.name.name(), dir)?;
    }
    Ok(runs)
}

/// `success_by_method.svg` and one `initial_poses_<label>.svg` per run.
pub fn write_figures(
    runs: &[MethodRun],
    region: Option<&ndap_models::region::SupportRegion>,
    task: &str,
    dir: &Path,
) -> Result<()> {
    crate::plots::ensure_dir(dir)?;
    let summaries: Vec<EvalSummary> = runs.iter().map(|r| r.summary.clone()).collect();
    let path = dir.join("success_by_method.svg");
    let n = summaries.iter().map(|s| s.episodes).max().unwrap_or(0);
    crate::plots::success_by_method(
        &summaries,
        &format!("{task}: success by method ({n} episodes)"),
        &path,
    )?;
    println!("wrote {}", path.display());
    for r in runs {
        let path = dir.join(format!("initial_poses_{}.svg", slug(&r.summary.label)));
        let s = &r.summary;
        crate::plots::initial_pose_map(
            &r.episodes,
            region,
            &format!(
                "{}: success {:.2} over {} episodes",
                s.label, s.success_rate, s.episodes
            ),
            &path,
        )?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

/// A label as a file-name part: ASCII letters and digits, the rest `_`.
fn slug(label: &str) -> String {
    label
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect()
}

fn eval_one(o: &EvalOptions, method: PlannerMethod, chunk_delay: ChunkDelay) -> Result<MethodRun> {
    let mut config = o.config.clone();
    config.planner.method = method;
    let support = o.region == "support";
    if !support {
        config.task = parse_region(o.region, &config)?;
    }
    if let Some(t) = o.seconds {
        if !(1.0..=600.0).contains(&t) {
            bail!("--seconds {t}: must be in 1..=600");
        }
        config.task.max_seconds = t;
    }
    let region = if o.watch_region {
        Some(load_region(&WeightsFile::policy(&config))?)
    } else {
        None
    };
    // The oracle replaces MPPI's model (method mppi) or the model the
    // policy's chunk selector rolls out on (`planner.policy_candidates` >
    // 1); NDAP's MPPI keeps the learned model.
    let oracle_selects = o.oracle && method != PlannerMethod::Mppi;
    if oracle_selects && config.planner.policy_candidates < 2 {
        bail!(
            "--dynamics oracle: with --method mppi, or with planner.policy_candidates > 1 (the policy's chunk selector); NDAP's MPPI plans on the learned model"
        );
    }
    if o.stop_in_region && region.is_none() {
        bail!("--stop-in-region needs --watch-region (the region to stop in)");
    }
    if let Some(p) = &o.perturb {
        p.check(&config)?;
    }
    // Load once up front: a bad file fails before any episode runs.
    let sampler = o.sampler.as_ref();
    let physics = ndap_tools::oracle::oracle_physics(&config);
    let oracle_select = |n: usize| -> Box<dyn BatchDynamics> {
        Box::new(ndap_tools::oracle::OracleDynamics::new(&physics, n))
    };
    let make = || -> Result<Box<dyn Planner>> {
        Ok(if o.oracle && !oracle_selects {
            Box::new(ndap_tools::oracle::oracle_mppi(&config)?)
        } else {
            load_planner_on(
                &config,
                sampler,
                oracle_selects.then_some(&oracle_select as _),
            )?
        })
    };
    make().context("cannot load the planner")?;
    if !o.oracle || oracle_selects {
        report_mppi_budget(&config);
    }
    let (episodes, support_draws) = if support {
        let r = load_region(&WeightsFile::policy(&config))
            .context("--region support draws from the policy's support region")?;
        let (e, rejected) = support_initial_states(&config.task, &r, o.seed, o.episodes)?;
        eprintln!(
            "  --region support: {} starts drawn uniformly from R (hull of {} demo starts + {} mm), \
             {rejected} draws rejected",
            e.len(),
            r.len(),
            r.margin_mm
        );
        (
            e,
            Some(SupportDraws {
                accepted: o.episodes,
                rejected,
            }),
        )
    } else {
        (initial_states(&config.task, o.seed, o.episodes), None)
    };
    let label = match &o.label {
        Some(l) if o.methods.len() > 1 => format!("{l} {}", method.name()),
        Some(l) => l.clone(),
        None => method.name().into(),
    };
    let prefix = format!("{}-", slug(&label));
    if let Some(dir) = o.record_mcap {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("--record-mcap: cannot create {}", dir.display()))?;
    }
    let mcap = o.record_mcap.map(|dir| McapEpisodes {
        dir,
        prefix: &prefix,
    });
    // SAFETY: the handler only stores to an atomic.
    unsafe { libc::signal(libc::SIGINT, on_sigint as *const () as libc::sighandler_t) };
    let results = run_parallel(
        &EpisodeBatch {
            config: &config,
            episodes: &episodes,
            threads: o.threads,
            record: false,
            region: region.as_ref(),
            stop_in_region: o.stop_in_region,
            perturb: o.perturb.as_ref(),
            mcap,
            chunk_delay,
        },
        || make().expect("loaded once already"),
        &|_, r: &EpisodeResult| {
            eprintln!(
                "  seed {:>5}: {} max coverage {:.3}{}{}{}",
                r.seed,
                if r.success { "success" } else { "failure" },
                r.max_coverage,
                r.time_to_success_s
                    .map(|t| format!(" in {t:.1} s"))
                    .unwrap_or_default(),
                match r.entered_region_s {
                    Some(t) => format!(", entered R at {t:.1} s"),
                    None if r.inside_region_at_end.is_some() => ", never in R".into(),
                    None => String::new(),
                },
                r.mcap
                    .as_ref()
                    .map(|p| format!(", recorded in {p}"))
                    .unwrap_or_default()
            )
        },
        &INTERRUPTED,
    )?;
    let done: Vec<&EpisodeResult> = results.iter().flatten().collect();
    if done.is_empty() {
        bail!("no episode finished");
    }
    if let Some(dir) = o.record_mcap {
        let sizes: Vec<u64> = done
            .iter()
            .filter_map(|r| std::fs::metadata(r.mcap.as_ref()?).ok())
            .map(|m| m.len())
            .collect();
        eprintln!(
            "  --record-mcap: {} MCAP files in {}, {:.1} MB in all, the largest {:.1} MB",
            sizes.len(),
            dir.display(),
            sizes.iter().sum::<u64>() as f64 / 1e6,
            sizes.iter().max().copied().unwrap_or(0) as f64 / 1e6
        );
    }
    let n = done.len() as f64;
    let successes: Vec<f64> = done.iter().filter_map(|r| r.time_to_success_s).collect();
    let mut weights = match method {
        PlannerMethod::Dp => config.planner.policy_weights.clone(),
        PlannerMethod::Mppi if o.oracle => "oracle (the simulator's physics)".into(),
        PlannerMethod::Mppi => config.planner.dynamics_weights.clone(),
        PlannerMethod::Ndap => format!(
            "{} + {}",
            config.planner.policy_weights, config.planner.dynamics_weights
        ),
    };
    if method != PlannerMethod::Mppi && config.planner.policy_candidates > 1 {
        let on = if o.oracle {
            "oracle (the simulator's physics)"
        } else {
            &config.planner.select_dynamics_weights
        };
        weights += &format!(
            "; {} candidates chosen on {on}",
            config.planner.policy_candidates
        );
    }
    let summary = EvalSummary {
        label,
        method: method.name().into(),
        task: config.task.name.name().into(),
        weights,
        reset: if support {
            "support".into()
        } else {
            describe_reset(&config.task)
        },
        support_draws,
        episodes: done.len(),
        success_rate: done.iter().filter(|r| r.success).count() as f64 / n,
        mean_max_coverage: done.iter().map(|r| r.max_coverage).sum::<f64>() / n,
        dp_score: dp_score(done.iter().map(|r| r.max_coverage)),
        mean_time_to_success_s: (!successes.is_empty())
            .then(|| successes.iter().sum::<f64>() / successes.len() as f64),
        planner_errors: done.iter().map(|r| r.planner_errors).sum(),
        reflex_stops: done.iter().filter(|r| r.reflex_stop).count(),
        entered_region_rate: region
            .as_ref()
            .map(|_| done.iter().filter(|r| r.entered_region_s.is_some()).count() as f64 / n),
        inside_region_at_end_rate: region.as_ref().map(|_| {
            done.iter()
                .filter(|r| r.inside_region_at_end == Some(true))
                .count() as f64
                / n
        }),
        mean_time_to_region_s: {
            let t: Vec<f64> = done.iter().filter_map(|r| r.entered_region_s).collect();
            (!t.is_empty()).then(|| t.iter().sum::<f64>() / t.len() as f64)
        },
        seconds_per_episode: config.task.max_seconds,
        interrupted: INTERRUPTED.load(Ordering::SeqCst),
        perturb: o.perturb.as_ref().map(|p| p.to_string()),
        buckets: o
            .perturb
            .as_ref()
            .map(|p| p.bucket_table(&outcomes(&done)))
            .unwrap_or_default(),
        planner_times: Some(PlannerTimesSummary::of(&done.iter().fold(
            PlannerTimes::default(),
            |mut all, r| {
                all.merge(&r.planner_times);
                all
            },
        ))),
    };
    Ok(MethodRun {
        summary,
        episodes: done.into_iter().cloned().collect(),
    })
}

/// Prints whether the configured MPPI would fit ndapd's planner period on
/// this machine. Lockstep evaluation is not timed, so a setting that does
/// not fit still runs, with a warning: ndapd refuses it at start-up.
fn report_mppi_budget(config: &Config) {
    match ndap_daemon::planning::check_mppi_budget(config) {
        Ok(Some(b)) => eprintln!(
            "mppi: {} sample-steps per replan, fastest replan {:.1} ms ({:.0} % of the {:.0} ms period, {:.0} sample-steps/s)",
            b.sample_steps,
            b.replan_s * 1e3,
            b.load() * 100.0,
            b.period_s * 1e3,
            b.sample_steps_per_s
        ),
        Ok(None) => {}
        Err(e) => eprintln!(
            "warning: {e}
  (lockstep evaluation is not timed, so it runs anyway; ndapd refuses this setting)"
        ),
    }
}

/// The drawn physics and results of the perturbed episodes of `done`.
fn outcomes<'a>(done: &[&'a EpisodeResult]) -> Vec<EpisodeOutcome<'a>> {
    done.iter()
        .filter_map(|r| {
            Some(EpisodeOutcome {
                physics: r.physics.as_ref()?,
                success: r.success,
                max_coverage: r.max_coverage,
            })
        })
        .collect()
}

/// `ndap plot`: the figures of `ndap eval --plot` from saved JSON files.
pub fn plot_files(files: &[std::path::PathBuf], policy: Option<&str>, dir: &Path) -> Result<()> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum EvalFile {
        Several { runs: Vec<MethodRun> },
        One(Box<MethodRun>),
    }
    let mut runs = Vec::new();
    for f in files {
        let bytes = std::fs::read(f).with_context(|| format!("cannot read {}", f.display()))?;
        match serde_json::from_slice::<EvalFile>(&bytes) {
            Ok(EvalFile::Several { runs: r }) => runs.extend(r),
            Ok(EvalFile::One(r)) => runs.push(*r),
            Err(e) => bail!(
                "{}: not an `ndap eval --json` file ({e}); expected `summary` and `episodes`, or `runs`",
                f.display()
            ),
        }
    }
    let region = policy
        .map(|p| load_region(&WeightsFile::cli(Model::Policy, "--policy", p)))
        .transpose()
        .context("--policy")?;
    let task = runs
        .first()
        .map(|r| r.summary.task.clone())
        .filter(|t| !t.is_empty())
        .unwrap_or_else(|| "push-t".into());
    write_figures(&runs, region.as_ref(), &task, dir)
}

/// Diffusion Policy's Push-T score of episodes with these max coverages:
/// the mean of min(1, coverage / 0.95) (0 for no episodes).
pub fn dp_score(max_coverages: impl Iterator<Item = f64>) -> f64 {
    let (mut sum, mut n) = (0.0, 0);
    for c in max_coverages {
        sum += (c / SUCCESS_COVERAGE).min(1.0);
        n += 1;
    }
    if n == 0 { 0.0 } else { sum / f64::from(n) }
}

pub fn print_summary(rows: &[EvalSummary]) {
    println!(
        "\n{:<24} {:<6} {:>8} {:>9} {:>13} {:>9} {:>10}  reset",
        "label", "method", "episodes", "success", "mean max cov", "DP score", "t success"
    );
    for s in rows {
        println!(
            "{:<24} {:<6} {:>8} {:>9.3} {:>13.3} {:>9.3} {:>10}  {}{}",
            s.label,
            s.method,
            s.episodes,
            s.success_rate,
            s.mean_max_coverage,
            s.dp_score,
            s.mean_time_to_success_s
                .map(|t| format!("{t:.1} s"))
                .unwrap_or_else(|| "-".into()),
            s.reset,
            if s.interrupted { " (interrupted)" } else { "" }
        );
        if let Some(spec) = &s.perturb {
            println!("{:<24} perturbed: {spec}", "");
            println!(
                "{:<24} {:>10} {:<14} {:>8} {:>9} {:>13}",
                "", "knob", "bucket", "episodes", "success", "mean max cov"
            );
        }
        for b in &s.buckets {
            println!(
                "{:<24} {:>10} {:<14} {:>8} {:>9.3} {:>13.3}",
                "", b.key, b.bucket, b.episodes, b.success_rate, b.mean_max_coverage
            );
        }
        if let Some(entered) = s.entered_region_rate {
            println!(
                "{:<24} reach R within {:.0} s: {:.3} (inside at the end {:.3}, mean time {})",
                "",
                s.seconds_per_episode,
                entered,
                s.inside_region_at_end_rate.unwrap_or(0.0),
                s.mean_time_to_region_s
                    .map_or("-".into(), |t| format!("{t:.1} s"))
            );
        }
        if let Some(t) = &s.planner_times {
            print_planner_times(t);
        }
    }
}

/// The rig's planner step times, as ndapd's `planner latency` and
/// `planner CPU time` rows report its own (this machine, not fixed by the
/// seeds).
fn print_planner_times(t: &PlannerTimesSummary) {
    let rows = [
        ("wall time", t.wall),
        ("CPU time", t.cpu),
        ("CPU time, MPPI's steps", t.cpu_mppi),
        ("CPU time, the policy's", t.cpu_policy),
    ];
    for (name, times) in rows {
        if let Some(x) = times {
            println!(
                "{:<24} planner step {name:<23} {:>6} steps  p50 {:>7.2}  p99 {:>7.2}  p99.9 {:>7.2}  max {:>7.2} ms",
                "", x.steps, x.p50_ms, x.p99_ms, x.p999_ms, x.max_ms
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{ChunkDelay, dp_score, parse_chunk_delay};
    use ndap_config::Config;

    #[test]
    fn a_chunk_delay_is_one_for_all_or_one_per_mode() {
        // The shipped config: 1 kHz servo, 10 Hz planner (100 cycles).
        let c = Config::shipped_default();
        assert_eq!(
            parse_chunk_delay(&c, "13").unwrap(),
            ChunkDelay::uniform(13)
        );
        let per_mode = parse_chunk_delay(&c, "mppi=13, policy=1").unwrap();
        assert_eq!((per_mode.mppi_cycles, per_mode.policy_cycles), (13, 1));
        // A mode not named is not delayed.
        assert_eq!(parse_chunk_delay(&c, "mppi=20").unwrap().policy_cycles, 0);
        let err = |spec: &str| parse_chunk_delay(&c, spec).unwrap_err().to_string();
        assert!(err("mppi=100").contains("shorter than one planner period"));
        assert!(err("dp=3").contains("\"dp=3\" is not mppi=D or policy=D"));
        assert!(err("mppi=x").contains("not a whole number of ms"));
    }

    #[test]
    fn the_dp_score_caps_each_episode_at_the_success_coverage() {
        // 0.95 and above count 1; 0.475 counts a half; the mean of the three.
        let s = dp_score([0.99, 0.95, 0.475].into_iter());
        assert!((s - 2.5 / 3.0).abs() < 1e-12, "{s}");
        assert_eq!(dp_score(std::iter::empty()), 0.0);
    }
}
