//! `ndapctl`: control and inspect a running ndapd.
//!
//! Exit codes: 0 ok, 2 invalid argument, 3 no daemon running, 4 timeout,
//! 5 refused by the daemon, 6 `check-driver` found a problem, 1 anything
//! else.

use clap::{Parser, Subcommand};
use ndap_daemon::client::{ClientError, ControlClient};
use ndap_daemon::status_text;
use ndap_rt::supervisor::Refusal;
use ndap_rt::wire::{ControlRequest, ControlResponse, control_op, control_result};
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(
    name = "ndapctl",
    version,
    about = "Control and inspect a running ndapd"
)]
struct Args {
    /// ndapd instance to talk to [default: `default`; for `check-driver`,
    /// the config's `ipc.instance`].
    #[arg(long, global = true)]
    instance: Option<String>,
    /// How long to wait for the daemon's answer, ms.
    #[arg(long, default_value_t = 2000, global = true)]
    timeout_ms: u64,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// What the controller is doing and how well it keeps time.
    Status {
        #[arg(long)]
        json: bool,
    },
    /// Timing statistics.
    Stats {
        #[arg(long)]
        json: bool,
        /// Print the statistics, then start them over (wake-up latency,
        /// cycle time, planner latency, overruns).
        #[arg(long)]
        reset: bool,
    },
    /// Move the pusher to (X, Y) mm in the table frame.
    Goto { x_mm: f64, y_mm: f64 },
    /// Hold the current position.
    Hold,
    /// Run the policy on TASK.
    Start { task: String },
    /// Brake to a stop and go idle.
    Stop,
    /// Leave FAULT once the state stream is healthy.
    Reset,
    /// Write the flight recorder (the last `recorder.seconds` of cycles) to
    /// a file in the daemon's `recorder.dump_dir`; prints its path and
    /// whether `ndap replay` can check it.
    Dump,
    /// Listen to a robot driver's state stream and report what ndapd
    /// would reject or ignore (rate, jitter, sequence, clock, ABI, finite
    /// fields, object pose, episodes, frames). Needs no running ndapd.
    CheckDriver {
        /// The config ndapd will run with (robot profile, loop rate, stale
        /// window, instance).
        #[arg(long)]
        config: std::path::PathBuf,
        /// How long to listen, s.
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
    },
}

const EXIT_INVALID: i32 = 2;
const EXIT_NO_DAEMON: i32 = 3;
const EXIT_TIMEOUT: i32 = 4;
const EXIT_REFUSED: i32 = 5;
const EXIT_CHECK_FAILED: i32 = 6;

fn fail(code: i32, message: &str) -> ! {
    eprintln!("ndapctl: {message}");
    std::process::exit(code);
}

fn main() {
    let args = match Args::try_parse() {
        Ok(a) => a,
        Err(e) => {
            let code = if e.use_stderr() { EXIT_INVALID } else { 0 };
            let _ = e.print();
            std::process::exit(code);
        }
    };
    if let Command::CheckDriver {
        config,
        seconds,
        json,
    } = &args.command
    {
        check_driver(args.instance.as_deref(), config, *seconds, *json);
    }
    let instance = args.instance.as_deref().unwrap_or("default");
    let mut request = ControlRequest::new(match &args.command {
        Command::Status { .. } => control_op::STATUS,
        Command::Stats { reset: false, .. } => control_op::STATS,
        Command::Stats { reset: true, .. } => control_op::RESET_STATS,
        Command::Goto { .. } => control_op::GOTO,
        Command::Hold => control_op::HOLD,
        Command::Start { .. } => control_op::START,
        Command::Stop => control_op::STOP,
        Command::Reset => control_op::RESET,
        Command::Dump => control_op::DUMP,
        Command::CheckDriver { .. } => unreachable!("handled above"),
    });
    match &args.command {
        Command::Goto { x_mm, y_mm } => {
            for (name, v) in [("X", x_mm), ("Y", y_mm)] {
                if !(0.0..=512.0).contains(v) {
                    fail(
                        EXIT_INVALID,
                        &format!("goto {name} = {v}: must be in 0..=512 mm (the table)"),
                    );
                }
            }
            request.x = x_mm * 1e-3;
            request.y = y_mm * 1e-3;
        }
        Command::Start { task } => request.text.set(task),
        _ => {}
    }
    let response = call(instance, &request, Duration::from_millis(args.timeout_ms));
    match response.result {
        control_result::OK => {}
        control_result::INVALID_ARGUMENT => fail(EXIT_INVALID, response.message.as_str()),
        control_result::REFUSED => fail(EXIT_REFUSED, &refused_text(&response)),
        _ => fail(1, &format!("unsupported: {}", response.message.as_str())),
    }
    match &args.command {
        Command::Status { json: true } => println!("{}", status_text::to_json(&response.status)),
        Command::Status { json: false } => {
            println!("{}", status_text::to_text(instance, &response.status))
        }
        Command::Stats { json: true, reset } => {
            let mut j = status_text::stats_json(&response.status);
            if *reset {
                j["reset"] = true.into();
            }
            println!("{j}")
        }
        Command::Stats { json: false, reset } => {
            println!("{}", status_text::stats_text(instance, &response.status));
            if *reset {
                println!("(statistics reset: a new window starts now)");
            }
        }
        Command::Dump => println!("dumped: {}", response.message.as_str()),
        _ => println!(
            "ok: {}",
            ndap_daemon::control::state_name(response.status.supervisor_state)
        ),
    }
}

