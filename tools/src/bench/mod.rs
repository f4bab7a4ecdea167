//! `ndap bench latency`: the controller's timing claims, measured on the
//! machine at hand, side by side with cyclictest in the same run.
//!
//! - [`servo_inproc`]: the servo loop on a SCHED_FIFO thread of the
//!   benchmark's own process (allocation counts, per-stage costs).
//! - [`latency`]: real `ndapd` and `ndap-sim` processes over iceoryx2, per
//!   trigger: wake-up latency, end-to-end latency, steady-state faults and
//!   memory, optionally under stress-ng.
//! - [`suite`]: the whole command, its targets, JSON and figure.
//! - [`cyclictest`], [`children`], [`procfs`], [`plot`]: the machine's floor,
//!   the child processes, /proc, and the histogram figure.
//!
//! Timing on a shared VM is noisy: read the numbers as distributions and
//! differences measured together, not as absolute guarantees.

pub mod children;
pub mod cyclictest;
pub mod latency;
pub mod plot;
pub mod procfs;
pub mod servo_inproc;
pub mod suite;

pub use servo_inproc::{LoopBenchOptions, LoopBenchResult, loop_bench};

use ndap_rt::wire::LatencySummary;
use serde_json::{Value, json};

/// A latency summary in µs, the JSON shape every bench command uses.
pub fn summary_json(l: &LatencySummary) -> Value {
    json!({
        "count": l.count,
        "p50_us": l.p50_ns as f64 / 1e3,
        "p99_us": l.p99_ns as f64 / 1e3,
        "p999_us": l.p999_ns as f64 / 1e3,
        "max_us": l.max_ns as f64 / 1e3,
    })
}

/// One row of a latency table: p50, p99, p99.9 and max, µs.
pub fn print_row(name: &str, s: &LatencySummary, extra: &str) {
    println!(
        "  {name:<30} {:>9.1} {:>9.1} {:>9.1} {:>9.1}  {extra}",
        s.p50_ns as f64 / 1e3,
        s.p99_ns as f64 / 1e3,
        s.p999_ns as f64 / 1e3,
        s.max_ns as f64 / 1e3
    );
}

pub fn print_header(title: &str) {
    println!(
        "{title:<32} {:>9} {:>9} {:>9} {:>9}",
        "p50", "p99", "p99.9", "max"
    );
}
