//! How ndapctl shows a status snapshot: a human-readable page and JSON.

use crate::control::state_name;
use ndap_rt::wire::{LatencySummary, StatusSnapshot, WIRE_ERROR_NAMES, fault, run_blocker};
use serde_json::{Value, json};

fn us(ns: u64) -> f64 {
    ns as f64 / 1e3
}

/// A counter that may be unknown (u64::MAX), as JSON.
fn known(v: u64) -> Value {
    if v == u64::MAX { Value::Null } else { json!(v) }
}

/// The rejected states by reason, as JSON: every reason, zero or not.
fn rejected_json(s: &StatusSnapshot) -> Value {
    WIRE_ERROR_NAMES
        .iter()
        .zip(s.rejected_by_reason)
        .map(|(name, n)| (name.to_string(), json!(n)))
        .collect::<serde_json::Map<_, _>>()
        .into()
}

/// The reasons that rejected a state, e.g. "not_finite 2, out_of_range 1".
fn rejected_text(s: &StatusSnapshot) -> String {
    WIRE_ERROR_NAMES
        .iter()
        .zip(s.rejected_by_reason)
        .filter(|(_, n)| *n > 0)
        .map(|(name, n)| format!("{name} {n}"))
        .collect::<Vec<_>>()
        .join(", ")
}

fn latency_json(l: &LatencySummary) -> Value {
    json!({
        "count": l.count,
        "p50_us": us(l.p50_ns),
        "p99_us": us(l.p99_ns),
        "p999_us": us(l.p999_ns),
        "max_us": us(l.max_ns),
    })
}

pub fn to_json(s: &StatusSnapshot) -> Value {
    json!({
        "state": state_name(s.supervisor_state),
        "state_code": s.supervisor_state,
        "mode": mode_name(s.mode),
        "mode_code": s.mode,
        "uptime_s": s.uptime_ns as f64 / 1e9,
        "cycles": s.cycles,
        "configured_rate_hz": s.configured_rate_hz,
        "achieved_rate_hz": s.achieved_rate_hz,
        "wakeup_latency": latency_json(&s.wakeup_latency),
        "cycle_time": latency_json(&s.cycle_time),
        "planner_latency": latency_json(&s.planner_latency),
        "planner_cpu_time": latency_json(&s.planner_cpu_time),
        "after_publish_time": latency_json(&s.after_publish_time),
        "ruckig": ruckig_json(s),
        "overruns": s.overruns,
        "missed_cycles": s.missed_cycles,
        "rejected_states": s.rejected_states,
        "rejected_states_by_reason": rejected_json(s),
        "stale_events": s.stale_events,
        "state_age_ms": if s.state_age_ns == u64::MAX { Value::Null } else { json!(s.state_age_ns as f64 / 1e6) },
        "commands_published": s.commands_published,
        "last_fault": s.last_fault,
        "last_fault_reason": s.last_fault_reason.as_str(),
        "robot_fault": fault::name(s.robot_fault_code),
        "ee_mm": [s.ee_xy[0] * 1e3, s.ee_xy[1] * 1e3],
        "target_mm": if s.target_xy[0].is_finite() { json!([s.target_xy[0] * 1e3, s.target_xy[1] * 1e3]) } else { Value::Null },
        "mode_switches": s.mode_switches,
        "handoffs": s.handoffs,
        "fallbacks": s.fallbacks,
        "run_blockers": run_blocker::describe(s.run_blockers).collect::<Vec<_>>(),
        "run_blocker_bits": s.run_blockers,
        "object_valid": s.object_valid != 0,
        "object_invalid_states": s.object_invalid_states,
        "episode": s.episode,
        "episode_changes": s.episode_changes,
        "servo_thread": servo_thread_json(s),
        "stats_resets": s.stats_resets,
        "stats_window_s": s.stats_window_ns as f64 / 1e9,
    })
}

/// The servo thread's allocations and page faults since its loop started.
fn servo_thread_json(s: &StatusSnapshot) -> Value {
    json!({
        "system_allocations": s.servo_system_allocations,
        "pool_allocations": s.servo_pool_allocations,
        "minor_page_faults": known(s.servo_minor_faults),
        "major_page_faults": known(s.servo_major_faults),
    })
}

fn servo_thread_text(s: &StatusSnapshot) -> String {
    let faults = if s.servo_minor_faults == u64::MAX {
        "page faults unknown".to_string()
    } else {
        format!(
            "{} minor / {} major page faults",
            s.servo_minor_faults, s.servo_major_faults
        )
    };
    format!(
        "servo thread     {} system / {} pool allocations, {faults} since its loop started",
        s.servo_system_allocations, s.servo_pool_allocations
    )
}

