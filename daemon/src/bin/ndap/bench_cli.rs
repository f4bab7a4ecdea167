//! `ndap bench …`: benchmarks that print distributions and ratios.

use crate::procs::sibling_binary;
use crate::{bench_models, load_config};
use anyhow::{Context, Result, bail};
use clap::Subcommand;
use std::path::PathBuf;

#[derive(Subcommand, Debug)]
pub enum BenchCmd {
    /// MPPI replan latency on one core, its GFLOP/s against the measured
    /// single-core peak, and the same rollout on candle.
    Mppi {
        /// Dynamics file (default: planner.dynamics_weights of the config).
        #[arg(long)]
        dynamics: Option<String>,
        #[arg(long, default_value_t = 200)]
        iters: usize,
        #[arg(long)]
        json: Option<PathBuf>,
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// The diffusion policy's chunk latency on one core, runtime vs candle.
    Inference {
        /// Policy file (default: planner.policy_weights of the config).
        #[arg(long)]
        policy: Option<String>,
        #[arg(long, default_value_t = 300)]
        iters: usize,
        #[arg(long)]
        json: Option<PathBuf>,
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// The servo loop's wake-up latency and cycle compute time, with
    /// cyclictest at the same rate and priority in the same run.
    Loop {
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        #[arg(long, default_value_t = 1000)]
        rate: u32,
        #[arg(long, default_value_t = 80)]
        priority: u8,
        /// Pin the servo thread (and cyclictest) to this CPU.
        #[arg(long)]
        cpu: Option<u32>,
        /// panda7 or gantry2.
        #[arg(long, default_value = "panda7")]
        profile: String,
        /// Write the report as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

pub fn run(cmd: BenchCmd) -> Result<()> {
    match cmd {
        BenchCmd::Mppi {
            dynamics,
            iters,
            json,
            config,
        } => load_config(config.as_deref()).and_then(|c| {
            let path = dynamics.unwrap_or_else(|| c.planner.dynamics_weights.clone());
            bench_models::mppi(&c, &path, iters.max(10), json.as_deref())
        }),
        BenchCmd::Inference {
            policy,
            iters,
            json,
            config,
        } => load_config(config.as_deref()).and_then(|c| {
            bench_models::inference(
                policy.as_deref().unwrap_or(&c.planner.policy_weights),
                iters.max(10),
                json.as_deref(),
            )
        }),
        BenchCmd::Loop {
            seconds,
            rate,
            priority,
            cpu,
            profile,
            json,
        } => bench_loop(seconds, rate, priority, cpu, &profile, json),
    }
}

fn bench_loop(
    seconds: f64,
    rate: u32,
    priority: u8,
    cpu: Option<u32>,
    profile: &str,
    json: Option<PathBuf>,
) -> Result<()> {
    let profile = match profile {
        "panda7" => ndap_config::RobotProfile::Panda7,
        "gantry2" => ndap_config::RobotProfile::Gantry2,
        other => bail!("--profile {other:?}: valid profiles are panda7, gantry2"),
    };
    if !(1..=99).contains(&priority) {
        bail!("--priority {priority}: must be in 1..=99");
    }
    let opts = ndap_daemon::bench::LoopBenchOptions {
        seconds,
        rate_hz: rate,
        priority,
        cpu,
        profile,
        sim_binary: sibling_binary("ndap-sim")?,
    };
    let report = ndap_daemon::bench::loop_bench(&opts)?;
    if let Some(path) = json {
        std::fs::write(&path, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("cannot write {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
