//! `ndap soak --minutes M`: the simulator, the daemon and NDAP episodes,
//! back to back for M minutes, as processes (the same episode driver as
//! `ndap demo`). It reports episodes, faults, overruns and the memory of
//! both processes, and fails on memory growth after warm-up or on any
//! unexpected fault that is ndap's own: with `--sched-trace`, each fault is
//! put on its cause from the scheduler trace (`trace_gaps::attribute`), and
//! the ones the kernel's tasks or the VM caused are reported beside the
//! verdict; without a trace every fault counts.
//!
//! CPUs: on a machine with two or more, and a config that places no
//! thread, the soak runs the two-CPU partition (`ndap_config::cpus`): the
//! servo thread and the simulator on one CPU, the planner, ndapd's control
//! thread and the soak itself on the other (`--no-cpu-partition` leaves
//! placement to the kernel).
//!
//! Memory: `VmRSS` of each process every `--sample-seconds`. After the
//! warm-up, a least-squares line through the samples gives the slope in
//! KiB/min. RSS moves in whole pages (4 KiB), so "zero growth" is defined
//! at that resolution: the fitted line may rise by less than one page over
//! the whole post-warm-up window (slope × window < 4 KiB). A process that
//! grew by a single page and kept it fails.

use anyhow::{Result, bail};
use clap::Args;
use ndap_daemon::status_text;
use serde::Serialize;
use serde_json::json;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use crate::live::{self, EpisodeEnd, EpisodeStats, LiveRig, PlannerChoice, SeenFault};
use crate::sched_trace::SchedTrace;
use crate::trace_gaps::{self, Attribution, Tally};
use std::collections::HashSet;

/// The resolution of RSS: one page.
const PAGE_KIB: f64 = 4.0;

#[derive(Args, Debug)]
pub struct SoakArgs {
    /// How long to run, minutes.
    #[arg(long)]
    pub minutes: f64,
    /// Warm-up excluded from the memory verdict, minutes (default: a sixth
    /// of the run, at most 5).
    #[arg(long)]
    pub warmup_minutes: Option<f64>,
    /// Memory sampling period, s.
    #[arg(long, default_value_t = 5.0)]
    pub sample_seconds: f64,
    #[command(flatten)]
    pub planner: PlannerChoice,
    /// Seed of the first episode (the k-th uses SEED + k); default: fresh.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Also write the report (and every sample and episode) as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Keep the kernel's scheduler trace (ftrace, root only) in a ring and
    /// save it into DIR at every unexpected fault, as `fault-K.trace`, and
    /// at the end, as `end.trace`: it shows what held a late thread off
    /// its CPU (`ndap trace-gaps`). See docs/reliability.md.
    #[arg(long, value_name = "DIR")]
    pub sched_trace: Option<PathBuf>,
    /// The trace's ring per CPU, KiB (32 MiB held about 100 s here).
    #[arg(long, default_value_t = 32768)]
    pub sched_trace_kib: u32,
    /// Leave CPU placement to the config and the kernel, instead of the
    /// two-CPU partition (see docs/operations.md, "CPU partitioning").
    #[arg(long)]
    pub no_cpu_partition: bool,
}

/// One RSS sample, KiB, at `t_min` minutes into the soak.
#[derive(Debug, Clone, Copy, Serialize)]
struct Sample {
    t_min: f64,
    daemon_kib: u64,
    sim_kib: u64,
}

/// The memory verdict for one process.
#[derive(Debug, Clone, Serialize)]
struct Growth {
    samples: usize,
    first_kib: u64,
    last_kib: u64,
    max_kib: u64,
    slope_kib_per_min: f64,
    /// slope × the post-warm-up window.
    fitted_growth_kib: f64,
    pass: bool,
}

/// The thread ids of processes `pids` now: the tasks that count as ndap's
/// own in a trace (a process that is gone has none).
fn thread_ids(pids: &[u32]) -> HashSet<u32> {
    pids.iter()
        .filter_map(|pid| std::fs::read_dir(format!("/proc/{pid}/task")).ok())
        .flatten()
        .filter_map(|e| e.ok()?.file_name().to_str()?.parse().ok())
        .collect()
}

