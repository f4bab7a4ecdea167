//! End-to-end tests of `ndapd` and `ndapctl` as real processes, against a
//! real `ndap-sim --realtime`.
//!
//! Every test runs on its own iceoryx2 instance with a temp config derived
//! from the shipped one (panda7, or the same with `robot.profile = gantry2`),
//! on the shared [`Rig`] (`common/rig.rs`), with the tolerant stale window
//! of [`common::rig::TOLERANT_STALE_CYCLES`] unless a test is about it.
//! The test watches the simulator's RobotState stream and the daemon's
//! JointCommand stream directly, as extra subscribers ([`StateWatch`],
//! [`CommandWatch`]), so what the emulated arm saw is checked independently
//! of what the daemon reports.
//!
//! Nothing asserts on wall-clock time except generous upper bounds on
//! waits that take milliseconds when things work (the machine is a noisy
//! 2-core VM and tests run in parallel).

mod common;

use common::rig::{MOTION_BOUND, Rig};
use common::{
    Bus, CommandWatch, NDAPD, Proc, SIM_SERVICES, StateWatch, TempDir, WAIT, distance_mm, ee_mm,
    f64_field, plain, u64_field, xy,
};
use iceoryx2::prelude::MessagingPattern;
use ndap_config::{Config, RobotProfile, SHIPPED_NDAP_TOML};
use ndap_rt::wire::{self, RobotState, fault, status};
use serde_json::Value;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The bound on seeing FAULT after the simulator dies: the stale window is
/// 50 ms (50 cycles at 1 kHz); this allows for polling through `ndapctl`
/// on a loaded machine.
const FAULT_BOUND: Duration = Duration::from_secs(2);

/// The largest measured joint speed of a state.
fn max_speed(s: &RobotState) -> f64 {
    s.dq[..s.n_joints as usize]
        .iter()
        .fold(0.0, |m, v| m.max(v.abs()))
}

// ------------------------------------------------------------- 1. goto

/// `ndapctl goto` to each target in turn: the daemon goes GOTO → HOLD with
/// the pusher within 2 mm, as the simulator itself reports, and the arm
/// never performs a reflex stop (or any stop) on the way.
fn goto_scenario(profile: RobotProfile, targets: &[[f64; 2]]) {
    let mut rig = Rig::new(profile, |_| {});
    rig.start_sim();
    // Watch the arm from before the daemon's first command.
    let states = StateWatch::start(&rig.instance);
    let start = states.wait_for(WAIT, "the simulator's first state", |_| true);
    let ready = rig.start_daemon();
    assert_eq!(ready["state"], "IDLE", "{ready}");
    assert!(
        distance_mm(ee_mm(&start), targets[0]) > 100.0,
        "the first target must be a real motion: start {:?}, target {:?}",
        ee_mm(&start),
        targets[0]
    );

    for &target in targets {
        rig.goto(target);
        let (arrived, ()) = rig.wait_status_for(
            MOTION_BOUND,
            &format!("HOLD within 2 mm of {target:?}"),
            |s| {
                let state = s["state"].as_str().unwrap_or("?");
                assert!(
                    state == "GOTO" || state == "HOLD",
                    "unexpected state {state} during the goto to {target:?}: {s}"
                );
                assert!(
                    s["target_mm"].is_array(),
                    "no target during the goto to {target:?}: {s}"
                );
                assert!(
                    distance_mm(xy(&s["target_mm"]), target) < 1e-6,
                    "wrong target during the goto to {target:?}: {s}"
                );
                assert_eq!(s["robot_fault"], "none", "{s}");
                (state == "HOLD" && distance_mm(xy(&s["ee_mm"]), target) < 2.0).then_some(())
            },
        );
        rig.assert_no_arm_stop(&states);
        // The simulator's own account of where the pusher is.
        let s = states.wait_for(WAIT, "a state after arriving", |_| true);
        assert!(
            distance_mm(ee_mm(&s), target) < 2.0,
            "the daemon reports HOLD at {:?} but the simulator's pusher is at {:?} (target {target:?}){}",
            arrived["ee_mm"],
            ee_mm(&s),
            rig.logs()
        );
        assert_eq!(s.rejected_commands, 0, "the arm rejected commands: {s:?}");
        // (A single tick may miss its command on a loaded machine.)
        states.wait_for(WAIT, "the arm applying commands while holding", |s| {
            s.has(status::COMMAND_APPLIED)
        });
    }

    let s = rig.status();
    assert_eq!(s["state"], "HOLD", "{s}");
    assert_eq!(s["rejected_states"], 0, "{s}");
    assert_eq!(s["stale_events"], 0, "{s}");
    assert_eq!(s["last_fault"], 0, "{s}");
    // Each GOTO was applied after a cycle's publish, so its first new
    // trajectory was computed right then (`loop.stage_trajectories`) and
    // used by the next cycle.
    let ruckig = &s["ruckig"];
    let (staged, used) = (
        u64_field(ruckig, "staged"),
        u64_field(ruckig, "staged_used"),
    );
    assert!(
        used >= targets.len() as u64 && used <= staged,
        "staged trajectories used: {s}"
    );
    assert!(u64_field(ruckig, "recalculations") >= used, "{s}");
    rig.assert_no_arm_stop(&states);
    let log = states.log();
    assert!(
        log.received > 1000,
        "the watcher saw too little of the motion ({} states)",
        log.received
    );
}

#[test]
fn goto_reaches_targets_without_reflex_panda7() {
    // Near the table corner (512, 0), back inside, then near (0, 512).
    goto_scenario(
        RobotProfile::Panda7,
        &[[495.0, 20.0], [256.0, 300.0], [20.0, 490.0]],
    );
}

