//! `ndap bench latency` end to end, as the README tells a user to run it
//! (from the repository, with the built-in default config): the in-process
//! servo phase and one ndapd + ndap-sim phase, one second each. What it
//! checks is what the benchmark reports, not this machine's timing: the
//! phase ran and stopped cleanly, the servo thread allocated nothing, and
//! the tail attribution is a consistent split of the cycles it measured.

mod common;

use common::{NDAP, NDAP_SIM, NDAPD, Proc, TempDir};
use serde_json::Value;
use std::time::Duration;

/// Two one-second phases, their start-up and the stage timings, on a
/// loaded 2-core machine.
const BOUND: Duration = Duration::from_secs(120);

#[test]
fn the_latency_bench_runs_both_phases_and_attributes_its_tail() {
    for bin in [NDAP, NDAP_SIM, NDAPD] {
        common::bin_path(bin);
    }
    let dir = TempDir::new();
    let json = dir.path().join("latency.json");
    let json_arg = json.display().to_string();
    let mut bench = Proc::spawn(
        NDAP,
        &[
            "bench",
            "latency",
            "--seconds",
            "1",
            "--trigger",
            "clock",
            "--json",
            &json_arg,
        ],
    );
    let status = bench.expect_exit(BOUND);
    // Before the fix this failed here: the ndapd phase's config was written
    // to a temp dir with the shipped config's relative weights paths.
    bench.check(status.success(), "ndap bench latency exits 0");
    let report: Value = serde_json::from_str(&std::fs::read_to_string(&json).expect("the JSON"))
        .expect("valid JSON");

    let servo = &report["servo_in_process"];
    let cycles = servo["cycle_compute"]["count"]
        .as_u64()
        .expect("cycle count");
    let recalculating = servo["cycle_compute_recalculating"]["count"]
        .as_u64()
        .expect("recalculating count");
    let staged = servo["cycle_compute_staged"]["count"]
        .as_u64()
        .expect("staged count");
    assert!(cycles >= 900, "{cycles} cycles in a 1 s phase at 1 kHz");
    // The phase sweeps GOTO targets across the table: every new target is
    // at least one new trajectory, computed in its cycle or staged after
    // the cycle before (a GOTO is applied after a publish, so its first
    // trajectory is staged).
    assert!(
        (1..cycles).contains(&(recalculating + staged)) && staged >= 1,
        "{recalculating} recalculating and {staged} staged cycles of {cycles}"
    );
    assert_eq!(servo["staging"]["enabled"], true, "{servo}");
    // The work after the publish is timed every cycle, next to the cycle.
    for key in ["after_publish", "cycle_and_after_publish"] {
        assert_eq!(servo[key]["count"].as_u64(), Some(cycles), "{key}: {servo}");
    }
    let tail = servo["cycle_tail"].as_array().expect("cycle_tail");
    assert_eq!(tail.len(), 2, "{tail:?}");
    for t in tail {
        let (above, of_which) = (
            t["cycles"].as_u64().unwrap(),
            t["recalculating"].as_u64().unwrap(),
        );
        assert!(of_which <= above && above <= cycles / 50, "{t}");
    }
    for target in report["targets"].as_array().expect("targets") {
        let name = target["name"].as_str().unwrap_or("?");
        if name.contains("allocations") {
            assert_eq!(target["value"], 0, "{target}");
        }
    }

    let clock = &report["triggers"]["clock"]["ndapd"];
    assert_eq!(clock["stopped_cleanly"], true, "{clock}");
    assert_eq!(clock["rejected_states"], 0, "{clock}");
    assert!(clock["cycles"].as_u64().unwrap_or(0) >= 900, "{clock}");
}