/// A refusal as ndapctl prints it: the reason's name and code, then its
/// text, e.g. "refused (in_fault, reason 2): in FAULT: run `ndapctl reset`
/// first". A refusal of the daemon's own (no code) has the text only.
fn refused_text(response: &ControlResponse) -> String {
    let text = response.message.as_str();
    match Refusal::from_code(response.refusal) {
        Some(r) => format!("refused ({}, reason {}): {text}", r.name(), r.code()),
        None if response.refusal != 0 => {
            format!("refused (reason {}): {text}", response.refusal)
        }
        None => format!("refused: {text}"),
    }
}

fn call(instance: &str, request: &ControlRequest, timeout: Duration) -> ControlResponse {
    let result = ControlClient::connect(instance).and_then(|mut c| c.call(request, timeout));
    match result {
        Ok(r) => r,
        Err(e @ ClientError::NoDaemon(_)) => fail(EXIT_NO_DAEMON, &e.to_string()),
        Err(e @ ClientError::Timeout { .. }) => fail(EXIT_TIMEOUT, &e.to_string()),
        Err(e @ ClientError::BadInstance(_)) => fail(EXIT_INVALID, &e.to_string()),
        Err(e) => fail(1, &e.to_string()),
    }
}

/// `ndapctl check-driver`: listens for `seconds`, prints the report, exits
/// 0 (pass), 6 (a problem) or 2 (bad arguments).
fn check_driver(
    instance: Option<&str>,
    config_path: &std::path::Path,
    seconds: f64,
    json: bool,
) -> ! {
    use ndap_daemon::driver_check::{CheckSettings, DriverCheck};
    if !(seconds.is_finite() && (0.1..=3600.0).contains(&seconds)) {
        fail(
            EXIT_INVALID,
            &format!("--seconds {seconds}: must be in 0.1..=3600"),
        );
    }
    let mut config = match ndap_config::Config::load(config_path) {
        Ok(c) => c,
        Err(e) => fail(EXIT_INVALID, &format!("--config: {e}")),
    };
    if let Some(i) = instance {
        config.ipc.instance = i.to_string();
    }
    let instance = config.ipc.instance.clone();
    let mut check = DriverCheck::new(CheckSettings::from_config(&config), &config);
    if let Err(e) = listen(&instance, seconds, &mut check) {
        fail(1, &e);
    }
    let report = check.report(seconds);
    if json {
        println!("{}", report.to_json());
    } else {
        println!("{}", report.to_text(&instance));
    }
    std::process::exit(if report.has_problems() {
        EXIT_CHECK_FAILED
    } else {
        0
    });
}

/// Feeds every state that arrives on `instance` within `seconds` to `check`.
/// Polls every 100 µs: the service keeps only the newest sample, so a
/// slower reader would see gaps the driver did not make.
fn listen(
    instance: &str,
    seconds: f64,
    check: &mut ndap_daemon::driver_check::DriverCheck,
) -> Result<(), String> {
    use ndap_rt::ipc::{self, NewestReader};
    use ndap_rt::wire::monotonic_ns;
    let node = ipc::node("ndapctl-check-driver").map_err(|e| e.to_string())?;
    let service = ipc::state_service(&node, instance).map_err(|e| e.to_string())?;
    let subscriber = service
        .subscriber_builder()
        .buffer_size(1)
        .create()
        .map_err(|e| format!("cannot subscribe to ndap/{instance}/state: {e:?}"))?;
    let mut states = NewestReader::new(subscriber);
    let end = monotonic_ns() + (seconds * 1e9) as u64;
    loop {
        let now = monotonic_ns();
        if now >= end {
            return Ok(());
        }
        match states.take() {
            Some(n) => check.observe(now, &n.value, n.new_source),
            None => std::thread::sleep(Duration::from_micros(100)),
        }
    }
}
