//! The engine trainer against the candle trainer on the same seed and
//! data, resume bit for bit, determinism, and what it refuses.

use std::path::PathBuf;

use ndap_models::engine::{EngineRun, train_dp_engine};
use ndap_models::kernels::Isa;
use ndap_models::policy::distill::{DistillOptions, distill_rounds, distill_rounds_on, round_file};
use ndap_models::policy::init::weights_by_name;
use ndap_models::policy::synthetic::synthetic_demos;
use ndap_models::policy::train::TrainLength;
use ndap_models::policy::{TrainOptions, train_dp};

fn opts(steps: usize) -> TrainOptions {
    let mut o = TrainOptions::tiny();
    o.optim.length = TrainLength::Steps(steps);
    o
}

fn run(threads: usize) -> EngineRun {
    EngineRun {
        threads,
        isa: Isa::detect(),
        ..EngineRun::all_cores()
    }
}

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("ndap-engine-{}-{name}", std::process::id()))
}

#[test]
fn three_hundred_steps_end_within_five_percent_of_candle() {
    let data = synthetic_demos(6, 60, 3);
    let o = opts(300);
    let reference = train_dp(&o, &data, false).unwrap();
    let engine = train_dp_engine(&o, &data, &run(2), false).unwrap();
    let (a, b) = (
        reference.meta.training_summary.final_loss,
        engine.meta.training_summary.final_loss,
    );
    let first = reference.meta.training_summary.first_loss;
    eprintln!("final loss: candle {a:.4}, engine {b:.4} (first {first:.4})");
    assert!(a < 0.7 * first, "the reference learnt: {first} -> {a}");
    assert!((a - b).abs() <= 0.05 * a, "candle {a} vs engine {b}");
    // The first steps see identical batches and weights: their losses
    // agree to rounding.
    for (k, (x, y)) in reference
        .losses
        .iter()
        .zip(&engine.losses)
        .take(3)
        .enumerate()
    {
        assert!((x - y).abs() <= 1e-4 * x.abs(), "step {k}: {x} vs {y}");
    }
}

#[test]
fn a_resumed_run_ends_bit_for_bit_where_a_straight_run_does() {
    let data = synthetic_demos(4, 50, 5);
    let o = opts(40);
    let straight = train_dp_engine(&o, &data, &run(2), false).unwrap();
    let ck = tmp("resume.ckpt");
    let first_half = EngineRun {
        checkpoint: Some(ck.clone()),
        stop_after: Some(20),
        ..run(2)
    };
    let first = train_dp_engine(&o, &data, &first_half, false).unwrap();
    let second_half = EngineRun {
        resume: Some(ck.clone()),
        ..run(2)
    };
    let resumed = train_dp_engine(&o, &data, &second_half, false).unwrap();
    let _ = std::fs::remove_file(&ck);
    assert_eq!(straight.losses, resumed.losses);
    let (a, b) = (
        weights_by_name(&straight.weights).unwrap(),
        weights_by_name(&resumed.weights).unwrap(),
    );
    assert_eq!(a, b, "final EMA weights differ");
    // The resumed run's wall time covers both sittings, not the last one.
    let (t1, t2) = (
        first.meta.training_summary.seconds,
        resumed.meta.training_summary.seconds,
    );
    assert!(
        t2 > t1,
        "resumed run reports {t2} s, its first sitting {t1} s"
    );
}

#[test]
fn the_same_seed_and_thread_count_give_the_same_weights() {
    let data = synthetic_demos(4, 40, 7);
    let o = opts(15);
    let a = train_dp_engine(&o, &data, &run(2), false).unwrap();
    let b = train_dp_engine(&o, &data, &run(2), false).unwrap();
    assert_eq!(a.losses, b.losses);
    assert_eq!(
        weights_by_name(&a.weights).unwrap(),
        weights_by_name(&b.weights).unwrap()
    );
    let mut o2 = o.clone();
    o2.optim.seed = 1;
    let c = train_dp_engine(&o2, &data, &run(2), false).unwrap();
    assert_ne!(a.losses, c.losses, "another seed trains differently");
}

