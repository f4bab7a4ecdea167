//! The process phases of `ndap bench latency`: for each trigger, real
//! `ndap-sim --realtime` and `ndapd` processes talking over iceoryx2, with
//! cyclictest at the same rate, priority and CPU in the same window, and,
//! with `--stress`, a bounded stress-ng CPU and memory load on the other
//! CPUs.
//!
//! ndap-sim runs under SCHED_FIFO (the servo priority − 10) on the CPUs
//! other than the servo's, as a robot's driver would.
//!
//! Measured in the window (it starts about 1 s after ndapd reaches IDLE):
//! - end to end, in ndap-sim: RobotState published → the JointCommand whose
//!   `state_seq` answers it, received back (see `ndap_sim::latency_probe`);
//! - ndapd's own wake-up latency and overruns, from its status (its
//!   histograms cover the daemon's whole run, start-up included: ndapd has
//!   no way to reset them, which can only make its numbers worse);
//! - page faults of ndapd's servo thread and of the whole process over the
//!   window, and its resident memory at both ends, from /proc.
//!
//! Allocations of a separate process cannot be counted from outside; they
//! are counted on the same servo loop in the in-process phase
//! ([`super::servo_inproc`]).
//!
//! Every phase is bounded in time, and every child is stopped on the way
//! out, on success, error or Ctrl-C (see [`super::children`]).

use super::children::{self, installed, output_to};
use super::cyclictest::{Cyclictest, CyclictestResult, INSTALL_HINT};
use super::{print_header, print_row, procfs, summary_json};
use crate::child_process::Proc;
use anyhow::{Context, Result, bail};
use ndap_config::{Config, RobotProfile, Trigger};
use ndap_daemon::client::ControlClient;
use ndap_rt::stats::Histogram;
use ndap_rt::supervisor::SupervisorState;
use ndap_rt::wire::{ControlRequest, LatencySummary, StatusSnapshot, control_op};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// How long ndapd may take to load its models and reach IDLE.
const START_BOUND: Duration = Duration::from_secs(60);
/// The probe's warm-up before its window (`ndap_sim::latency_probe::WARMUP_NS`).
const WARMUP: Duration = Duration::from_secs(1);
/// A new GOTO target this often, so IK and smoothing work every cycle.
const GOTO_EVERY: Duration = Duration::from_millis(750);
const GOTO_TARGETS: [[f64; 2]; 6] = [
    [0.06, 0.06],
    [0.45, 0.07],
    [0.44, 0.45],
    [0.07, 0.44],
    [0.256, 0.256],
    [0.35, 0.15],
];
/// stress-ng's memory worker: bytes it keeps touching.
const STRESS_VM_BYTES: &str = "256M";

pub struct PhaseOptions<'a> {
    pub seconds: f64,
    pub rate_hz: u32,
    pub priority: u8,
    pub cpu: Option<u32>,
    pub profile: RobotProfile,
    pub stress: bool,
    pub sim_binary: &'a Path,
    pub daemon_binary: &'a Path,
    pub work_dir: &'a Path,
}

pub struct PhaseResult {
    pub report: Value,
    pub e2e_received: Histogram,
    pub cyclictest: Option<Histogram>,
    /// ndapd's wake-up p99 and cyclictest's, ns (for the targets).
    pub ndapd_wakeup: LatencySummary,
    pub cyclictest_summary: Option<LatencySummary>,
    pub e2e_summary: LatencySummary,
    pub servo_faults: Option<(u64, u64)>,
}

pub fn trigger_name(t: Trigger) -> &'static str {
    match t {
        Trigger::Clock => "clock",
        Trigger::State => "state",
        Trigger::Lockstep => "lockstep",
    }
}

/// How much of a period ndap-sim busy-waits for each answer. A
/// state-triggered daemon answers within tens of µs, so the wait is short
/// and exact. A clock-triggered one answers at its own next deadline, up to
/// a period later: waiting that long would keep a real-time simulator
/// spinning for most of every period and crowd the rest of the machine
/// onto the servo's CPU (measured: ndapd's clock wake-up p99 +70 µs over
/// cyclictest with a 0.9 wait, against +12 µs with the simulator not
/// real-time). Answers after the wait are seen at the next tick, and
/// `published_by_ndapd` stays exact either way.
fn spin_fraction(trigger: Trigger) -> f64 {
    match trigger {
        Trigger::Clock => 0.25,
        _ => 0.9,
    }
}

