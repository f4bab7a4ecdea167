//! End-to-end latency as the robot sees it: from a RobotState published
//! by the simulator to the JointCommand that answers it (its `state_seq`),
//! received back here. Used by `ndap bench latency` through
//! `ndap-sim --latency-probe PATH`.
//!
//! Two numbers per answered state, both on CLOCK_MONOTONIC (one machine, so
//! the two processes share the clock):
//! - `received`: the simulator's receive time − the state's `stamp_ns`. After
//!   each publication the simulator polls its command port for the answer
//!   for up to a fraction of a period (`spin_fraction`, default
//!   [`SPIN_FRACTION`]; busy-waiting, so the receive
//!   time is exact to the poll's cost); an answer that comes later is seen at
//!   the next tick, as a simulator that polls once per tick would see it.
//! - `answered`: the command's own `stamp_ns` (set by the daemon right before
//!   it publishes) − the state's `stamp_ns`, which does not depend on how the
//!   simulator polls.
//!
//! The probe measures a window of `window_s` seconds that starts
//! [`WARMUP_NS`] after the first answered state (so the daemon's start-up is
//! not in it), then writes its histograms as JSON to its file, once.

use ndap_rt::stats::Histogram;
use ndap_rt::wire::{JointCommand, LatencySummary, RobotState};
use std::path::PathBuf;

/// Warm-up after the first answer before the window starts, ns.
pub const WARMUP_NS: u64 = 1_000_000_000;
/// Default fraction of a period the simulator waits for each answer.
pub const SPIN_FRACTION: f64 = 0.9;
const RING: usize = 256;

#[derive(Clone, Copy, Default)]
struct Sent {
    seq: u64,
    stamp_ns: u64,
    answered: bool,
}

pub struct LatencyProbe {
    path: PathBuf,
    window_ns: u64,
    ring: [Sent; RING],
    window_start_ns: Option<u64>,
    received: Histogram,
    answered: Histogram,
    states_in_window: u64,
    answered_late: u64,
    written: bool,
    spin_fraction: f64,
}

impl LatencyProbe {
    pub fn new(path: PathBuf, window_s: f64) -> Self {
        Self::with_spin(path, window_s, SPIN_FRACTION)
    }

    /// `spin_fraction`: how much of a period to wait for each answer.
    pub fn with_spin(path: PathBuf, window_s: f64, spin_fraction: f64) -> Self {
        Self {
            path,
            window_ns: (window_s.max(0.0) * 1e9) as u64,
            ring: [Sent::default(); RING],
            window_start_ns: None,
            received: Histogram::new(),
            answered: Histogram::new(),
            states_in_window: 0,
            answered_late: 0,
            written: false,
            spin_fraction: spin_fraction.clamp(0.0, 0.95),
        }
    }

    pub fn spin_fraction(&self) -> f64 {
        self.spin_fraction
    }

    fn in_window(&self, t: u64) -> bool {
        self.window_start_ns
            .is_some_and(|s| t >= s && t < s + self.window_ns)
    }

    /// A state was just published.
    pub fn published(&mut self, s: &RobotState) {
        self.ring[(s.seq as usize) % RING] = Sent {
            seq: s.seq,
            stamp_ns: s.stamp_ns,
            answered: false,
        };
        if self.in_window(s.stamp_ns) {
            self.states_in_window += 1;
        }
    }

    /// A command was received at `now_ns`; `late` when it was picked up at a
    /// tick rather than by the wait after publication. Returns whether it
    /// answers `waiting_for`.
    pub fn received(
        &mut self,
        c: &JointCommand,
        now_ns: u64,
        late: bool,
        waiting_for: u64,
    ) -> bool {
        let slot = &mut self.ring[(c.state_seq as usize) % RING];
        if slot.seq != c.state_seq || slot.seq == 0 || slot.answered {
            return c.state_seq >= waiting_for;
        }
        slot.answered = true;
        let stamp = slot.stamp_ns;
        if self.window_start_ns.is_none() {
            self.window_start_ns = Some(now_ns + WARMUP_NS);
        }
        if self.in_window(stamp) {
            self.received.record(now_ns.saturating_sub(stamp));
            self.answered.record(c.stamp_ns.saturating_sub(stamp));
            if late {
                self.answered_late += 1;
            }
        }
        c.state_seq >= waiting_for
    }

