//! How ndapctl shows a status snapshot: a human-readable page and JSON.

use crate::control::state_name;
use ndap_rt::wire::{LatencySummary, StatusSnapshot, fault, run_blocker};
use serde_json::{Value, json};

fn us(ns: u64) -> f64 {
    ns as f64 / 1e3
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
        "overruns": s.overruns,
        "missed_cycles": s.missed_cycles,
        "rejected_states": s.rejected_states,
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
    })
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
        format!(
            "ndapd '{instance}' timing (µs), over {:.1} s",
            s.uptime_ns as f64 / 1e9
        ),
        format!(
            "{:<16} {:>9} {:>9} {:>9} {:>9} {:>10}",
            "", "p50", "p99", "p99.9", "max", "samples"
        ),
        row("wake-up latency", &s.wakeup_latency),
        row("cycle time", &s.cycle_time),
        row("planner latency", &s.planner_latency),
        format!(
            "loop rate {:.1} of {:.0} Hz; {} overruns, {} cycles skipped",
            s.achieved_rate_hz, s.configured_rate_hz, s.overruns, s.missed_cycles
        ),
    ]
    .join("\n")
}

/// `ndapctl stats --json`.
pub fn stats_json(s: &StatusSnapshot) -> Value {
    json!({
        "uptime_s": s.uptime_ns as f64 / 1e9,
        "configured_rate_hz": s.configured_rate_hz,
        "achieved_rate_hz": s.achieved_rate_hz,
        "wakeup_latency": latency_json(&s.wakeup_latency),
        "cycle_time": latency_json(&s.cycle_time),
        "planner_latency": latency_json(&s.planner_latency),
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
            "rejected states  {}   stale events {}",
            s.rejected_states, s.stale_events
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
        assert_eq!(j["object_valid"], false);
        assert_eq!(j["run_blocker_bits"], 3);
    }
}
