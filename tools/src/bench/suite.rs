//! `ndap bench latency` as a whole: the in-process servo phase, then one
//! process phase per trigger, the targets checked on what was measured in
//! the same run, the JSON report and the histogram figure.

use super::latency::{self, PhaseOptions, PhaseResult, trigger_name};
use super::plot;
use super::servo_inproc::{LoopBenchOptions, loop_bench};
use anyhow::{Result, bail};
use ndap_config::{RobotProfile, Trigger};
use ndap_rt::stats::Histogram;
use serde_json::{Value, json};
use std::path::PathBuf;

pub struct LatencyOptions {
    pub seconds: f64,
    pub rate_hz: u32,
    pub priority: u8,
    /// CPU of the servo thread and of cyclictest (the load takes the others).
    pub cpu: Option<u32>,
    pub profile: RobotProfile,
    /// Triggers of the process phases, in order.
    pub triggers: Vec<Trigger>,
    pub stress: bool,
    /// Also run the in-process servo phase (allocations, stage costs).
    pub servo_phase: bool,
    pub sim_binary: PathBuf,
    pub daemon_binary: PathBuf,
    pub plot: Option<PathBuf>,
}

/// Rejects settings the run cannot honour, before anything starts.
pub fn validate(o: &LatencyOptions) -> Result<()> {
    if !(10..=10_000).contains(&o.rate_hz) {
        bail!("--rate {}: must be in 10..=10000 Hz", o.rate_hz);
    }
    if !(o.seconds >= 1.0 && o.seconds <= 600.0) {
        bail!("--seconds {}: must be in 1..=600", o.seconds);
    }
    if !(1..=99).contains(&o.priority) {
        bail!("--priority {}: must be in 1..=99", o.priority);
    }
    let n = std::thread::available_parallelism().map_or(1, |n| n.get()) as u32;
    if let Some(c) = o.cpu
        && c >= n
    {
        bail!("--cpu {c}: this machine has CPUs 0..={}", n - 1);
    }
    if o.triggers.is_empty() && !o.servo_phase {
        bail!("nothing to run: no trigger and no servo phase");
    }
    if o.stress {
        latency::check_stress(o.cpu)?;
    }
    if let Some(p) = &o.plot {
        let ext = p.extension().and_then(|e| e.to_str()).unwrap_or("");
        if ext != "svg" {
            bail!(
                "--plot {}: the figure is written as SVG; give a path ending in .svg",
                p.display()
            );
        }
    }
    Ok(())
}

struct Target {
    name: String,
    value_us: f64,
    limit_us: f64,
}