/// Attributes the faults in `faults` past the ones `causes` already holds
/// ([`save_sched_trace`]) and appends their causes.
fn attribute_new_faults(
    trace: &mut Option<SchedTrace>,
    faults: &[SeenFault],
    causes: &mut Vec<Option<Attribution>>,
    ours: &HashSet<u32>,
) {
    let new = &faults[causes.len()..];
    let first = causes.len() + 1;
    causes.extend(save_sched_trace(trace, first, new, ours));
}

/// Saves the scheduler trace when `faults` (those since the last save)
/// happened, one file for them (the ring already holds the time around
/// them), and puts each on its cause; `ours` are the thread ids of ndap's
/// processes. Returns one attribution per fault, `None` where the trace
/// could not be saved or read: the trace is evidence, not the thing under
/// test, so the soak goes on (and counts such a fault as ndap's).
fn save_sched_trace(
    trace: &mut Option<SchedTrace>,
    first: usize,
    faults: &[SeenFault],
    ours: &HashSet<u32>,
) -> Vec<Option<Attribution>> {
    let none = || vec![None; faults.len()];
    let Some(t) = trace else { return none() };
    if faults.is_empty() {
        return Vec::new();
    }
    let last = first + faults.len() - 1;
    let path = match t.save(&format!("fault-{last}")) {
        Ok(path) => path,
        Err(e) => {
            eprintln!("  scheduler trace of fault {last} not saved: {e:#}");
            return none();
        }
    };
    println!("  scheduler trace of fault {last}: {}", path.display());
    let read = match trace_gaps::Trace::read(&path) {
        Ok(read) => read,
        Err(e) => {
            eprintln!("    (not analysed: {e:#})");
            return none();
        }
    };
    match trace_gaps::summary(&read, &["ndapd-servo", "ndap-sim"], 5.0) {
        Ok(lines) => lines.iter().for_each(|l| println!("    {l}")),
        Err(e) => eprintln!("    (no summary: {e:#})"),
    }
    faults
        .iter()
        .zip(first..)
        .map(|(f, k)| {
            let a = read.attribute(f.seen_mono_ns, f.suspects, ours);
            println!(
                "    fault {k} caused by {}: {}",
                a.culprit.label(),
                a.evidence
            );
            Some(a)
        })
        .collect()
}

/// Least-squares slope of `y` over `x`.
fn slope(points: &[(f64, f64)]) -> f64 {
    let n = points.len() as f64;
    if points.len() < 2 {
        return 0.0;
    }
    let mx = points.iter().map(|p| p.0).sum::<f64>() / n;
    let my = points.iter().map(|p| p.1).sum::<f64>() / n;
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    if sxx == 0.0 { 0.0 } else { sxy / sxx }
}

fn growth(samples: &[Sample], pick: fn(&Sample) -> u64) -> Option<Growth> {
    let (first, last) = (samples.first()?, samples.last()?);
    let points: Vec<(f64, f64)> = samples.iter().map(|s| (s.t_min, pick(s) as f64)).collect();
    let slope = slope(&points);
    let fitted = slope * (last.t_min - first.t_min);
    Some(Growth {
        samples: samples.len(),
        first_kib: pick(first),
        last_kib: pick(last),
        max_kib: samples.iter().map(pick).max().unwrap_or(0),
        slope_kib_per_min: slope,
        fitted_growth_kib: fitted,
        pass: samples.len() >= 2 && fitted < PAGE_KIB,
    })
}

fn growth_line(name: &str, g: &Option<Growth>) -> String {
    match g {
        Some(g) => format!(
            "{name:<8} RSS {} → {} KiB (max {}), slope {:+.3} KiB/min, fitted growth {:+.1} KiB over the window: {}",
            g.first_kib,
            g.last_kib,
            g.max_kib,
            g.slope_kib_per_min,
            g.fitted_growth_kib,
            if g.pass { "zero growth" } else { "GROWS" }
        ),
        None => format!("{name:<8} no samples after the warm-up"),
    }
}

