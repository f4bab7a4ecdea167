//! The whole chain on the toy quasi-static physics of `dynamics_common`:
//! random-pusher data → trained dynamics model → MPPI on that model, run
//! in closed loop on the true physics, pushes the block toward a target
//! pose. (The simulator's own data and physics replace the toy ones in
//! `ndap train dynamics` / `ndap eval --method mppi`.)

#[path = "dynamics_common/mod.rs"]
mod common;

use ndap_config::MppiConfig;
use ndap_models::dynamics::eval::keypoint_error_mm;
use ndap_models::dynamics::{DynamicsRuntime, TrainOptions, train_dynamics};
use ndap_models::mppi::Mppi;

#[test]
fn mppi_on_a_learned_model_pushes_the_real_block_to_its_target() {
    let data = common::collect(21, 80, 100);
    let opts = TrainOptions {
        hidden: vec![64, 64],
        steps: 600,
        batch: 64,
        rollout_steps: 5,
        lr: 3e-3,
        ..TrainOptions::default()
    };
    let (weights, _) = train_dynamics(&opts, &data, false).unwrap();
    // The approach weight trades getting to the block against pushing it
    // well: the shipped 3.0 was tuned on the simulator, where the pusher
    // often starts far from the block (docs/results.md); this test's
    // pusher starts next to it, where 0.2 (the value it was written for)
    // lets the pose term lead.
    let cfg = MppiConfig {
        weight_approach: 0.2,
        ..MppiConfig::default()
    };
    // A slide, and a slide with a 0.8 rad turn.
    for (target, start) in [
        ([300.0f32, 250.0, 0.5], [240.0f32, 230.0, 0.5, 150.0, 300.0]),
        ([300.0, 300.0, 1.2], [220.0, 240.0, 0.4, 120.0, 150.0]),
    ] {
        let mut mppi = Mppi::new(&cfg, DynamicsRuntime::new(&weights, 256)).unwrap();
        let goal = [target[0], target[1], target[2], 0.0, 0.0];
        let mut s = start;
        let e0 = keypoint_error_mm(&s, &goal);
        for _ in 0..100 {
            let a = mppi.replan(&s, &target).unwrap()[0];
            s = common::toy_step(&s, &a);
        }
        let e = keypoint_error_mm(&s, &goal);
        println!("target {target:?}: keypoint error {e0:.1} → {e:.1} mm");
        assert!(
            e < 0.5 * e0,
            "target {target:?}: keypoint error {e:.1} mm, started at {e0:.1} mm"
        );
        assert_eq!(mppi.stats().non_finite, 0);
    }
}
