//! End-to-end tests of the documented Python client,
//! `daemon/examples/python_driver.py` (the `iceoryx2` package from PyPI):
//!
//! - `python_driver_speaks_the_wire_abi`: the test plays the daemon with the
//!   canonical Rust openers (`ndap_rt::ipc`) against services the Python
//!   driver created, checks every state field the driver owns, and feeds it
//!   valid and invalid commands.
//! - `python_driver_holds_on_commands_from_before_a_reset`: after a reset
//!   (a bumped `episode`), a command answering an older state is not applied.
//! - `python_robot_follows_ndapd_goto`: the real `ndapd` (gantry2 profile)
//!   drives the Python robot; `ndapctl goto` moves it, and it must end
//!   within 2 mm of the target without rejecting a single command.
//!
//! The Python package is a hard requirement: when `import iceoryx2` fails
//! the tests fail and say what to install (CI installs it), they never skip.
//! Every wait is bounded; every child is stopped when its guard drops and
//! killed if the test process dies.

mod common;

use common::python::*;
use common::{Bus, NDAPCTL, NDAPD, Proc, TempDir, WAIT, distance_mm, xy};
use iceoryx2::prelude::MessagingPattern;
use ndap_rt::wire::{self, JointCommand, RobotState, mode};
use serde_json::Value;
use std::time::Duration;

/// The driver's own check of its ctypes layouts against docs/wire.md.
fn driver_self_check() {
    let args = vec![driver_path().display().to_string(), "--self-check".into()];
    let (status, out, err) = run(&python(), &args, SHORT);
    assert!(
        status.success(),
        "{DRIVER} --self-check failed ({}): the ctypes layouts do not match docs/wire.md\n{out}{err}",
        common::describe(status)
    );
    let report: Value = serde_json::from_str(out.trim()).expect("--self-check prints JSON");
    assert_eq!(report["layout"], "ok");
    assert_eq!(report["sizes"]["RobotState"], size_of::<RobotState>());
    assert_eq!(report["sizes"]["JointCommand"], size_of::<JointCommand>());
}

/// Starts the driver as the robot of `instance` at `start` (m), with
/// `extra` arguments.
fn start_driver(instance: &str, start: [f64; 2], seconds: u32, extra: &[&str]) -> Proc {
    let mut args = vec![driver_path().display().to_string()];
    args.extend(strings(&["--instance", instance, "--seconds"]));
    args.push(seconds.to_string());
    args.push("--start".into());
    args.extend(start.iter().map(|v| v.to_string()));
    args.extend(strings(extra));
    start_program(&python(), &args)
}

/// Waits until `leaf` of `instance` exists (the driver created it).
fn wait_for_service(driver: &mut Proc, instance: &str, leaf: &str, pattern: MessagingPattern) {
    common::wait_until(
        WAIT,
        &format!("the driver to create ndap/{instance}/{leaf}"),
        || {
            assert_running(driver);
            common::service_exists(instance, leaf, pattern).then_some(())
        },
    );
}

fn final_q(summary: &Value) -> [f64; 2] {
    let q = summary["final_q"].as_array().expect("final_q is an array");
    [q[0].as_f64().unwrap(), q[1].as_f64().unwrap()]
}

fn command(seq: u64, q: [f64; 2]) -> JointCommand {
    let mut c = JointCommand::zeroed();
    c.n_joints = 2;
    c.seq = seq;
    c.stamp_ns = wire::monotonic_ns();
    c.q[..2].copy_from_slice(&q);
    c.mode_flags = mode::POSITION;
    c
}

// ------------------------------------------------------------------ tests

