//! Times the panda7 IK as the servo loop uses it: one solve per 1 ms cycle,
//! seeded with the previous cycle's solution, toward a target moving over the
//! whole table. Prints the median and tail solve times (no pass/fail: timing
//! is machine dependent, see the design's real-time rules).
//!
//! `cargo run --release -p ndap-rt --example ik_timing`

use ndap_rt::kinematics::panda7::{self, Panda7Ik};
use std::hint::black_box;
use std::time::Instant;

fn percentile(sorted: &[u64], p: f64) -> u64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn main() {
    let mut ik = Panda7Ik::default();
    let cycles = 200_000;
    let mut q = ik.mount().q_ready;
    let mut out = [0.0; 7];
    let mut ns = Vec::with_capacity(cycles);
    let mut iters = Vec::with_capacity(cycles);
    let mut not_ok = 0usize;
    for k in 0..cycles {
        // A Lissajous figure over the table at up to ~0.4 m/s, like set-points
        // interpolated from a policy's action chunk.
        let t = k as f64 * 1e-3;
        let target = [
            0.256 + 0.24 * (1.3 * t).sin(),
            0.256 + 0.24 * (0.7 * t).cos(),
        ];
        let t0 = Instant::now();
        let r = ik.solve(black_box(&q), black_box(target), &mut out);
        ns.push(t0.elapsed().as_nanos() as u64);
        iters.push(r.iterations);
        not_ok += usize::from(!r.is_ok());
        q = out;
    }
    ns.sort_unstable();
    let mean_iters = iters.iter().map(|&i| f64::from(i)).sum::<f64>() / cycles as f64;
    println!("panda7 IK, tracking a moving target, {cycles} servo cycles (1 solve each):");
    println!(
        "  solve time: median {:.2} µs, p90 {:.2} µs, p99 {:.2} µs, p99.9 {:.2} µs, max {:.2} µs",
        percentile(&ns, 0.5) as f64 / 1e3,
        percentile(&ns, 0.9) as f64 / 1e3,
        percentile(&ns, 0.99) as f64 / 1e3,
        percentile(&ns, 0.999) as f64 / 1e3,
        *ns.last().unwrap() as f64 / 1e3,
    );
    println!(
        "  iterations: mean {mean_iters:.2}, max {}; not converged: {not_ok}",
        iters.iter().max().unwrap()
    );

    // Cold solves (ready pose to each corner), and the pieces of one iteration.
    let corners = [[0.0, 0.0], [0.512, 0.0], [0.0, 0.512], [0.512, 0.512]];
    let mut cold = Vec::new();
    for _ in 0..2_000 {
        for c in corners {
            let t0 = Instant::now();
            let r = ik.solve_cold(black_box(c), &mut out);
            cold.push((t0.elapsed().as_nanos() as u64, r.iterations));
        }
    }
    cold.sort_unstable();
    let cold_ns: Vec<u64> = cold.iter().map(|c| c.0).collect();
    println!(
        "  cold solve ready → corner: median {:.2} µs ({} iterations), max {:.2} µs",
        percentile(&cold_ns, 0.5) as f64 / 1e3,
        cold[cold.len() / 2].1,
        *cold_ns.last().unwrap() as f64 / 1e3,
    );
    // Worst case: a seed it cannot solve from runs all `max_iters` iterations.
    let mut worst = Vec::new();
    for _ in 0..2_000 {
        let t0 = Instant::now();
        let r = ik.solve(black_box(&[0.0; 7]), black_box([0.0, 0.0]), &mut out);
        worst.push(t0.elapsed().as_nanos() as u64);
        assert_eq!(r.iterations, ik.config().max_iters);
    }
    worst.sort_unstable();
    println!(
        "  bounded worst case ({} iterations, stalled seed): median {:.2} µs",
        ik.config().max_iters,
        percentile(&worst, 0.5) as f64 / 1e3,
    );
    let reps = 200_000;
    let t0 = Instant::now();
    for _ in 0..reps {
        black_box(panda7::fk_frames(black_box(&q)));
    }
    let fk = t0.elapsed().as_nanos() as f64 / reps as f64;
    let t0 = Instant::now();
    for _ in 0..reps {
        black_box(panda7::jacobian(black_box(&q)));
    }
    let jac = t0.elapsed().as_nanos() as f64 / reps as f64;
    println!("  fk_frames {fk:.0} ns, fk + jacobian {jac:.0} ns");
}
