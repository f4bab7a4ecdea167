//! The random pusher's data and the dynamics model trained on it, on the
//! toy quasi-static physics of `dynamics_common` (the simulator's data
//! replaces it once `ndap collect interactions` exists): the pusher makes
//! contact often, training beats the zero-motion baseline on held-out
//! episodes, training is reproducible, and the weights file refuses what
//! it cannot serve.

#[path = "dynamics_common/mod.rs"]
mod common;

use ndap_models::data::TrajectorySet;
use ndap_models::dynamics::{
    DynamicsError, DynamicsSpec, DynamicsWeights, TrainOptions, evaluate, train_dynamics,
    train_dynamics_on,
};
use ndap_models::engine::EngineRun;

fn split(set: &TrajectorySet, held: usize) -> (TrajectorySet, TrajectorySet) {
    let mut train = set.clone();
    let test = train.episodes.split_off(set.episodes.len() - held);
    let held_out = TrajectorySet {
        meta: set.meta.clone(),
        episodes: test,
    };
    (train, held_out)
}

#[test]
fn the_random_pusher_makes_contact_often_and_moves_the_block_every_way() {
    let data = common::collect(11, 40, 100);
    let (mut contact, mut moved, mut turned_pos, mut turned_neg, mut n) = (0, 0, 0, 0, 0);
    let mut displaced = 0;
    for ep in &data.episodes {
        for t in 0..ep.actions.len() {
            let (a, b) = (&ep.states[t], &ep.states[t + 1]);
            n += 1;
            contact += usize::from(common::gap_mm(b) < 0.5);
            moved += usize::from((a[0] - b[0]).hypot(a[1] - b[1]) > 0.5);
            turned_pos += usize::from(b[2] - a[2] > 0.02);
            turned_neg += usize::from(b[2] - a[2] < -0.02);
        }
        let (s0, s1) = (ep.states[0], ep.states[ep.states.len() - 1]);
        displaced += usize::from((s0[0] - s1[0]).hypot(s0[1] - s1[1]) > 20.0);
    }
    let frac = |c: usize| c as f64 / n as f64;
    assert!(
        frac(contact) > 0.35,
        "contact on {:.2} of ticks",
        frac(contact)
    );
    assert!(
        frac(moved) > 0.25,
        "block moved on {:.2} of ticks",
        frac(moved)
    );
    // Off-centre pushes from both sides: the block turns both ways.
    assert!(
        frac(turned_pos) > 0.05 && frac(turned_neg) > 0.05,
        "turns + {:.2} / − {:.2}",
        frac(turned_pos),
        frac(turned_neg)
    );
    assert!(
        displaced >= 32,
        "{displaced} of 40 episodes moved the block > 20 mm"
    );
}

#[test]
fn a_trained_model_beats_zero_motion_on_held_out_episodes() {
    let data = common::collect(1, 80, 100);
    let (train, held_out) = split(&data, 10);
    let opts = TrainOptions {
        hidden: vec![64, 64],
        steps: 600,
        batch: 64,
        rollout_steps: 5,
        lr: 3e-3,
        ..TrainOptions::default()
    };
    let (weights, summary) = train_dynamics(&opts, &train, false).unwrap();
    assert!(
        summary.val_loss < 0.2 * summary.val_baseline_loss,
        "validation rollout loss {} vs zero motion {}",
        summary.val_loss,
        summary.val_baseline_loss
    );
    let r = evaluate(&weights, &held_out);
    r.print_table();
    assert_eq!(r.one_step.model.n, 1000);
    assert_eq!(r.multi_step.model.n, 10 * 91);
    let ratio = |v: &ndap_models::dynamics::eval::Versus| v.model.mean_mm / v.zero_motion.mean_mm;
    // Where the block moved, the model must explain most of the motion, one
    // step ahead and over 10 steps of its own predictions.
    assert!(ratio(&r.one_step_moving) < 0.5, "{:?}", r.one_step_moving);
    assert!(
        ratio(&r.multi_step_moving) < 0.6,
        "{:?}",
        r.multi_step_moving
    );
    assert!(ratio(&r.pusher_one_step) < 0.4, "{:?}", r.pusher_one_step);
    assert!(r.one_step.model.p90_mm < r.one_step.zero_motion.p90_mm);
    // The file records where the weights came from.
    let t = &weights.meta.training;
    assert_eq!(t.data_hash, train.content_hash());
    assert_eq!((t.steps, t.rollout_steps, t.batch), (600, 5, 64));
    assert_eq!(weights.meta.layer_sizes, vec![6, 64, 64, 5]);
}