#[test]
fn goto_reaches_targets_without_reflex_gantry2() {
    // Near the table corner (512, 0), then near (0, 512).
    goto_scenario(
        RobotProfile::Gantry2,
        &[[490.0, 22.0], [300.0, 200.0], [22.0, 490.0]],
    );
}

// ------------------------------------------------------------ 2. status

const STATUS_FIELDS: [&str; 29] = [
    "state",
    "state_code",
    "mode",
    "uptime_s",
    "cycles",
    "configured_rate_hz",
    "achieved_rate_hz",
    "wakeup_latency",
    "cycle_time",
    "planner_latency",
    "planner_cpu_time",
    "after_publish_time",
    "ruckig",
    "overruns",
    "missed_cycles",
    "rejected_states",
    "stale_events",
    "state_age_ms",
    "commands_published",
    "last_fault",
    "last_fault_reason",
    "robot_fault",
    "ee_mm",
    "target_mm",
    "mode_switches",
    "rejected_states_by_reason",
    "servo_thread",
    "stats_resets",
    "stats_window_s",
];

const LATENCY_FIELDS: [&str; 5] = ["count", "p50_us", "p99_us", "p999_us", "max_us"];

/// Checks one latency summary: every field, and p50 ≤ p99 ≤ p99.9 ≤ max.
fn check_latency(s: &Value, key: &str, cycles: u64) {
    let l = &s[key];
    for f in LATENCY_FIELDS {
        assert!(l.get(f).is_some(), "{key}.{f} missing: {s}");
    }
    let count = l["count"].as_u64().expect("count is an integer");
    let v = |f: &str| {
        l[f].as_f64()
            .unwrap_or_else(|| panic!("{key}.{f} is not a number: {s}"))
    };
    let (p50, p99, p999, max) = (v("p50_us"), v("p99_us"), v("p999_us"), v("max_us"));
    assert!(
        0.0 <= p50 && p50 <= p99 && p99 <= p999 && p999 <= max,
        "{key}: percentiles out of order: {l}"
    );
    // One sample per cycle. The daemon reads the histograms and the cycle
    // counter live but not atomically together, so allow a cycle or two.
    assert!(
        count.abs_diff(cycles) <= 2,
        "{key}.count differs from cycles: {s}"
    );
    assert!(max > 0.0, "{key}: no time measured: {l}");
}

#[test]
fn status_json_is_complete_and_sane() {
    let mut rig = Rig::new(RobotProfile::Panda7, |_| {});
    rig.start_sim();
    let states = StateWatch::start(&rig.instance);
    let first = rig.start_daemon();
    assert_eq!(first["state"], "IDLE", "after start: {first}");
    assert_eq!(first["state_code"], 1, "{first}");

    // The achieved rate is measured over 1 s windows: wait for the first.
    let s1 = rig.wait_status("a measured loop rate", |s| {
        s["achieved_rate_hz"].as_f64().is_some_and(|r| r > 0.0)
    });
    for f in STATUS_FIELDS {
        assert!(s1.get(f).is_some(), "field {f} missing: {s1}");
    }
    assert_eq!(s1["state"], "IDLE", "{s1}");
    let cycles1 = u64_field(&s1, "cycles");
    for key in [
        "overruns",
        "missed_cycles",
        "rejected_states",
        "stale_events",
        "commands_published",
        "last_fault",
        "mode_switches",
        "mode_code",
    ] {
        u64_field(&s1, key);
    }
    assert_eq!(s1["mode"], "none", "no chunk planned outside RUN: {s1}");
    check_latency(&s1, "wakeup_latency", cycles1);
    check_latency(&s1, "cycle_time", cycles1);
    // The work after each publish (the next cycle's staged trajectory).
    check_latency(&s1, "after_publish_time", cycles1);
    for f in LATENCY_FIELDS {
        assert!(s1["planner_latency"].get(f).is_some(), "{s1}");
    }
    let configured = f64_field(&s1, "configured_rate_hz");
    assert_eq!(configured, 1000.0, "the shipped rate: {s1}");
    let achieved = f64_field(&s1, "achieved_rate_hz");
    assert!(
        (configured * 0.5..=configured * 1.5).contains(&achieved),
        "achieved rate {achieved} Hz is not within 50% of {configured} Hz: {s1}"
    );
    assert!(f64_field(&s1, "uptime_s") > 0.0, "{s1}");
    let age = f64_field(&s1, "state_age_ms");
    assert!(
        (0.0..1000.0).contains(&age),
        "state_age_ms {age} while the simulator runs: {s1}"
    );
    let published = u64_field(&s1, "commands_published");
    assert!(
        published > 0 && published <= cycles1,
        "commands_published {published} of {cycles1} cycles: {s1}"
    );
    assert_eq!(s1["stale_events"], 0, "{s1}");
    assert_eq!(s1["rejected_states"], 0, "{s1}");
    assert_eq!(
        s1["rejected_states_by_reason"],
        serde_json::json!({"abi_version": 0, "n_joints": 0, "not_finite": 0, "out_of_range": 0, "seq_regressed": 0}),
        "{s1}"
    );
    // The servo thread's memory: no system allocation, one pool cell per
    // published command (iceoryx2's), and its page faults are known.
    let servo = &s1["servo_thread"];
    assert_eq!(servo["system_allocations"], 0, "{s1}");
    let pool = u64_field(servo, "pool_allocations");
    assert!(
        pool.abs_diff(published) <= 2,
        "pool allocations {pool} for {published} commands: {s1}"
    );
    u64_field(servo, "minor_page_faults");
    u64_field(servo, "major_page_faults");
    assert_eq!(s1["stats_resets"], 0, "{s1}");
    assert_eq!(s1["last_fault"], 0, "{s1}");
    assert_eq!(s1["last_fault_reason"], "", "{s1}");
    assert_eq!(s1["robot_fault"], "none", "{s1}");
    assert!(s1["target_mm"].is_null(), "no target in IDLE: {s1}");
    // The pusher position is the simulator's (the arm holds still in IDLE).
    let sim_ee = ee_mm(&states.wait_for(WAIT, "a state", |_| true));
    assert!(
        distance_mm(xy(&s1["ee_mm"]), sim_ee) < 1.0,
        "ee_mm {:?} but the simulator's pusher is at {sim_ee:?}",
        s1["ee_mm"]
    );

    // The loop keeps running between two calls.
    let s2 = rig.wait_status("cycles to grow", |s| {
        s["cycles"].as_u64().is_some_and(|c| c > cycles1)
    });
    assert!(
        u64_field(&s2, "commands_published") > published,
        "no commands published between two calls: {s1}\n{s2}"
    );

    // The human-readable page.
    let out = rig.ctl(&["status"]);
    assert_eq!(out.code, 0, "{}", out.text());
    assert!(out.stdout.contains("IDLE"), "{}", out.text());
    assert!(out.stdout.contains("wake-up latency"), "{}", out.text());
    assert!(out.stdout.contains(&rig.instance), "{}", out.text());
    assert!(
        out.stdout.contains("servo thread     0 system"),
        "{}",
        out.text()
    );

    // `stats --reset` prints the window that ends and starts a new one.
    let out = rig.ctl(&["stats", "--reset", "--json"]);
    assert_eq!(out.code, 0, "{}", out.text());
    let ended: Value = serde_json::from_str(&out.stdout).expect("stats --json is JSON");
    assert_eq!(ended["reset"], true, "{ended}");
    assert_eq!(ended["resets"], 0, "the window that ended: {ended}");
    let before_reset = u64_field(&ended["wakeup_latency"], "count");
    assert!(before_reset >= cycles1, "{ended}");
    let out = rig.ctl(&["stats", "--json"]);
    assert_eq!(out.code, 0, "{}", out.text());
    let fresh: Value = serde_json::from_str(&out.stdout).expect("stats --json is JSON");
    assert_eq!(fresh["resets"], 1, "{fresh}");
    assert!(
        f64_field(&fresh, "window_s") < f64_field(&fresh, "uptime_s"),
        "{fresh}"
    );
    let s3 = rig.status();
    let since = u64_field(&s3["wakeup_latency"], "count");
    assert!(
        since < u64_field(&s3, "cycles") - cycles1,
        "the histogram started over: {since} samples after the reset, {s3}"
    );
    assert_eq!(s3["stats_resets"], 1, "{s3}");
    let out = rig.ctl(&["stats"]);
    assert!(
        out.stdout.contains("since the last reset"),
        "{}",
        out.text()
    );
    rig.assert_no_arm_stop(&states);
}