/// The CPUs other than `cpu` (the load's CPUs).
pub fn other_cpus(cpu: Option<u32>) -> Vec<u32> {
    let n = std::thread::available_parallelism().map_or(1, |n| n.get()) as u32;
    (0..n).filter(|c| Some(*c) != cpu).collect()
}

/// Checks that stress-ng can run, before anything starts.
pub fn check_stress(cpu: Option<u32>) -> Result<()> {
    if cpu.is_none() {
        bail!(
            "--stress needs --cpu: the load runs on the other CPUs, so the servo CPU must be fixed"
        );
    }
    if other_cpus(cpu).is_empty() {
        bail!("--stress: this machine has one CPU, so there is no other core to load");
    }
    if !installed("stress-ng") {
        bail!("--stress: stress-ng is not installed (Debian/Ubuntu: apt-get install stress-ng)");
    }
    Ok(())
}

/// A bounded stress-ng CPU and memory load on the CPUs other than `cpu`,
/// ending by itself after `timeout_s` even if nothing stops it.
pub fn start_stress(cpu: Option<u32>, timeout_s: u64, log: &Path) -> Result<Proc> {
    let args = [
        "--cpu",
        "1",
        "--vm",
        "1",
        "--vm-bytes",
        STRESS_VM_BYTES,
        "--timeout",
        &format!("{timeout_s}s"),
    ]
    .map(String::from);
    children::spawn(
        "stress-ng",
        Path::new("stress-ng"),
        &args,
        output_to(Some(log))?,
        Some(other_cpus(cpu)),
    )
}

fn tail(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(8)..].join("\n    ")
}

fn interrupted() -> Result<()> {
    if ndap_rt::signals::terminate_requested() {
        bail!("interrupted: stopped every process the benchmark had started");
    }
    Ok(())
}

fn alive(child: &mut Proc, log: &Path) -> Result<()> {
    if let Some(status) = child.exited() {
        bail!(
            "{} exited early ({status}); the end of its log {}:\n    {}",
            child.name,
            log.display(),
            tail(log)
        );
    }
    Ok(())
}

fn status(client: &mut ControlClient) -> Option<StatusSnapshot> {
    client
        .call(
            &ControlRequest::new(control_op::STATS),
            Duration::from_secs(2),
        )
        .ok()
        .map(|r| r.status)
}

fn goto(client: &mut ControlClient, xy: [f64; 2]) -> bool {
    let mut req = ControlRequest::new(control_op::GOTO);
    req.x = xy[0];
    req.y = xy[1];
    client
        .call(&req, Duration::from_secs(2))
        .is_ok_and(|r| r.result == ndap_rt::wire::control_result::OK)
}

struct Steady {
    servo: Option<(u64, u64)>,
    process: Option<(u64, u64)>,
    rss_kib: Option<u64>,
}

fn steady(pid: u32, servo_tid: Option<u32>) -> Steady {
    Steady {
        servo: servo_tid.and_then(|t| procfs::thread_faults(pid, t)),
        process: procfs::process_faults(pid),
        rss_kib: procfs::rss_kib(pid),
    }
}

fn delta(a: Option<(u64, u64)>, b: Option<(u64, u64)>) -> Option<(u64, u64)> {
    Some((b?.0.saturating_sub(a?.0), b?.1.saturating_sub(a?.1)))
}

fn histogram_from(v: &Value) -> Histogram {
    let mut h = Histogram::new();
    if let Some(buckets) = v["buckets_ns"].as_array() {
        for b in buckets {
            if let (Some(ns), Some(n)) = (b[0].as_u64(), b[1].as_u64()) {
                h.record_n(ns, n);
            }
        }
    }
    h
}

