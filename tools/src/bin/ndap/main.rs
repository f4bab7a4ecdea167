//! `ndap`: the tool. One module per command family: `demo` (the simulator
//! and the daemon as processes), `collect` (demonstrations and random
//! interactions on the lockstep rig), `train`, `eval` and `bench`.

mod bench_cli;
mod bench_models;
mod collect;
mod demo;
mod efficiency;
mod eval;
mod export;
mod fit;
mod lerobot;
mod live;
mod planners;
mod plots;
mod replay;
mod sched_trace;
mod soak;
mod starts;
mod summary;
mod trace_gaps;
mod train;

use anyhow::{Result, bail};
use clap::{Parser, Subcommand};
use ndap_config::Config;
use ndap_config::perturb::PerturbSpec;
use ndap_models::augment::Augmentation;
use ndap_models::obs::ObsFrame;
use std::path::{Path, PathBuf};

// The same allocator as ndapd, so `ndap bench loop` measures the servo loop
// exactly as the daemon runs it (and can count its allocations).
#[global_allocator]
static ALLOCATOR: ndap_rt::rt_alloc::RtPoolAllocator = ndap_rt::rt_alloc::RtPoolAllocator;

#[derive(Parser, Debug)]
#[command(
    name = "ndap",
    version,
    about = "ndap tool: demo, collect, train, eval, bench, import, export"
)]
struct Args {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand, Debug)]
enum CollectCmd {
    /// Expert demonstrations (privileged sampling planner on cloned physics).
    Demos {
        #[arg(long, default_value = "push-t")]
        task: String,
        #[arg(long)]
        n: usize,
        /// `config` ([task.region]), `reference` (full reset distribution) or
        /// X_MM,Y_MM,THETA_DEG,HALF_X_MM,HALF_Y_MM,HALF_THETA_DEG.
        #[arg(long, default_value = "config")]
        region: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
        /// Give up after this many attempts (default 3 × n).
        #[arg(long)]
        max_attempts: Option<usize>,
        /// DART noise: per-axis standard deviation (mm, 0..=30) added to the
        /// expert's executed targets; the set records the intended ones, so
        /// the demonstrations hold recovery states. 0 = the plain expert.
        #[arg(long, default_value_t = 0.0)]
        dart_noise_mm: f64,
        /// The expert plans afresh at every decision instead of carrying a
        /// push plan, so its target is a function of what the policy
        /// observes (slower to collect: one planning per decision).
        #[arg(long)]
        expert_replan: bool,
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// Physics drawn per episode from the episode seed, e.g.
        /// `friction=0.1,com_mm=0:5,inertia=0.9:1.1,radius_mm=14:16`
        /// (key=value fixed, key=lo:hi uniform; docs/configuration.md).
        #[arg(long, value_parser = PerturbSpec::parse)]
        perturb: Option<PerturbSpec>,
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Self-practice: the policy's own finished episodes (alone from starts
    /// in its support region, or its stretches after NDAP's hand-overs),
    /// for `ndap train dp --practice` (models/src/practice.rs).
    Practice {
        #[arg(long, default_value = "push-t")]
        task: String,
        /// `support`: the policy alone from starts in its R, whole episodes
        /// kept; `handover`: NDAP from the task's reset distribution, the
        /// policy's stretch from its last hand-over kept.
        #[arg(long, value_enum, default_value = "support")]
        from: collect::PracticeFrom,
        /// The practising policy (default: planner.policy_weights).
        #[arg(long)]
        policy: Option<PathBuf>,
        /// Episodes attempted.
        #[arg(long)]
        episodes: usize,
        /// First episode seed; keep practice seeds apart from evaluation
        /// seeds.
        #[arg(long, default_value_t = 100_000)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// Domain randomisation of the practice: each episode's physics
        /// drawn from the episode seed (the syntax of `eval --perturb`).
        #[arg(long, value_parser = PerturbSpec::parse)]
        perturb: Option<PerturbSpec>,
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Task-agnostic random pushes for the dynamics model.
    Interactions {
        #[arg(long, default_value = "push-t")]
        task: String,
        #[arg(long)]
        episodes: usize,
        /// Seconds per episode.
        #[arg(long, default_value_t = 20.0)]
        seconds: f64,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// Physics drawn per episode from the episode seed, e.g.
        /// `friction=0.1,com_mm=0:5,inertia=0.9:1.1,radius_mm=14:16`
        /// (key=value fixed, key=lo:hi uniform; docs/configuration.md).
        #[arg(long, value_parser = PerturbSpec::parse)]
        perturb: Option<PerturbSpec>,
        /// Who pushes: `random` (task-agnostic pushes) or `planner` (the
        /// config's planner, e.g. NDAP: the robot's own experience).
        #[arg(long, value_enum, default_value = "random")]
        agent: collect::InteractionAgent,
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

#[derive(Subcommand, Debug)]
enum TrainCmd {
    /// The diffusion policy (DDPM teacher; its file also runs DDIM).
    /// Unset, the network and optimiser are the shipped few-shot recipe:
    /// U-Net 32,64,128, 12000 steps at batch 128, lr 1e-3 (the shipped
    /// policies also pass `--augment mirror --tube-margin-mm 10`).
    Dp {
        /// Demonstrations from `ndap collect demos`.
        #[arg(long)]
        data: PathBuf,
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        steps: Option<usize>,
        #[arg(long, conflicts_with = "steps")]
        epochs: Option<usize>,
        #[arg(long)]
        batch: Option<usize>,
        #[arg(long)]
        lr: Option<f64>,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// The CI-sized network and schedule (seconds).
        #[arg(long)]
        tiny: bool,
        /// U-Net channels per level, e.g. 64,128,256.
        #[arg(long, value_delimiter = ',')]
        down_dims: Option<Vec<usize>>,
        /// Slack of the support region around the demos' hull (mm; 1° = 1 mm).
        #[arg(long, default_value_t = 5.0)]
        region_margin_mm: f64,
        /// Width of the demonstrations' state tube, NDAP's fallback test
        /// (scaled mm; docs/planner.md).
        #[arg(long, default_value_t = train::DEFAULT_TUBE_MARGIN_MM)]
        tube_margin_mm: f64,
        /// Use only the first N demonstrations.
        #[arg(long)]
        demos: Option<usize>,
        /// Augment the demonstrations: `mirror` adds each one reflected
        /// across the goal's stem axis (the task's symmetry;
        /// rt-core/src/task/mirror.rs); `trim-pauses` cuts every pause
        /// (block and pusher at rest) to 0.3 s, so the policy does not
        /// learn to hover (models/src/augment.rs). The region R stays the
        /// expert's.
        #[arg(long, value_delimiter = ',', value_parser = parse_augmentation)]
        augment: Vec<Augmentation>,
        /// Practice files from `ndap collect practice` (the policy's own
        /// successful episodes), added after the demonstrations; repeat or
        /// separate with commas. R stays the expert's.
        #[arg(long, value_delimiter = ',')]
        practice: Vec<PathBuf>,
        /// The frame the policy sees and writes in: `table` (the reference
        /// Push-T's keypoints and targets) or `block` (the goal and the
        /// pusher seen from the block, targets in the block's frame;
        /// models/src/obs.rs).
        #[arg(long, default_value = "table", value_parser = ObsFrame::parse)]
        frame: ObsFrame,
        #[command(flatten)]
        engine: train::EngineArgs,
    },
    /// The neural dynamics model, on random interactions.
    Dynamics {
        /// Interactions from `ndap collect interactions`; several files
        /// separated by commas are trained on together (same task and rate).
        #[arg(long, value_delimiter = ',', required = true)]
        data: Vec<PathBuf>,
        /// Held-out interactions to report the open-loop errors on.
        #[arg(long)]
        held_out: Option<PathBuf>,
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        steps: Option<usize>,
        #[arg(long)]
        batch: Option<usize>,
        /// Hidden widths, e.g. 256,256.
        #[arg(long, value_delimiter = ',')]
        hidden: Option<Vec<usize>>,
        /// Open-loop steps of the rollout loss (default 10); a chunk
        /// selector's model is rolled out over the policy's whole
        /// prediction (about 15 steps).
        #[arg(long)]
        rollout_steps: Option<usize>,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        tiny: bool,
        #[command(flatten)]
        engine: train::EngineArgs,
    },
    /// Store the state tube of its demonstrations in a policy file trained
    /// before the tube existed (NDAP needs it; docs/planner.md).
    Tube {
        #[arg(long)]
        policy: PathBuf,
        /// The demonstrations the policy was trained on.
        #[arg(long)]
        data: PathBuf,
        /// The practice files it was trained on, in order.
        #[arg(long, value_delimiter = ',')]
        practice: Vec<PathBuf>,
        #[arg(long, default_value_t = train::DEFAULT_TUBE_MARGIN_MM)]
        margin_mm: f64,
        /// Fit the margin instead: just wide enough to hold --margin-share
        /// of the block states of these episodes (the policy's own
        /// successes from its R, `ndap collect practice`).
        #[arg(long, conflicts_with = "margin_mm")]
        margin_from: Option<PathBuf>,
        #[arg(long, default_value_t = train::DEFAULT_MARGIN_SHARE, requires = "margin_from")]
        margin_share: f64,
    },
    /// Progressive distillation of a teacher to 2 and 1 network evaluations.
    Distill {
        #[arg(long)]
        teacher: PathBuf,
        #[arg(long)]
        data: PathBuf,
        /// The practice files the teacher was trained on, in order.
        #[arg(long, value_delimiter = ',')]
        practice: Vec<PathBuf>,
        /// Where the 2-step student goes.
        #[arg(long)]
        out2: PathBuf,
        /// Where the 1-step student goes.
        #[arg(long)]
        out1: PathBuf,
        #[arg(long)]
        steps_per_round: Option<usize>,
        #[arg(long)]
        batch: Option<usize>,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        tiny: bool,
        #[command(flatten)]
        engine: train::EngineArgs,
    },
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Train a model with candle.
    #[command(subcommand)]
    Train(TrainCmd),
    /// Collect trajectories on the in-process lockstep rig.
    #[command(subcommand)]
    Collect(CollectCmd),
    /// Evaluate a method over seeded lockstep episodes (both cores).
    Eval {
        /// dp, mppi or ndap, or several separated by commas (run one after
        /// the other on the same seeds).
        #[arg(long, value_delimiter = ',', required = true)]
        method: Vec<String>,
        #[arg(long, default_value = "push-t")]
        task: String,
        #[arg(long, default_value_t = 50)]
        episodes: usize,
        #[arg(long, default_value_t = 1000)]
        seed: u64,
        /// Initial states: `reference` (full distribution), `config`
        /// ([task.region]), `support` (uniform in the policy's actual R:
        /// the hull of its demos' starts plus its margin) or
        /// X,Y,THETA,HX,HY,HTHETA.
        #[arg(long, default_value = "reference")]
        region: String,
        /// Diffusion-policy weights (default: planner.policy_weights).
        #[arg(long)]
        policy: Option<String>,
        /// MPPI's dynamics weights (default: planner.dynamics_weights), or
        /// `oracle`: MPPI (method mppi) or the policy's chunk selector
        /// (candidates > 1) rolls out on the simulator's own physics.
        #[arg(long)]
        dynamics: Option<String>,
        /// Dynamics weights the policy's chunk selector rolls out on
        /// (default: planner.select_dynamics_weights).
        #[arg(long)]
        select_dynamics: Option<String>,
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// End each episode when the block enters R (with --watch-region):
        /// reach-R runs that do not need the rest of the episode.
        #[arg(long)]
        stop_in_region: bool,
        /// Row label in the summary table.
        #[arg(long)]
        label: Option<String>,
        /// Report when the block enters the policy's support region R.
        #[arg(long)]
        watch_region: bool,
        /// Episode length, s (default: task.max_seconds).
        #[arg(long)]
        seconds: Option<f64>,
        /// What MPPI plans toward: goal or region (s_R).
        #[arg(long)]
        mppi_target: Option<String>,
        /// Run the policy's network with another sampler: ddpm or ddimN.
        #[arg(long)]
        sampler: Option<ndap_daemon::planning::SamplerChoice>,
        /// Physics drawn per episode from the episode seed, e.g.
        /// `friction=0.1,com_mm=0:5,inertia=0.9:1.1,radius_mm=14:16`
        /// (key=value fixed, key=lo:hi uniform; docs/configuration.md).
        #[arg(long, value_parser = PerturbSpec::parse)]
        perturb: Option<PerturbSpec>,
        #[arg(long)]
        json: Option<PathBuf>,
        /// Write SVG figures here: success by method, initial-pose maps.
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Write one MCAP recording per episode into this directory
        /// (`<label>-seed<seed>.mcap`: every servo cycle from the reset on,
        /// the planner's steps; open in Foxglove, docs/flight-recorder.md).
        #[arg(long)]
        record_mcap: Option<PathBuf>,
        /// Hand each chunk to the controller this many ms after the planner
        /// step that made it, as a live planner's latency does (the chunk
        /// keeps its schedule; the previous one runs meanwhile): D for
        /// every chunk, or `mppi=D1,policy=D2` by the mode that made it.
        /// 0: at once, as in ndapd's lockstep. Less than one planner period.
        #[arg(long, default_value = "0")]
        chunk_delay_ms: String,
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Data efficiency: train a policy on the first 1, 3, 5, 10, 30
    /// demonstrations, evaluate dp and ndap with each (the paper's Fig. 5).
    Efficiency(efficiency::EfficiencyArgs),
    /// Does a policy fit its training data? Open-loop error of the executed
    /// targets on every training window, and closed-loop replay from every
    /// demonstration's start.
    EvalFit {
        #[arg(long)]
        policy: PathBuf,
        /// The demonstrations it was trained on.
        #[arg(long)]
        data: PathBuf,
        /// `ddpm` or `ddimN` (default: the policy file's own sampler).
        #[arg(long)]
        sampler: Option<ndap_daemon::planning::SamplerChoice>,
        #[arg(long, default_value_t = 2)]
        threads: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        json: Option<PathBuf>,
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Figures from earlier `ndap eval --json` files (one or several methods
    /// each), drawn together as one comparison.
    Plot {
        /// `ndap eval --json` outputs.
        #[arg(required = true)]
        json: Vec<PathBuf>,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// Outline this policy's support region on the pose maps.
        #[arg(long)]
        policy: Option<String>,
    },
    /// Benchmarks that print distributions and ratios.
    #[command(subcommand)]
    Bench(bench_cli::BenchCmd),
    /// Convert a policy trained elsewhere into an ndap policy file.
    #[command(subcommand)]
    Import(lerobot::ImportCmd),
    /// Re-run the controller on a flight-recorder dump and check every command.
    Replay(replay::ReplayArgs),
    /// Convert a flight-recorder dump into a file other tools open (MCAP
    /// with Foxglove schemas), or demonstrations into a LeRobot dataset
    /// (`ndap export lerobot`).
    Export(export::ExportArgs),
    /// Run the simulator, the daemon and NDAP episodes continuously.
    Soak(soak::SoakArgs),
    /// The longest stretches a thread spent off its CPU in a scheduler trace
    /// saved by `ndap soak --sched-trace`, what its CPU did instead, and why.
    TraceGaps(trace_gaps::TraceGapsArgs),
    /// Start ndap-sim (realtime) and ndapd with the shipped config and
    /// weights, run NDAP episodes from seeded resets with live progress,
    /// print a summary with the daemon's loop timing, stop both.
    Demo(demo::DemoArgs),
}

fn main() {
    // candle's CPU thread pool spins; on a 2-core machine one thread trains
    // several times faster than two (measured: 42 ms against 261 ms per
    // dynamics step), and `ndap eval` already runs one episode per core.
    // Set before any candle op creates the pool; an explicit setting wins.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // SAFETY: single-threaded here, before any thread exists.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    }
    let args = Args::parse();
    let result = match args.command {
        Cmd::Demo(d) => demo::run(d),
        Cmd::Collect(c) => run_collect(c),
        Cmd::Train(TrainCmd::Dp {
            data,
            out,
            steps,
            epochs,
            batch,
            lr,
            seed,
            tiny,
            down_dims,
            region_margin_mm,
            tube_margin_mm,
            demos,
            augment,
            practice,
            frame,
            engine,
        }) => train::dp(&train::DpArgs {
            data: &data,
            out: &out,
            steps,
            epochs,
            batch,
            lr,
            seed,
            tiny,
            down_dims,
            region_margin_mm,
            tube_margin_mm,
            demos,
            augment,
            practice: &practice,
            frame,
            engine,
        })
        .map(|_| ()),
        Cmd::Train(TrainCmd::Tube {
            policy,
            data,
            practice,
            margin_mm,
            margin_from,
            margin_share,
        }) => train::tube(&train::TubeArgs {
            policy: &policy,
            data: &data,
            practice: &practice,
            margin: match margin_from {
                Some(path) => train::TubeMargin::Fit {
                    episodes: path,
                    share: margin_share,
                },
                None => train::TubeMargin::Mm(margin_mm),
            },
        }),
        Cmd::Train(TrainCmd::Dynamics {
            data,
            held_out,
            out,
            steps,
            batch,
            hidden,
            rollout_steps,
            seed,
            tiny,
            engine,
        }) => train::dynamics(&train::DynamicsArgs {
            data: &data,
            held_out: held_out.as_deref(),
            out: &out,
            steps,
            batch,
            hidden,
            rollout_steps,
            seed,
            tiny,
            engine,
        }),
        Cmd::Train(TrainCmd::Distill {
            teacher,
            data,
            practice,
            out2,
            out1,
            steps_per_round,
            batch,
            seed,
            tiny,
            engine,
        }) => train::distill(&train::DistillArgs {
            teacher: &teacher,
            data: &data,
            practice: &practice,
            out2: &out2,
            out1: &out1,
            steps_per_round,
            batch,
            seed,
            tiny,
            engine,
        }),
        Cmd::Eval {
            method,
            task,
            episodes,
            seed,
            region,
            policy,
            dynamics,
            select_dynamics,
            threads,
            label,
            sampler,
            watch_region,
            seconds,
            mppi_target,
            perturb,
            json,
            plot,
            record_mcap,
            chunk_delay_ms,
            config,
            stop_in_region,
        } => (|| {
            let mut config = load_config(config.as_deref())?;
            collect::select_task(&task, &mut config)?;
            let methods = method
                .iter()
                .map(|m| parse_method(m))
                .collect::<Result<Vec<_>>>()?;
            if let Some(p) = policy {
                config.planner.policy_weights = ndap_config::cli_path(p);
            }
            let oracle = dynamics.as_deref() == Some("oracle");
            if let Some(d) = dynamics.filter(|_| !oracle) {
                config.planner.dynamics_weights = ndap_config::cli_path(d);
            }
            if let Some(d) = select_dynamics {
                if oracle {
                    bail!(
                        "--select-dynamics with --dynamics oracle: the oracle already rolls the candidates out"
                    );
                }
                config.planner.select_dynamics_weights = ndap_config::cli_path(&d);
            }
            if let Some(t) = mppi_target {
                config.planner.mppi_target = match t.as_str() {
                    "goal" => ndap_config::MppiTarget::Goal,
                    "region" => ndap_config::MppiTarget::Region,
                    other => bail!("--mppi-target {other:?}: valid targets are goal, region"),
                };
            }
            if episodes == 0 {
                bail!("--episodes 0: evaluate at least one episode");
            }
            eval::eval(eval::EvalOptions {
                config,
                methods,
                episodes,
                seed,
                region: &region,
                threads,
                json: json.as_deref(),
                label,
                sampler,
                watch_region,
                seconds,
                plot_dir: plot.as_deref(),
                oracle,
                stop_in_region,
                perturb,
                record_mcap: record_mcap.as_deref(),
                chunk_delay_ms: &chunk_delay_ms,
            })
            .map(|_| ())
        })(),
        Cmd::Efficiency(e) => efficiency::run(e),
        Cmd::EvalFit {
            policy,
            data,
            sampler,
            threads,
            seed,
            json,
            config,
        } => (|| {
            let config = load_config(config.as_deref())?;
            fit::run(&fit::FitOptions {
                config: &config,
                policy: &policy,
                data: &data,
                sampler,
                threads,
                seed,
                json: json.as_deref(),
            })
            .map(|_| ())
        })(),
        Cmd::Plot { json, out, policy } => eval::plot_files(&json, policy.as_deref(), &out),
        Cmd::Bench(b) => bench_cli::run(b),
        Cmd::Import(c) => lerobot::run_import(c),
        Cmd::Replay(r) => replay::run(r),
        Cmd::Export(e) => export::run(e),
        Cmd::Soak(s) => soak::run(s),
        Cmd::TraceGaps(t) => trace_gaps::run(t),
    };
    if let Err(e) = result {
        eprintln!("ndap: error: {e:#}");
        std::process::exit(1);
    }
}

/// The config at `path`, or the shipped default.
pub fn load_config(path: Option<&Path>) -> Result<Config> {
    Ok(match path {
        Some(p) => Config::load(p)?,
        None => Config::shipped_default(),
    })
}

fn command_line() -> String {
    std::env::args().collect::<Vec<_>>().join(" ")
}

fn run_collect(c: CollectCmd) -> Result<()> {
    match c {
        CollectCmd::Demos {
            task,
            n,
            region,
            seed,
            out,
            max_attempts,
            dart_noise_mm,
            expert_replan,
            threads,
            perturb,
            config,
        } => {
            let mut config = load_config(config.as_deref())?;
            collect::select_task(&task, &mut config)?;
            if n == 0 {
                bail!("--n 0: collect at least one demonstration");
            }
            ndap_models::dart::validate_noise_mm(dart_noise_mm)
                .map_err(|e| anyhow::anyhow!("--dart-noise-mm: {e}"))?;
            collect::demos(&collect::DemoOptions {
                config: &config,
                n,
                region: &region,
                seed,
                max_attempts: max_attempts.unwrap_or(3 * n),
                dart_noise_mm,
                expert_replan,
                threads,
                out: &out,
                command: command_line(),
                perturb: perturb.as_ref(),
            })?;
            Ok(())
        }
        CollectCmd::Practice {
            task,
            from,
            policy,
            episodes,
            seed,
            out,
            threads,
            perturb,
            config,
        } => {
            let mut config = load_config(config.as_deref())?;
            collect::select_task(&task, &mut config)?;
            if let Some(p) = policy {
                config.planner.policy_weights = ndap_config::cli_path(p);
            }
            if episodes == 0 {
                bail!("--episodes 0: practise at least one episode");
            }
            collect::practice(&collect::PracticeOptions {
                config: &config,
                from,
                episodes,
                seed,
                threads,
                out: &out,
                command: command_line(),
                perturb: perturb.as_ref(),
            })
            .map(|_| ())
        }
        CollectCmd::Interactions {
            task,
            episodes,
            seconds,
            seed,
            out,
            threads,
            perturb,
            agent,
            config,
        } => {
            let mut config = load_config(config.as_deref())?;
            collect::select_task(&task, &mut config)?;
            if episodes == 0 || !(1.0..=600.0).contains(&seconds) {
                bail!("--episodes must be ≥ 1 and --seconds in 1..=600");
            }
            collect::interactions(collect::InteractionOptions {
                config: &config,
                agent,
                episodes,
                seconds,
                seed,
                threads,
                out: &out,
                command: command_line(),
                perturb: perturb.as_ref(),
            })?;
            Ok(())
        }
    }
}

/// `--augment` values, by name (clap's error then lists the valid ones).
fn parse_augmentation(name: &str) -> Result<Augmentation, String> {
    Augmentation::parse(name)
}

fn parse_method(m: &str) -> Result<ndap_config::PlannerMethod> {
    use ndap_config::PlannerMethod::*;
    Ok(match m {
        "dp" => Dp,
        "mppi" => Mppi,
        "ndap" => Ndap,
        other => bail!("--method {other:?}: valid methods are dp, mppi, ndap"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse_error(args: &[&str]) -> String {
        Args::try_parse_from(args.iter().copied())
            .expect_err("the command line should be refused")
            .to_string()
    }

    #[test]
    fn export_takes_a_dump_or_the_lerobot_subcommand() {
        let mcap =
            Args::try_parse_from(["ndap", "export", "--mcap", "o.mcap", "d.ndaprec"]).unwrap();
        assert!(matches!(
            mcap.command,
            Cmd::Export(export::ExportArgs {
                format: None,
                dump: Some(_),
                ..
            })
        ));
        let lr = Args::try_parse_from(["ndap", "export", "lerobot", "--data", "d", "--out", "o"])
            .unwrap();
        assert!(matches!(
            lr.command,
            Cmd::Export(export::ExportArgs {
                format: Some(lerobot::ExportCmd::Lerobot { .. }),
                dump: None,
                mcap: None,
            })
        ));
        // The two forms do not mix.
        assert!(
            Args::try_parse_from([
                "ndap", "export", "--mcap", "o.mcap", "lerobot", "--data", "d"
            ])
            .is_err()
        );
    }

    #[test]
    fn perturb_is_parsed_on_eval_and_every_collect_command() {
        let spec = "friction=0:0.1,radius_mm=14:16";
        let parsed = |args: &[&str]| match Args::try_parse_from(args.iter().copied()) {
            Ok(Args {
                command:
                    Cmd::Eval { perturb, .. }
                    | Cmd::Collect(CollectCmd::Demos { perturb, .. })
                    | Cmd::Collect(CollectCmd::Practice { perturb, .. })
                    | Cmd::Collect(CollectCmd::Interactions { perturb, .. }),
            }) => perturb.map(|p| p.to_string()),
            other => panic!("{args:?}: {other:?}"),
        };
        let spec_arg = ["--perturb", spec];
        let eval = [&["ndap", "eval", "--method", "dp"][..], &spec_arg].concat();
        let demos = [
            &["ndap", "collect", "demos", "--n", "1", "--out", "d"][..],
            &spec_arg,
        ]
        .concat();
        let inter = [
            &[
                "ndap",
                "collect",
                "interactions",
                "--episodes",
                "1",
                "--out",
                "i",
            ][..],
            &spec_arg,
        ]
        .concat();
        let practice = [
            &[
                "ndap",
                "collect",
                "practice",
                "--episodes",
                "1",
                "--out",
                "p",
            ][..],
            &spec_arg,
        ]
        .concat();
        for args in [&eval, &demos, &inter, &practice] {
            assert_eq!(parsed(args).as_deref(), Some(spec), "{args:?}");
        }
        assert_eq!(parsed(&eval[..4]), None);
    }

    #[test]
    fn an_out_of_range_perturbation_is_refused_with_its_field_named() {
        for args in [
            &[
                "ndap",
                "eval",
                "--method",
                "dp",
                "--perturb",
                "radius_mm=12:25",
            ][..],
            &[
                "ndap",
                "collect",
                "demos",
                "--n",
                "1",
                "--out",
                "d",
                "--perturb",
                "radius_mm=25",
            ],
        ] {
            let e = parse_error(args);
            assert!(
                e.contains("radius_mm = 25")
                    && e.contains("5..=20")
                    && e.contains("sim.physics.pusher_radius_mm"),
                "{e}"
            );
        }
        let e = parse_error(&["ndap", "eval", "--method", "dp", "--perturb", "mass=2"]);
        assert!(
            e.contains("unknown key `mass`") && e.contains("friction"),
            "{e}"
        );
    }
}