/// ruckig's recalculations and the staging of the next cycle's
/// trajectory after the publish, since start-up.
fn ruckig_json(s: &StatusSnapshot) -> Value {
    json!({
        "recalculations": s.ruckig_recalculations,
        "staged": s.staged_trajectories,
        "staged_used": s.staged_hits,
        "staged_discarded": s.staged_misses,
    })
}

fn ruckig_text(s: &StatusSnapshot) -> String {
    format!(
        "ruckig: {} new trajectories since start-up; {} computed ahead after a publish ({} used by the next cycle, {} discarded)",
        s.ruckig_recalculations, s.staged_trajectories, s.staged_hits, s.staged_misses
    )
}

/// How long the timing statistics cover, e.g. "12.0 s" or "3.5 s since
/// the last reset".
fn window_text(s: &StatusSnapshot) -> String {
    let secs = s.stats_window_ns as f64 / 1e9;
    if s.stats_resets == 0 {
        format!("{secs:.1} s")
    } else {
        format!("{secs:.1} s since the last reset")
    }
}

fn latency_line(name: &str, l: &LatencySummary) -> String {
    format!(
        "{name:<16} p50 {:>8.1} µs   p99 {:>8.1} µs   max {:>9.1} µs   ({} samples)",
        us(l.p50_ns),
        us(l.p99_ns),
        us(l.max_ns),
        l.count
    )
}

/// `ndapctl stats`: the timing distributions only, with p99.9.
pub fn stats_text(instance: &str, s: &StatusSnapshot) -> String {
    let row = |name: &str, l: &LatencySummary| {
        format!(
            "{name:<16} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>10}",
            us(l.p50_ns),
            us(l.p99_ns),
            us(l.p999_ns),
            us(l.max_ns),
            l.count
        )
    };
    [
        format!("ndapd '{instance}' timing (µs), over {}", window_text(s)),
        format!(
            "{:<16} {:>9} {:>9} {:>9} {:>9} {:>10}",
            "", "p50", "p99", "p99.9", "max", "samples"
        ),
        row("wake-up latency", &s.wakeup_latency),
        row("cycle time", &s.cycle_time),
        // The servo thread's work after the publish (the next cycle's
        // staged trajectory): off the latency path, inside the period.
        row("after publish", &s.after_publish_time),
        row("planner latency", &s.planner_latency),
        // The same steps on the planner thread's own clock: latency minus
        // CPU time is time spent waiting for a CPU.
        row("planner CPU time", &s.planner_cpu_time),
        format!(
            "loop rate {:.1} of {:.0} Hz; {} overruns, {} cycles skipped",
            s.achieved_rate_hz, s.configured_rate_hz, s.overruns, s.missed_cycles
        ),
        ruckig_text(s),
    ]
    .join("\n")
}

/// `ndapctl stats --json`.
pub fn stats_json(s: &StatusSnapshot) -> Value {
    json!({
        "uptime_s": s.uptime_ns as f64 / 1e9,
        "window_s": s.stats_window_ns as f64 / 1e9,
        "resets": s.stats_resets,
        "configured_rate_hz": s.configured_rate_hz,
        "achieved_rate_hz": s.achieved_rate_hz,
        "wakeup_latency": latency_json(&s.wakeup_latency),
        "cycle_time": latency_json(&s.cycle_time),
        "planner_latency": latency_json(&s.planner_latency),
        "planner_cpu_time": latency_json(&s.planner_cpu_time),
        "after_publish_time": latency_json(&s.after_publish_time),
        "ruckig": ruckig_json(s),
        "overruns": s.overruns,
        "missed_cycles": s.missed_cycles,
    })
}

/// Name of a planner mode code (`StatusSnapshot::mode`).
pub fn mode_name(code: u32) -> &'static str {
    use ndap_models::planner::PlanMode;
    [PlanMode::Policy, PlanMode::Mppi, PlanMode::Scripted]
        .into_iter()
        .find(|m| m.code() == code)
        .map_or("none", PlanMode::name)
}

