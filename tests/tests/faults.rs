//! The fault matrix (docs/reliability.md): each case injects one fault into
//! real `ndap-sim --realtime` and `ndapd` processes and asserts the outcome
//! `docs/architecture.md` ("Reliability promises") states, and that nothing is lost on
//! the way (the daemon's counters and log, the simulator's episode).
//!
//! How "never reaches a command" is checked: a [`CommandTape`] records every
//! JointCommand sample the test sees on `ndap/<instance>/command` (as a
//! logger would), and each one must pass the wire's own command validation
//! against the robot's hardware limits; while the daemon holds, the commands
//! must not move at all. Independently, the simulator's arm validates every
//! command and performs a reflex stop on any limit violation, which a
//! [`StateWatch`] would see.
//!
//! Tests run one at a time ([`serial`]): each starts a simulator and a
//! daemon on the shared [`Rig`] (`common/rig.rs`), and on a 2-core machine two such pairs at once would mostly test
//! the scheduler. No test asserts on wall-clock time beyond generous upper
//! bounds on waits; `ndapctl_load_leaves_the_loop_running` prints timing
//! side by side instead (and is `#[ignore]`d: it runs for 20 s).

mod common;

use common::rig::{MOTION_BOUND, Rig};
use common::{
    Bus, CommandListener, SimClient, StateWatch, WAIT, distance_mm, ee_mm, f64_field, plain,
    u64_field,
};
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use ndap_config::{Config, RobotProfile};
use ndap_rt::ipc::{self, Ipc};
use ndap_rt::wire::{
    self, ControlRequest, JointBounds, JointCommand, control_op, control_result, fault, mode,
    sim_fault, status, validate_command,
};
use serde_json::Value;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// `safety.stale_cycles` for these tests: 500 ms at 1 kHz. Long enough that
/// a scheduling hiccup of the (non-real-time) simulator on a loaded 2-core
/// machine is not a stale stream; short faults below stay far under it and
/// long ones far over it.
const STALE_CYCLES: u32 = 500;

/// A fault that must NOT make the stream stale lasts this many ticks.
const SHORT: u64 = 50;

/// A fault that MUST make the stream stale lasts this many ticks (3× the
/// stale window).
const LONG: u64 = 1500;

/// Bound on reaching FAULT once a stream went stale (0.5 s when things work).
const FAULT_BOUND: Duration = Duration::from_secs(10);

/// The simulator's `sim.missed_command_limit` (the shipped value).
const MISSED_COMMAND_LIMIT: u32 = 20;

/// One test at a time (see the module docs).
fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|p| p.into_inner())
}

// ------------------------------------------------------------------ rig

/// The shared [`Rig`] with this file's stale window ([`STALE_CYCLES`]),
/// then `edit`.
fn fault_rig(profile: RobotProfile, edit: impl FnOnce(&mut Config)) -> Rig {
    Rig::new(profile, |c| {
        c.safety.stale_cycles = STALE_CYCLES;
        edit(c);
    })
}

/// Waits until the simulator's tick count has advanced by `ticks` (so a
/// fault armed now has surely run its course).
fn wait_sim_ticks(sim: &mut SimClient, ticks: u64) {
    let start = sim.query().tick;
    wait_until_tick(sim, start + ticks);
}

/// Waits until the simulator has reached `tick`.
fn wait_until_tick(sim: &mut SimClient, tick: u64) {
    common::wait_until(WAIT, &format!("simulator tick {tick}"), || {
        (sim.query().tick >= tick).then_some(())
    });
}

// ------------------------------------------------------- command tape

/// Every JointCommand sample seen on an instance, with its arrival time.
struct CommandTape {
    tape: Arc<Mutex<Vec<(Instant, JointCommand)>>>,
    _listener: CommandListener,
}

impl CommandTape {
    fn start(instance: &str) -> CommandTape {
        let tape = Arc::new(Mutex::new(Vec::with_capacity(100_000)));
        let shared = tape.clone();
        let listener = CommandListener::start(
            instance,
            "ndap-e2e-tape",
            Duration::from_millis(2),
            move |batch| {
                let mut t = shared.lock().unwrap_or_else(|p| p.into_inner());
                t.extend(batch.iter().map(|&c| (Instant::now(), c)));
            },
        );
        CommandTape {
            tape,
            _listener: listener,
        }
    }

    fn len(&self) -> usize {
        self.tape.lock().unwrap_or_else(|p| p.into_inner()).len()
    }

    /// The commands recorded from position `from` on.
    fn since(&self, from: usize) -> Vec<JointCommand> {
        let t = self.tape.lock().unwrap_or_else(|p| p.into_inner());
        t[from.min(t.len())..].iter().map(|(_, c)| *c).collect()
    }

    fn last(&self) -> Option<(Instant, JointCommand)> {
        self.tape
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .last()
            .copied()
    }
}

/// Every command passes the wire's validation against `bounds` (finite,
/// inside the joint limits and velocity limits).
fn assert_all_valid(commands: &[JointCommand], bounds: &JointBounds, what: &str) {
    for c in commands {
        if let Err(e) = validate_command(c, bounds, (0.0, 0.08)) {
            panic!("{what}: an invalid command was published ({e}): {c:?}");
        }
    }
}

/// The largest joint-position difference between any command and `reference`.
fn max_deviation(commands: &[JointCommand], reference: &JointCommand) -> f64 {
    let n = reference.n_joints as usize;
    commands
        .iter()
        .flat_map(|c| (0..n).map(move |i| (c.q[i] - reference.q[i]).abs()))
        .fold(0.0, f64::max)
}