// ---------------------------------------------------- 3. stale → FAULT

#[test]
fn simulator_crash_faults_silences_commands_and_reset_recovers() {
    let shipped = Config::shipped_default().safety.stale_cycles;
    let mut rig = Rig::new(RobotProfile::Panda7, |c| c.safety.stale_cycles = shipped);
    rig.start_sim();
    let states = StateWatch::start(&rig.instance);
    let commands = CommandWatch::start(&rig.instance);
    let ready = rig.start_daemon();
    assert_eq!(ready["state"], "IDLE", "{ready}");
    let before = commands.log().received;
    common::wait_until(WAIT, "commands from ndapd", || {
        (commands.log().received > before + 10).then_some(())
    });

    // SIGKILL: no goodbye, the state stream just stops.
    let killed_at = Instant::now();
    {
        let sim = rig.sim.as_mut().expect("sim");
        sim.signal(libc::SIGKILL);
        sim.expect_exit(WAIT);
    }
    let (faulted, ()) = rig.wait_status_for(FAULT_BOUND, "FAULT after the simulator died", |s| {
        (s["state"] == "FAULT").then_some(())
    });
    let took = killed_at.elapsed();
    assert!(took <= FAULT_BOUND, "FAULT only after {took:?}");
    assert_eq!(faulted["last_fault"], 1, "a stale fault: {faulted}");
    assert!(
        faulted["last_fault_reason"]
            .as_str()
            .is_some_and(|r| r.contains("stale")),
        "{faulted}"
    );
    assert_eq!(faulted["stale_events"], 1, "{faulted}");

    // A faulted daemon commands nothing.
    std::thread::sleep(Duration::from_millis(100));
    let quiet_from = commands.log();
    let published = u64_field(&rig.status(), "commands_published");
    std::thread::sleep(Duration::from_millis(600));
    let quiet_to = commands.log();
    assert_eq!(
        (quiet_to.received, quiet_to.last.map(|c| c.seq)),
        (quiet_from.received, quiet_from.last.map(|c| c.seq)),
        "commands were published in FAULT: newest {:?}{}",
        quiet_to.last,
        rig.logs()
    );
    let s = rig.status();
    assert_eq!(s["state"], "FAULT", "{s}");
    assert_eq!(
        u64_field(&s, "commands_published"),
        published,
        "the daemon counts commands in FAULT: {s}"
    );

    // Motion requests are refused until a reset; a reset needs fresh state.
    let out = rig.ctl(&["goto", "200", "200"]);
    assert_eq!(out.code, 5, "goto in FAULT:\n{}", out.text());
    assert!(out.stderr.contains("reset"), "{}", out.text());
    assert!(
        out.stderr
            .contains("refused (in_fault, reason 2): in FAULT: run `ndapctl reset` first"),
        "the reason's name, code and text: {}",
        out.text()
    );
    let out = rig.ctl(&["reset"]);
    assert_eq!(out.code, 5, "reset without a state stream:\n{}", out.text());
    assert!(out.stderr.contains("stale"), "{}", out.text());
    assert!(
        out.stderr.contains("(state_stale, reason 8)"),
        "{}",
        out.text()
    );
    // The daemon's log names the refusals too (it drains asynchronously).
    common::wait_until(WAIT, "the refusal logged", || {
        rig.logs()
            .contains("request refused (state_stale, reason 8)")
            .then_some(())
    });

    // A new simulator: fresh state, but still FAULT (auto_recover = false).
    rig.sim = None;
    rig.start_sim();
    let s = rig.wait_status("fresh state from the new simulator", |s| {
        s["state_age_ms"].as_f64().is_some_and(|a| a < 20.0)
    });
    assert_eq!(s["state"], "FAULT", "no auto-recovery was configured: {s}");
    let out = rig.ctl(&["reset"]);
    assert_eq!(out.code, 0, "reset:\n{}{}", out.text(), rig.logs());
    assert!(out.stdout.contains("IDLE"), "{}", out.text());
    let s = rig.status();
    assert_eq!(s["state"], "IDLE", "{s}");

    // Commands flow again, and the new arm applies them without a stop.
    let last_seq = quiet_to.last.map_or(0, |c| c.seq);
    common::wait_until(WAIT, "commands after the reset", || {
        let log = commands.log();
        (log.received > quiet_to.received + 10 && log.last.is_some_and(|c| c.seq > last_seq))
            .then_some(())
    });
    let seq_now = commands.log().last.map_or(0, |c| c.seq);
    states.wait_for(WAIT, "the new arm to apply the daemon's commands", |s| {
        s.last_command_seq > seq_now && s.has(status::COMMAND_APPLIED)
    });
    rig.assert_no_arm_stop(&states);
    let s = rig.status();
    assert_eq!(s["state"], "IDLE", "{s}");
}

