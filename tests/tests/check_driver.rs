//! End-to-end tests of `ndapctl check-driver` and of what a third-party
//! driver meets in ndapd (issue 22):
//!
//! - the checker passes `ndap-sim` and the example Python driver
//!   (`daemon/examples/python_driver.py`), which is written from
//!   docs/wire.md and docs/frames.md alone;
//! - it names each rule a deliberately faulty driver
//!   (`tests/drivers/faulty_driver.py`) breaks, and exits 6;
//! - ndapd refuses `start` while the driver sends no valid object pose, and
//!   says why in `ndapctl status`;
//! - the example driver, at SCHED_OTHER, runs NDAP episodes (planner busy)
//!   with ndapd without a FAULT, through resets that bump `episode`.
//!
//! Every wait is bounded; nothing is timed: the assertions are on exit
//! codes, named findings, counters and supervisor states.

mod common;

use common::python::*;
use common::{NDAP_SIM, NDAPCTL, NDAPD, Proc, TempDir, WAIT};
use iceoryx2::prelude::MessagingPattern;
use ndap_config::{Config, PlannerMethod, RobotProfile, SHIPPED_NDAP_TOML};
use serde_json::Value;
use std::time::Duration;

/// The faulty driver, relative to the workspace root.
const FAULTY: &str = "tests/drivers/faulty_driver.py";

/// Tests run in parallel on a 2-core machine next to other work: a 1 s
/// stale window keeps scheduling hiccups of the (SCHED_OTHER) drivers from
/// being judged as the driver's fault. Only the `stale_gap` case uses the
/// shipped 50-cycle window, against a driver that stalls for 120 ms.
const TOLERANT_STALE_CYCLES: u32 = 1000;

/// A config for `profile` on a fresh instance, with `edit` applied.
fn config(
    dir: &TempDir,
    profile: RobotProfile,
    edit: impl FnOnce(&mut Config),
) -> (String, String) {
    let instance = common::unique_instance();
    let path = common::write_config(dir, "ndap.toml", SHIPPED_NDAP_TOML, |c| {
        c.robot.profile = profile;
        c.ipc.instance = instance.clone();
        c.safety.stale_cycles = TOLERANT_STALE_CYCLES;
        edit(c);
    });
    (instance, path.display().to_string())
}

/// Starts a Python driver script with `args` on `instance`, and waits until
/// it publishes (its state service exists).
fn start_python_driver(script: &str, instance: &str, args: &[&str]) -> Proc {
    let mut all = vec![
        common::workspace_file(script).display().to_string(),
        "--instance".into(),
        instance.into(),
        "--seconds".into(),
        "300".into(),
    ];
    all.extend(args.iter().map(|a| a.to_string()));
    let mut p = start_program(&python(), &all);
    common::wait_until(WAIT, &format!("{script} to create its services"), || {
        assert_running(&mut p);
        common::service_exists(instance, "state", MessagingPattern::PublishSubscribe).then_some(())
    });
    p
}

/// `ndapctl check-driver --json` for `seconds`: (exit code, report).
fn check_driver(instance: &str, config: &str, seconds: f64) -> (i32, Value) {
    let out = common::ndapctl(
        instance,
        &[
            "check-driver",
            "--config",
            config,
            "--seconds",
            &seconds.to_string(),
            "--json",
        ],
    );
    let report = serde_json::from_str(out.stdout.trim())
        .unwrap_or_else(|e| panic!("check-driver printed no JSON ({e}):\n{}", out.text()));
    (out.code, report)
}

/// `check_driver`, asserting it passes with no problem; `peer` (the driver
/// or simulator checked) has its stderr shown on a failure. The report.
fn check_driver_passes(instance: &str, config: &str, seconds: f64, peer: &Proc) -> Value {
    let (code, report) = check_driver(instance, config, seconds);
    assert_eq!(
        (code, problems(&report)),
        (0, vec![]),
        "{report:#}\n{} stderr:\n{}",
        peer.name(),
        peer.stderr()
    );
    report
}

fn findings(report: &Value) -> Vec<(String, String)> {
    report["findings"]
        .as_array()
        .expect("findings is a list")
        .iter()
        .map(|f| {
            (
                f["check"].as_str().unwrap().to_string(),
                f["severity"].as_str().unwrap().to_string(),
            )
        })
        .collect()
}

fn problems(report: &Value) -> Vec<String> {
    findings(report)
        .into_iter()
        .filter(|(_, severity)| severity == "problem")
        .map(|(check, _)| check)
        .collect()
}