    /// Writes the report once the window is over (call every tick).
    pub fn maybe_write(&mut self, now_ns: u64) -> std::io::Result<bool> {
        let over = self
            .window_start_ns
            .is_some_and(|s| now_ns >= s + self.window_ns + 100_000_000);
        if self.written || !over {
            return Ok(false);
        }
        self.written = true;
        let report = serde_json::json!({
            "window_s": self.window_ns as f64 / 1e9,
            "states": self.states_in_window,
            "answered_states": self.received.count(),
            "answered_after_the_wait": self.answered_late,
            "spin_fraction_of_period": self.spin_fraction,
            "received": histogram_json(&self.received),
            "answered": histogram_json(&self.answered),
        });
        // Written to a temporary name and renamed, so a reader never sees
        // half a file.
        let tmp = self.path.with_extension("tmp");
        std::fs::write(&tmp, serde_json::to_string_pretty(&report)?)?;
        std::fs::rename(&tmp, &self.path)?;
        Ok(true)
    }
}

fn summary_json(s: &LatencySummary) -> serde_json::Value {
    serde_json::json!({
        "count": s.count,
        "p50_us": s.p50_ns as f64 / 1e3,
        "p99_us": s.p99_ns as f64 / 1e3,
        "p999_us": s.p999_ns as f64 / 1e3,
        "max_us": s.max_ns as f64 / 1e3,
    })
}

/// A histogram as its summary plus its non-empty buckets
/// (`[largest value in the bucket ns, count]`), so a reader can rebuild it.
pub fn histogram_json(h: &Histogram) -> serde_json::Value {
    serde_json::json!({
        "summary": summary_json(&h.summary()),
        "buckets_ns": h.buckets().map(|(v, c)| [v, c]).collect::<Vec<_>>(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(seq: u64, stamp_ns: u64) -> RobotState {
        RobotState {
            seq,
            stamp_ns,
            ..RobotState::zeroed()
        }
    }

    fn answer(state_seq: u64, stamp_ns: u64) -> JointCommand {
        JointCommand {
            seq: state_seq,
            state_seq,
            stamp_ns,
            ..JointCommand::zeroed()
        }
    }

    #[test]
    fn measures_only_the_window_and_each_state_once() {
        let dir = std::env::temp_dir().join(format!("ndap-probe-{}", std::process::id()));
        let _ = std::fs::create_dir_all(&dir);
        let path = dir.join("probe.json");
        let mut p = LatencyProbe::new(path.clone(), 1.0);
        // First answer at t = 1 ms: the window is [1.001 s, 2.001 s).
        p.published(&state(1, 0));
        assert!(p.received(&answer(1, 10_000), 1_000_000, false, 1));
        let ms = 1_000_000u64;
        for k in 0..2000u64 {
            let t = 1_000 * ms + k * ms;
            let seq = 2 + k;
            p.published(&state(seq, t));
            assert!(p.received(&answer(seq, t + 20_000), t + 30_000, false, seq));
            // A repeat answer to the same state is not counted twice.
            p.received(&answer(seq, t + 40_000), t + 50_000, true, seq + 1);
            p.maybe_write(t + 60_000).unwrap();
        }
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        // States stamped in [1.001, 2.001) s: k = 1..=1000.
        assert_eq!(v["answered_states"], 1000);
        assert_eq!(v["states"], 1000);
        assert_eq!(v["answered_after_the_wait"], 0);
        let r = v["received"]["summary"]["p50_us"].as_f64().unwrap();
        assert!((29.0..=31.0).contains(&r), "{r}");
        let a = v["answered"]["summary"]["max_us"].as_f64().unwrap();
        assert!((19.0..=21.0).contains(&a), "{a}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