/// One trigger's phase.
pub fn phase(o: &PhaseOptions, trigger: Trigger) -> Result<PhaseResult> {
    let name = trigger_name(trigger);
    let instance = format!("bench-latency-{}-{name}", std::process::id());
    let mut config = Config::shipped_default();
    config.ipc.instance = instance.clone();
    config.robot.profile = o.profile;
    config.servo_loop.rate_hz = o.rate_hz;
    config.servo_loop.priority = o.priority;
    config.servo_loop.cpu = o.cpu;
    config.servo_loop.trigger = trigger;
    config.sim.rate_hz = o.rate_hz;
    // The simulator runs without real-time priority; under --stress a
    // scheduling hiccup of tens of ms is possible, and a stale FAULT would
    // stop the motion this benchmark needs. Stale events are still counted
    // and reported.
    config.safety.stale_cycles = o.rate_hz.clamp(1, 10_000);
    // The config is written to the phase's work directory, so its weights
    // paths must not stay relative to the shipped config's.
    config.pin_weights_paths();
    config
        .validate()
        .map_err(|p| anyhow::anyhow!("invalid bench config: {p:?}"))?;
    let file = o.work_dir.join(format!("{name}.toml"));
    std::fs::write(&file, config.to_toml_string())
        .with_context(|| format!("cannot write {}", file.display()))?;
    let probe_path = o.work_dir.join(format!("{name}-e2e.json"));
    let _ = std::fs::remove_file(&probe_path);
    let sim_log = o.work_dir.join(format!("{name}-ndap-sim.log"));
    let daemon_log = o.work_dir.join(format!("{name}-ndapd.log"));

    // Children are dropped (stopped) in reverse order of creation: stress,
    // cyclictest, ndapd (it brakes while the simulator still answers), sim.
    // The simulator plays the robot's driver, which runs real-time on a
    // robot: SCHED_FIFO below the servo loop, on the other CPUs. Without it,
    // its wait for each answer (SCHED_OTHER, next to other work) measured
    // its own scheduling more than the daemon.
    let sim_priority = o.priority.saturating_sub(10).max(1);
    let mut sim = children::spawn_with(
        "ndap-sim",
        o.sim_binary,
        &[
            "--config".into(),
            file.display().to_string(),
            "--realtime".into(),
            "--latency-probe".into(),
            probe_path.display().to_string(),
            "--latency-probe-seconds".into(),
            o.seconds.to_string(),
            "--latency-probe-spin".into(),
            spin_fraction(trigger).to_string(),
        ],
        output_to(Some(&sim_log))?,
        Some(other_cpus(o.cpu)),
        Some(sim_priority),
    )?;
    std::thread::sleep(Duration::from_millis(300));
    alive(&mut sim, &sim_log)?;
    let mut daemon = children::spawn(
        "ndapd",
        o.daemon_binary,
        &["--config".into(), file.display().to_string()],
        output_to(Some(&daemon_log))?,
        None,
    )?;

    // Wait for IDLE.
    let started = Instant::now();
    let mut client = loop {
        interrupted()?;
        alive(&mut sim, &sim_log)?;
        alive(&mut daemon, &daemon_log)?;
        if started.elapsed() > START_BOUND {
            bail!(
                "ndapd did not reach IDLE within {} s; the end of its log {}:\n    {}",
                START_BOUND.as_secs(),
                daemon_log.display(),
                tail(&daemon_log)
            );
        }
        if let Ok(mut c) = ControlClient::connect(&instance)
            && let Some(s) = status(&mut c)
            && s.supervisor_state == SupervisorState::Idle.code()
        {
            break c;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let pid = daemon.pid();
    let servo_tid = procfs::thread_named(pid, "ndapd-servo");

    let stress_log = o.work_dir.join(format!("{name}-stress-ng.log"));
    let window = Duration::from_secs_f64(o.seconds);
    let bound = WARMUP + window + Duration::from_secs(10);
    let mut stress = if o.stress {
        Some(start_stress(o.cpu, bound.as_secs() + 5, &stress_log)?)
    } else {
        None
    };
    let cyclic = Cyclictest::start(
        o.rate_hz,
        o.priority,
        o.cpu,
        (WARMUP + window).as_secs_f64() + 0.5,
        &o.work_dir.join(format!("{name}-cyclictest.txt")),
    )?;

    // Run: GOTO targets all over the table until the probe has written its
    // window (or the bound runs out).
    let run_start = Instant::now();
    let mut next_goto = run_start;
    let mut k = 0;
    let mut gotos_refused = 0u64;
    let mut at_window_start: Option<Steady> = None;
    let status_before = status(&mut client);
    while !probe_path.exists() {
        interrupted()?;
        alive(&mut sim, &sim_log)?;
        alive(&mut daemon, &daemon_log)?;
        if let Some(s) = stress.as_mut() {
            alive(s, &stress_log)?;
        }
        if run_start.elapsed() > bound {
            bail!(
                "ndap-sim wrote no latency report within {} s (did ndapd answer its states?); the end of its log {}:\n    {}",
                bound.as_secs(),
                sim_log.display(),
                tail(&sim_log)
            );
        }
        if at_window_start.is_none() && run_start.elapsed() >= WARMUP {
            at_window_start = Some(steady(pid, servo_tid));
        }
        if Instant::now() >= next_goto {
            if !goto(&mut client, GOTO_TARGETS[k % GOTO_TARGETS.len()]) {
                gotos_refused += 1;
            }
            k += 1;
            next_goto += GOTO_EVERY;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let at_end = steady(pid, servo_tid);
    let final_status = status(&mut client);
    let cyclic_result: Option<Result<CyclictestResult>> =
        cyclic.map(|c| c.finish(Duration::from_secs(5)));
    if let Some(s) = stress.as_mut() {
        s.terminate();
    }
    drop(client);
    let daemon_exit = daemon.terminate().status();
    sim.terminate();

    let probe: Value = serde_json::from_str(
        &std::fs::read_to_string(&probe_path)
            .with_context(|| format!("cannot read {}", probe_path.display()))?,
    )
    .with_context(|| format!("{}: not the probe's JSON", probe_path.display()))?;
    let received = histogram_from(&probe["received"]);
    let answered = histogram_from(&probe["answered"]);
    let st = final_status.unwrap_or_default();
    let start = at_window_start.unwrap_or(Steady {
        servo: None,
        process: None,
        rss_kib: None,
    });
    let servo_faults = delta(start.servo, at_end.servo);
    let process_faults = delta(start.process, at_end.process);

    // Print.
    println!();
    println!(
        "trigger {name}: ndapd + ndap-sim processes over iceoryx2, {} at {} Hz, priority {}, CPU {} (ndap-sim: FIFO {sim_priority}, CPU {:?}), {:.0} s window{}",
        o.profile.name(),
        o.rate_hz,
        o.priority,
        o.cpu.map_or("any".into(), |c| c.to_string()),
        other_cpus(o.cpu),
        o.seconds,
        if o.stress {
            format!(
                ", stress-ng --cpu 1 --vm 1 --vm-bytes {STRESS_VM_BYTES} on CPU {:?}",
                other_cpus(o.cpu)
            )
        } else {
            String::new()
        }
    );
    let wake_label = match trigger {
        Trigger::Clock => "ndapd servo (clock → cycle)",
        _ => "ndapd servo (state → cycle)",
    };
    print_header("  wake-up latency (µs)");
    print_row(
        wake_label,
        &st.wakeup_latency,
        &format!(
            "overruns {} ({} cycles skipped)",
            st.overruns, st.missed_cycles
        ),
    );
    let cyc = match &cyclic_result {
        Some(Ok(r)) => {
            let s = r.latency.summary();
            print_row(
                "cyclictest",
                &s,
                &format!("{} wake-ups ≥ 1 period late", r.over_period),
            );
            Some(s)
        }
        Some(Err(e)) => {
            println!("  cyclictest: {e:#}");
            None
        }
        None => {
            println!("  {INSTALL_HINT}");
            None
        }
    };
    let diff_us = |a: u64, b: u64| (a as f64 - b as f64) / 1e3;
    if let (Some(c), Trigger::Clock) = (&cyc, trigger) {
        let d = diff_us(st.wakeup_latency.p99_ns, c.p99_ns);
        println!(
            "  p99 ndapd − cyclictest: {d:+.1} µs (target ≤ +20 µs: {})",
            if d <= 20.0 { "met" } else { "missed" }
        );
    }
    print_header("  end to end, state → command (µs)");
    let e2e = received.summary();
    print_row("received back in ndap-sim", &e2e, "");
    print_row("published by ndapd", &answered.summary(), "");
    println!(
        "  {} of {} states answered in the window ({} seen only at the next tick)",
        probe["answered_states"], probe["states"], probe["answered_after_the_wait"]
    );
    if let Some(c) = &cyc {
        let d = diff_us(e2e.p99_ns, c.p99_ns);
        let verdict = match trigger {
            Trigger::State => {
                if d <= 50.0 {
                    "target ≤ +50 µs: met"
                } else {
                    "target ≤ +50 µs: missed"
                }
            }
            _ => "no target: a clock-triggered daemon answers at its own next cycle",
        };
        println!("  p99 end to end − cyclictest: {d:+.1} µs ({verdict})");
    }
    let pair =
        |p: Option<(u64, u64)>| p.map_or("?".into(), |(a, b)| format!("{a} minor / {b} major"));
    println!(
        "  steady state over the window: ndapd servo thread {} page faults; whole process {}; RSS {} → {} KiB",
        pair(servo_faults),
        pair(process_faults),
        start.rss_kib.map_or("?".into(), |v| v.to_string()),
        at_end.rss_kib.map_or("?".into(), |v| v.to_string()),
    );
    println!(
        "  ndapd: {} cycles, final state {}, {} stale events, {} rejected states, {} refused GOTOs; stopped: {}",
        st.cycles,
        ndap_daemon::control::state_name(st.supervisor_state),
        st.stale_events,
        st.rejected_states,
        gotos_refused,
        daemon_exit.map_or("killed after 5 s".into(), |s| s.to_string())
    );

    let cyc_json = |f: &dyn Fn(&CyclictestResult) -> Value| match &cyclic_result {
        Some(Ok(r)) => f(r),
        _ => Value::Null,
    };
    let report = json!({
        "trigger": name,
        "window_s": o.seconds,
        "sim_sched_fifo_priority": sim_priority,
        "sim_wait_fraction_of_period": spin_fraction(trigger),
        "sim_cpus": other_cpus(o.cpu),
        "wakeup_latency": {
            "ndapd": summary_json(&st.wakeup_latency),
            "ndapd_meaning": match trigger { Trigger::Clock => "clock deadline to cycle start", _ => "state publication to cycle start" },
            "ndapd_note": "ndapd's histogram covers its whole run, start-up included",
            "cyclictest": cyc_json(&|r| summary_json(&r.latency.summary())),
            "p99_ndapd_minus_cyclictest_us": cyc.map(|c| diff_us(st.wakeup_latency.p99_ns, c.p99_ns)),
        },
        "overruns": {
            "ndapd_overruns": st.overruns,
            "ndapd_missed_cycles": st.missed_cycles,
            "cyclictest_wakeups_over_one_period": cyc_json(&|r| json!(r.over_period)),
        },
        "end_to_end": {
            "received_in_sim": summary_json(&e2e),
            "published_by_ndapd": summary_json(&answered.summary()),
            "states": probe["states"],
            "answered_states": probe["answered_states"],
            "answered_after_the_wait": probe["answered_after_the_wait"],
            "p99_received_minus_cyclictest_us": cyc.map(|c| diff_us(e2e.p99_ns, c.p99_ns)),
        },
        "steady_state": {
            "servo_thread_minor_faults": servo_faults.map(|f| f.0),
            "servo_thread_major_faults": servo_faults.map(|f| f.1),
            "process_minor_faults": process_faults.map(|f| f.0),
            "process_major_faults": process_faults.map(|f| f.1),
            "rss_kib_window_start": start.rss_kib,
            "rss_kib_window_end": at_end.rss_kib,
            "allocations": Value::Null,
            "allocations_note": "not observable from outside a process; counted on the same servo loop in servo_in_process",
        },
        "ndapd": {
            "cycles": st.cycles,
            "cycles_before_window": status_before.map(|s| s.cycles),
            "final_state": ndap_daemon::control::state_name(st.supervisor_state),
            "stale_events": st.stale_events,
            "rejected_states": st.rejected_states,
            "robot_fault_code": st.robot_fault_code,
            "refused_gotos": gotos_refused,
            "stopped_cleanly": daemon_exit.is_some_and(|s| s.success()),
        },
        "logs": {
            "ndapd": daemon_log.display().to_string(),
            "ndap_sim": sim_log.display().to_string(),
        },
    });
    Ok(PhaseResult {
        report,
        e2e_received: received,
        cyclictest: match cyclic_result {
            Some(Ok(r)) => Some(r.latency),
            _ => None,
        },
        ndapd_wakeup: st.wakeup_latency,
        cyclictest_summary: cyc,
        e2e_summary: e2e,
        servo_faults,
    })
}

/// A scratch directory for one run's configs, logs and raw outputs.
pub fn work_dir() -> Result<PathBuf> {
    let dir = std::env::temp_dir().join(format!("ndap-bench-latency-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    Ok(dir)
}