/// The arm never stopped at all (no reflex, no communication stop), and
/// never rejected a command.
fn assert_no_arm_stop(states: &StateWatch, rig: &Rig) {
    rig.assert_no_reflex(states);
    rig.assert_no_arm_stop(states);
}

// -------------------------------------------------------------- iceoryx2

/// Every iceoryx2 node (alive, or dead and not yet cleaned up) owned by
/// process `pid`, described for messages.
fn nodes_of(pid: u32) -> Vec<String> {
    let mut found = Vec::new();
    Node::<Ipc>::list(iceoryx2::config::Config::global_config(), |state| {
        let (kind, details) = match &state {
            NodeState::Alive(v) => ("alive", v.details().clone()),
            NodeState::Dead(v) => ("dead", v.details().clone()),
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => ("?", None),
        };
        if let Some(d) = details
            && d.process_id().value() as u32 == pid
        {
            found.push(format!("{kind} node '{}' of pid {pid}", d.name()));
        }
        CallbackProgression::Continue
    })
    .expect("list iceoryx2 nodes");
    found
}

/// Every service of an instance (the simulator's and the daemon's).
fn all_services() -> Vec<(&'static str, MessagingPattern)> {
    let mut services = common::SIM_SERVICES.to_vec();
    services.push((wire::service::CONTROL, MessagingPattern::RequestResponse));
    services
}

/// Publishers on the instance's command service right now.
fn command_publishers(bus: &Bus) -> usize {
    ipc::command_service(&bus.node, &bus.instance)
        .expect("command service")
        .dynamic_config()
        .number_of_publishers()
}

/// After `rig` is gone (every process stopped, the test's own ports
/// dropped), nothing of the instance remains in iceoryx2.
fn assert_instance_cleaned_up(rig: Rig, pids: &[u32]) {
    let instance = rig.instance.clone();
    drop(rig);
    // A fresh node runs iceoryx2's dead-node cleanup on creation.
    let _probe = ipc::node("ndap-e2e-probe").expect("create an iceoryx2 node");
    for &pid in pids {
        let left = nodes_of(pid);
        assert!(left.is_empty(), "stale iceoryx2 nodes: {left:?}");
    }
    let left = common::existing_services(&instance, &all_services());
    assert!(
        left.is_empty(),
        "services of instance {instance} left behind: {left:?}"
    );
}

// ================================================== 1. simulator crash

/// kill -9 of the simulator in the middle of a policy episode: the daemon
/// brakes to FAULT (stale), publishes nothing more, keeps its counters and
/// its log; a new simulator's fresh state is seen, `ndapctl reset` brings
/// the daemon back to IDLE, and a new episode runs the policy again. The
/// dead simulator's iceoryx2 node is cleaned up, and nothing is left after
/// the end.
#[test]
fn simulator_killed_mid_episode_faults_and_a_restarted_one_runs_again() {
    let _serial = serial();
    let mut rig = fault_rig(RobotProfile::Panda7, |c| {
        c.task.reset = ndap_config::ResetDistribution::Region;
    });
    let first_client = rig.start_sim();
    let tape = CommandTape::start(&rig.instance);
    let states = StateWatch::start(&rig.instance);
    rig.start_daemon_idle();
    let start_ee = ee_mm(&states.wait_for(WAIT, "a state", |_| true));
    rig.ctl_ok(&["start", "push-t"]);
    let running = rig.wait_status_within(MOTION_BOUND, "RUN with planned chunks", |s| {
        s["state"] == "RUN"
            && s["planner_latency"]["count"]
                .as_u64()
                .is_some_and(|n| n >= 10)
    });
    states.wait_for(MOTION_BOUND, "the pusher to move", |s| {
        distance_mm(ee_mm(s), start_ee) > 5.0
    });
    assert_no_arm_stop(&states, &rig);

    // kill -9 mid-episode.
    let old_sim = rig.sim_pid();
    {
        let sim = rig.sim.as_mut().expect("sim");
        sim.signal(libc::SIGKILL);
        sim.expect_exit(WAIT);
    }
    let faulted = rig.wait_status_within(FAULT_BOUND, "FAULT after the simulator died", |s| {
        s["state"] == "FAULT"
    });
    assert_eq!(faulted["last_fault"], 1, "a stale fault: {faulted}");
    assert_eq!(faulted["stale_events"], 1, "{faulted}");
    // Nothing lost: the counters only grew.
    for key in ["cycles", "commands_published"] {
        assert!(
            u64_field(&faulted, key) >= u64_field(&running, key),
            "{key} went back: {running}\n{faulted}"
        );
    }
    assert!(
        u64_field(&faulted["planner_latency"], "count")
            >= u64_field(&running["planner_latency"], "count"),
        "{faulted}"
    );
    // Every command of the episode and of the braking was valid.
    assert_all_valid(&tape.since(0), &rig.bounds(), "episode and braking");
    // A faulted daemon publishes nothing.
    std::thread::sleep(Duration::from_millis(100));
    let quiet = tape.len();
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(tape.len(), quiet, "commands were published in FAULT");
    // The log tells the story, in order.
    let log = rig.daemon_log();
    let run_at = log
        .find("-> RUN")
        .unwrap_or_else(|| panic!("no RUN in the log:\n{log}"));
    let fault_at = log
        .find("-> FAULT (stale")
        .unwrap_or_else(|| panic!("no stale FAULT in the log:\n{log}"));
    assert!(run_at < fault_at, "{log}");
    // The flight recorder kept the cycles up to the fault.
    common::wait_until(WAIT, "the fault's flight-recorder dump", || {
        (rig.daemon_log().contains("flight recorder dumped to")
            && !rig.dumps(".ndaprec").is_empty())
        .then_some(())
    });

    // A new simulator: fresh state, still FAULT until a reset.
    drop(first_client);
    rig.sim = None;
    let client = rig.start_sim();
    let left = nodes_of(old_sim);
    assert!(
        left.is_empty(),
        "the dead simulator's nodes remain: {left:?}"
    );
    let s = rig.wait_status("fresh state from the new simulator", |s| {
        s["state_age_ms"].as_f64().is_some_and(|a| a < 50.0)
    });
    assert_eq!(s["state"], "FAULT", "no auto-recovery was configured: {s}");
    common::wait_until(WAIT, "the log to note the new state publisher", || {
        rig.daemon_log()
            .contains("a new state publisher appeared")
            .then_some(())
    });
    rig.reset();

    // A new episode runs the policy again, on the new arm, without a stop.
    drop(states);
    let states = StateWatch::start(&rig.instance);
    let planned = u64_field(&rig.status()["planner_latency"], "count");
    let start_ee = ee_mm(&states.wait_for(WAIT, "a state", |_| true));
    let from = tape.len();
    rig.ctl_ok(&["start", "push-t"]);
    let s = rig.wait_status_within(MOTION_BOUND, "RUN with new chunks", |s| {
        s["state"] == "RUN"
            && s["planner_latency"]["count"]
                .as_u64()
                .is_some_and(|n| n >= planned + 10)
    });
    assert_eq!(s["stale_events"], 1, "one stale episode in all: {s}");
    states.wait_for(MOTION_BOUND, "the pusher to move again", |s| {
        distance_mm(ee_mm(s), start_ee) > 5.0
    });
    rig.ctl_ok(&["stop"]);
    rig.wait_status_within(MOTION_BOUND, "IDLE after stop", |s| s["state"] == "IDLE");
    assert_no_arm_stop(&states, &rig);
    assert_all_valid(&tape.since(from), &rig.bounds(), "the second episode");
    let pids = [rig.sim_pid(), rig.daemon.as_ref().expect("daemon").pid()];
    drop((states, tape, client));
    assert_instance_cleaned_up(rig, &pids);
}