// ---------------------------------------------------- 4. SIGTERM braking

#[test]
fn sigterm_during_goto_brakes_the_arm_and_exits_zero() {
    let mut rig = Rig::new(RobotProfile::Panda7, |_| {});
    rig.start_sim();
    let states = StateWatch::start(&rig.instance);
    let commands = CommandWatch::start(&rig.instance);
    let ready = rig.start_daemon();
    assert_eq!(ready["state"], "IDLE", "{ready}");
    let start = ee_mm(&states.wait_for(WAIT, "a state", |_| true));
    let target = [495.0, 20.0];
    let total = distance_mm(start, target);
    assert!(total > 200.0, "a long motion: {start:?} → {target:?}");

    rig.goto(target);
    // Interrupt it in full swing, before half way.
    let moving = states.wait_for(MOTION_BOUND, "the arm moving early in the goto", |s| {
        max_speed(s) > 0.05 && distance_mm(ee_mm(s), target) > 0.5 * total
    });
    let braking_before = commands.log().braking;
    rig.daemon().signal(libc::SIGTERM);
    let exit = rig.daemon().wait_exit(Duration::from_secs(10));
    let Some(exit) = exit else {
        panic!("ndapd still runs 10 s after SIGTERM{}", rig.logs());
    };
    assert_eq!(
        exit.code(),
        Some(0),
        "ndapd ended with {} after SIGTERM{}",
        common::describe(exit),
        rig.logs()
    );
    let log = plain(&rig.daemon().stderr());
    assert!(log.contains("GOTO -> BRAKING (terminate)"), "{log}");
    assert!(log.contains("BRAKING -> IDLE (stopped)"), "{log}");

    // The daemon braked: braking commands, the last one at rest.
    let c = commands.log();
    assert!(
        c.braking > braking_before,
        "no BRAKING command after SIGTERM{}",
        rig.logs()
    );
    let last = c.last.expect("commands were published");
    let n = last.n_joints as usize;
    assert!(
        last.dq[..n].iter().all(|v| v.abs() < 1e-3),
        "the daemon's last command is not at rest: {last:?}"
    );

    // The arm comes to rest where the daemon left it, short of the target,
    // and never performs a reflex stop. (Once the daemon is gone, the arm
    // stops itself after its missed-command limit: a communication stop is
    // expected, a reflex is not.)
    let rest = states.wait_for(Duration::from_secs(5), "the arm at rest", |s| {
        max_speed(s) < 1e-3
    });
    let log = states.log();
    assert!(
        log.first_reflex.is_none(),
        "reflex stop: {:?}",
        log.first_reflex
    );
    if let Some(f) = log.first_fault {
        assert_eq!(
            f.fault_code,
            fault::COMMUNICATION_CONSTRAINTS,
            "the arm faulted with {}: {f:?}",
            fault::name(f.fault_code)
        );
        assert!(
            max_speed(&f) < 1e-2,
            "the arm was still moving when the commands stopped: {f:?}"
        );
    }
    let left = distance_mm(ee_mm(&rest), target);
    assert!(
        left > 5.0,
        "the goto was not interrupted (SIGTERM at {:?}, rest at {:?}, target {target:?})",
        ee_mm(&moving),
        ee_mm(&rest)
    );
}

// ------------------------------------------------- 5. a second daemon

#[test]
fn second_daemon_on_the_same_instance_is_refused() {
    let mut rig = Rig::new(RobotProfile::Gantry2, |_| {});
    rig.start_sim();
    let commands = CommandWatch::start(&rig.instance);
    let ready = rig.start_daemon();
    assert_eq!(ready["state"], "IDLE", "{ready}");
    let cycles = u64_field(&ready, "cycles");

    let mut second = rig.spawn_daemon();
    let exit = second.expect_exit(WAIT);
    assert!(
        !exit.success(),
        "a second ndapd on the instance started ({}){}",
        common::describe(exit),
        rig.logs()
    );
    let err = plain(&second.stderr());
    assert!(
        err.contains("another ndapd") && err.contains(&rig.instance),
        "the refusal does not say why:\n{err}"
    );

    // The first one is unharmed: it answers, loops and commands.
    let s = rig.status();
    assert_eq!(s["state"], "IDLE", "{s}");
    let seen = commands.log();
    rig.wait_status("the first daemon's cycles to grow", |s| {
        s["cycles"].as_u64().is_some_and(|c| c > cycles)
    });
    common::wait_until(WAIT, "the first daemon's commands", || {
        let now = commands.log();
        (now.received > seen.received && now.last.map(|c| c.seq) > seen.last.map(|c| c.seq))
            .then_some(())
    });
    rig.check_daemon_alive();
}

