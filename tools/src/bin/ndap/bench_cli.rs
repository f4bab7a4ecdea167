//! `ndap bench …`: benchmarks that print distributions and ratios.

use crate::{bench_models, load_config};
use anyhow::{Context, Result, bail};
use clap::Subcommand;
use ndap_tools::child_process::sibling_binary;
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
        /// Then NDAP episodes on the lockstep rig, each planner step timed
        /// as ndapd times its own: the daemon's work on real states
        /// (0: none).
        #[arg(long, default_value_t = 0)]
        episodes: usize,
        #[arg(long)]
        json: Option<PathBuf>,
        /// Write the replan latency histogram here (SVG).
        #[arg(long)]
        plot: Option<PathBuf>,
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
        /// Write the planner-step latency histogram here (SVG).
        #[arg(long)]
        plot: Option<PathBuf>,
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Training throughput of the engine and of candle on the same U-Net:
    /// samples/s, GFLOP/s and the fraction of the single-core sgemm roof
    /// measured in the same run, per batch size and thread count.
    Train {
        /// U-Net channel widths per level.
        #[arg(long, value_delimiter = ',', default_value = "32,64,128")]
        down_dims: Vec<usize>,
        #[arg(long, value_delimiter = ',', default_value = "32,256")]
        batches: Vec<usize>,
        /// Engine thread counts (default: 1 and all cores).
        #[arg(long, value_delimiter = ',')]
        threads: Option<Vec<usize>>,
        /// Timed engine steps per setting (after one warm-up step).
        #[arg(long, default_value_t = 8)]
        engine_steps: usize,
        /// Timed candle steps per batch (candle is slow).
        #[arg(long, default_value_t = 2)]
        candle_steps: usize,
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Wake-up and end-to-end latency of the servo loop, side by side with
    /// cyclictest at the same rate, priority and CPU in the same run:
    /// the servo loop in-process (allocations, stage costs), then real
    /// ndapd and ndap-sim processes for each trigger.
    #[command(alias = "loop")]
    Latency(LatencyArgs),
}

#[derive(clap::Args, Debug)]
pub struct LatencyArgs {
    /// Length of each phase's measurement window, s (1..=600).
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Servo (and simulator, and cyclictest) rate, Hz (10..=10000).
    #[arg(long, default_value_t = 1000)]
    rate: u32,
    /// Trigger of the ndapd phase: clock or state (default: both, one
    /// after the other).
    #[arg(long, value_parser = ["clock", "state"])]
    trigger: Option<String>,
    /// Also load the other CPUs with a bounded stress-ng CPU + memory load.
    #[arg(long)]
    stress: bool,
    /// SCHED_FIFO priority of the servo thread and of cyclictest (1..=99).
    #[arg(long, default_value_t = 80)]
    priority: u8,
    /// CPU of the servo thread and cyclictest (default: the last CPU).
    #[arg(long)]
    cpu: Option<u32>,
    /// panda7 or gantry2.
    #[arg(long, default_value = "panda7")]
    profile: String,
    /// Skip the in-process servo phase (its allocation count and stages).
    #[arg(long)]
    no_servo_phase: bool,
    /// Write the report as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write the latency histograms here (SVG).
    #[arg(long)]
    plot: Option<PathBuf>,
}

pub fn run(cmd: BenchCmd) -> Result<()> {
    match cmd {
        BenchCmd::Mppi {
            dynamics,
            iters,
            episodes,
            json,
            plot,
            config,
        } => load_config(config.as_deref()).and_then(|c| {
            let path = match dynamics {
                Some(d) => ndap_config::cli_path(d).into(),
                None => c.resolve_path(&c.planner.dynamics_weights),
            };
            bench_models::mppi(
                &c,
                &path,
                iters.max(10),
                episodes,
                json.as_deref(),
                plot.as_deref(),
            )
        }),
        BenchCmd::Inference {
            policy,
            iters,
            json,
            plot,
            config,
        } => load_config(config.as_deref()).and_then(|c| {
            let path = match policy {
                Some(p) => ndap_config::cli_path(p).into(),
                None => c.resolve_path(&c.planner.policy_weights),
            };
            bench_models::inference(&path, iters.max(10), json.as_deref(), plot.as_deref())
        }),
        BenchCmd::Train {
            down_dims,
            batches,
            threads,
            engine_steps,
            candle_steps,
            json,
        } => bench_train(
            down_dims,
            batches,
            threads,
            engine_steps,
            candle_steps,
            json,
        ),
        BenchCmd::Latency(args) => bench_latency(args),
    }
}