// ===================================================== 2. daemon crash

/// kill -9 of the daemon mid-episode: the arm extrapolates, stops after
/// exactly `missed_command_limit` (20) missed commands with a communication
/// stop (no reflex), the simulator's episode goes on; a new daemon takes the
/// command slot (one publisher), the dead daemon's nodes are gone, and it
/// runs a new episode. Nothing of the instance is left at the end.
#[test]
fn daemon_killed_mid_episode_the_arm_stops_after_20_misses_and_a_new_daemon_reattaches() {
    let _serial = serial();
    let mut rig = fault_rig(RobotProfile::Panda7, |c| {
        c.task.reset = ndap_config::ResetDistribution::Region;
    });
    let mut client = rig.start_sim();
    let states = StateWatch::start(&rig.instance);
    rig.start_daemon_idle();
    let start_ee = ee_mm(&states.wait_for(WAIT, "a state", |_| true));
    rig.ctl_ok(&["start", "push-t"]);
    rig.wait_status_within(MOTION_BOUND, "RUN with planned chunks", |s| {
        s["state"] == "RUN"
            && s["planner_latency"]["count"]
                .as_u64()
                .is_some_and(|n| n >= 10)
    });
    states.wait_for(MOTION_BOUND, "the pusher to move", |s| {
        distance_mm(ee_mm(s), start_ee) > 5.0
    });
    let episode = client.query();
    let before_kill = states.wait_for(WAIT, "a state before the kill", |_| true);

    let mut old = rig.daemon.take().expect("daemon");
    let old_pid = old.pid();
    old.signal(libc::SIGKILL);
    old.expect_exit(WAIT);
    let log = plain(&old.stderr());
    assert!(
        log.contains("-> RUN"),
        "the dead daemon's log is intact:\n{log}"
    );
    let stopped = states.wait_for(WAIT, "the arm's communication stop", |s| {
        s.has(status::COMMUNICATION_STOP)
    });
    assert_eq!(
        stopped.fault_code,
        fault::COMMUNICATION_CONSTRAINTS,
        "{stopped:?}"
    );
    assert_eq!(
        stopped.missed_commands, MISSED_COMMAND_LIMIT,
        "the arm stops at its missed-command limit: {stopped:?}"
    );
    assert!(
        stopped.total_missed_commands >= before_kill.total_missed_commands + MISSED_COMMAND_LIMIT,
        "{before_kill:?}\n{stopped:?}"
    );
    rig.assert_no_reflex(&states);
    // The survivor is unharmed: same episode, still ticking, and its
    // episode result so far is kept.
    let during = client.query();
    assert_eq!(during.episode, episode.episode, "the episode changed");
    assert!(during.tick > episode.tick, "{episode:?}\n{during:?}");
    assert!(during.max_coverage >= episode.max_coverage);

    // The new daemon takes the command slot.
    rig.start_daemon_idle();
    let left = nodes_of(old_pid);
    assert!(left.is_empty(), "the dead daemon's nodes remain: {left:?}");
    assert_eq!(command_publishers(&rig.bus), 1, "one command publisher");
    let log = rig.daemon_log();
    assert!(!log.contains("another ndapd"), "{log}");
    let start_ee = ee_mm(&states.wait_for(WAIT, "a state", |_| true));
    let tape = CommandTape::start(&rig.instance);
    rig.ctl_ok(&["start", "push-t"]);
    rig.wait_status_within(MOTION_BOUND, "RUN under the new daemon", |s| {
        s["state"] == "RUN"
            && s["planner_latency"]["count"]
                .as_u64()
                .is_some_and(|n| n >= 10)
    });
    let moving = states.wait_for(MOTION_BOUND, "the arm to follow the new daemon", |s| {
        !s.has(status::COMMUNICATION_STOP) && distance_mm(ee_mm(s), start_ee) > 5.0
    });
    assert!(!moving.has(status::REFLEX_STOP), "{moving:?}");
    rig.assert_no_reflex(&states);
    assert_eq!(
        client.query().episode,
        episode.episode,
        "the episode changed"
    );
    rig.ctl_ok(&["stop"]);
    rig.wait_status_within(MOTION_BOUND, "IDLE after stop", |s| s["state"] == "IDLE");
    assert_all_valid(&tape.since(0), &rig.bounds(), "the new daemon's episode");
    let pids = [
        old_pid,
        rig.sim_pid(),
        rig.daemon.as_ref().expect("daemon").pid(),
    ];
    drop((states, tape, client));
    assert_instance_cleaned_up(rig, &pids);
}