// ------------------------------------------------ 6. a malformed config

#[test]
fn malformed_config_names_the_field_and_starts_nothing() {
    let instance = common::unique_instance();
    let dir = TempDir::new();
    let mut bad = Config::shipped_default();
    bad.ipc.instance = instance.clone();
    bad.servo_loop.rate_hz = 5;
    bad.safety.stale_cycles = 0;
    let out_of_range = dir.write("out-of-range.toml", &bad.to_toml_string());
    let typo = dir.write(
        "typo.toml",
        &SHIPPED_NDAP_TOML.replace("stale_cycles = 50", "stale_cycle = 50"),
    );

    let run = |path: &PathBuf| {
        let config = path.display().to_string();
        let mut daemon = Proc::spawn(NDAPD, &["--config", &config, "--instance", &instance]);
        let exit = daemon.expect_exit(WAIT);
        (exit, plain(&daemon.stderr()))
    };

    let (exit, err) = run(&out_of_range);
    assert!(!exit.success(), "ndapd accepted rate_hz = 5:\n{err}");
    for needle in [
        "loop.rate_hz",
        "10..=10000",
        "safety.stale_cycles",
        "1..=10000",
    ] {
        assert!(err.contains(needle), "stderr lacks {needle:?}:\n{err}");
    }

    let (exit, err) = run(&typo);
    assert!(!exit.success(), "ndapd accepted an unknown field:\n{err}");
    assert!(
        err.contains("stale_cycle"),
        "stderr lacks the field:\n{err}"
    );

    let mut services = SIM_SERVICES.to_vec();
    services.push((wire::service::CONTROL, MessagingPattern::RequestResponse));
    let left = common::existing_services(&instance, &services);
    assert!(
        left.is_empty(),
        "a refused ndapd left services behind: {left:?}"
    );
    let out = common::ndapctl(&instance, &["status"]);
    assert_eq!(out.code, 3, "{}", out.text());
}

// ----------------------------------------------------- 7. ndapctl errors

#[test]
fn ndapctl_reports_a_missing_daemon_and_bad_arguments() {
    let out = common::ndapctl("nobody", &["status"]);
    assert_eq!(out.code, 3, "{}", out.text());
    assert!(
        out.stderr.contains("no ndapd instance 'nobody' running"),
        "{}",
        out.text()
    );
    let out = common::ndapctl("nobody", &["status", "--json"]);
    assert_eq!(out.code, 3, "{}", out.text());
    assert!(
        out.stdout.is_empty(),
        "no JSON without a daemon: {}",
        out.text()
    );

    for args in [
        &["goto", "9999", "0"][..],
        &["goto", "0", "-1"],
        &["goto", "NaN", "0"],
        &["goto", "10"],
        &["frobnicate"],
    ] {
        let out = common::ndapctl("nobody", args);
        assert_eq!(out.code, 2, "ndapctl {args:?}:\n{}", out.text());
        assert!(!out.stderr.is_empty(), "ndapctl {args:?} says nothing");
    }
    let out = common::ndapctl("nobody", &["goto", "9999", "0"]);
    assert!(out.stderr.contains("0..=512"), "{}", out.text());
}

// ------------------------------------------------------- 8. sd_notify

/// Datagrams received on a fake `NOTIFY_SOCKET`, with their arrival times.
struct NotifySocket {
    path: PathBuf,
    got: Arc<Mutex<Vec<(Instant, String)>>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl NotifySocket {
    fn bind(dir: &TempDir) -> NotifySocket {
        let path = dir.path().join("notify.sock");
        let socket = UnixDatagram::bind(&path).expect("bind the notify socket");
        socket
            .set_read_timeout(Some(Duration::from_millis(20)))
            .expect("read timeout");
        let got = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (got, stop) = (got.clone(), stop.clone());
            std::thread::spawn(move || {
                let mut buf = [0u8; 4096];
                while !stop.load(Ordering::Relaxed) {
                    if let Ok(n) = socket.recv(&mut buf) {
                        let text = String::from_utf8_lossy(&buf[..n]).into_owned();
                        got.lock().unwrap().push((Instant::now(), text));
                    }
                }
            })
        };
        NotifySocket {
            path,
            got,
            stop,
            thread: Some(thread),
        }
    }

    fn messages(&self) -> Vec<(Instant, String)> {
        self.got.lock().unwrap().clone()
    }

    fn count(&self, message: &str) -> usize {
        self.messages().iter().filter(|(_, m)| m == message).count()
    }

    fn first(&self, message: &str) -> Option<Instant> {
        self.messages()
            .iter()
            .find(|(_, m)| m == message)
            .map(|(t, _)| *t)
    }
}