/// The test is the daemon: Rust ports (canonical settings) on services the
/// Python driver created, every field of its states, and its validation.
#[test]
fn python_driver_speaks_the_wire_abi() {
    require_python_iceoryx2();
    driver_self_check();
    let instance = common::unique_instance();
    let start = [0.1, 0.2];
    let mut driver = start_driver(&instance, start, 120, &[]);
    // The driver creates the services first, so these opens check that it
    // created them with settings the Rust peers accept.
    wait_for_service(
        &mut driver,
        &instance,
        wire::service::STATE,
        MessagingPattern::PublishSubscribe,
    );
    wait_for_service(
        &mut driver,
        &instance,
        wire::service::COMMAND,
        MessagingPattern::PublishSubscribe,
    );
    wait_for_service(
        &mut driver,
        &instance,
        wire::service::STATE_EVENT,
        MessagingPattern::Event,
    );
    let bus = Bus::new(&instance);
    let states = bus.states();

    let first = states.wait_for(WAIT, "a first state from the driver", |_| true);
    let now = wire::monotonic_ns();
    assert_eq!(first.abi_version, wire::ABI_VERSION);
    assert_eq!(first.n_joints, 2);
    assert_eq!(&first.q[..2], &start);
    assert_eq!(first.ee_xy, start, "gantry2: ee_xy = q");
    // The tracked object (the driver's default `--object`), as a valid
    // measurement in the table frame, and the first episode.
    assert_eq!(first.object_valid, 1);
    assert_eq!(first.object_pose, [0.3, 0.2, 1.0]);
    assert_eq!(first.episode, 0);
    assert_eq!((first.last_command_seq, first.rejected_commands), (0, 0));
    assert!(first.q[2..].iter().chain(&first.dq[2..]).all(|v| *v == 0.0));
    assert_eq!(first.reserved, 0);
    // Same clock domain as the Rust side (CLOCK_MONOTONIC, ns): stamped in
    // the past, and not by another clock (a minute is a loose bound).
    assert!(
        first.stamp_ns <= now && now - first.stamp_ns < 60_000_000_000,
        "stamp_ns {} is not CLOCK_MONOTONIC (now {now})",
        first.stamp_ns
    );
    let second = states.wait_for(WAIT, "a newer state", |s| s.seq > first.seq);
    assert!(second.stamp_ns >= first.stamp_ns);

    // The Python-created command service keeps the one-publisher rule.
    let commands = bus.commands();
    let service = ndap_rt::ipc::command_service(&bus.node, &instance).expect("command service");
    assert!(
        service.publisher_builder().create().is_err(),
        "a second command publisher was accepted: the driver created \
         ndap/{instance}/command without max_publishers(1)"
    );

    // A valid command is applied, with its seq echoed.
    let target = [0.15, 0.25];
    let mut c = command(1, target);
    c.dq[..2].copy_from_slice(&[0.01, -0.02]);
    commands.publish(&c);
    let s = states.wait_for(WAIT, "the driver to apply command 1", |s| {
        s.last_command_seq == 1
    });
    assert_eq!(&s.q[..2], &target);
    assert_eq!(s.ee_xy, target);

    // Invalid commands are rejected and counted, and the arm stays put.
    let bad: Vec<(&str, JointCommand)> = vec![
        ("NaN position", {
            let mut c = command(2, target);
            c.q[0] = f64::NAN;
            c
        }),
        ("position beyond the axis limit", command(3, [0.6, 0.2])),
        ("velocity beyond the axis limit", {
            let mut c = command(4, target);
            c.dq[1] = 1.5;
            c
        }),
        ("wrong joint count", {
            let mut c = command(5, target);
            c.n_joints = 7;
            c
        }),
        ("wrong ABI version", {
            let mut c = command(6, target);
            c.abi_version = 2;
            c
        }),
        ("sequence going backwards", command(0, [0.3, 0.3])),
    ];
    for (i, (what, c)) in bad.iter().enumerate() {
        commands.publish(c);
        let rejected = i as u32 + 1;
        let s = states.wait_for(WAIT, &format!("the driver to reject a {what}"), |s| {
            s.rejected_commands >= rejected
        });
        assert_eq!(s.rejected_commands, rejected, "after the {what}");
        assert_eq!(&s.q[..2], &target, "the {what} moved the arm");
        assert_eq!(s.last_command_seq, 1);
    }

    // A later valid command is applied again.
    let last = [0.2, 0.3];
    commands.publish(&command(10, last));
    states.wait_for(WAIT, "the driver to apply command 10", |s| {
        s.last_command_seq == 10
    });

    let summary = stop_driver(&mut driver);
    assert_eq!(summary["commands_applied"], 2, "{summary}");
    assert_eq!(summary["commands_rejected"], bad.len(), "{summary}");
    assert_eq!(summary["last_command_seq"], 10, "{summary}");
    assert_eq!(final_q(&summary), last, "{summary}");
}