// ============================================ 3. state-stream faults

/// One corrupting fault: its kind, a name, and the text the daemon's
/// rejection log line must contain.
struct Corruption {
    kind: u32,
    name: &'static str,
    logged: &'static str,
    /// Its key in `status --json`'s `rejected_states_by_reason`.
    reason: &'static str,
}

const CORRUPTIONS: [Corruption; 5] = [
    Corruption {
        kind: sim_fault::NAN,
        name: "NaN joint position",
        logged: "state rejected: q[0] is not finite",
        reason: "not_finite",
    },
    Corruption {
        kind: sim_fault::INF,
        name: "+Inf joint position",
        logged: "state rejected: q[0] is not finite",
        reason: "not_finite",
    },
    Corruption {
        kind: sim_fault::OUT_OF_RANGE,
        name: "huge (1e9, finite) joint position",
        logged: "state rejected: q[0] = 1000000000 is outside",
        reason: "out_of_range",
    },
    Corruption {
        kind: sim_fault::BAD_ABI,
        name: "wrong abi_version",
        logged: "state rejected: abi_version is 1001, this build speaks 1",
        reason: "abi_version",
    },
    Corruption {
        kind: sim_fault::REPLAY,
        name: "regressed sequence (a replayed older state)",
        logged: "is older than the last accepted",
        reason: "seq_regressed",
    },
];

/// NaN, +Inf, huge values, a wrong abi_version and a regressed sequence,
/// each for 50 states while the daemon holds a position: every bad state
/// it reads is rejected, counted in `rejected_states` and logged once; none
/// reaches a command (all commands valid, and the held position does not
/// move by a nanometre); the stream never goes stale, so the daemon stays
/// in HOLD; the arm never stops.
#[test]
fn corrupt_states_are_rejected_counted_and_never_reach_a_command() {
    let _serial = serial();
    let mut rig = fault_rig(RobotProfile::Gantry2, |_| {});
    let mut sim = rig.start_sim();
    let states = StateWatch::start(&rig.instance);
    let tape = CommandTape::start(&rig.instance);
    rig.start_daemon_idle();
    rig.goto_and_hold([300.0, 200.0]);
    let bounds = rig.bounds();

    let mut total_rejected = 0;
    for c in &CORRUPTIONS {
        let before = rig.status();
        let logged_before = rig.log_count(c.logged);
        let (_, hold) = tape.last().expect("commands while holding");
        let from = tape.len();
        sim.inject_fault(c.kind, SHORT);
        wait_sim_ticks(&mut sim, SHORT + sim_fault::REPLAY_WARMUP + 20);
        std::thread::sleep(Duration::from_millis(20));
        let after = rig.status();
        let rejected = u64_field(&after, "rejected_states") - u64_field(&before, "rejected_states");
        // All of them for this fault's reason, none for another.
        let by_reason =
            |s: &serde_json::Value, r: &str| u64_field(&s["rejected_states_by_reason"], r);
        for r in [
            "abi_version",
            "n_joints",
            "not_finite",
            "out_of_range",
            "seq_regressed",
        ] {
            let want = if r == c.reason { rejected } else { 0 };
            assert_eq!(
                by_reason(&after, r) - by_reason(&before, r),
                want,
                "{}: rejected_states_by_reason.{r}:\n{before}\n{after}",
                c.name
            );
        }
        assert!(
            (1..=SHORT).contains(&rejected),
            "{}: {rejected} states rejected, expected 1..={SHORT}:\n{before}\n{after}{}",
            c.name,
            rig.logs()
        );
        total_rejected += rejected;
        // Each rejection is logged (the log drains asynchronously).
        common::wait_until(WAIT, &format!("{} rejections logged", c.name), || {
            (rig.log_count(c.logged) - logged_before == rejected as usize).then_some(())
        });
        assert_eq!(after["state"], "HOLD", "{}: {after}", c.name);
        assert_eq!(
            after["stale_events"], before["stale_events"],
            "{}: a short fault made the stream stale: {after}",
            c.name
        );
        assert_eq!(after["last_fault"], 0, "{}: {after}", c.name);
        let during = tape.since(from);
        assert!(
            !during.is_empty(),
            "{}: no commands during the fault",
            c.name
        );
        assert_all_valid(&during, &bounds, c.name);
        let moved = max_deviation(&during, &hold);
        assert!(
            moved < 1e-9,
            "{}: the held command moved by {moved} during the fault",
            c.name
        );
        assert!(
            during.iter().all(|c| c.mode_flags & mode::BRAKING == 0),
            "{}: the daemon braked for a short fault",
            c.name
        );
        assert_no_arm_stop(&states, &rig);
    }
    let s = rig.status();
    assert_eq!(u64_field(&s, "rejected_states"), total_rejected, "{s}");
    // Still commanding normally: another goto works.
    rig.goto_and_hold([200.0, 300.0]);
    assert_no_arm_stop(&states, &rig);
    assert_all_valid(&tape.since(0), &bounds, "the whole run");
}