impl Drop for NotifySocket {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[test]
fn systemd_notify_ready_watchdog_and_stopping() {
    let mut rig = Rig::new(RobotProfile::Gantry2, |_| {});
    let socket = NotifySocket::bind(&rig.dir);
    let path = socket.path.display().to_string();
    // The daemon first, as systemd starts it: it must not claim READY
    // before it has run a cycle on a valid state.
    rig.daemon =
        Some(rig.spawn_daemon_env(&[("NOTIFY_SOCKET", &path), ("WATCHDOG_USEC", "200000")]));
    let waiting = rig.wait_status("ndapd to answer in INIT", |_| true);
    assert_eq!(waiting["state"], "INIT", "no simulator runs yet: {waiting}");
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(
        socket.count("READY=1"),
        0,
        "READY=1 before any robot state: {:?}",
        socket.messages()
    );

    rig.start_sim();
    common::wait_until(WAIT, "READY=1", || socket.first("READY=1"));
    // The status snapshot is refreshed at 10 Hz: it may show INIT a moment
    // longer.
    let s = rig.wait_status("the status to leave INIT after READY=1", |s| {
        s["state"] != "INIT"
    });
    assert_eq!(s["state"], "IDLE", "READY=1 sent, yet: {s}");
    assert!(u64_field(&s, "commands_published") > 0, "{s}");

    // WATCHDOG=1 every WATCHDOG_USEC / 2 = 100 ms: several within seconds.
    let before = socket.count("WATCHDOG=1");
    common::wait_until(Duration::from_secs(5), "repeated WATCHDOG=1", || {
        (socket.count("WATCHDOG=1") >= before + 3).then_some(())
    });

    rig.daemon().signal(libc::SIGTERM);
    let exit = rig.daemon().expect_exit(WAIT);
    assert_eq!(exit.code(), Some(0), "{}", rig.logs());
    common::wait_until(Duration::from_secs(5), "STOPPING=1", || {
        socket.first("STOPPING=1")
    });
    let messages = socket.messages();
    for m in &messages {
        assert!(
            ["READY=1", "WATCHDOG=1", "STOPPING=1"].contains(&m.1.as_str()),
            "unexpected notification {:?}",
            m.1
        );
    }
    assert_eq!(socket.count("READY=1"), 1, "{messages:?}");
    assert_eq!(socket.count("STOPPING=1"), 1, "{messages:?}");
    let ready = socket.first("READY=1").expect("READY=1");
    let stopping = socket.first("STOPPING=1").expect("STOPPING=1");
    assert!(ready < stopping, "{messages:?}");
}

// -------------------------------------------------------- 9. SIGHUP

#[test]
fn sighup_with_an_invalid_config_keeps_the_daemon_running() {
    let mut rig = Rig::new(RobotProfile::Panda7, |_| {});
    rig.start_sim();
    let ready = rig.start_daemon();
    assert_eq!(ready["state"], "IDLE", "{ready}");

    let reloads = [
        (
            "garbage",
            "this is = not [a valid\n ndap config ]]\n".to_string(),
            "not valid ndap TOML",
        ),
        (
            "an out-of-range value",
            SHIPPED_NDAP_TOML.replace("rate_hz = 1000          #", "rate_hz = 0 #"),
            "loop.rate_hz",
        ),
    ];
    let valid = std::fs::read_to_string(&rig.config).expect("read the config");
    for (n, (what, text, needle)) in reloads.into_iter().enumerate() {
        assert_ne!(
            text, SHIPPED_NDAP_TOML,
            "the edit for {what} changed nothing"
        );
        std::fs::write(&rig.config, text).expect("overwrite the config");
        let cycles = u64_field(&rig.status(), "cycles");
        rig.daemon().signal(libc::SIGHUP);
        let log = common::wait_until(WAIT, "the reload to be rejected", || {
            let log = plain(&rig.daemon.as_ref().expect("daemon").stderr());
            (log.matches("SIGHUP: rejected").count() > n).then_some(log)
        });
        assert!(
            log.contains(needle),
            "the rejection of {what} lacks {needle:?}:\n{log}"
        );
        let s = rig.wait_status("cycles to grow after SIGHUP", |s| {
            s["cycles"].as_u64().is_some_and(|c| c > cycles)
        });
        assert_eq!(s["state"], "IDLE", "after SIGHUP with {what}: {s}");
        assert_eq!(s["configured_rate_hz"], 1000.0, "{s}");
    }

    // The same path accepts a valid file (so the rejections above were
    // about the files, not about SIGHUP).
    std::fs::write(&rig.config, valid).expect("restore the config");
    rig.daemon().signal(libc::SIGHUP);
    common::wait_until(WAIT, "the valid config to be accepted", || {
        let log = plain(&rig.daemon.as_ref().expect("daemon").stderr());
        log.contains("is valid; changes take effect").then_some(())
    });
    let log = plain(&rig.daemon().stderr());
    assert_eq!(log.matches("SIGHUP: rejected").count(), 2, "{log}");
    let s = rig.status();
    assert_eq!(s["state"], "IDLE", "{s}");
    rig.check_daemon_alive();
}

#[test]
fn lockstep_trigger_runs_one_cycle_per_simulator_tick() {
    let mut rig = Rig::new(RobotProfile::Gantry2, |c| {
        c.servo_loop.trigger = ndap_config::Trigger::Lockstep;
        c.sim.mode = ndap_config::SimMode::Lockstep;
    });
    rig.start_sim_in("--lockstep");
    rig.start_daemon();
    rig.goto([400.0, 120.0]);
    let s = rig.wait_status("HOLD at the target", |s| s["state"] == "HOLD");
    assert!(distance_mm(xy(&s["ee_mm"]), [400.0, 120.0]) < 2.0, "{s}");
    // In lockstep each simulator tick waits for the command that answers its
    // state: once commanding started, no tick went without its command.
    let state = Bus::new(&rig.instance)
        .states()
        .next(WAIT)
        .expect("a state from the lockstep simulator");
    assert_eq!(state.total_missed_commands, 0, "{state:?}{}", rig.logs());
    assert_eq!(state.rejected_commands, 0);
    assert_eq!(state.fault_code, 0);
    assert_eq!(u64_field(&rig.status(), "stale_events"), 0);
}

/// Each thread of `pid`: its name and the CPUs it may run on.
fn thread_cpus(pid: u32) -> Vec<(String, Vec<u32>)> {
    let mut out = Vec::new();
    for task in std::fs::read_dir(format!("/proc/{pid}/task")).unwrap() {
        let dir = task.unwrap().path();
        let name = std::fs::read_to_string(dir.join("comm")).unwrap();
        let status = std::fs::read_to_string(dir.join("status")).unwrap();
        let list = status
            .lines()
            .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
            .unwrap();
        let cpus = ndap_rt::cpus::parse_list(list).unwrap();
        out.push((name.trim().to_string(), cpus));
    }
    out.sort();
    out
}

/// The CPUs of the thread called `name` among `threads`.
fn cpus_of(threads: &[(String, Vec<u32>)], name: &str) -> Vec<u32> {
    threads
        .iter()
        .find(|(n, _)| n == name)
        .map(|(_, c)| c.clone())
        .unwrap_or_else(|| panic!("no thread {name}: {threads:?}"))
}

#[test]
fn with_loop_cpu_the_servo_runs_there_and_the_non_real_time_threads_keep_off_it() {
    let machine = ndap_rt::cpus::allowed().unwrap();
    let servo_cpu = machine[0];
    let mut rig = Rig::new(RobotProfile::Gantry2, |c| {
        c.servo_loop.cpu = Some(servo_cpu)
    });
    rig.start_sim();
    rig.start_daemon();
    let threads = thread_cpus(rig.daemon().pid());
    assert_eq!(cpus_of(&threads, "ndapd-servo"), [servo_cpu], "{threads:?}");
    if machine.len() < 2 {
        println!("skipped: one CPU only ({machine:?}), nothing to keep off");
        return;
    }
    // The control thread (the main thread, "ndapd"), every thread it
    // started, and the planner (no `planner.cpu`: it keeps to the control
    // thread's CPUs) run anywhere but the servo's CPU.
    for (name, cpus) in &threads {
        if name != "ndapd-servo" {
            assert!(
                !cpus.contains(&servo_cpu),
                "{name} may run on the servo's CPU: {threads:?}"
            );
            assert_eq!(cpus.len(), machine.len() - 1, "{name}: {threads:?}");
        }
    }
    assert!(threads.iter().any(|(n, _)| n == "ndapd"), "{threads:?}");
    println!("{threads:?}");
}

#[test]
fn the_two_cpu_partition_puts_each_thread_where_the_config_says() {
    let machine = ndap_rt::cpus::allowed().unwrap();
    let mut config = ndap_config::Config::shipped_default();
    let Some(p) = config.partition_cpus(&machine) else {
        println!("skipped: one CPU only ({machine:?}), nothing to partition");
        return;
    };
    let mut rig = Rig::new(RobotProfile::Gantry2, |c| {
        c.servo_loop.cpu = config.servo_loop.cpu;
        c.servo_loop.control_cpus = config.servo_loop.control_cpus.clone();
        c.planner.cpu = config.planner.cpu;
        c.sim.cpu = config.sim.cpu;
    });
    rig.start_sim();
    rig.start_daemon();
    let threads = thread_cpus(rig.daemon().pid());
    assert_eq!(
        cpus_of(&threads, "ndapd-servo"),
        [p.real_time],
        "{threads:?}"
    );
    assert_eq!(
        cpus_of(&threads, "ndapd-planner"),
        [p.planner],
        "{threads:?}"
    );
    for (name, cpus) in &threads {
        if name != "ndapd-servo" && name != "ndapd-planner" {
            assert_eq!(cpus, &p.control, "{name}: {threads:?}");
        }
    }
    // The simulator pinned itself (sim.cpu), every thread of it.
    let sim = thread_cpus(rig.sim.as_ref().expect("the simulator was started").pid());
    assert!(!sim.is_empty());
    for (name, cpus) in &sim {
        assert_eq!(cpus, &[p.real_time], "{name}: {sim:?}");
    }
    println!("ndapd {threads:?}; ndap-sim {sim:?}");
}

#[test]
fn require_rt_refuses_to_start_when_real_time_cannot_be_had() {
    // CPU 1000 does not exist, so pinning the servo thread fails; with
    // require_rt the daemon must refuse rather than run without it.
    let rig = Rig::new(RobotProfile::Gantry2, |c| {
        c.servo_loop.cpu = Some(1000);
        c.servo_loop.require_rt = true;
    });
    let mut daemon = rig.spawn_daemon();
    let status = daemon.expect_exit(WAIT);
    assert!(!status.success());
    let err = plain(&daemon.stderr());
    assert!(
        err.contains("require_rt") && err.contains("CPU 1000"),
        "{err}"
    );
    assert!(!common::service_exists(
        &rig.instance,
        wire::service::CONTROL,
        MessagingPattern::RequestResponse
    ));
}

#[test]
fn daemon_killed_and_restarted_reattaches_to_the_arm() {
    // systemd's Restart=on-failure: the daemon dies without a goodbye, the
    // arm stops itself after its missed-command limit, and the new daemon
    // takes over the (dead node's) command slot and commands again.
    let mut rig = Rig::new(RobotProfile::Gantry2, |_| {});
    rig.start_sim();
    let states = StateWatch::start(&rig.instance);
    rig.start_daemon();
    rig.goto([150.0, 150.0]);
    rig.wait_status("HOLD", |s| s["state"] == "HOLD");

    let mut old = rig.daemon.take().expect("daemon");
    old.signal(libc::SIGKILL);
    old.expect_exit(WAIT);
    let stopped = states.wait_for(WAIT, "the arm's communication stop", |s| {
        s.has(status::COMMUNICATION_STOP)
    });
    assert_eq!(stopped.fault_code, fault::COMMUNICATION_CONSTRAINTS);
    assert!(!stopped.has(status::REFLEX_STOP), "{stopped:?}");

    // The new daemon gets the command slot (iceoryx2 cleans up the dead
    // node) and its commands are a new control session for the arm.
    let ready = rig.start_daemon();
    assert_eq!(ready["state"], "IDLE", "{ready}{}", rig.logs());
    rig.goto([350.0, 300.0]);
    let s = rig.wait_status("HOLD at the new target", |s| s["state"] == "HOLD");
    assert!(distance_mm(xy(&s["ee_mm"]), [350.0, 300.0]) < 2.0, "{s}");
    let now = states.wait_for(WAIT, "a fresh state", |_| true);
    assert!(
        !now.has(status::COMMUNICATION_STOP) && !now.has(status::REFLEX_STOP),
        "{now:?}"
    );
    assert!(distance_mm(ee_mm(&now), [350.0, 300.0]) < 2.0, "{now:?}");
}

// ------------------------------------------------------- 14. the planner

/// `ndapctl start push-t` with the shipped diffusion policy: the planner
/// task runs at 10 Hz, its chunks go through IK and ruckig to the emulated
/// arm, which moves and never stops; `ndapctl status` shows the mode and
/// the planner's latency; `stop` brakes back to IDLE. A wrong task name is
/// refused.
#[test]
fn start_runs_the_shipped_policy_and_stop_brakes() {
    let mut rig = Rig::new(RobotProfile::Panda7, |c| {
        c.task.reset = ndap_config::ResetDistribution::Region;
    });
    rig.start_sim();
    let states = StateWatch::start(&rig.instance);
    let ready = rig.start_daemon();
    assert_eq!(ready["state"], "IDLE", "{ready}");
    let wrong = rig.ctl(&["start", "insert-peg"]);
    assert_ne!(wrong.code, 0, "a wrong task was accepted: {}", wrong.text());
    assert!(wrong.text().contains("push-t"), "{}", wrong.text());

    let start_ee = ee_mm(&states.wait_for(WAIT, "a state", |_| true));
    let out = rig.ctl(&["start", "push-t"]);
    assert_eq!(
        out.code,
        0,
        "ndapctl start failed:\n{}{}",
        out.text(),
        rig.logs()
    );
    let (running, _) = rig.wait_status_for(MOTION_BOUND, "planned chunks", |s| {
        (s["state"] == "RUN"
            && s["mode"] == "dp"
            && s["planner_latency"]["count"]
                .as_u64()
                .is_some_and(|n| n >= 10))
        .then_some(())
    });
    assert!(
        f64_field(&running["planner_latency"], "p50_us") > 0.0,
        "{running}"
    );
    // The planner's CPU time is taken over the same steps as its latency
    // (the two histograms are read one after the other, so a step can fall
    // between them), and no step works longer than it lasts.
    let stepped = u64_field(&running["planner_latency"], "count");
    let timed = u64_field(&running["planner_cpu_time"], "count");
    assert!(stepped.abs_diff(timed) <= 1, "{running}");
    let cpu_p50 = f64_field(&running["planner_cpu_time"], "p50_us");
    assert!(
        cpu_p50 > 0.0 && cpu_p50 <= f64_field(&running["planner_latency"], "p99_us"),
        "{running}"
    );
    let moved = states.wait_for(MOTION_BOUND, "the pusher to move", |s| {
        distance_mm(ee_mm(s), start_ee) > 10.0
    });
    assert!(moved.status_flags & status::REFLEX_STOP == 0);
    rig.assert_no_arm_stop(&states);

    let out = rig.ctl(&["stop"]);
    assert_eq!(out.code, 0, "{}", out.text());
    rig.wait_status_for(MOTION_BOUND, "IDLE after stop", |s| {
        (s["state"] == "IDLE").then_some(())
    });
    rig.assert_no_arm_stop(&states);
    let s = rig.status();
    assert_eq!(u64_field(&s, "stale_events"), 0, "{s}");
}

/// A policy file that is missing, or not a policy, or a model trained at
/// another planner rate than `planner.rate_hz`, stops start-up with a
/// message naming the config field and the file (and both rates); nothing
/// is left behind.
#[test]
fn a_bad_policy_file_names_field_and_file_and_starts_nothing() {
    let instance = common::unique_instance();
    let dir = TempDir::new();
    let garbage = dir.write("garbage.safetensors", "not a safetensors file");
    let missing = dir.path().join("missing.safetensors");
    type Edit = Box<dyn Fn(&mut Config)>;
    let weights = |p: &Path| -> Edit {
        let p = p.display().to_string();
        Box::new(move |c| c.planner.policy_weights = p.clone())
    };
    let cases: [(Edit, &[&str]); 3] = [
        (weights(&missing), &["missing.safetensors", "no such file"]),
        (weights(&garbage), &["garbage.safetensors"]),
        (
            // The shipped 10 Hz policy under a valid 20 Hz config.
            Box::new(|c| c.planner.rate_hz = 20),
            &[
                "pusht_fewshot_trim_2step.safetensors",
                "trained for a 10 Hz planner",
                "planner.rate_hz = 20",
            ],
        ),
    ];
    for (edit, needles) in cases {
        let config = common::write_config(&dir, "bad-policy.toml", SHIPPED_NDAP_TOML, |c| {
            c.ipc.instance = instance.clone();
            edit(c);
        });
        let config = config.display().to_string();
        let mut daemon = Proc::spawn(NDAPD, &["--config", &config, "--instance", &instance]);
        let exit = daemon.expect_exit(WAIT);
        let err = plain(&daemon.stderr());
        assert!(!exit.success(), "ndapd started with {needles:?}:\n{err}");
        for n in ["planner.policy_weights"].iter().chain(needles) {
            assert!(err.contains(n), "stderr lacks {n:?}:\n{err}");
        }
    }
    let mut services = SIM_SERVICES.to_vec();
    services.push((wire::service::CONTROL, MessagingPattern::RequestResponse));
    let left = common::existing_services(&instance, &services);
    assert!(
        left.is_empty(),
        "a refused ndapd left services behind: {left:?}"
    );
}
