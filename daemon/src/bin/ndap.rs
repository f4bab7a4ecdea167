//! `ndap`: the tool. `ndap demo` starts the simulator and the daemon as
//! separate processes over iceoryx2 and runs a demonstration on them.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use ndap_config::Config;
use ndap_daemon::client::ControlClient;
use ndap_daemon::control::state_name;
use ndap_daemon::status_text;
use ndap_rt::wire::{ControlRequest, control_op, control_result};
use std::path::PathBuf;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

// The same allocator as ndapd, so `ndap bench loop` measures the servo loop
// exactly as the daemon runs it (and can count its allocations).
#[global_allocator]
static ALLOCATOR: ndap_rt::rt_alloc::RtPoolAllocator = ndap_rt::rt_alloc::RtPoolAllocator;

#[derive(Parser, Debug)]
#[command(
    name = "ndap",
    version,
    about = "ndap tool: demo (collect, train, eval and bench arrive with the models)"
)]
struct Args {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand, Debug)]
enum BenchCmd {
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

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Benchmarks that print distributions and ratios.
    #[command(subcommand)]
    Bench(BenchCmd),
    /// Start ndap-sim (realtime) and ndapd with the shipped config, drive the
    /// pusher around the table with `goto`, print the daemon's status, stop both.
    Demo {
        /// Config file; default: the shipped config/ndap.toml (panda7, 1 kHz).
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

/// Kills the child on drop, so the demo never leaves processes behind.
struct Proc {
    name: &'static str,
    child: Child,
}

impl Proc {
    fn terminate(&mut self) -> Result<std::process::ExitStatus> {
        // SIGTERM first: both processes stop cleanly on it.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let deadline = Instant::now() + Duration::from_secs(5);
        while Instant::now() < deadline {
            if let Some(status) = self.child.try_wait()? {
                return Ok(status);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.child.kill()?;
        bail!("{} did not stop within 5 s of SIGTERM; killed", self.name)
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn sibling_binary(name: &str) -> Result<PathBuf> {
    let exe = std::env::current_exe()?;
    let dir = exe.parent().context("the ndap binary has no directory")?;
    // Under `cargo run`, make sure the sibling binaries are built and current.
    if let Ok(cargo) = std::env::var("CARGO") {
        let profile = if dir.ends_with("release") {
            vec!["--release"]
        } else {
            vec![]
        };
        let status = Command::new(cargo)
            .args([
                "build",
                "--quiet",
                "-p",
                "ndap-sim",
                "-p",
                "ndap-daemon",
                "--bins",
            ])
            .args(profile)
            .status()
            .context("cannot run cargo to build ndap-sim and ndapd")?;
        if !status.success() {
            bail!("building ndap-sim and ndapd failed");
        }
    }
    let path = dir.join(name);
    if !path.exists() {
        bail!(
            "{} not found next to ndap; build it with `cargo build --release --workspace`",
            path.display()
        );
    }
    Ok(path)
}

fn main() {
    let args = Args::parse();
    let result = match args.command {
        Cmd::Demo { config } => demo(config),
        Cmd::Bench(BenchCmd::Loop {
            seconds,
            rate,
            priority,
            cpu,
            profile,
            json,
        }) => bench_loop(seconds, rate, priority, cpu, &profile, json),
    };
    if let Err(e) = result {
        eprintln!("ndap: error: {e:#}");
        std::process::exit(1);
    }
}

fn demo(config_path: Option<PathBuf>) -> Result<()> {
    let mut config = match &config_path {
        Some(p) => Config::load(p)?,
        None => Config::shipped_default(),
    };
    let instance = format!("demo-{}", std::process::id());
    config.ipc.instance = instance.clone();
    let file = std::env::temp_dir().join(format!("ndap-{instance}.toml"));
    std::fs::write(&file, config.to_toml_string())?;
    let sim_bin = sibling_binary("ndap-sim")?;
    let daemon_bin = sibling_binary("ndapd")?;
    println!(
        "ndap demo: {} on instance '{instance}'",
        config.robot.profile.name()
    );

    let mut sim = Proc {
        name: "ndap-sim",
        child: Command::new(&sim_bin)
            .args(["--config", file.to_str().unwrap(), "--realtime"])
            .spawn()
            .context("cannot start ndap-sim")?,
    };
    std::thread::sleep(Duration::from_millis(300));
    let mut daemon = Proc {
        name: "ndapd",
        child: Command::new(&daemon_bin)
            .args(["--config", file.to_str().unwrap()])
            .env(
                "NDAP_LOG",
                std::env::var("NDAP_LOG").unwrap_or_else(|_| "warn".into()),
            )
            .spawn()
            .context("cannot start ndapd")?,
    };

    // Wait for the daemon to go IDLE.
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut client = loop {
        if let Ok(c) = ControlClient::connect(&instance) {
            break c;
        }
        if Instant::now() > deadline {
            bail!("ndapd did not come up within 10 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let timeout = Duration::from_secs(2);
    loop {
        let s = client
            .call(&ControlRequest::new(control_op::STATUS), timeout)?
            .status;
        if state_name(s.supervisor_state) == "IDLE" {
            break;
        }
        if Instant::now() > deadline {
            bail!(
                "ndapd did not reach IDLE within 10 s (state {})",
                state_name(s.supervisor_state)
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }

    let targets_mm = [
        [100.0, 100.0],
        [412.0, 100.0],
        [412.0, 412.0],
        [100.0, 412.0],
        [256.0, 256.0],
    ];
    let mut worst_mm: f64 = 0.0;
    for [x, y] in targets_mm {
        let mut r = ControlRequest::new(control_op::GOTO);
        r.x = x * 1e-3;
        r.y = y * 1e-3;
        let resp = client.call(&r, timeout)?;
        if resp.result != control_result::OK {
            bail!("goto ({x}, {y}) refused: {}", resp.message.as_str());
        }
        let started = Instant::now();
        if state_name(resp.status.supervisor_state) != "GOTO" {
            bail!(
                "goto ({x}, {y}) accepted but the daemon is in {}",
                state_name(resp.status.supervisor_state)
            );
        }
        let s = loop {
            std::thread::sleep(Duration::from_millis(20));
            let s = client
                .call(&ControlRequest::new(control_op::STATUS), timeout)?
                .status;
            let name = state_name(s.supervisor_state);
            if name == "HOLD" || name == "FAULT" || started.elapsed() > Duration::from_secs(10) {
                break s;
            }
        };
        let err = ((s.ee_xy[0] * 1e3 - x).powi(2) + (s.ee_xy[1] * 1e3 - y).powi(2)).sqrt();
        worst_mm = worst_mm.max(err);
        println!(
            "goto ({x:>5.1}, {y:>5.1}) mm -> pusher at ({:>6.1}, {:>6.1}) mm, error {err:.2} mm, {:.2} s, state {}",
            s.ee_xy[0] * 1e3,
            s.ee_xy[1] * 1e3,
            started.elapsed().as_secs_f64(),
            state_name(s.supervisor_state)
        );
        if state_name(s.supervisor_state) == "FAULT" {
            bail!(
                "the daemon faulted: {} (robot: {})",
                s.last_fault_reason.as_str(),
                ndap_rt::wire::fault::name(s.robot_fault_code)
            );
        }
    }
    let status = client
        .call(&ControlRequest::new(control_op::STATUS), timeout)?
        .status;
    println!("\n{}\n", status_text::to_text(&instance, &status));
    println!(
        "summary: {} gotos, worst final error {worst_mm:.2} mm",
        targets_mm.len()
    );
    drop(client);
    let d = daemon.terminate()?;
    let s = sim.terminate()?;
    let _ = std::fs::remove_file(&file);
    println!("stopped: ndapd {d}, ndap-sim {s}");
    if !d.success() {
        bail!("ndapd exited with {d}");
    }
    Ok(())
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
