//! How much a full ruckig recalculation (a new joint target) costs as a
//! function of the time since the smoother's previous call: the servo loop
//! calls it once per 1 ms cycle, a tight benchmark back to back. Between
//! calls the thread either spins (no system call, no context switch) or
//! sleeps, as the loop does. docs/performance.md, "Which cycles are the
//! tail", reads the numbers. No pass/fail: timing is the machine's.
//!
//! `taskset -c 1 cargo run --release -p ndap-rt --example recalc_gap [-- --cpu-dma-latency-0]`
//!
//! With `--cpu-dma-latency-0` the run holds `/dev/cpu_dma_latency` at 0
//! (root only), which keeps the CPUs out of deep idle states, as
//! cyclictest does by default.

use ndap_config::RobotProfile;
use ndap_rt::limits::JointSmoother;
use ndap_rt::profile::hardware_limits;
use std::time::{Duration, Instant};

/// Cycles per target: one recalculation, then tracking.
const CYCLES_PER_TARGET: usize = 200;
const TARGETS: usize = 300;

#[derive(Clone, Copy)]
enum Gap {
    Spin(u64),
    Sleep(u64),
}

fn percentile(sorted: &[u64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize] as f64 / 1e3
}

/// Recalculation and tracking call times (ns) with `gap` between calls.
fn measure(gap: Gap) -> (Vec<u64>, Vec<u64>) {
    let mut smoother =
        JointSmoother::new(hardware_limits(RobotProfile::Panda7), 0.5, 1e-3).expect("limits");
    let q0 = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8];
    smoother.sync_to(&q0).expect("sync");
    let (mut out_q, mut out_dq) = ([0.0; 7], [0.0; 7]);
    let (mut recalc, mut track) = (Vec::new(), Vec::new());
    for k in 0..TARGETS {
        // Six joint targets a few degrees apart, visited in turn.
        let s = (k % 6) as f64 + 1.0;
        let mut target = q0;
        for (j, q) in target.iter_mut().enumerate() {
            *q += 0.05 * (s * (j as f64 + 1.0)).sin();
        }
        for _ in 0..CYCLES_PER_TARGET {
            match gap {
                Gap::Spin(us) => {
                    let t = Instant::now();
                    while t.elapsed() < Duration::from_micros(us) {
                        std::hint::spin_loop();
                    }
                }
                Gap::Sleep(us) => std::thread::sleep(Duration::from_micros(us)),
            }
            let before = smoother.counters().recalculations;
            let t = Instant::now();
            let _ = smoother.track(&target, &mut out_q, &mut out_dq);
            let ns = t.elapsed().as_nanos() as u64;
            if smoother.counters().recalculations != before {
                recalc.push(ns);
            } else {
                track.push(ns);
            }
        }
    }
    recalc.sort_unstable();
    track.sort_unstable();
    (recalc, track)
}

fn main() {
    // Held open for the whole run: the request lasts while the file is open.
    let _latency_request = std::env::args()
        .any(|a| a == "--cpu-dma-latency-0")
        .then(|| {
            use std::io::Write;
            let mut f = std::fs::OpenOptions::new()
                .write(true)
                .open("/dev/cpu_dma_latency")
                .expect("/dev/cpu_dma_latency (needs root)");
            f.write_all(&0i32.to_ne_bytes()).expect("write 0");
            println!("holding /dev/cpu_dma_latency at 0");
            f
        });
    println!(
        "{:<22} {:>8} {:>12} {:>12} {:>12} {:>14}",
        "gap between calls", "recalcs", "recalc p50", "recalc p99", "recalc max", "tracking p50"
    );
    for gap in [
        Gap::Spin(0),
        Gap::Spin(10),
        Gap::Spin(50),
        Gap::Spin(200),
        Gap::Spin(900),
        Gap::Sleep(900),
    ] {
        let (recalc, track) = measure(gap);
        let name = match gap {
            Gap::Spin(us) => format!("spin {us} µs"),
            Gap::Sleep(us) => format!("sleep {us} µs"),
        };
        println!(
            "{name:<22} {:>8} {:>9.1} µs {:>9.1} µs {:>9.1} µs {:>11.2} µs",
            recalc.len(),
            percentile(&recalc, 0.5),
            percentile(&recalc, 0.99),
            percentile(&recalc, 1.0),
            percentile(&track, 0.5)
        );
    }
}
