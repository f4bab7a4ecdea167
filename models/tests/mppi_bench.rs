//! The MPPI benchmark's report is internally consistent (a tiny config, so
//! it runs in the test suite); the full default-config benchmark is
//! `--ignored` (timing is a benchmark's job, never a test's assertion):
//!
//! `cargo test --release -p ndap-models --test mppi_bench -- --ignored --nocapture`

use ndap_config::MppiConfig;
use ndap_models::dynamics::{DynamicsWeights, Normaliser};
use ndap_models::kernels::Isa;
use ndap_models::mppi::{RegionGoal, bench_mppi};
use ndap_models::region::SupportRegion;
use ndap_rt::task::Pose2;

/// A box of corners around push-t's few-shot region (±25 mm, ±20°).
fn region() -> RegionGoal {
    let corners: Vec<Pose2> = [-1.0, 1.0]
        .iter()
        .flat_map(|&sx| [-1.0, 1.0].map(move |sy| (sx, sy)))
        .flat_map(|(sx, sy)| {
            [-1.0, 1.0].map(move |st: f64| {
                Pose2::new(0.2 + sx * 0.025, 0.3 + sy * 0.025, st * 20f64.to_radians())
            })
        })
        .collect();
    RegionGoal::new(SupportRegion::from_poses(&corners, 5.0).unwrap()).unwrap()
}

#[test]
fn the_bench_report_adds_up() {
    let cfg = MppiConfig {
        samples: 32,
        horizon_steps: 4,
        iterations: 3,
        // Below the 32 samples (the default 32 would be refused).
        primitives: 8,
        ..MppiConfig::default()
    };
    let w = DynamicsWeights::random_init(&[48, 32], Normaliser::identity(), 1);
    let r = bench_mppi(&cfg, &w, None, 5).unwrap();
    assert!(r.replan_into_region.is_none());
    assert_eq!((r.samples, r.horizon, r.iterations), (32, 4, 3));
    assert_eq!(r.sample_steps_per_replan, 32 * 4 * 3);
    let macs = 6 * 48 + 48 * 32 + 32 * 5;
    let want = 2.0 * macs as f64 * (32 * 4 * 3) as f64 / 1e9;
    assert!((r.model_gflop_per_replan - want).abs() < 1e-12);
    assert_eq!(r.layer_sizes, vec![6, 48, 32, 5]);
    // Every other path this CPU runs is timed next to the chosen one.
    let others: Vec<&str> = r
        .rollout_other_paths
        .iter()
        .map(|p| p.isa.as_str())
        .collect();
    let want: Vec<&str> = Isa::available()
        .into_iter()
        .filter(|&i| i != Isa::detect())
        .map(Isa::name)
        .collect();
    assert_eq!((r.isa.as_str(), others), (Isa::detect().name(), want));
    for l in [
        r.replan,
        r.rollout,
        r.rollout_matrixmultiply,
        r.rollout_candle,
    ]
    .into_iter()
    .chain(r.rollout_other_paths.iter().map(|p| p.latency))
    {
        assert!(l.n >= 5 && l.p50_ms > 0.0 && l.p50_ms <= l.p99_ms && l.p99_ms <= l.max_ms);
    }
    assert!(r.peak_gflops > 0.5, "roof {}", r.peak_gflops);
    assert!((r.rollout_fraction_of_peak - r.rollout_gflops / r.peak_gflops).abs() < 1e-9);
    assert!((r.candle_over_packed - r.rollout_candle.p50_ms / r.rollout.p50_ms).abs() < 1e-9);
    let best = r.rollout_matrixmultiply.p50_ms.min(r.rollout_candle.p50_ms);
    assert!((r.best_alternative_over_packed - best / r.rollout.p50_ms).abs() < 1e-9);
    let json = serde_json::to_string(&r).unwrap();
    assert!(json.contains("rollout_fraction_of_peak"));
}

#[test]
fn given_a_region_the_bench_also_times_replans_into_it() {
    let cfg = MppiConfig {
        samples: 32,
        horizon_steps: 4,
        iterations: 2,
        primitives: 8,
        ..MppiConfig::default()
    };
    let w = DynamicsWeights::random_init(&[48, 32], Normaliser::identity(), 1);
    let r = bench_mppi(&cfg, &w, Some(&region()), 7).unwrap();
    let l = r.replan_into_region.expect("a region was given");
    assert!(l.n == 7 && l.p50_ms > 0.0 && l.p50_ms <= l.p99_ms && l.p99_ms <= l.max_ms);
    assert_eq!(r.replan.n, 7);
    let json = serde_json::to_string(&r).unwrap();
    assert!(json.contains("replan_into_region"));
}

#[test]
#[ignore = "benchmark: run with --ignored --nocapture"]
fn bench_the_default_config() {
    let cfg = MppiConfig::default();
    // Untrained weights (the cost of a forward pass does not depend on
    // them) with a trained model's scales: features of ~100 mm, motions of
    // a few mm, so the closed loop stays on the table.
    let norm = Normaliser {
        in_std: vec![100.0; 6],
        out_std: vec![1.0, 1.0, 0.01, 5.0, 5.0],
        ..Normaliser::identity()
    };
    let w = DynamicsWeights::random_init(&[256, 256], norm, 1);
    let r = bench_mppi(&cfg, &w, Some(&region()), 300).unwrap();
    r.print_table();
    println!("{}", serde_json::to_string_pretty(&r).unwrap());
}
