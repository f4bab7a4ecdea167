//! `ndap demo`: ndap-sim (realtime) and ndapd as separate processes over
//! iceoryx2, with the shipped config and weights, running NDAP episodes
//! from seeded resets; a summary with the daemon's own loop timing at the
//! end. Exit status: 0 when every episode ran without a fault and both
//! processes stopped cleanly (whatever the success rate: it is reported,
//! not judged), 1 otherwise.

use anyhow::{Result, bail};
use clap::Args;
use ndap_daemon::status_text;
use serde_json::json;
use std::path::PathBuf;

use crate::live::{self, EpisodeEnd, EpisodeStats, LiveRig, PlannerChoice};

#[derive(Args, Debug)]
pub struct DemoArgs {
    #[command(flatten)]
    pub planner: PlannerChoice,
    /// Number of episodes.
    #[arg(long, default_value_t = 5)]
    pub episodes: usize,
    /// Seed of the first episode (the k-th uses SEED + k); default: a fresh
    /// one, printed so the run can be repeated.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Also write the episodes and the summary as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

pub fn run(args: DemoArgs) -> Result<()> {
    if args.episodes == 0 {
        bail!("--episodes 0: run at least one episode");
    }
    let mut config = crate::load_config(args.planner.config.as_deref())?;
    live::configure(&mut config, &args.planner)?;
    let seed = args.seed.unwrap_or_else(live::fresh_seed);
    println!(
        "ndap demo: method {} on {}, {} arm, servo {} Hz, planner {} Hz; {} episodes of at most {:.0} s from seed {seed}",
        config.planner.method.name(),
        config.task.name.name(),
        config.robot.profile.name(),
        config.servo_loop.rate_hz,
        config.planner.rate_hz,
        args.episodes,
        config.task.max_seconds,
    );
    println!("  (repeat with --seed {seed}; Ctrl-C stops both processes cleanly)");
    let mut rig = LiveRig::start(config)?;
    let mut episodes = Vec::new();
    let mut failure = None;
    for k in 0..args.episodes {
        let label = format!("episode {}/{}", k + 1, args.episodes);
        match rig.run_episode(&label, seed + k as u64, &mut |_| true) {
            Ok(e) => {
                let stop = e.end == EpisodeEnd::Interrupted;
                episodes.push(e);
                if stop {
                    break;
                }
            }
            Err(e) => {
                failure = Some(e);
                break;
            }
        }
    }
    let status = rig.status().ok();
    let faults: Vec<String> = rig.faults().iter().map(|f| f.what.clone()).collect();
    let instance = rig.instance.clone();
    let shutdown = rig.shutdown();
    let stats = EpisodeStats::of(&episodes);

    println!();
    println!("summary: {}", stats.line());
    println!(
        "faults: {}{}",
        faults.len(),
        if faults.is_empty() {
            String::new()
        } else {
            format!(" ({})", faults.join("; "))
        }
    );
    match &status {
        Some(s) => println!(
            "loop timing (ndapctl stats at the end):\n{}",
            status_text::stats_text(&instance, s)
        ),
        None => println!("loop timing: the daemon did not answer a final status"),
    }
    println!(
        "stopped: ndapd {}, ndap-sim {}{}",
        shutdown.daemon,
        shutdown.sim,
        if shutdown.removed_nodes > 0 {
            format!("; removed {} stale iceoryx2 nodes", shutdown.removed_nodes)
        } else {
            String::new()
        }
    );
    if let Some(path) = &args.json {
        let doc = json!({
            "method": args.planner.method,
            "task": args.planner.task,
            "seed": seed,
            "summary": stats,
            "faults": faults,
            "episodes": episodes,
            "timing": status.as_ref().map(status_text::stats_json),
            "clean_shutdown": shutdown.clean(),
        });
        std::fs::write(path, serde_json::to_string_pretty(&doc)? + "\n")?;
    }
    if let Some(e) = failure {
        return Err(e.context("the demo stopped early"));
    }
    if ndap_rt::signals::terminate_requested() {
        bail!("interrupted after {} episodes", stats.episodes);
    }
    if !faults.is_empty() {
        bail!("{} unexpected fault(s) during the demo", faults.len());
    }
    if !shutdown.clean() {
        bail!(
            "the processes did not stop cleanly: ndapd {}, ndap-sim {}",
            shutdown.daemon,
            shutdown.sim
        );
    }
    Ok(())
}