#[test]
fn check_driver_passes_the_simulator() {
    common::bin_path(NDAPCTL);
    let dir = TempDir::new();
    let (instance, config) = config(&dir, RobotProfile::Panda7, |_| {});
    let sim = Proc::spawn(
        NDAP_SIM,
        &["--config", &config, "--instance", &instance, "--realtime"],
    );
    common::wait_until(WAIT, "ndap-sim to publish", || {
        common::service_exists(&instance, "state", MessagingPattern::PublishSubscribe).then_some(())
    });
    let report = check_driver_passes(&instance, &config, 2.0, &sim);
    assert_eq!(report["pass"], true);
    assert_eq!(report["profile"], "panda7");
    let fresh = report["fresh_states"].as_u64().unwrap();
    assert!(fresh > 0, "{report:#}");
    assert_eq!(
        report["object_valid_states"], report["states"],
        "{report:#}"
    );
}

#[test]
fn check_driver_passes_the_python_example() {
    require_python_iceoryx2();
    common::bin_path(NDAPCTL);
    let dir = TempDir::new();
    let (instance, config) = config(&dir, RobotProfile::Gantry2, |_| {});
    let mut driver = start_python_driver(DRIVER, &instance, &["--reset-every", "0.5"]);
    let report = check_driver_passes(&instance, &config, 2.0, &driver);
    assert_running(&mut driver);
    assert_eq!(report["profile"], "gantry2");
    // The resets were seen as episodes, and none looked like a teleport.
    assert!(
        report["episode_changes"].as_u64().unwrap() >= 1,
        "{report:#}"
    );
}

#[test]
fn check_driver_names_each_fault_of_a_faulty_driver() {
    require_python_iceoryx2();
    common::bin_path(NDAPCTL);
    let faults = [
        "object_never_valid",
        "not_finite",
        "abi_version",
        "seq_regressed",
        "stamp_not_monotonic_clock",
        "ee_xy_not_fk",
        "object_outside_table",
        "teleport_without_episode",
        "stale_gap",
    ];
    for fault in faults {
        let dir = TempDir::new();
        let (instance, config) = config(&dir, RobotProfile::Gantry2, |c| {
            if fault == "stale_gap" {
                c.safety.stale_cycles = Config::shipped_default().safety.stale_cycles;
            }
        });
        let mut driver = start_python_driver(FAULTY, &instance, &["--fault", fault]);
        let (code, report) = check_driver(&instance, &config, 2.5);
        assert_running(&mut driver);
        let found = problems(&report);
        assert!(
            found.iter().any(|c| c == fault),
            "fault {fault}: the checker found {found:?}\n{report:#}"
        );
        assert_eq!(code, 6, "fault {fault}: exit code\n{report:#}");
        assert_eq!(report["pass"], false);
    }
}

/// ndapd's `status --json`, waiting while it does not answer yet.
fn status(instance: &str) -> Value {
    common::wait_until(WAIT, "ndapd to answer", || common::ndapctl_status(instance))
}

fn start_daemon(instance: &str, config: &str) -> Proc {
    let mut daemon = Proc::spawn(NDAPD, &["--config", config, "--instance", instance]);
    common::wait_until(WAIT, "ndapd to leave INIT", || {
        let alive = daemon.is_running();
        daemon.check(alive, "ndapd exited early");
        common::ndapctl_status(instance).filter(|s| s["state"] != "INIT")
    });
    daemon
}

#[test]
fn start_is_refused_without_an_object_pose_and_status_says_why() {
    require_python_iceoryx2();
    common::bin_path(NDAPCTL);
    let dir = TempDir::new();
    let (instance, config) = config(&dir, RobotProfile::Gantry2, |c| {
        c.planner.method = PlannerMethod::Dp;
    });
    let _driver = start_python_driver(FAULTY, &instance, &["--fault", "object_never_valid"]);
    let _daemon = start_daemon(&instance, &config);
    let s = status(&instance);
    assert_eq!(s["state"], "IDLE", "{s}");
    assert_eq!(s["object_valid"], false, "{s}");
    assert!(s["object_invalid_states"].as_u64().unwrap() > 0, "{s}");
    let blockers = s["run_blockers"].as_array().unwrap();
    assert!(
        blockers
            .iter()
            .any(|b| b.as_str().unwrap().contains("no valid object pose")),
        "{s}"
    );
    let out = common::ndapctl(&instance, &["start", "push-t"]);
    assert_eq!(out.code, 5, "{}", out.text());
    assert!(
        out.stderr.contains("no valid object pose"),
        "{}",
        out.text()
    );
    let text = common::ndapctl(&instance, &["status"]);
    assert!(
        text.stdout
            .contains("run              waiting: no valid object pose"),
        "{}",
        text.text()
    );
    assert_eq!(status(&instance)["state"], "IDLE");
}