/// NaN states for 3× the stale window while the arm is moving: each is
/// rejected and counted, the stream of garbage goes stale like a silent
/// one, and the daemon brakes within limits (no reflex) to FAULT; once the
/// stream is healthy again, `ndapctl reset` returns to IDLE and a goto works.
#[test]
fn a_long_corrupt_stream_brakes_to_fault_and_reset_recovers() {
    let _serial = serial();
    let mut rig = fault_rig(RobotProfile::Gantry2, |_| {});
    let mut sim = rig.start_sim();
    let states = StateWatch::start(&rig.instance);
    let tape = CommandTape::start(&rig.instance);
    rig.start_daemon_idle();
    let start = ee_mm(&states.wait_for(WAIT, "a state", |_| true));
    let target = [480.0, 40.0];
    assert!(
        distance_mm(start, target) > 150.0,
        "a real motion: {start:?}"
    );
    rig.ctl_ok(&["goto", "480", "40"]);
    states.wait_for(MOTION_BOUND, "the arm moving", |s| {
        s.dq[..2].iter().any(|v| v.abs() > 0.02)
    });
    // Twice LONG, so the reset below surely falls inside the fault.
    let armed = sim.inject_fault(sim_fault::NAN, 2 * LONG).tick;
    let faulted = rig.wait_status_within(FAULT_BOUND, "FAULT on a stream of NaN states", |s| {
        s["state"] == "FAULT"
    });
    assert_eq!(faulted["last_fault"], 1, "a stale fault: {faulted}");
    assert_eq!(faulted["stale_events"], 1, "{faulted}");
    assert!(
        u64_field(&faulted, "rejected_states") >= u64::from(STALE_CYCLES) / 2,
        "the NaN states were not counted: {faulted}"
    );
    let log = rig.daemon_log();
    assert!(log.contains("GOTO -> BRAKING (stale"), "{log}");
    assert!(log.contains("BRAKING -> FAULT (stale"), "{log}");
    let commands = tape.since(0);
    assert_all_valid(&commands, &rig.bounds(), "motion and braking");
    assert!(
        commands.iter().any(|c| c.mode_flags & mode::BRAKING != 0),
        "the daemon did not brake"
    );
    let last = commands.last().expect("commands");
    assert!(
        last.dq[..2].iter().all(|v| v.abs() < 1e-3),
        "the last command before FAULT is not at rest: {last:?}"
    );
    rig.assert_no_reflex(&states);
    // A reset while the garbage lasts is refused …
    let out = rig.ctl(&["reset"]);
    assert_eq!(out.code, 5, "reset on a NaN stream:\n{}", out.text());
    // … and accepted once the stream is healthy again.
    wait_until_tick(&mut sim, armed + 2 * LONG + 20);
    rig.wait_status("fresh state after the fault", |s| {
        s["state_age_ms"].as_f64().is_some_and(|a| a < 50.0)
    });
    // The arm stopped itself meanwhile (FAULT commands nothing); recover it.
    sim.recover();
    rig.reset();
    rig.goto_and_hold([256.0, 256.0]);
    rig.assert_no_reflex(&states);
}