fn bench_latency(a: LatencyArgs) -> Result<()> {
    let profile = match a.profile.as_str() {
        "panda7" => ndap_config::RobotProfile::Panda7,
        "gantry2" => ndap_config::RobotProfile::Gantry2,
        other => bail!("--profile {other:?}: valid profiles are panda7, gantry2"),
    };
    use ndap_config::Trigger;
    let triggers = match a.trigger.as_deref() {
        None => vec![Trigger::Clock, Trigger::State],
        Some("clock") => vec![Trigger::Clock],
        Some("state") => vec![Trigger::State],
        Some(other) => bail!("--trigger {other:?}: valid triggers are clock, state"),
    };
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get()) as u32;
    let opts = ndap_tools::bench::suite::LatencyOptions {
        seconds: a.seconds,
        rate_hz: a.rate,
        priority: a.priority,
        cpu: Some(a.cpu.unwrap_or(cpus - 1)),
        profile,
        triggers,
        stress: a.stress,
        servo_phase: !a.no_servo_phase,
        sim_binary: sibling_binary("ndap-sim")?,
        daemon_binary: sibling_binary("ndapd")?,
        plot: a.plot,
    };
    // Settings are checked before the JSON path is touched or anything starts.
    ndap_tools::bench::suite::validate(&opts)?;
    if let Some(p) = &a.json
        && let Some(dir) = p.parent()
        && !dir.as_os_str().is_empty()
        && !dir.is_dir()
    {
        bail!(
            "--json {}: directory {} does not exist",
            p.display(),
            dir.display()
        );
    }
    let report = ndap_tools::bench::suite::run(&opts)?;
    if let Some(path) = a.json {
        std::fs::write(&path, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("cannot write {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

fn bench_train(
    down_dims: Vec<usize>,
    batches: Vec<usize>,
    threads: Option<Vec<usize>>,
    engine_steps: usize,
    candle_steps: usize,
    json: Option<PathBuf>,
) -> Result<()> {
    use ndap_models::engine::bench::{TrainBenchOptions, bench_train};
    if batches.contains(&0) || engine_steps == 0 {
        bail!("--batches and --engine-steps must be at least 1");
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let threads = threads.unwrap_or_else(|| if cores > 1 { vec![1, cores] } else { vec![1] });
    if let Some(t) = threads.iter().find(|&&t| t == 0 || t > cores) {
        bail!("--threads {t}: must be in 1..={cores} (this machine's cores)");
    }
    let unet = ndap_models::nn::unet::UnetConfig {
        down_dims,
        ..ndap_models::nn::unet::UnetConfig::default()
    };
    let report = bench_train(&TrainBenchOptions {
        unet,
        batches: batches.clone(),
        threads,
        engine_steps,
        candle_steps,
        isa: ndap_models::kernels::Isa::detect(),
    })
    .map_err(|e| anyhow::anyhow!("bench train: {e}"))?;
    println!(
        "train bench on {} ({}), U-Net {:?} ({} parameters, {:.1} MFLOP per sample per step); \
         single-core roof {:.1} GFLOP/s (512³ sgemm, this run)",
        report.cpu,
        report.isa,
        report.unet.down_dims,
        report.n_params,
        report.mflop_per_sample,
        report.single_core_roof_gflops
    );
    println!(
        "{:<8} {:>6} {:>8} {:>12} {:>12} {:>10} {:>12}",
        "engine", "batch", "threads", "step p50 ms", "samples/s", "GFLOP/s", "of roof"
    );
    for r in &report.rows {
        println!(
            "{:<8} {:>6} {:>8} {:>12.1} {:>12.1} {:>10.1} {:>11.0}%",
            r.engine,
            r.batch,
            r.threads,
            r.step_ms_p50,
            r.samples_per_s,
            r.gflops,
            100.0 * r.fraction_of_roof
        );
    }
    for &b in &batches {
        if let (Some(e), Some(c)) = (report.best("engine", b), report.best("candle", b)) {
            println!(
                "batch {b}: engine {:.1}× candle ({} threads against candle's best)",
                e.samples_per_s / c.samples_per_s,
                e.threads
            );
        }
    }
    if let Some(path) = json {
        std::fs::write(&path, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("cannot write {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
