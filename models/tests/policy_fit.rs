//! The open-loop fit report tells a trained policy from an untrained one on
//! its own training windows, and its trivial baselines do not depend on the
//! policy at all.

use ndap_models::obs::ObsFrame;
use ndap_models::policy::fit::{OpenLoopFit, open_loop_fit};
use ndap_models::policy::synthetic::synthetic_demos;
use ndap_models::policy::train::TrainLength;
use ndap_models::policy::{TrainOptions, train_dp};

fn assert_trained_halves_the_error(before: &OpenLoopFit, after: &OpenLoopFit) {
    assert!(
        after.policy.p50_mm < 0.5 * before.policy.p50_mm,
        "trained {:?} vs untrained {:?}",
        after.policy,
        before.policy
    );
}

#[test]
fn training_lowers_the_open_loop_error_on_the_training_windows() {
    let set = synthetic_demos(4, 30, 11);
    let mut opts = TrainOptions::tiny();
    opts.optim.length = TrainLength::Steps(1);
    let untrained = train_dp(&opts, &set, false).unwrap();
    opts.optim.length = TrainLength::Steps(400);
    let trained = train_dp(&opts, &set, false).unwrap();

    let before = open_loop_fit(&untrained, &set, 3).unwrap();
    let after = open_loop_fit(&trained, &set, 3).unwrap();
    println!(
        "untrained p50 {:.1} mm, trained p50 {:.1} mm (mean {:.1}), stay {:.1}, const-vel {:.1}",
        before.policy.p50_mm,
        after.policy.p50_mm,
        after.policy.mean_mm,
        after.stay.p50_mm,
        after.constant_velocity.p50_mm
    );
    assert_eq!(before.windows, after.windows);
    let h = trained.meta.horizons;
    assert_eq!(after.policy.n, after.windows * h.n_action_steps);
    assert_eq!(after.policy_first_step.n, after.windows);
    // The baselines read only the data.
    assert_eq!(before.stay, after.stay);
    assert_eq!(before.constant_velocity, after.constant_velocity);
    assert_trained_halves_the_error(&before, &after);
    // The worst windows are sorted, worst first, and name real windows.
    let w = &after.worst_windows;
    assert!(!w.is_empty() && w.windows(2).all(|p| p[0].mean_mm >= p[1].mean_mm));
    assert!(w.iter().all(|x| x.episode < set.episodes.len()));
}

#[test]
fn a_block_frame_policy_is_measured_on_the_table_like_any_other() {
    // The synthetic demonstrator drives to a point fixed in the block's
    // frame: the block frame makes that one map for every block pose.
    let set = synthetic_demos(4, 30, 11);
    let mut opts = TrainOptions::tiny();
    opts.frame = ObsFrame::Block;
    opts.optim.length = TrainLength::Steps(1);
    let untrained = train_dp(&opts, &set, false).unwrap();
    opts.optim.length = TrainLength::Steps(400);
    let trained = train_dp(&opts, &set, false).unwrap();
    let before = open_loop_fit(&untrained, &set, 3).unwrap();
    let after = open_loop_fit(&trained, &set, 3).unwrap();
    let mut table_opts = TrainOptions::tiny();
    table_opts.optim.length = TrainLength::Steps(1);
    let table = open_loop_fit(&train_dp(&table_opts, &set, false).unwrap(), &set, 3).unwrap();
    println!(
        "block frame: untrained p50 {:.1} mm, trained p50 {:.1} mm, stay {:.1}",
        before.policy.p50_mm, after.policy.p50_mm, after.stay.p50_mm
    );
    // The same windows and the same table-frame baselines as any policy.
    assert_eq!(after.windows, table.windows);
    assert_eq!(after.stay, table.stay);
    assert_eq!(after.constant_velocity, table.constant_velocity);
    assert_trained_halves_the_error(&before, &after);
}