#[test]
fn the_engine_trains_like_candle_and_repeats_itself() {
    let data = common::collect(1, 80, 100);
    let (train, _) = split(&data, 10);
    let opts = TrainOptions {
        hidden: vec![64, 64],
        steps: 300,
        batch: 64,
        rollout_steps: 5,
        lr: 3e-3,
        ..TrainOptions::default()
    };
    let (_, candle) = train_dynamics(&opts, &train, false).unwrap();
    let run = EngineRun {
        threads: 2,
        ..EngineRun::all_cores()
    };
    let (weights, engine) = train_dynamics_on(&opts, &train, false, Some(&run)).unwrap();
    println!(
        "300 steps: train loss candle {:.5} engine {:.5}; validation candle {:.5} engine {:.5} (zero motion {:.5})",
        candle.final_train_loss,
        engine.final_train_loss,
        candle.val_loss,
        engine.val_loss,
        engine.val_baseline_loss
    );
    // The same initial weights and batches: the two differ by rounding.
    let rel = |a: f64, b: f64| (a - b).abs() / b;
    assert!(rel(engine.final_train_loss, candle.final_train_loss) < 0.05);
    assert!(rel(engine.val_loss, candle.val_loss) < 0.05);
    assert!(engine.val_loss < 0.5 * engine.val_baseline_loss);
    // Bit for bit again for the same seed and thread count.
    let (again, _) = train_dynamics_on(&opts, &train, false, Some(&run)).unwrap();
    assert_eq!(weights.layers, again.layers);
}

#[test]
fn training_is_deterministic_for_a_seed() {
    let data = common::collect(5, 12, 40);
    let opts = TrainOptions {
        hidden: vec![16],
        steps: 30,
        batch: 16,
        rollout_steps: 3,
        seed: 42,
        ..TrainOptions::default()
    };
    let (a, sa) = train_dynamics(&opts, &data, false).unwrap();
    let (b, sb) = train_dynamics(&opts, &data, false).unwrap();
    assert_eq!(a.layers, b.layers);
    assert_eq!(sa.final_train_loss.to_bits(), sb.final_train_loss.to_bits());
    let other = TrainOptions { seed: 43, ..opts };
    let (c, _) = train_dynamics(&other, &data, false).unwrap();
    assert_ne!(a.layers, c.layers);
}

#[test]
fn bad_options_and_too_short_data_are_refused_by_name() {
    let data = common::collect(2, 3, 4);
    let long = TrainOptions {
        rollout_steps: 10,
        ..TrainOptions::default()
    };
    let err = train_dynamics(&long, &data, false).unwrap_err();
    assert!(matches!(err, DynamicsError::Data(_)), "{err}");
    assert!(err.to_string().contains("rollout_steps"), "{err}");
    let bad = TrainOptions {
        hidden: vec![],
        ..TrainOptions::default()
    };
    let err = train_dynamics(&bad, &data, false).unwrap_err().to_string();
    assert!(err.contains("hidden"), "{err}");
}

#[test]
fn the_weights_file_round_trips_and_refuses_mismatches_naming_both_sides() {
    let dir = std::env::temp_dir().join(format!("ndap-dyn-file-{}", std::process::id()));
    let path = dir.join("dyn.safetensors");
    let data = common::collect(3, 4, 30);
    let norm = ndap_models::dynamics::Normaliser::fit(&data, &[0, 1, 2, 3]).unwrap();
    let w = DynamicsWeights::random_init(&[32, 24], norm, 7);
    w.save(&path).unwrap();
    let spec = DynamicsSpec::current();
    assert_eq!(DynamicsWeights::load(&path, &spec).unwrap(), w);

    // The caller expects another state layout.
    let other = DynamicsSpec {
        state_layout: "block_keypoints9_mm,pusher_xy_mm".into(),
        ..spec.clone()
    };
    let err = DynamicsWeights::load(&path, &other)
        .unwrap_err()
        .to_string();
    for needle in [
        "dyn.safetensors",
        "state_layout",
        "block_xy_mm,block_theta_rad,pusher_xy_mm",
        "block_keypoints9_mm,pusher_xy_mm",
    ] {
        assert!(err.contains(needle), "`{needle}` missing from: {err}");
    }
    // Another normaliser kind, another feature version.
    let other = DynamicsSpec {
        normaliser_kind: "minmax".into(),
        ..spec.clone()
    };
    let err = DynamicsWeights::load(&path, &other)
        .unwrap_err()
        .to_string();
    assert!(err.contains("zscore") && err.contains("minmax"), "{err}");
    let other = DynamicsSpec {
        feature_version: 9,
        ..spec.clone()
    };
    let err = DynamicsWeights::load(&path, &other)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("feature_version") && err.contains('9'),
        "{err}"
    );

    // A file whose normaliser has the wrong number of columns.
    let mut broken = w.clone();
    broken.meta.normaliser.in_std.pop();
    broken.save(&path).unwrap();
    let err = DynamicsWeights::load(&path, &spec).unwrap_err().to_string();
    assert!(err.contains("normaliser.in_std"), "{err}");
    // A non-positive std.
    let mut broken = w.clone();
    broken.meta.normaliser.out_std[2] = 0.0;
    broken.save(&path).unwrap();
    let err = DynamicsWeights::load(&path, &spec).unwrap_err().to_string();
    assert!(err.contains("normaliser.out_std[2]"), "{err}");

    std::fs::write(&path, b"not a model").unwrap();
    let err = DynamicsWeights::load(&path, &spec).unwrap_err().to_string();
    assert!(err.contains("dyn.safetensors"), "{err}");
    std::fs::remove_dir_all(dir).ok();
}