/// The example driver at SCHED_OTHER (as a test runs it) with
/// `planner.method = "ndap"`, the planner busy every period. Two RUNs
/// around resets of the driver (which bump `episode`): no FAULT, no stale
/// event, no rejected state, the planner delivered chunks (RUN did not
/// wait for one), and `check-driver`, watching across a reset during the
/// first RUN, finds no problem. The stale window is the tolerant one: tests
/// share two cores with each other, and a SCHED_OTHER Python process there
/// is held off for more than the shipped 50 ms now and then whatever ndapd
/// does;
/// the shipped window is measured, not asserted (docs/operations.md,
/// "Scheduling", `scripts/driver_sched.sh`).
#[test]
fn python_driver_runs_ndap_episodes_without_a_fault() {
    require_python_iceoryx2();
    common::bin_path(NDAPCTL);
    let dir = TempDir::new();
    let (instance, config) = config(&dir, RobotProfile::Gantry2, |c| {
        c.planner.method = PlannerMethod::Ndap;
    });
    let mut driver = start_python_driver(
        DRIVER,
        &instance,
        &["--start", "0.1", "0.1", "--reset-every", "4"],
    );
    let mut daemon = start_daemon(&instance, &config);
    let mut episodes_seen = 0;
    for run in 0..2 {
        let out = common::ndapctl(&instance, &["start", "push-t"]);
        assert_eq!(
            out.code,
            0,
            "run {run}: {}\n{}",
            out.text(),
            daemon.stderr()
        );
        if run == 0 {
            // The driver as ndapd commands it, planner busy, for longer
            // than its reset period: a reset must not let a command from
            // before it move the stage back (`teleport_without_episode`),
            // nor anything else be a problem.
            let report = check_driver_passes(&instance, &config, 5.0, &driver);
            assert!(
                report["episode_changes"].as_u64().unwrap() >= 1,
                "check-driver saw no reset in 5 s (the driver resets every 4 s)\n{report:#}"
            );
        }
        // Poll until the planner's chunks have moved the pusher for a while
        // (mode set, no chunk missing), then a little longer.
        let mut polls_with_chunk = 0;
        common::wait_until(
            Duration::from_secs(60),
            "RUN on the planner's chunks",
            || {
                assert_running(&mut driver);
                let alive = daemon.is_running();
                daemon.check(alive, "ndapd exited during RUN");
                let s = common::ndapctl_status(&instance)?;
                assert_ne!(s["state"], "FAULT", "run {run}: {s}\n{}", daemon.stderr());
                assert_eq!(s["state"], "RUN", "run {run}: {s}");
                assert_eq!(s["stale_events"], 0, "run {run}: {s}");
                assert_eq!(s["rejected_states"], 0, "run {run}: {s}");
                episodes_seen = s["episode_changes"].as_u64().unwrap();
                if s["run_blocker_bits"] == 0 && s["mode"] != "none" {
                    polls_with_chunk += 1;
                }
                (polls_with_chunk >= 20).then_some(())
            },
        );
        let out = common::ndapctl(&instance, &["stop"]);
        assert_eq!(out.code, 0, "{}", out.text());
        common::wait_until(WAIT, "the stop to brake to IDLE", || {
            let s = common::ndapctl_status(&instance)?;
            assert_ne!(s["state"], "FAULT", "{s}");
            (s["state"] == "IDLE").then_some(())
        });
    }
    // Wait for a reset, if none came during the runs, and check ndapd took it.
    let s = common::wait_until(Duration::from_secs(30), "a driver reset", || {
        let s = common::ndapctl_status(&instance)?;
        (s["episode_changes"].as_u64()? >= 1).then_some(s)
    });
    assert!(s["episode_changes"].as_u64().unwrap() >= episodes_seen);
    assert_eq!(s["stale_events"], 0, "{s}");
    assert_eq!(s["last_fault"], 0, "{s}");
    let summary = stop_driver(&mut driver);
    assert_eq!(summary["commands_rejected"], 0, "{summary}");
    assert!(summary["episodes"].as_u64().unwrap() >= 2, "{summary}");
}