/// A reset (the driver's `--reset-every`) bumps `episode`; a command that
/// answers a state of the episode before (its `state_seq` is older than the
/// new episode's first state) continues the old trajectory, and the driver
/// holds on it instead of jumping back (docs/wire.md, "Episodes and
/// resets"). A command answering a state of the new episode is applied.
#[test]
fn python_driver_holds_on_commands_from_before_a_reset() {
    require_python_iceoryx2();
    let instance = common::unique_instance();
    let start = [0.1, 0.2];
    // A reset every 3 s: the first one comes after command 1, the second
    // one long after command 3.
    let mut driver = start_driver(&instance, start, 120, &["--reset-every", "3"]);
    wait_for_service(
        &mut driver,
        &instance,
        wire::service::COMMAND,
        MessagingPattern::PublishSubscribe,
    );
    let bus = Bus::new(&instance);
    let states = bus.states();
    let commands = bus.commands();

    // Episode 0: a command is applied (its state_seq, 0, is not older than
    // the episode's start).
    let moved = [0.15, 0.25];
    commands.publish(&command(1, moved));
    let s = states.wait_for(WAIT, "the driver to apply command 1", |s| {
        s.last_command_seq == 1
    });
    assert_eq!(s.episode, 0);
    assert_eq!(&s.q[..2], &moved);

    // The reset: back at the start, in episode 1.
    let reset = states.wait_for(WAIT, "the driver's first reset", |s| s.episode == 1);
    assert_eq!(&reset.q[..2], &start);

    // A command computed from a state of episode 0 is held on.
    let published_ns = wire::monotonic_ns();
    commands.publish(&command(2, [0.3, 0.3]));
    // A state stamped after the publication, then the next one: that tick
    // took its command after the publication.
    let after = states.wait_for(WAIT, "a state after command 2", |s| {
        s.stamp_ns > published_ns
    });
    let next = states.wait_for(WAIT, "the state after that", |s| s.seq > after.seq);
    assert_eq!(next.episode, 1, "a second reset came too soon: {next:?}");
    assert_eq!(
        (&next.q[..2], next.last_command_seq, next.rejected_commands),
        (&start[..], 1, 0),
        "command 2 answers state 0, before the reset, and must not move the stage"
    );

    // A command answering a state of episode 1 is applied.
    let target = [0.2, 0.3];
    let mut c = command(3, target);
    c.state_seq = next.seq;
    commands.publish(&c);
    let s = states.wait_for(WAIT, "the driver to apply command 3", |s| {
        s.last_command_seq == 3
    });
    assert_eq!(
        (s.episode, &s.q[..2]),
        (1, &target[..]),
        "command 3 answers a state of episode 1 and must be applied"
    );

    let summary = stop_driver(&mut driver);
    assert_eq!(summary["commands_before_reset"], 1, "{summary}");
    assert_eq!(summary["commands_applied"], 2, "{summary}");
    assert_eq!(summary["commands_rejected"], 0, "{summary}");
}