/// A frozen stream (the same state, same seq, every tick): shorter than the
/// stale window it is harmless (nothing rejected, no stale event, HOLD
/// kept, commands unchanged); longer, the daemon reports a stale FAULT,
/// stays there when the stream thaws (auto_recover = false) and returns to
/// IDLE on `ndapctl reset`.
#[test]
fn a_frozen_stream_faults_only_beyond_the_stale_window_and_reset_recovers() {
    let _serial = serial();
    let mut rig = fault_rig(RobotProfile::Gantry2, |_| {});
    let mut sim = rig.start_sim();
    let states = StateWatch::start(&rig.instance);
    let tape = CommandTape::start(&rig.instance);
    rig.start_daemon_idle();
    rig.goto_and_hold([150.0, 350.0]);

    let before = rig.status();
    let (_, hold) = tape.last().expect("commands while holding");
    let from = tape.len();
    sim.inject_fault(sim_fault::FREEZE, u64::from(STALE_CYCLES) / 5);
    wait_sim_ticks(&mut sim, u64::from(STALE_CYCLES) / 5 + 20);
    let after = rig.status();
    assert_eq!(after["state"], "HOLD", "{after}");
    assert_eq!(after["stale_events"], 0, "{after}");
    assert_eq!(
        after["rejected_states"], before["rejected_states"],
        "{after}"
    );
    let during = tape.since(from);
    assert_all_valid(&during, &rig.bounds(), "a short freeze");
    assert!(max_deviation(&during, &hold) < 1e-9, "the hold moved");

    let armed = sim.inject_fault(sim_fault::FREEZE, LONG).tick;
    let faulted = rig.wait_status_within(FAULT_BOUND, "FAULT on a frozen stream", |s| {
        s["state"] == "FAULT"
    });
    assert_eq!(faulted["last_fault"], 1, "{faulted}");
    assert_eq!(faulted["stale_events"], 1, "{faulted}");
    assert_eq!(
        faulted["rejected_states"], before["rejected_states"],
        "a repeated state is not corrupt: {faulted}"
    );
    // The status ages by the supervisor's freshness: the repeated samples
    // keep arriving, yet the newest fresh state is a stale window old
    // (STALE_CYCLES cycles of at least one period each).
    let age = faulted["state_age_ms"].as_f64().unwrap_or(0.0);
    assert!(
        age >= 0.9 * STALE_CYCLES as f64,
        "state_age_ms {age} of a frozen stream at its stale FAULT: {faulted}"
    );
    wait_until_tick(&mut sim, armed + LONG + 20);
    let s = rig.wait_status("fresh state after the thaw", |s| {
        s["state_age_ms"].as_f64().is_some_and(|a| a < 50.0)
    });
    assert_eq!(s["state"], "FAULT", "no auto-recovery was configured: {s}");
    assert_all_valid(&tape.since(0), &rig.bounds(), "freeze and braking");
    rig.assert_no_reflex(&states);
    sim.recover();
    rig.reset();
    rig.goto_and_hold([300.0, 300.0]);
    rig.assert_no_reflex(&states);
}

/// With `safety.auto_recover = true`, a stale FAULT (frozen stream) ends by
/// itself once fresh state returns *and* the arm is ready again: the arm
/// stopped itself while FAULT commanded nothing, so the fault stays (reset
/// refused, naming the arm's recovery) until it is recovered; then
/// FAULT → IDLE without a reset, and a GOTO moves the arm.
#[test]
fn auto_recover_leaves_a_stale_fault_by_itself() {
    let _serial = serial();
    let mut rig = fault_rig(RobotProfile::Gantry2, |c| c.safety.auto_recover = true);
    let mut sim = rig.start_sim();
    rig.start_daemon_idle();
    sim.inject_fault(sim_fault::FREEZE, LONG);
    rig.wait_status_within(FAULT_BOUND, "FAULT on a frozen stream", |s| {
        s["state"] == "FAULT"
    });
    // The stream is back (LONG has passed); give auto-recovery a second.
    rig.wait_status("fresh state again", |s| {
        s["state_age_ms"].as_f64().is_some_and(|a| a < 50.0)
    });
    wait_sim_ticks(&mut sim, 1000);
    let s = rig.status();
    assert_eq!(
        s["state"], "FAULT",
        "auto-recovered onto a stopped arm: {s}"
    );
    let out = rig.ctl(&["reset"]);
    assert!(
        out.code != 0 && out.text().contains("communication stop"),
        "reset of a stopped arm: {}",
        out.text()
    );
    sim.recover();
    let s = rig.wait_status("IDLE by auto-recovery", |s| s["state"] == "IDLE");
    assert_eq!(s["stale_events"], 1, "{s}");
    let log = rig.daemon_log();
    assert!(log.contains("FAULT -> IDLE (auto_recover)"), "{log}");
    rig.goto_and_hold([300.0, 300.0]);
}

/// Late and bursty state streams. States each delayed by 2 ms (arriving
/// late and at under half the rate) and a burst (30 states held back, then
/// published back to back in one tick) stay within the stale window: nothing
/// is rejected, nothing goes stale, HOLD is kept and the commands do not
/// move. States delayed by more than the stale window (700 ms each) make
/// the stream stale: FAULT, and reset recovers once the delay is lifted.
#[test]
fn delayed_and_bursty_streams_are_tolerated_until_they_go_stale() {
    let _serial = serial();
    let mut rig = fault_rig(RobotProfile::Gantry2, |_| {});
    let mut sim = rig.start_sim();
    let states = StateWatch::start(&rig.instance);
    let tape = CommandTape::start(&rig.instance);
    rig.start_daemon_idle();
    rig.goto_and_hold([350.0, 150.0]);
    let bounds = rig.bounds();

    for (kind, count, name, ticks) in [
        (sim_fault::DELAY, 2000, "2 ms delay", 1000),
        (sim_fault::BURST, 30, "burst of 30", 30),
    ] {
        let before = rig.status();
        let (_, hold) = tape.last().expect("commands while holding");
        let from = tape.len();
        sim.inject_fault(kind, count);
        let mut oldest_ms: f64 = 0.0;
        if kind == sim_fault::DELAY {
            // The daemon sees the late states as older than usual.
            let s = rig.wait_status("the delay to show in state_age_ms", |s| {
                s["state_age_ms"].as_f64().is_some_and(|a| a >= 1.0)
            });
            oldest_ms = f64_field(&s, "state_age_ms");
        }
        wait_sim_ticks(&mut sim, ticks + 20);
        let after = rig.status();
        assert_eq!(after["state"], "HOLD", "{name}: {after}{}", rig.logs());
        assert_eq!(after["stale_events"], 0, "{name}: {after}");
        assert_eq!(
            after["rejected_states"], before["rejected_states"],
            "{name}: in-order states were rejected: {after}"
        );
        assert!(
            u64_field(&after, "commands_published") > u64_field(&before, "commands_published"),
            "{name}: {after}"
        );
        let during = tape.since(from);
        assert_all_valid(&during, &bounds, name);
        assert!(
            max_deviation(&during, &hold) < 1e-9,
            "{name}: the hold moved"
        );
        assert_no_arm_stop(&states, &rig);
        println!("{name}: ok (state age seen up to {oldest_ms:.1} ms)");
    }

    // 700 ms per state: beyond the 500 ms stale window.
    sim.inject_fault(sim_fault::DELAY, 700_000);
    let faulted = rig.wait_status_within(FAULT_BOUND, "FAULT on a stream late by 700 ms", |s| {
        s["state"] == "FAULT"
    });
    assert_eq!(faulted["last_fault"], 1, "{faulted}");
    sim.inject_fault(sim_fault::NONE, 0);
    rig.wait_status("fresh state after the delay", |s| {
        s["state_age_ms"].as_f64().is_some_and(|a| a < 50.0)
    });
    assert_all_valid(&tape.since(0), &bounds, "delays and braking");
    rig.assert_no_reflex(&states);
    sim.recover();
    rig.reset();
    rig.goto_and_hold([200.0, 200.0]);
    rig.assert_no_reflex(&states);
}

