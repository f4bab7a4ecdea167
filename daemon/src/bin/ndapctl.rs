//! `ndapctl`: control and inspect a running ndapd.
//!
//! Exit codes: 0 ok, 2 invalid argument, 3 no daemon running, 4 timeout,
//! 5 refused by the daemon, 1 anything else.

use clap::{Parser, Subcommand};
use ndap_daemon::client::{ClientError, ControlClient};
use ndap_daemon::status_text;
use ndap_rt::wire::{ControlRequest, ControlResponse, control_op, control_result};
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(
    name = "ndapctl",
    version,
    about = "Control and inspect a running ndapd"
)]
struct Args {
    /// ndapd instance to talk to.
    #[arg(long, default_value = "default", global = true)]
    instance: String,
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
}

const EXIT_INVALID: i32 = 2;
const EXIT_NO_DAEMON: i32 = 3;
const EXIT_TIMEOUT: i32 = 4;
const EXIT_REFUSED: i32 = 5;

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
    let mut request = ControlRequest::new(match &args.command {
        Command::Status { .. } => control_op::STATUS,
        Command::Stats { .. } => control_op::STATS,
        Command::Goto { .. } => control_op::GOTO,
        Command::Hold => control_op::HOLD,
        Command::Start { .. } => control_op::START,
        Command::Stop => control_op::STOP,
        Command::Reset => control_op::RESET,
        Command::Dump => control_op::DUMP,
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
    let response = call(
        &args.instance,
        &request,
        Duration::from_millis(args.timeout_ms),
    );
    match response.result {
        control_result::OK => {}
        control_result::INVALID_ARGUMENT => fail(EXIT_INVALID, response.message.as_str()),
        control_result::REFUSED => fail(
            EXIT_REFUSED,
            &format!("refused: {}", response.message.as_str()),
        ),
        _ => fail(1, &format!("unsupported: {}", response.message.as_str())),
    }
    match &args.command {
        Command::Status { json: true } => println!("{}", status_text::to_json(&response.status)),
        Command::Status { json: false } => {
            println!("{}", status_text::to_text(&args.instance, &response.status))
        }
        Command::Stats { json: true } => println!("{}", status_text::stats_json(&response.status)),
        Command::Stats { json: false } => {
            println!(
                "{}",
                status_text::stats_text(&args.instance, &response.status)
            )
        }
        Command::Dump => println!("dumped: {}", response.message.as_str()),
        _ => println!(
            "ok: {}",
            ndap_daemon::control::state_name(response.status.supervisor_state)
        ),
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