pub fn run(args: SoakArgs) -> Result<()> {
    if !(args.minutes.is_finite() && args.minutes > 0.0) {
        bail!(
            "--minutes {}: must be a positive number of minutes",
            args.minutes
        );
    }
    let warmup = args
        .warmup_minutes
        .unwrap_or_else(|| (args.minutes / 6.0).min(5.0));
    if !(warmup.is_finite() && warmup >= 0.0 && warmup < args.minutes) {
        bail!(
            "--warmup-minutes {warmup}: must be at least 0 and less than --minutes {}",
            args.minutes
        );
    }
    if !(args.sample_seconds.is_finite() && args.sample_seconds >= 0.1) {
        bail!(
            "--sample-seconds {}: must be at least 0.1 s",
            args.sample_seconds
        );
    }
    let mut config = crate::load_config(args.planner.config.as_deref())?;
    live::configure(&mut config, &args.planner)?;
    let partition = if args.no_cpu_partition {
        None
    } else {
        config.partition_cpus(&ndap_rt::cpus::allowed().map_err(anyhow::Error::msg)?)
    };
    // A placement this machine cannot give refuses the soak: its results
    // would not be of the partition asked for.
    let misplaced = config.check_cpus(&ndap_rt::cpus::online());
    if !misplaced.is_empty() {
        return Err(ndap_config::ConfigError::Invalid {
            file: "the soak's config on this machine".into(),
            problems: misplaced,
        }
        .into());
    }
    if let Some(p) = &partition {
        // The soak's own polling and trace saving are not real time
        // either; its children start from this mask and place themselves.
        ndap_rt::cpus::pin("ndap soak", &p.control).map_err(anyhow::Error::msg)?;
    }
    let cpu_line = match (&partition, config.places_cpus()) {
        (Some(p), _) => format!(
            "CPUs: servo thread and ndap-sim on {}, planner on {}, control thread and the soak on {}",
            p.real_time,
            p.planner,
            ndap_config::cpus::list_text(&p.control)
        ),
        (None, true) => format!(
            "CPUs as the config places them: loop.cpu {:?}, planner.cpu {:?}, loop.control_cpus {:?}, sim.cpu {:?}",
            config.servo_loop.cpu,
            config.planner.cpu,
            config.servo_loop.control_cpus,
            config.sim.cpu
        ),
        (None, false) => "CPUs: placement left to the kernel".to_string(),
    };
    let seed = args.seed.unwrap_or_else(live::fresh_seed);
    println!(
        "ndap soak: {:.1} min (warm-up {:.1} min), method {} on {}, episodes of at most {:.0} s from seed {seed}; RSS every {} s",
        args.minutes,
        warmup,
        config.planner.method.name(),
        config.task.name.name(),
        config.task.max_seconds,
        args.sample_seconds
    );
    println!("{cpu_line}");
    // Armed before the processes start, so a refusal starts nothing.
    let mut sched_trace = args
        .sched_trace
        .as_deref()
        .map(|dir| SchedTrace::arm(dir, args.sched_trace_kib))
        .transpose()?;
    let mut rig = LiveRig::start(config)?;
    let first_status = rig.status()?;
    let (daemon_pid, sim_pid) = rig.pids();
    let ours = || thread_ids(&[daemon_pid, sim_pid, std::process::id()]);
    // One per fault, in order.
    let mut causes: Vec<Option<Attribution>> = Vec::new();
    let started = Instant::now();
    let end = started + Duration::from_secs_f64(args.minutes * 60.0);
    let period = Duration::from_secs_f64(args.sample_seconds);
    let mut samples: Vec<Sample> = Vec::new();
    let mut next_sample = started;
    let mut sample = |rig: &mut LiveRig| {
        let now = Instant::now();
        if now >= next_sample {
            if let (Some(d), Some(s)) = rig.rss_kib() {
                samples.push(Sample {
                    t_min: (now - started).as_secs_f64() / 60.0,
                    daemon_kib: d,
                    sim_kib: s,
                });
            }
            next_sample += period;
        }
        now < end
    };
    let mut episodes = Vec::new();
    let mut failure = None;
    let mut k = 0u64;
    while Instant::now() < end && !ndap_rt::signals::terminate_requested() {
        let label = format!(
            "soak {:>5.1}/{:.0} min  episode {}",
            started.elapsed().as_secs_f64() / 60.0,
            args.minutes,
            k + 1
        );
        let outcome = rig.run_episode(&label, seed + k, &mut sample);
        attribute_new_faults(&mut sched_trace, rig.faults(), &mut causes, &ours());
        match outcome {
            Ok(e) => episodes.push(e),
            Err(e) => {
                failure = Some(e);
                break;
            }
        }
        k += 1;
    }
    // Recover from a fault that ended the last episode, so it is counted.
    if failure.is_none()
        && let Err(e) = rig.settle_to_idle()
    {
        failure = Some(e);
    }
    attribute_new_faults(&mut sched_trace, rig.faults(), &mut causes, &ours());
    // The last minute or so of the run, faults or not: what the overruns
    // were (`ndap trace-gaps DIR/end.trace --min-ms 2`).
    if let Some(t) = &mut sched_trace {
        match t.save("end") {
            Ok(path) => println!("scheduler trace of the run's end: {}", path.display()),
            Err(e) => eprintln!("scheduler trace of the run's end not saved: {e:#}"),
        }
    }
    let last_status = rig.status().ok();
    let faults = rig.faults().to_vec();
    let instance = rig.instance.clone();
    let shutdown = rig.shutdown();
    let minutes_run = started.elapsed().as_secs_f64() / 60.0;

    let stats = EpisodeStats::of(&episodes);
    let cut = episodes
        .iter()
        .filter(|e| e.end == EpisodeEnd::Interrupted)
        .count();
    let after: Vec<Sample> = samples
        .iter()
        .copied()
        .filter(|s| s.t_min >= warmup)
        .collect();
    let daemon = growth(&after, |s| s.daemon_kib);
    let sim = growth(&after, |s| s.sim_kib);
    let delta = |f: fn(&ndap_rt::wire::StatusSnapshot) -> u64| {
        last_status
            .as_ref()
            .map(|s| f(s).saturating_sub(f(&first_status)))
    };
    let overruns = delta(|s| s.overruns);
    let missed = delta(|s| s.missed_cycles);
    let stale = delta(|s| s.stale_events);
    let rejected = delta(|s| s.rejected_states);
    let memory_ok = daemon.as_ref().is_some_and(|g| g.pass) && sim.as_ref().is_some_and(|g| g.pass);
    let tally = Tally::of(causes.iter().map(|c| c.as_ref().map(|a| &a.culprit)));
    let pass = failure.is_none() && tally.counted() == 0 && memory_ok && shutdown.clean();

    let opt = |v: Option<u64>| v.map_or("?".to_string(), |v| v.to_string());
    println!();
    println!(
        "soak: {minutes_run:.1} min, {} episodes ({} cut short at the end or by Ctrl-C)",
        stats.episodes, cut
    );
    println!("episodes: {}", stats.line());
    println!(
        "faults: {} unexpected{}",
        faults.len(),
        if faults.is_empty() {
            String::new()
        } else {
            let what: Vec<&str> = faults.iter().map(|f| f.what.as_str()).collect();
            format!(" ({})", what.join("; "))
        }
    );
    for (k, (f, c)) in faults.iter().zip(&causes).enumerate() {
        println!(
            "  fault {}: {} -- {}",
            k + 1,
            f.what,
            c.as_ref()
                .map_or("not traced (counted)".to_string(), |a| format!(
                    "{} ({})",
                    a.culprit.label(),
                    if a.culprit.counts() {
                        "counted"
                    } else {
                        "beside the verdict"
                    }
                ))
        );
    }
    println!(
        "fault causes: {}{}",
        tally.line(),
        if sched_trace.is_none() {
            " (no --sched-trace: every fault counts)"
        } else {
            ""
        }
    );
    println!(
        "daemon: {} overruns ({} cycles skipped), {} stale events, {} rejected states",
        opt(overruns),
        opt(missed),
        opt(stale),
        opt(rejected)
    );
    println!(
        "memory after {warmup:.1} min warm-up, {} samples (one page = 4 KiB):",
        after.len()
    );
    println!("  {}", growth_line("ndapd", &daemon));
    println!("  {}", growth_line("ndap-sim", &sim));
    if let Some(s) = &last_status {
        println!(
            "loop timing (ndapctl stats at the end):\n{}",
            status_text::stats_text(&instance, s)
        );
    }
    if let (Some(t), Some(dir)) = (&sched_trace, &args.sched_trace) {
        println!(
            "scheduler traces: {} saved in {}",
            t.saved_count(),
            dir.display()
        );
    }
    println!(
        "stopped: ndapd {}, ndap-sim {}",
        shutdown.daemon, shutdown.sim
    );
    println!(
        "soak: {} ({} faults counted: ndap's own or unexplained; {} beside them: the kernel's or the VM's)",
        if pass { "PASS" } else { "FAIL" },
        tally.counted(),
        tally.beside()
    );
    if let Some(path) = &args.json {
        let doc = json!({
            "minutes": minutes_run,
            "warmup_minutes": warmup,
            "sample_seconds": args.sample_seconds,
            "method": args.planner.method,
            "seed": seed,
            "episodes": stats,
            "episodes_cut_short": cut,
            "cpus": partition.as_ref().map(|p| json!({
                "real_time": p.real_time,
                "planner": p.planner,
                "control": p.control,
            })),
            "faults": faults,
            "fault_causes": causes,
            "fault_tally": tally,
            "counted_faults": tally.counted(),
            "overruns": overruns,
            "missed_cycles": missed,
            "stale_events": stale,
            "rejected_states": rejected,
            "rss": { "daemon": daemon, "sim": sim, "page_kib": PAGE_KIB },
            "timing": last_status.as_ref().map(status_text::stats_json),
            "clean_shutdown": shutdown.clean(),
            "error": failure.as_ref().map(|e| format!("{e:#}")),
            "pass": pass,
            "samples": samples,
            "episode_list": episodes,
        });
        std::fs::write(path, serde_json::to_string_pretty(&doc)? + "\n")?;
    }
    if let Some(e) = failure {
        return Err(e.context("the soak stopped early"));
    }
    if !pass {
        bail!(
            "soak failed: {} unexpected faults of ndap's (or of no cause the trace shows), {} beside them, memory {}",
            tally.counted(),
            tally.beside(),
            if memory_ok {
                "flat"
            } else {
                "grew (or was not sampled)"
            }
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn samples(kib: &[u64]) -> Vec<Sample> {
        kib.iter()
            .enumerate()
            .map(|(i, &k)| Sample {
                t_min: i as f64,
                daemon_kib: k,
                sim_kib: k,
            })
            .collect()
    }

    #[test]
    fn flat_memory_passes_and_a_kept_page_fails() {
        let g = growth(&samples(&[1000; 10]), |s| s.daemon_kib).unwrap();
        assert!(g.pass && g.slope_kib_per_min == 0.0);
        // One page allocated half-way and kept: growth, however small.
        let mut kib = vec![1000; 5];
        kib.extend([1004; 5]);
        let g = growth(&samples(&kib), |s| s.daemon_kib).unwrap();
        assert!(!g.pass, "{g:?}");
        // A page that comes and goes is not growth.
        let g = growth(&samples(&[1000, 1004, 1000, 1004, 1000, 1004, 1000]), |s| {
            s.daemon_kib
        })
        .unwrap();
        assert!(g.pass, "{g:?}");
    }

    #[test]
    fn slope_of_a_line() {
        let pts: Vec<(f64, f64)> = (0..5).map(|i| (i as f64, 3.0 * i as f64 + 7.0)).collect();
        assert!((slope(&pts) - 3.0).abs() < 1e-12);
    }
}