/// The real daemon drives the Python robot through an `ndapctl goto`.
#[test]
fn python_robot_follows_ndapd_goto() {
    require_python_iceoryx2();
    let instance = common::unique_instance();
    let dir = TempDir::new();
    let config = common::write_config(
        &dir,
        "python-gantry2.toml",
        ndap_config::SHIPPED_NDAP_TOML,
        |c| {
            c.robot.profile = ndap_config::RobotProfile::Gantry2;
            c.ipc.instance = instance.clone();
            // A Python process is not a real-time robot, and tests run in
            // parallel on a 2-core machine: allow it a 1 s scheduling hiccup
            // (the default 50 cycles is 50 ms) before the daemon calls the
            // state stream stale. Any stale event still fails the test below.
            c.safety.stale_cycles = 1000;
        },
    );
    // Build both binaries before anything starts, so no build time counts
    // against a wait.
    common::bin_path(NDAPD);
    common::bin_path(NDAPCTL);

    let start = [0.1, 0.1];
    let target_mm = [300.0, 200.0];
    // The daemon starts first, as under systemd: it creates the services and
    // the Python driver opens them (the other test has the driver create
    // them), then it waits in INIT for the robot's first state.
    let config_arg = config.display().to_string();
    let mut daemon = Proc::spawn(NDAPD, &["--config", &config_arg, "--instance", &instance]);
    let waiting = common::wait_until(WAIT, "ndapd to answer `ndapctl status`", || {
        let alive = daemon.is_running();
        daemon.check(alive, "ndapd exited early");
        common::ndapctl_status(&instance)
    });
    assert_eq!(waiting["state"], "INIT", "no robot runs yet: {waiting}");
    let mut driver = start_driver(&instance, start, 300, &[]);

    // The daemon has taken the Python robot's state.
    let ready = common::wait_until(
        WAIT,
        "ndapd to leave INIT on the Python robot's state",
        || {
            assert_running(&mut driver);
            let alive = daemon.is_running();
            daemon.check(alive, "ndapd exited early");
            common::ndapctl_status(&instance)
                .filter(|s| s["state"] != "INIT" && !s["state_age_ms"].is_null())
        },
    );
    assert_eq!(ready["state"], "IDLE", "{ready}");
    assert!(
        distance_mm(xy(&ready["ee_mm"]), [100.0, 100.0]) < 1e-6,
        "{ready}"
    );

    let out = common::ndapctl(
        &instance,
        &["goto", &target_mm[0].to_string(), &target_mm[1].to_string()],
    );
    assert_eq!(
        out.code,
        0,
        "ndapctl goto failed\n{}{}\nndapd stderr:\n{}",
        out.stdout,
        out.stderr,
        daemon.stderr()
    );

    // GOTO, then HOLD once arrived.
    let arrived = common::wait_until(
        Duration::from_secs(60),
        "the robot to reach the goto target",
        || {
            assert_running(&mut driver);
            let alive = daemon.is_running();
            daemon.check(alive, "ndapd exited during the goto");
            let s = common::ndapctl_status(&instance)?;
            assert_ne!(
                s["state"],
                "FAULT",
                "the daemon faulted: {s}\nndapd stderr:\n{}",
                daemon.stderr()
            );
            if s["state"] == "GOTO" {
                assert!(
                    distance_mm(xy(&s["target_mm"]), target_mm) < 1e-6,
                    "GOTO toward the wrong target: {s}"
                );
            }
            (s["state"] == "HOLD" && distance_mm(xy(&s["ee_mm"]), target_mm) < 2.0).then_some(s)
        },
    );
    assert_eq!(
        arrived["rejected_states"], 0,
        "ndapd rejected Python states: {arrived}"
    );
    assert_eq!(
        arrived["stale_events"], 0,
        "the Python state stream went stale: {arrived}"
    );

    // The robot's own account: where it ended, and no rejected command.
    let summary = stop_driver(&mut driver);
    let q_mm = final_q(&summary).map(|v| v * 1e3);
    assert!(
        distance_mm(q_mm, target_mm) < 2.0,
        "the Python robot ended at {q_mm:?} mm, not within 2 mm of {target_mm:?}: {summary}"
    );
    assert_eq!(
        summary["commands_rejected"], 0,
        "the driver rejected commands: {summary}"
    );
    assert!(
        summary["commands_applied"].as_u64().unwrap_or(0) > 0,
        "{summary}"
    );
    drop(daemon);
}
