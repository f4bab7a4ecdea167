//! Models record the planner rate of their training data: files written
//! before the field existed load as 10 Hz, the field survives a save and
//! load, and every trainer refuses data collected at a rate it does not
//! build models for (naming both rates) before it trains anything.

use std::path::{Path, PathBuf};

use ndap_models::data::TrajectorySet;
use ndap_models::dynamics::{self, train_dynamics};
use ndap_models::obs::PLANNER_RATE_HZ;
use ndap_models::policy::synthetic::synthetic_demos;
use ndap_models::policy::{DistillOptions, TrainOptions, TrainedPolicy, distill_rounds, train_dp};

fn shipped(file: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("weights")
        .join(file)
}

fn demos_at(rate_hz: u32) -> TrajectorySet {
    let mut set = synthetic_demos(2, 12, 4);
    set.meta.planner_rate_hz = rate_hz;
    set
}

#[test]
fn policy_files_without_the_field_load_as_10_hz_and_the_field_round_trips() {
    let path = shipped("pusht_fewshot_dart_long_2step.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let json = &header.metadata().as_ref().unwrap()[ndap_models::policy::file::META_KEY];
    assert!(
        !json.contains("planner_rate_hz"),
        "the shipped file predates the field; this test checks the default"
    );
    let mut policy = TrainedPolicy::load(&path).unwrap();
    assert_eq!(policy.meta.planner_rate_hz, 10);

    policy.meta.planner_rate_hz = 20;
    let out = std::env::temp_dir().join(format!("ndap-rate-{}.safetensors", std::process::id()));
    policy.save(&out).unwrap();
    let back = TrainedPolicy::load(&out).unwrap();
    std::fs::remove_file(&out).unwrap();
    assert_eq!(back.meta.planner_rate_hz, 20);
}

#[test]
fn trainers_refuse_data_collected_at_another_rate_naming_both() {
    let expect = |err: String| {
        for n in [
            "planner_rate_hz = 20",
            &format!("{PLANNER_RATE_HZ} Hz models"),
        ] {
            assert!(err.contains(n), "lacks {n:?}: {err}");
        }
    };
    let data = demos_at(20);
    expect(
        train_dp(&TrainOptions::tiny(), &data, false)
            .unwrap_err()
            .to_string(),
    );

    let teacher =
        TrainedPolicy::load(&shipped("pusht_fewshot_dart_long_teacher.safetensors")).unwrap();
    let err = distill_rounds(&teacher, &DistillOptions::tiny(), &data, false).unwrap_err();
    expect(err.to_string());

    let err = train_dynamics(&dynamics::train::TrainOptions::default(), &data, false).unwrap_err();
    expect(err.to_string());

    // At the trainers' rate the same data passes the check (and would train).
    assert_eq!(
        demos_at(PLANNER_RATE_HZ).meta.trainable_rate(),
        Ok(PLANNER_RATE_HZ)
    );
}