/// The whole benchmark. Returns the JSON report.
pub fn run(o: &LatencyOptions) -> Result<Value> {
    validate(o)?;
    ndap_rt::signals::install_termination_handlers();
    let work_dir = latency::work_dir()?;
    println!(
        "ndap bench latency: {} at {} Hz, SCHED_FIFO priority {}, CPU {}, {:.0} s per phase{}; raw outputs in {}",
        o.profile.name(),
        o.rate_hz,
        o.priority,
        o.cpu.map_or("any".into(), |c| c.to_string()),
        o.seconds,
        if o.stress {
            format!(", stress-ng on CPU {:?}", latency::other_cpus(o.cpu))
        } else {
            String::new()
        },
        work_dir.display()
    );
    let mut series: Vec<(String, Histogram)> = Vec::new();
    let mut targets: Vec<Target> = Vec::new();
    let mut zero_checks: Vec<(String, Option<u64>)> = Vec::new();

    let servo_json = if o.servo_phase {
        // The load runs through this phase too, when asked.
        let _stress = if o.stress {
            Some(latency::start_stress(
                o.cpu,
                o.seconds.ceil() as u64 + 30,
                &work_dir.join("servo-phase-stress-ng.log"),
            )?)
        } else {
            None
        };
        println!();
        let r = loop_bench(&LoopBenchOptions {
            seconds: o.seconds,
            rate_hz: o.rate_hz,
            priority: o.priority,
            cpu: o.cpu,
            profile: o.profile,
            sim_binary: o.sim_binary.clone(),
            work_dir: work_dir.clone(),
        })?;
        if ndap_rt::signals::terminate_requested() {
            bail!("interrupted: stopped every process the benchmark had started");
        }
        series.push(("servo loop in-process: wake-up".into(), r.wakeup));
        if let Some(c) = r.cyclictest {
            series.push(("cyclictest (in-process phase)".into(), c));
            targets.push(Target {
                name: "in-process servo wake-up p99 − cyclictest p99".into(),
                value_us: (r.wakeup.summary().p99_ns as f64 - c.summary().p99_ns as f64) / 1e3,
                limit_us: 20.0,
            });
        }
        let ss = &r.report["steady_state"];
        for key in ["system_allocations", "minor_faults", "major_faults"] {
            zero_checks.push((format!("in-process servo thread {key}"), ss[key].as_u64()));
        }
        r.report
    } else {
        Value::Null
    };

    let mut phases = serde_json::Map::new();
    for &t in &o.triggers {
        let name = trigger_name(t);
        let p: PhaseResult = latency::phase(
            &PhaseOptions {
                seconds: o.seconds,
                rate_hz: o.rate_hz,
                priority: o.priority,
                cpu: o.cpu,
                profile: o.profile,
                stress: o.stress,
                sim_binary: &o.sim_binary,
                daemon_binary: &o.daemon_binary,
                work_dir: &work_dir,
            },
            t,
        )?;
        series.push((format!("end to end, trigger {name}"), p.e2e_received));
        if let Some(c) = p.cyclictest {
            series.push((format!("cyclictest (trigger {name} phase)"), c));
        }
        if let Some(c) = p.cyclictest_summary {
            match t {
                Trigger::Clock => targets.push(Target {
                    name: "ndapd wake-up p99 − cyclictest p99 (trigger clock)".into(),
                    value_us: (p.ndapd_wakeup.p99_ns as f64 - c.p99_ns as f64) / 1e3,
                    limit_us: 20.0,
                }),
                Trigger::State => targets.push(Target {
                    name: "end-to-end p99 − cyclictest p99 (trigger state)".into(),
                    value_us: (p.e2e_summary.p99_ns as f64 - c.p99_ns as f64) / 1e3,
                    limit_us: 50.0,
                }),
                Trigger::Lockstep => {}
            }
        }
        zero_checks.push((
            format!("ndapd servo thread minor faults (trigger {name})"),
            p.servo_faults.map(|f| f.0),
        ));
        zero_checks.push((
            format!("ndapd servo thread major faults (trigger {name})"),
            p.servo_faults.map(|f| f.1),
        ));
        phases.insert(name.to_string(), p.report);
    }

    println!();
    println!(
        "targets (each measured side by side in this run; the machine is shared, so read them with their spread):"
    );
    let mut target_json = Vec::new();
    for t in &targets {
        let met = t.value_us <= t.limit_us;
        println!(
            "  {:<56} {:+8.1} µs  (≤ +{:.0} µs) {}",
            t.name,
            t.value_us,
            t.limit_us,
            if met { "met" } else { "MISSED" }
        );
        target_json.push(
            json!({"name": t.name, "value_us": t.value_us, "limit_us": t.limit_us, "met": met}),
        );
    }
    for (name, v) in &zero_checks {
        let met = *v == Some(0);
        println!(
            "  {:<56} {:>8}       (= 0)     {}",
            name,
            v.map_or("?".into(), |v| v.to_string()),
            if met { "met" } else { "MISSED" }
        );
        target_json.push(json!({"name": name, "value": v, "limit": 0, "met": met}));
    }
    if let Some(path) = &o.plot {
        plot::latency_histograms(
            path,
            &format!(
                "ndap bench latency: {} Hz, priority {}{}",
                o.rate_hz,
                o.priority,
                if o.stress { ", under stress-ng" } else { "" }
            ),
            &series,
        )?;
        println!("wrote {}", path.display());
    }
    Ok(json!({
        "benchmark": "latency",
        "settings": {
            "profile": o.profile.name(),
            "rate_hz": o.rate_hz,
            "priority": o.priority,
            "cpu": o.cpu,
            "seconds": o.seconds,
            "stress": o.stress,
            "stress_cpus": if o.stress { json!(latency::other_cpus(o.cpu)) } else { Value::Null },
        },
        "machine": machine(),
        "servo_in_process": servo_json,
        "triggers": phases,
        "targets": target_json,
        "raw_outputs": work_dir.display().to_string(),
    }))
}

/// The machine, as far as it matters for timing.
fn machine() -> Value {
    let read = |p: &str| std::fs::read_to_string(p).unwrap_or_default();
    let model = read("/proc/cpuinfo")
        .lines()
        .find_map(|l| l.strip_prefix("model name"))
        .map(|l| l.trim_start_matches([' ', '\t', ':']).to_string());
    json!({
        "cpus": std::thread::available_parallelism().map_or(1, |n| n.get()),
        "cpu_model": model,
        "kernel": read("/proc/sys/kernel/osrelease").trim(),
        "rt_runtime_us": read("/proc/sys/kernel/sched_rt_runtime_us").trim(),
    })
}