pub fn to_text(instance: &str, s: &StatusSnapshot) -> String {
    let age = if s.state_age_ns == u64::MAX {
        "no state received yet".to_string()
    } else {
        format!("{:.1} ms", s.state_age_ns as f64 / 1e6)
    };
    let fault_line = if s.last_fault == 0 {
        "none".to_string()
    } else {
        s.last_fault_reason.as_str().to_string()
    };
    [
        format!("ndapd '{instance}': {}", state_name(s.supervisor_state)),
        format!(
            "mode             {} ({} switches; NDAP: {} hand-offs, {} fallbacks)",
            mode_name(s.mode),
            s.mode_switches,
            s.handoffs,
            s.fallbacks
        ),
        format!(
            "uptime           {:.1} s, {} cycles",
            s.uptime_ns as f64 / 1e9,
            s.cycles
        ),
        format!(
            "loop rate        {:.1} Hz achieved of {:.0} Hz configured",
            s.achieved_rate_hz, s.configured_rate_hz
        ),
        latency_line("wake-up latency", &s.wakeup_latency),
        latency_line("cycle time", &s.cycle_time),
        format!(
            "overruns         {} ({} cycles skipped)",
            s.overruns, s.missed_cycles
        ),
        format!(
            "rejected states  {}{}   stale events {}",
            s.rejected_states,
            match rejected_text(s) {
                by if by.is_empty() => by,
                by => format!(" ({by})"),
            },
            s.stale_events
        ),
        format!("newest state     {age} old"),
        format!("last fault       {fault_line}"),
        format!("robot            {}", fault::name(s.robot_fault_code)),
        format!(
            "pusher           ({:.1}, {:.1}) mm   target {}",
            s.ee_xy[0] * 1e3,
            s.ee_xy[1] * 1e3,
            if s.target_xy[0].is_finite() {
                format!(
                    "({:.1}, {:.1}) mm",
                    s.target_xy[0] * 1e3,
                    s.target_xy[1] * 1e3
                )
            } else {
                "none".to_string()
            }
        ),
        format!("commands sent    {}", s.commands_published),
        servo_thread_text(s),
        format!(
            "robot stream     episode {} ({} changes), object pose {} ({} states without one)",
            s.episode,
            s.episode_changes,
            if s.object_valid != 0 {
                "valid"
            } else {
                "missing"
            },
            s.object_invalid_states
        ),
        waiting_line(s),
    ]
    .join("\n")
}

/// What RUN lacks ("waiting: …"), or "ready" when nothing is missing.
fn waiting_line(s: &StatusSnapshot) -> String {
    let missing: Vec<&str> = run_blocker::describe(s.run_blockers).collect();
    if missing.is_empty() {
        "run              ready".to_string()
    } else {
        format!("run              waiting: {}", missing.join("; "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_names_what_run_waits_for() {
        let mut s = StatusSnapshot::default();
        assert!(to_text("t", &s).ends_with("run              ready"));
        assert_eq!(to_json(&s)["run_blockers"], json!([]));
        s.run_blockers = run_blocker::NO_OBJECT_POSE | run_blocker::NO_CHUNK;
        s.object_invalid_states = 12;
        let text = to_text("t", &s);
        assert!(
            text.ends_with(
                "run              waiting: no valid object pose (RobotState.object_valid = 0): \
                 the planner does not run; no action chunk from the planner yet for this RUN"
            ),
            "{text}"
        );
        assert!(
            text.contains("object pose missing (12 states without one)"),
            "{text}"
        );
        let j = to_json(&s);
        assert_eq!(j["run_blockers"].as_array().unwrap().len(), 2);
        assert_eq!(j["servo_thread"]["minor_page_faults"], 0);
        assert_eq!(j["object_valid"], false);
        assert_eq!(j["run_blocker_bits"], 3);
    }

    #[test]
    fn rejected_states_by_reason_and_the_servo_threads_memory() {
        let mut s = StatusSnapshot {
            rejected_states: 3,
            rejected_by_reason: [0, 0, 2, 1, 0],
            servo_system_allocations: 0,
            servo_pool_allocations: 1500,
            servo_minor_faults: u64::MAX,
            servo_major_faults: u64::MAX,
            ..StatusSnapshot::default()
        };
        let j = to_json(&s);
        assert_eq!(j["rejected_states"], 3);
        assert_eq!(
            j["rejected_states_by_reason"],
            json!({"abi_version": 0, "n_joints": 0, "not_finite": 2, "out_of_range": 1, "seq_regressed": 0})
        );
        assert_eq!(j["servo_thread"]["pool_allocations"], 1500);
        assert_eq!(j["servo_thread"]["minor_page_faults"], Value::Null);
        let text = to_text("t", &s);
        assert!(
            text.contains("rejected states  3 (not_finite 2, out_of_range 1)   stale events 0"),
            "{text}"
        );
        assert!(
            text.contains("servo thread     0 system / 1500 pool allocations, page faults unknown"),
            "{text}"
        );
        s.servo_minor_faults = 4;
        s.servo_major_faults = 0;
        s.stats_resets = 1;
        s.stats_window_ns = 2_500_000_000;
        assert!(to_text("t", &s).contains("4 minor / 0 major page faults"));
        assert!(stats_text("t", &s).contains("over 2.5 s since the last reset"));
        assert_eq!(stats_json(&s)["resets"], 1);
    }
}
