//! `ndap collect demos|practice|interactions`: episodes on the in-process
//! lockstep rig (the real controller and simulator core), written as a
//! `TrajectorySet`.

use anyhow::{Context, Result, bail};
use ndap_config::perturb::PerturbSpec;
use ndap_config::{Config, ResetDistribution};
use ndap_models::data::{SetMeta, TrajectorySet};
use ndap_models::practice::final_policy_segment;
use ndap_tools::lockstep::{EpisodeBatch, EpisodeResult, run_parallel};
use std::path::Path;
use std::sync::atomic::AtomicBool;

use crate::planners::ExpertPlanner;
use crate::starts::{describe_reset, initial_states, parse_region, support_initial_states};

/// `--task`: see [`Config::select_task`]; an unknown name lists the valid ones.
pub fn select_task(task: &str, config: &mut Config) -> Result<()> {
    config
        .select_task(task)
        .map_err(|e| anyhow::anyhow!("--task {task:?}: {e}"))
}

pub struct DemoOptions<'a> {
    pub config: &'a Config,
    pub n: usize,
    pub region: &'a str,
    pub seed: u64,
    pub max_attempts: usize,
    /// DART noise on the expert's executed targets, mm (0: none).
    pub dart_noise_mm: f64,
    /// The expert plans afresh every decision (no hidden push plan).
    pub expert_replan: bool,
    pub threads: usize,
    pub out: &'a Path,
    pub command: String,
    /// Domain randomisation: each demonstration's physics drawn from these.
    pub perturb: Option<&'a PerturbSpec>,
}

/// Attempts expert episodes until `n` succeed; keeps the successful ones.
pub fn demos(o: &DemoOptions) -> Result<TrajectorySet> {
    if let Some(p) = o.perturb {
        p.check(o.config)?;
    }
    let task = parse_region(o.region, o.config)?;
    let mut config = o.config.clone();
    config.task = task.clone();
    let stop = AtomicBool::new(false);
    let mut kept: Vec<EpisodeResult> = Vec::new();
    let mut attempted = 0usize;
    let mut next_seed = o.seed;
    let started = std::time::Instant::now();
    while kept.len() < o.n && attempted < o.max_attempts {
        // Run a batch of the expected size; the last batch may overshoot.
        let want = (o.n - kept.len()).min(o.max_attempts - attempted);
        let batch = initial_states(&task, next_seed, want);
        next_seed += want as u64;
        attempted += want;
        let results = run_parallel(
            &EpisodeBatch {
                perturb: o.perturb,
                ..EpisodeBatch::recorded(&config, &batch, o.threads)
            },
            || {
                Box::new(
                    ExpertPlanner::with_dart(&config, o.dart_noise_mm, o.expert_replan)
                        .expect("noise level validated by the caller"),
                )
            },
            &|i, r: &EpisodeResult| {
                eprintln!(
                    "  demo seed {:>5}: {} max coverage {:.3}{}",
                    batch[i].0,
                    if r.success { "success" } else { "failure" },
                    r.max_coverage,
                    r.time_to_success_s
                        .map(|t| format!(" in {t:.1} s"))
                        .unwrap_or_default()
                )
            },
            &stop,
        )?;
        for r in results.into_iter().flatten() {
            if r.reflex_stop {
                bail!(
                    "seed {}: the arm reflex-stopped during a demonstration",
                    r.seed
                );
            }
            if r.success && kept.len() < o.n {
                kept.push(r);
            }
        }
    }
    let successes = kept.len();
    let set = TrajectorySet {
        meta: SetMeta {
            kind: "demos".into(),
            task: config.task.name.name().into(),
            reset: describe_reset(&task),
            seed: o.seed,
            planner_rate_hz: config.planner.rate_hz,
            profile: config.robot.profile.name().into(),
            collector_success_rate: successes as f64 / attempted.max(1) as f64,
            attempted_episodes: attempted as u32,
            command: o.command.clone(),
            dart_noise_mm: o.dart_noise_mm,
        },
        episodes: kept.into_iter().filter_map(|r| r.trajectory).collect(),
    };
    println!(
        "expert: {successes} successes in {attempted} attempts (success rate {:.3}), {:.1} s",
        set.meta.collector_success_rate,
        started.elapsed().as_secs_f64()
    );
    if successes < o.n {
        bail!(
            "only {successes} of {} demonstrations succeeded within {} attempts; raise --max-attempts",
            o.n,
            o.max_attempts
        );
    }
    set.save(o.out)?;
    println!(
        "wrote {} ({} demos, {} steps)",
        o.out.display(),
        set.episodes.len(),
        set.total_actions()
    );
    Ok(set)
}

