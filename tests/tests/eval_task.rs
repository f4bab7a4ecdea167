//! `ndap eval --task insert-t` runs insert-t's shipped policy, as it starts
//! episodes in insert-t's region, with no `--policy`: the task selects
//! both (`Config::select_task`).

mod common;

use common::{NDAP, Proc, TempDir};
use std::time::Duration;

#[test]
fn eval_task_insert_t_runs_the_insert_t_shipped_policy() {
    let dir = TempDir::new();
    let json = dir.path().join("eval.json");
    let json_arg = json.display().to_string();
    let mut eval = Proc::spawn(
        NDAP,
        &[
            "eval",
            "--task",
            "insert-t",
            "--method",
            "dp",
            "--episodes",
            "1",
            "--seconds",
            "1",
            "--json",
            &json_arg,
        ],
    );
    let status = eval.expect_exit(Duration::from_secs(600));
    assert!(
        status.success(),
        "ndap eval --task insert-t failed:\n{}{}",
        eval.stdout(),
        eval.stderr()
    );
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let summary = if v["summary"].is_object() {
        &v["summary"]
    } else {
        &v["runs"][0]["summary"]
    };
    assert_eq!(summary["task"], "insert-t", "{v}");
    let weights = summary["weights"]
        .as_str()
        .expect("the summary names the weights");
    assert!(
        weights.ends_with("models/weights/insertt_fewshot_handover_2step.safetensors"),
        "{weights}"
    );
}

#[test]
fn a_chunk_delay_of_a_whole_planner_period_is_refused_by_its_flag() {
    let mut eval = Proc::spawn(
        NDAP,
        &[
            "eval",
            "--method",
            "dp",
            "--episodes",
            "1",
            "--seconds",
            "1",
            "--chunk-delay-ms",
            "100",
        ],
    );
    let status = eval.expect_exit(Duration::from_secs(120));
    assert!(!status.success(), "a 100 ms delay at 10 Hz was accepted");
    let err = eval.stderr();
    assert!(
        err.contains("--chunk-delay-ms 100") && err.contains("shorter than one planner period"),
        "{err}"
    );
}