#[test]
fn a_checkpoint_of_another_network_data_or_thread_count_is_refused() {
    let data = synthetic_demos(4, 40, 7);
    let o = opts(10);
    let ck = tmp("refuse.ckpt");
    let save = EngineRun {
        checkpoint: Some(ck.clone()),
        ..run(2)
    };
    train_dp_engine(&o, &data, &save, false).unwrap();
    let resume = |o: &TrainOptions, data, threads| {
        let r = EngineRun {
            resume: Some(ck.clone()),
            ..run(threads)
        };
        train_dp_engine(o, data, &r, false).unwrap_err().to_string()
    };
    let mut wider = o.clone();
    wider.unet.down_dims = vec![16, 48];
    let e = resume(&wider, &data, 2);
    assert!(
        e.contains(&ck.display().to_string()) && e.contains("unet"),
        "{e}"
    );
    let other = synthetic_demos(4, 40, 8);
    let e = resume(&o, &other, 2);
    assert!(e.contains("data_hash"), "{e}");
    let e = resume(&o, &data, 1);
    assert!(e.contains("threads"), "{e}");
    std::fs::write(&ck, b"garbage").unwrap();
    let e = resume(&o, &data, 2);
    assert!(e.contains("not an engine checkpoint"), "{e}");
    let _ = std::fs::remove_file(&ck);
}

/// Distillation on the engine makes the candle path's rounds (the same
/// draws: the first step's loss agrees to rounding), and a run stopped in
/// its second round and resumed ends bit for bit where a straight run does.
#[test]
fn engine_distillation_follows_candle_and_resumes_bit_for_bit() {
    let data = synthetic_demos(3, 30, 2);
    let teacher = train_dp_engine(&opts(20), &data, &run(2), false).unwrap();
    let mut d = DistillOptions::tiny();
    d.target_nfe = 2;
    d.reparam_length = TrainLength::Steps(6);
    d.optim.length = TrainLength::Steps(6);
    d.optim.batch_size = 16;
    let candle = distill_rounds(&teacher, &d, &data, false).unwrap();
    let straight = distill_rounds_on(&teacher, &d, &data, false, Some(&run(2))).unwrap();
    assert_eq!(straight.len(), 3);
    for (c, e) in candle.iter().zip(&straight) {
        assert_eq!(c.meta.sampler.timesteps, e.meta.sampler.timesteps);
        assert_eq!(c.losses.len(), e.losses.len());
    }
    let (c0, e0) = (candle[0].losses[0], straight[0].losses[0]);
    assert!(
        (c0 - e0).abs() <= 1e-4 * c0.abs(),
        "first step: candle {c0}, engine {e0}"
    );

    let ck = tmp("distill.ckpt");
    // 6 steps of the first round, 3 of the second.
    let first = EngineRun {
        checkpoint: Some(ck.clone()),
        stop_after: Some(9),
        ..run(2)
    };
    let partial = distill_rounds_on(&teacher, &d, &data, false, Some(&first)).unwrap();
    assert_eq!(partial.len(), 1, "the first sitting finished one round");
    assert!(round_file(&ck, 0).exists());
    let second = EngineRun {
        checkpoint: Some(ck.clone()),
        resume: Some(ck.clone()),
        ..run(2)
    };
    let resumed = distill_rounds_on(&teacher, &d, &data, false, Some(&second)).unwrap();
    // Another teacher's checkpoint is refused, naming the stage.
    let other = train_dp_engine(&opts(21), &data, &run(2), false).unwrap();
    let e = distill_rounds_on(&other, &d, &data, false, Some(&second))
        .expect_err("another teacher")
        .to_string();
    for f in [
        ck.clone(),
        round_file(&ck, 0),
        round_file(&ck, 1),
        round_file(&ck, 2),
    ] {
        let _ = std::fs::remove_file(f);
    }
    assert!(e.contains("stage"), "{e}");
    assert_eq!(resumed.len(), 3);
    // Round 0 was read back from its file (a loaded policy has no per-step
    // losses); rounds 1 and 2 were trained, in part or whole, in this one.
    assert!(resumed[0].losses.is_empty());
    for (k, (a, b)) in straight.iter().zip(&resumed).enumerate() {
        if k > 0 {
            assert_eq!(a.losses, b.losses, "round {k}");
        }
        assert_eq!(
            weights_by_name(&a.weights).unwrap(),
            weights_by_name(&b.weights).unwrap(),
            "round {k}"
        );
    }
}