// ================================================ 4. exclusive control

/// The daemon is the only commander. A second ndapd on the instance is
/// refused (and leaves no node behind) while the first keeps commanding; a
/// rogue process cannot create a command publisher, neither through the
/// canonical opener nor by opening the service raw or asking for more
/// publishers; the arm sees only the daemon's commands. Once the daemon has
/// exited, the same rogue calls succeed (so the refusals were the daemon's
/// exclusive slot, not a broken opener).
#[test]
fn only_the_daemon_can_command_the_arm() {
    let _serial = serial();
    let mut rig = fault_rig(RobotProfile::Gantry2, |_| {});
    let _sim = rig.start_sim();
    let states = StateWatch::start(&rig.instance);
    let tape = CommandTape::start(&rig.instance);
    rig.start_daemon_idle();
    rig.goto_and_hold([250.0, 250.0]);

    // A second daemon.
    let mut second = rig.spawn_daemon();
    let exit = second.expect_exit(WAIT);
    let err = plain(&second.stderr());
    assert!(!exit.success(), "a second ndapd started:\n{err}");
    assert!(err.contains("another ndapd"), "{err}");
    let left = nodes_of(second.pid());
    assert!(left.is_empty(), "the refused daemon left nodes: {left:?}");

    // A rogue publisher, three ways.
    let rogue = ipc::node("rogue").expect("node");
    let name = ServiceName::new(&wire::service::name(&rig.instance, wire::service::COMMAND))
        .expect("service name");
    let canonical = ipc::command_service(&rogue, &rig.instance).expect("open the service");
    let refused = canonical.publisher_builder().create();
    assert!(refused.is_err(), "the canonical opener got a publisher");
    let raw = rogue
        .service_builder(&name)
        .publish_subscribe::<JointCommand>()
        .open()
        .expect("open the command service raw");
    let refused_raw = raw.publisher_builder().create();
    assert!(refused_raw.is_err(), "a raw open got a publisher");
    let more = rogue
        .service_builder(&name)
        .publish_subscribe::<JointCommand>()
        .max_publishers(2)
        .open();
    assert!(more.is_err(), "the service was reopened for two publishers");
    assert_eq!(command_publishers(&rig.bus), 1);

    // The first daemon is unharmed and alone on the arm.
    let s = rig.status();
    assert_eq!(s["state"], "HOLD", "{s}");
    let seen = tape.len();
    let last = states.wait_for(WAIT, "the arm applying commands", |s| {
        s.has(status::COMMAND_APPLIED)
    });
    common::wait_until(WAIT, "more commands from the daemon", || {
        (tape.len() > seen + 10).then_some(())
    });
    let cmds = tape.since(0);
    assert!(
        cmds.windows(2).all(|w| w[1].seq > w[0].seq),
        "the command stream is not one publisher's increasing sequence"
    );
    assert!(last.last_command_seq <= cmds.last().expect("commands").seq);
    assert_no_arm_stop(&states, &rig);
    drop((refused, refused_raw, more));

    // With the daemon gone, the slot is free: the rogue calls succeed.
    rig.daemon().signal(libc::SIGTERM);
    let exit = rig.daemon().expect_exit(WAIT);
    assert_eq!(exit.code(), Some(0), "{}", rig.logs());
    let free = canonical.publisher_builder().create();
    assert!(free.is_ok(), "no publisher even without a daemon: {free:?}");
}

// ================================================= 5. ndapctl under load

/// Requests per second, and seconds, of the load.
const LOAD_RATE: u64 = 1000;
const LOAD_SECONDS: u64 = 10;

/// Parallel clients sharing the load (each waits for its reply, so one
/// alone could not keep 1000 requests per second against a control thread
/// that polls every millisecond).
const LOAD_CLIENTS: u64 = 4;

fn latency_row(name: &str, s: &Value) -> String {
    let v = |k: &str| s[k].as_f64().unwrap_or(f64::NAN);
    format!(
        "{name:<28} p50 {:>7.1}  p99 {:>7.1}  p99.9 {:>8.1}  max {:>8.1} µs  ({} samples)",
        v("p50_us"),
        v("p99_us"),
        v("p999_us"),
        v("max_us"),
        s["count"]
    )
}