/// Where practice episodes start, and what of them is kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PracticeFrom {
    /// The policy alone from starts uniform in its support region; whole
    /// finished episodes are kept.
    Support,
    /// NDAP from the task's reset distribution (MPPI into R, then the
    /// policy); of each finished episode, the policy's stretch from the
    /// last hand-over on is kept (`ndap_models::practice::final_policy_segment`).
    Handover,
}

/// A kept hand-over stretch has at least this many planner steps (one
/// observation horizon and one executed chunk, 0.8 s at 10 Hz).
const MIN_HANDOVER_ACTIONS: usize = 8;

pub struct PracticeOptions<'a> {
    /// The policy practises as `planner.policy_weights` names it, on this
    /// config's task and success test.
    pub config: &'a Config,
    pub from: PracticeFrom,
    /// Episodes attempted, each from its own seeded start.
    pub episodes: usize,
    pub seed: u64,
    pub threads: usize,
    pub out: &'a Path,
    pub command: String,
    /// Domain randomisation: each episode's physics drawn from these (the
    /// command line in the file's metadata records the spec).
    pub perturb: Option<&'a PerturbSpec>,
}

/// Practice episodes for seeds `seed..seed + episodes`, started and kept
/// as [`PracticeFrom`] says (`models/src/practice.rs`). Use seeds apart from the evaluation's, so no
/// evaluation start is a practice start.
pub fn practice(o: &PracticeOptions) -> Result<TrajectorySet> {
    if let Some(p) = o.perturb {
        p.check(o.config)?;
    }
    let mut config = o.config.clone();
    config.planner.method = match o.from {
        PracticeFrom::Support => ndap_config::PlannerMethod::Dp,
        PracticeFrom::Handover => ndap_config::PlannerMethod::Ndap,
    };
    let file = ndap_daemon::planning::WeightsFile::policy(&config);
    let region = ndap_daemon::planning::load_region(&file)
        .context("practice starts are drawn from the policy's support region")?;
    let load = || ndap_daemon::planning::load_planner_on(&config, None, None);
    load().context("cannot load the planner")?;
    let (starts, reset) = match o.from {
        PracticeFrom::Support => (
            support_initial_states(&config.task, &region, o.seed, o.episodes)?.0,
            format!(
                "support region of {} ({} starts)",
                file.resolved.display(),
                region.len()
            ),
        ),
        PracticeFrom::Handover => (
            initial_states(&config.task, o.seed, o.episodes),
            format!(
                "NDAP hand-overs from {}; the policy's final stretch",
                describe_reset(&config.task)
            ),
        ),
    };
    let stop = AtomicBool::new(false);
    let started = std::time::Instant::now();
    let results = run_parallel(
        &EpisodeBatch {
            perturb: o.perturb,
            ..EpisodeBatch::recorded(&config, &starts, o.threads)
        },
        || load().expect("loaded once already"),
        &|i, r: &EpisodeResult| {
            eprintln!(
                "  practice seed {:>6}: {} max coverage {:.3}",
                starts[i].0,
                if r.success { "success" } else { "failure" },
                r.max_coverage
            )
        },
        &stop,
    )?;
    let attempted = results.len();
    let finished = results
        .into_iter()
        .flatten()
        .filter(|r| r.success && !r.reflex_stop);
    let kept: Vec<_> = match o.from {
        PracticeFrom::Support => finished.filter_map(|r| r.trajectory).collect(),
        PracticeFrom::Handover => finished
            .filter_map(|r| {
                let t = r.trajectory.as_ref()?;
                final_policy_segment(t, &r.trajectory_modes, MIN_HANDOVER_ACTIONS)
            })
            .collect(),
    };
    let set = TrajectorySet {
        meta: SetMeta {
            kind: ndap_models::practice::PRACTICE_KIND.into(),
            task: config.task.name.name().into(),
            reset,
            seed: o.seed,
            planner_rate_hz: config.planner.rate_hz,
            profile: config.robot.profile.name().into(),
            collector_success_rate: kept.len() as f64 / attempted.max(1) as f64,
            attempted_episodes: attempted as u32,
            command: o.command.clone(),
            dart_noise_mm: 0.0,
        },
        episodes: kept,
    };
    println!(
        "practice: {} of {attempted} episodes finished (success rate {:.3}), {:.1} s",
        set.episodes.len(),
        set.meta.collector_success_rate,
        started.elapsed().as_secs_f64()
    );
    if set.episodes.is_empty() {
        bail!("the policy finished none of its {attempted} practice episodes; nothing to keep");
    }
    set.save(o.out)?;
    println!(
        "wrote {} ({} episodes, {} steps)",
        o.out.display(),
        set.episodes.len(),
        set.total_actions()
    );
    Ok(set)
}