/// `ndapctl`-style load: 1000 STATUS/STATS requests per second for 10 s
/// over the control service, while the daemon holds. Every request is
/// answered OK, the loop keeps running at its rate (cycles plus skipped
/// cycles match the elapsed time within a generous 25 %), the daemon
/// neither faults nor goes stale. Timing is printed, idle window against
/// loaded window, never asserted. The histograms are cumulative since
/// start, so the "after" column includes the idle window; overruns and
/// skipped cycles are per-window deltas.
///
/// `#[ignore]`: it runs for over 20 s. Run it with
/// `cargo test --release -p ndap-e2e --test faults -- --ignored --nocapture`.
#[test]
#[ignore = "20 s of load; run with --ignored (see docs/reliability.md)"]
fn ndapctl_load_leaves_the_loop_running() {
    let _serial = serial();
    let mut rig = fault_rig(RobotProfile::Gantry2, |_| {});
    let _sim = rig.start_sim();
    let states = StateWatch::start(&rig.instance);
    rig.start_daemon_idle();
    rig.goto_and_hold([256.0, 256.0]);

    let stats = |rig: &Rig| -> Value {
        let out = rig.ctl_ok(&["stats", "--json"]);
        serde_json::from_str(out.stdout.trim()).expect("stats JSON")
    };
    // The idle window, as long as the loaded one.
    let idle_from = rig.status();
    std::thread::sleep(Duration::from_secs(LOAD_SECONDS));
    let idle_to = rig.status();
    let idle_stats = stats(&rig);

    let per_client = LOAD_RATE * LOAD_SECONDS / LOAD_CLIENTS;
    let period = Duration::from_nanos(1_000_000_000 * LOAD_CLIENTS / LOAD_RATE);
    let started = Instant::now();
    let threads: Vec<_> = (0..LOAD_CLIENTS)
        .map(|k| {
            let instance = rig.instance.clone();
            std::thread::spawn(move || {
                let bus = Bus::new(&instance);
                let mut rpc = bus.control();
                // Stagger the clients across the period.
                let first = Instant::now() + period * (k as u32) / (LOAD_CLIENTS as u32);
                let (mut ok, mut late, mut worst) = (0u64, 0u64, Duration::ZERO);
                for i in 0..per_client {
                    let due = first + period * (i as u32);
                    let now = Instant::now();
                    if now < due {
                        std::thread::sleep(due - now);
                    } else if now > due + period {
                        late += 1;
                    }
                    let op = if i % 2 == 0 {
                        control_op::STATUS
                    } else {
                        control_op::STATS
                    };
                    let t0 = Instant::now();
                    let r = rpc
                        .call(ControlRequest::new(op), Duration::from_secs(5))
                        .unwrap_or_else(|e| panic!("request {i} of client {k}: {e}"));
                    worst = worst.max(t0.elapsed());
                    assert_eq!(r.result, control_result::OK, "{r:?}");
                    assert_ne!(
                        r.status.supervisor_state,
                        ndap_rt::supervisor::SupervisorState::Fault.code(),
                        "FAULT under load"
                    );
                    ok += 1;
                }
                (ok, late, worst)
            })
        })
        .collect();
    let results: Vec<_> = threads
        .into_iter()
        .map(|t| t.join().expect("a load client panicked"))
        .collect();
    let elapsed = started.elapsed();
    let loaded_to = rig.status();
    let loaded_stats = stats(&rig);

    let answered: u64 = results.iter().map(|r| r.0).sum();
    let late: u64 = results.iter().map(|r| r.1).sum();
    let worst = results.iter().map(|r| r.2).max().unwrap_or_default();
    assert_eq!(answered, LOAD_RATE * LOAD_SECONDS, "every request answered");
    assert_eq!(loaded_to["state"], "HOLD", "{loaded_to}");
    assert_eq!(loaded_to["stale_events"], 0, "{loaded_to}");
    assert_eq!(loaded_to["last_fault"], 0, "{loaded_to}");
    let window = |from: &Value, to: &Value, key: &str| u64_field(to, key) - u64_field(from, key);
    let cycles = window(&idle_to, &loaded_to, "cycles");
    let skipped = window(&idle_to, &loaded_to, "missed_cycles");
    let expected = elapsed.as_secs_f64() * f64_field(&loaded_to, "configured_rate_hz");
    let ticks = (cycles + skipped) as f64;
    assert!(
        (0.75 * expected..=1.25 * expected).contains(&ticks),
        "the loop ran {cycles} cycles + {skipped} skipped in {elapsed:?} (expected about {expected:.0})"
    );
    assert_no_arm_stop(&states, &rig);

    println!(
        "ndapctl load: {answered} requests in {elapsed:.2?} ({:.0}/s) from {LOAD_CLIENTS} clients; {late} sent over a period late; slowest reply {worst:.2?}",
        answered as f64 / elapsed.as_secs_f64()
    );
    for (name, from, to) in [
        ("idle", &idle_from, &idle_to),
        ("loaded", &idle_to, &loaded_to),
    ] {
        println!(
            "{name:<7} window: {} cycles, {} overruns, {} cycles skipped",
            window(from, to, "cycles"),
            window(from, to, "overruns"),
            window(from, to, "missed_cycles")
        );
    }
    for key in ["wakeup_latency", "cycle_time"] {
        println!(
            "{}",
            latency_row(&format!("{key} (idle, cumulative)"), &idle_stats[key])
        );
        println!(
            "{}",
            latency_row(&format!("{key} (+ load, cumulative)"), &loaded_stats[key])
        );
    }
}