/// Who pushes in `ndap collect interactions`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum InteractionAgent {
    /// Task-agnostic random pushes (`ndap_models::interaction::RandomPusher`).
    Random,
    /// The configured planner itself (`planner.method` of the config, e.g.
    /// NDAP with its policy): the robot's own experience, where the policy's
    /// chunk selector has to rank pushes (docs/results.md, "A chunk
    /// selector's own dynamics model"). Every episode is kept, failures too;
    /// no expert is involved.
    Planner,
}

pub struct InteractionOptions<'a> {
    pub config: &'a Config,
    pub agent: InteractionAgent,
    pub episodes: usize,
    pub seconds: f64,
    pub seed: u64,
    pub threads: usize,
    pub out: &'a Path,
    pub command: String,
    /// Domain randomisation: each episode's physics drawn from these.
    pub perturb: Option<&'a PerturbSpec>,
}

/// Episodes of `agent` from the full reset distribution, every one kept.
pub fn interactions(o: InteractionOptions) -> Result<TrajectorySet> {
    let InteractionOptions {
        config,
        agent,
        episodes,
        seconds,
        seed,
        threads,
        out,
        command,
        perturb,
    } = o;
    if let Some(p) = perturb {
        p.check(config)?;
    }
    let mut config = config.clone();
    config.task.reset = ResetDistribution::Reference;
    config.task.max_seconds = seconds;
    // Never stop an interaction episode early on "success": the data
    // should cover the goal pose too.
    config.task.success_coverage = 1.0;
    let batch = initial_states(&config.task, seed, episodes);
    let load = || ndap_daemon::planning::load_planner_on(&config, None, None);
    if agent == InteractionAgent::Planner {
        load().context("--agent planner: cannot load the configured planner")?;
    }
    let stop = AtomicBool::new(false);
    let started = std::time::Instant::now();
    let results = run_parallel(
        &EpisodeBatch {
            perturb,
            ..EpisodeBatch::recorded(&config, &batch, threads)
        },
        || match agent {
            InteractionAgent::Random => crate::planners::random_pusher(seed),
            InteractionAgent::Planner => load().expect("loaded once already"),
        },
        &|i, _r: &EpisodeResult| {
            if (i + 1) % 10 == 0 {
                eprintln!("  interactions: episode {} of {episodes}", i + 1);
            }
        },
        &stop,
    )?;
    let mut kept = Vec::with_capacity(episodes);
    for r in results.into_iter().flatten() {
        if r.reflex_stop {
            bail!(
                "seed {}: the arm reflex-stopped during random pushes",
                r.seed
            );
        }
        kept.extend(r.trajectory);
    }
    let reset = match agent {
        InteractionAgent::Random => describe_reset(&config.task),
        InteractionAgent::Planner => format!(
            "{}; pushed by planner.method = {}",
            describe_reset(&config.task),
            config.planner.method.name()
        ),
    };
    let set = TrajectorySet {
        meta: SetMeta {
            kind: "interactions".into(),
            task: config.task.name.name().into(),
            reset,
            seed,
            planner_rate_hz: config.planner.rate_hz,
            profile: config.robot.profile.name().into(),
            collector_success_rate: 0.0,
            attempted_episodes: episodes as u32,
            command,
            dart_noise_mm: 0.0,
        },
        episodes: kept,
    };
    set.save(out)?;
    println!(
        "wrote {} ({} episodes, {} steps) in {:.1} s",
        out.display(),
        set.episodes.len(),
        set.total_actions(),
        started.elapsed().as_secs_f64()
    );
    Ok(set)
}
