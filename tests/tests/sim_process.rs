//! End-to-end tests of the `ndap-sim` process: the test plays the daemon
//! over iceoryx2 (it subscribes to the state, publishes the commands and
//! uses the sim service), with the gantry2 config, whose joints are the
//! pusher's table xy.
//!
//! Nothing here asserts on wall-clock time. Lockstep runs are paced by the
//! test's own answers; every wait is bounded (see `common`), every process
//! gets `--max-ticks` and is stopped when its guard drops.

mod common;

use common::{Bus, CommandWriter, NDAP_SIM, Proc, SimClient, StateReader, TempDir, WAIT};
use core::f64::consts::PI;
use ndap_config::SHIPPED_GANTRY2_TOML;
use ndap_rt::task::Pose2;
use ndap_rt::wire::{self, JointCommand, RobotState, SimResponse, fault, mode, status};
use std::path::Path;

type Joints = [f64; 7];
const ZERO: Joints = [0.0; 7];
const DT: f64 = 1e-3; // gantry2.toml: sim.rate_hz = 1000
const STOPS: u32 = status::REFLEX_STOP | status::COMMUNICATION_STOP;

/// Position and velocity at command `k` of a (1 − cos) blend from `a` to `b`
/// over `ticks` commands (then `b` at rest): smooth enough for the arm's
/// finite-difference reflexes.
fn blend(a: &Joints, b: &Joints, k: u64, ticks: u64) -> (Joints, Joints) {
    let (mut q, mut dq) = (*b, ZERO);
    if k < ticks {
        let phase = PI * k as f64 / ticks as f64;
        let s = 0.5 * (1.0 - phase.cos());
        let ds = 0.5 * phase.sin() * PI / (ticks as f64 * DT);
        for i in 0..2 {
            q[i] = a[i] + (b[i] - a[i]) * s;
            dq[i] = (b[i] - a[i]) * ds;
        }
    }
    (q, dq)
}

/// gantry2.toml in lockstep mode with `timeout_ms` of lockstep timeout.
fn lockstep_config(dir: &TempDir, timeout_ms: u32) -> String {
    let path = common::write_config(dir, "gantry2-lockstep.toml", SHIPPED_GANTRY2_TOML, |c| {
        c.sim.mode = ndap_config::SimMode::Lockstep;
        c.sim.lockstep_timeout_ms = timeout_ms;
    });
    path.display().to_string()
}

fn gantry2_path() -> String {
    common::workspace_file("config/gantry2.toml")
        .display()
        .to_string()
}

/// Starts `ndap-sim --config CONFIG --instance INSTANCE MODE --max-ticks N`
/// (MODE: `--realtime` or `--lockstep`).
fn spawn_sim(config: &str, instance: &str, mode: &str, max_ticks: u64) -> Proc {
    let max = max_ticks.to_string();
    Proc::spawn(
        NDAP_SIM,
        &[
            "--config",
            config,
            "--instance",
            instance,
            mode,
            "--max-ticks",
            &max,
        ],
    )
}

/// A simulator process and the test's ports on its instance, with the
/// bookkeeping of a daemon: command numbering and the last state answered.
struct Client {
    // Ports drop before the node, the node before the process is stopped.
    states: StateReader,
    commands: CommandWriter,
    sim: SimClient,
    _bus: Bus,
    proc: Proc,
    lockstep: bool,
    seq: u64,
    answered: u64,
    /// A state already taken from the reader but not yet answered.
    pending: Option<RobotState>,
}

impl Client {
    /// Starts `ndap-sim --instance <unique> ARGS… --max-ticks N` and waits
    /// until its sim service answers.
    fn start(args: &[&str], max_ticks: u64) -> Client {
        let instance = common::unique_instance();
        let max = max_ticks.to_string();
        let mut all = vec!["--instance", &instance, "--max-ticks", &max];
        all.extend_from_slice(args);
        let proc = Proc::spawn(NDAP_SIM, &all);
        let bus = Bus::new(&instance);
        let sim = bus.sim_answering(&proc);
        Client {
            states: bus.states(),
            commands: bus.commands(),
            sim,
            _bus: bus,
            proc,
            lockstep: args.contains(&"--lockstep"),
            seq: 0,
            answered: 0,
            pending: None,
        }
    }

    /// The next state whose seq this client has not answered yet.
    fn fresh_state(&mut self) -> RobotState {
        let answered = self.answered;
        if let Some(s) = self.pending.take().filter(|s| s.seq > answered) {
            return s;
        }
        self.states
            .wait_for(WAIT, "a fresh state", |s| s.seq > answered)
    }

    /// Publishes the command answering `state` (lockstep: `state_seq` is its seq).
    fn answer(&mut self, state: &RobotState, q: Joints, dq: Joints) {
        self.seq += 1;
        let command = JointCommand {
            n_joints: 2,
            seq: self.seq,
            stamp_ns: wire::monotonic_ns(),
            state_seq: state.seq,
            q,
            dq,
            mode_flags: mode::POSITION,
            ..JointCommand::zeroed()
        };
        self.commands.publish(&command);
        self.answered = self.answered.max(state.seq);
    }

    /// Resets to a known block pose and pusher position; returns the reply
    /// and the first state of the new episode. In lockstep that is the
    /// reset's own state, published straight away (the simulator then waits
    /// for its answer); in realtime the next tick's.
    fn reset_to(&mut self, pose: [f64; 3], pusher: [f64; 2]) -> (SimResponse, RobotState) {
        let r = self.sim.reset_to(pose, pusher);
        self.check_reset_state(r)
    }

    fn reset_seeded(&mut self, seed: u64) -> (SimResponse, RobotState) {
        let r = self.sim.reset_seeded(seed);
        self.check_reset_state(r)
    }

    fn check_reset_state(&mut self, r: SimResponse) -> (SimResponse, RobotState) {
        let s = self.states.wait_for(WAIT, "the reset's state", |s| {
            s.episode == r.episode && s.seq >= r.tick
        });
        if self.lockstep {
            self.proc.check(
                s.seq == r.tick,
                &format!(
                    "the reset's own state (seq {}) was never published; first state of the \
                     episode: {s:?}",
                    r.tick
                ),
            );
            assert_eq!(s.object_pose, r.object_pose);
        }
        self.pending = Some(s);
        assert_eq!(s.status_flags & STOPS, 0, "a reset clears any stop: {s:?}");
        (r, s)
    }

    /// Lockstep: answers `commands.len()` fresh states with the given
    /// set-points and returns the states answered, plus the state that
    /// followed the last command.
    fn drive(&mut self, commands: &[(Joints, Joints)]) -> Vec<RobotState> {
        let mut seen = Vec::with_capacity(commands.len() + 1);
        for &(q, dq) in commands {
            let s = self.fresh_state();
            self.answer(&s, q, dq);
            seen.push(s);
        }
        seen.push(self.fresh_state());
        seen
    }
}

/// (1 − cos) from `from` to `to` over `ticks` commands, then `hold` more at `to`.
fn path(from: [f64; 2], to: [f64; 2], ticks: u64, hold: u64) -> Vec<(Joints, Joints)> {
    let (mut a, mut b) = (ZERO, ZERO);
    a[..2].copy_from_slice(&from);
    b[..2].copy_from_slice(&to);
    (0..ticks + hold).map(|k| blend(&a, &b, k, ticks)).collect()
}

fn assert_healthy(client: &Client, states: &[RobotState]) {
    for (k, s) in states.iter().enumerate() {
        client.proc.check(
            s.status_flags & STOPS == 0 && s.fault_code == fault::NONE,
            &format!("state {k} shows a stop: {s:?}"),
        );
        // Every command answered the state before it, so each tick after
        // the first applied a fresh command.
        if k > 0 {
            assert!(s.has(status::COMMAND_APPLIED), "state {k}: {s:?}");
            assert_eq!(
                s.missed_commands, 0,
                "state {k}: a lockstep tick went unanswered"
            );
        }
    }
}

// ----------------------------------------------------------------- pushing

#[test]
fn a_client_acting_as_daemon_pushes_the_t_in_lockstep() {
    let dir = TempDir::new();
    let config = lockstep_config(&dir, 10_000);
    let mut c = Client::start(&["--config", &config, "--lockstep"], 20_000);

    // Block upright at the table centre, pusher 91 mm below its bar's
    // bottom edge (the block's origin).
    let block = [0.256, 0.256, 0.0];
    let (_, start) = c.reset_to(block, [0.256, 0.15]);
    assert_eq!(&start.q[..2], &[0.256, 0.15]);
    assert_eq!(start.ee_xy, [0.256, 0.15]);
    assert!(
        (start.object_pose[0] - 0.256).abs() < 1e-6 && (start.object_pose[1] - 0.256).abs() < 1e-6
    );
    let missed_before = start.total_missed_commands;

    // Push straight up (+y) by 150 mm of pusher travel: contact from
    // y = 241 mm on, so the block should travel about 60 mm.
    let states = c.drive(&path([0.256, 0.15], [0.256, 0.30], 2000, 300));
    assert_healthy(&c, &states);
    let end = *states.last().unwrap();
    assert_eq!(
        end.total_missed_commands, missed_before,
        "no lockstep tick timed out"
    );
    assert_eq!(end.last_command_seq, c.seq);
    assert!(
        (end.ee_xy[1] - 0.30).abs() < 1e-4,
        "the pusher arrived: {:?}",
        end.ee_xy
    );
    let (dx, dy) = (end.object_pose[0] - block[0], end.object_pose[1] - block[1]);
    let dtheta = end.object_pose[2] - block[2];
    assert!(
        dy > 0.04,
        "the block moved only {:.1} mm along the push",
        dy * 1e3
    );
    assert!(
        dx.abs() < 0.01 && dtheta.abs() < 0.1,
        "a centred push stays straight: dx {dx}, dθ {dtheta}"
    );
    // Quasi-static contact: the block stops when the pusher does, just
    // ahead of it (pusher radius 15 mm from the bar's bottom edge).
    assert!(
        (end.ee_xy[1] + 0.015 - end.object_pose[1]).abs() < 0.003,
        "{end:?}"
    );

    // The sim service reports the same episode.
    let q = c.sim.query();
    assert_eq!(q.tick, end.seq);
    assert_eq!(q.object_pose, end.object_pose);
    assert_eq!(q.coverage, end.coverage);
}

#[test]
fn a_reset_between_a_command_and_the_next_state_is_published_at_once() {
    let dir = TempDir::new();
    let config = lockstep_config(&dir, 10_000);
    let mut c = Client::start(&["--config", &config, "--lockstep"], 20_000);
    let (_, mut s) = c.reset_to([0.35, 0.35, 0.0], [0.1, 0.1]);
    for round in 0..20 {
        let hold = s.q;
        // Answer a few states, then send the last answer and a RESET back
        // to back (an evaluation harness ending an episode does this).
        for _ in 0..5 {
            c.answer(&s, hold, ZERO);
            s = c.fresh_state();
        }
        c.answer(&s, hold, ZERO);
        let pusher = if round % 2 == 0 {
            [0.12, 0.1]
        } else {
            [0.1, 0.1]
        };
        let (r, reset_state) = c.reset_to([0.35, 0.35, 0.0], pusher);
        assert_eq!(
            reset_state.missed_commands, 0,
            "round {round}: the simulator waited for an answer to a state it never published"
        );
        assert_eq!(r.episode, round + 2);
        s = reset_state;
    }
}

/// One lockstep episode from `--seed seed`: the start the CLI seed gave
/// (reported by QUERY), then a RESET with the same seed and a push from
/// wherever that put the pusher through the block. Returns the start pose
/// and every state of the push.
fn seeded_push(seed: u64) -> ([f64; 3], Vec<RobotState>) {
    let dir = TempDir::new();
    let config = lockstep_config(&dir, 10_000);
    let seed_arg = seed.to_string();
    let mut c = Client::start(
        &["--config", &config, "--lockstep", "--seed", &seed_arg],
        20_000,
    );
    let initial = c.sim.query().object_pose;
    let (_, s) = c.reset_seeded(seed);
    assert_eq!(
        s.object_pose, initial,
        "--seed {seed} and RESET with seed {seed} start the same episode"
    );
    let block = Pose2::new(s.object_pose[0], s.object_pose[1], s.object_pose[2]);
    let inside = block.transform_point([0.0, 0.045]);
    let from = [s.q[0], s.q[1]];
    let d = [inside[0] - from[0], inside[1] - from[1]];
    let len = d[0].hypot(d[1]);
    let to = [0, 1].map(|i| (inside[i] + 0.06 * d[i] / len).clamp(0.03, 0.48));
    let states = c.drive(&path(from, to, 3000, 300));
    assert_healthy(&c, &states);
    (initial, states)
}

#[test]
fn lockstep_runs_with_the_same_seed_and_commands_are_identical_across_processes() {
    let (start_a, a) = seeded_push(42);
    let (start_b, b) = seeded_push(42);
    assert_eq!(start_a, start_b);
    assert_eq!(a.len(), b.len());
    for (k, (x, y)) in a.iter().zip(&b).enumerate() {
        let bits = |s: &RobotState| s.object_pose.map(f64::to_bits);
        assert_eq!(bits(x), bits(y), "state {k}: object poses diverged");
        assert_eq!(x.q, y.q, "state {k}: joints diverged");
    }
    let end = a.last().unwrap().object_pose;
    let moved = (end[0] - start_a[0]).hypot(end[1] - start_a[1]);
    assert!(
        moved > 0.02,
        "the push moved the block only {:.1} mm",
        moved * 1e3
    );

    let (start_c, _) = seeded_push(43);
    assert_ne!(start_c, start_a, "another seed starts elsewhere");
}

// ------------------------------------------------------------ bad config

#[test]
fn a_malformed_config_is_refused_by_name_and_creates_no_service() {
    let dir = TempDir::new();
    let bad = SHIPPED_GANTRY2_TOML
        .replacen(
            "rate_hz = 1000          # servo rate",
            "rate_hz = 5 # servo rate",
            1,
        )
        .replacen("missed_command_limit = 20", "missed_command_limit = 0", 1);
    assert_ne!(bad, SHIPPED_GANTRY2_TOML);
    let bad_path = dir.write("bad.toml", &bad);
    let unknown = dir.write(
        "unknown.toml",
        &SHIPPED_GANTRY2_TOML.replacen("[loop]", "[loop]\nrate = 3", 1),
    );
    let missing = dir.path().join("missing.toml");

    let cases: [(&Path, &[&str]); 3] = [
        (
            &bad_path,
            &[
                "loop.rate_hz",
                "5",
                "10..=10000",
                "sim.missed_command_limit",
                "1..=1000",
            ],
        ),
        (&unknown, &["unknown field", "rate"]),
        (&missing, &["cannot read config file", "missing.toml"]),
    ];
    for (path, expected) in cases {
        let instance = common::unique_instance();
        let config = path.display().to_string();
        let mut p = spawn_sim(&config, &instance, "--lockstep", 100);
        let status = p.expect_exit(WAIT);
        let stderr = p.stderr();
        assert!(
            !status.success(),
            "{config}: exited with {}",
            common::describe(status)
        );
        assert!(stderr.contains(&config), "stderr names the file:\n{stderr}");
        for word in expected {
            assert!(stderr.contains(word), "stderr lacks {word:?}:\n{stderr}");
        }
        assert_eq!(
            common::existing_services(&instance, &common::SIM_SERVICES),
            Vec::<&str>::new(),
            "a refused config left iceoryx2 services behind"
        );
    }

    // The existence check does see a simulator's services when one runs.
    let instance = common::unique_instance();
    let good = gantry2_path();
    let mut p = spawn_sim(&good, &instance, "--realtime", 60000);
    let all: Vec<&str> = common::SIM_SERVICES.iter().map(|(leaf, _)| *leaf).collect();
    common::wait_until(WAIT, "the simulator's services", || {
        let running = p.try_status().is_none();
        p.check(running, "ndap-sim exited early");
        (common::existing_services(&instance, &common::SIM_SERVICES) == all).then_some(())
    });
}

// --------------------------------------------------------- fault injection

/// Fault tests: first fault tick, far enough out that the test connects
/// (and resets) before it even if the machine is slow.
const FAULT_AT: u64 = 100;

/// Starts a lockstep simulator with `flags` armed at [`FAULT_AT`], resets it
/// and answers every fresh state with a hold command until a state with
/// seq ≥ `until` arrives. Returns every sample received (repeats included).
fn observe_faults(flags: &[&str], timeout_ms: u32, until: u64) -> (Client, Vec<RobotState>) {
    let dir = TempDir::new();
    let config = lockstep_config(&dir, timeout_ms);
    let at = FAULT_AT.to_string();
    let mut args = vec!["--config", &config, "--lockstep", "--fault-at-tick", &at];
    args.extend_from_slice(flags);
    let mut c = Client::start(&args, 5_000);
    let (_, first) = c.reset_to([0.35, 0.35, 0.0], [0.1, 0.1]);
    c.proc.check(
        first.seq < FAULT_AT,
        "the test connected after the fault tick",
    );
    let hold = first.q;
    let mut seen = vec![first];
    let mut s = first;
    while s.seq < until {
        if s.seq > c.answered {
            c.answer(&s, hold, ZERO);
        }
        s = c.states.next(WAIT).unwrap_or_else(|| {
            panic!("no state after seq {}\nstderr:\n{}", s.seq, c.proc.stderr())
        });
        seen.push(s);
    }
    (c, seen)
}

#[test]
fn drop_states_leaves_a_gap_in_the_stream() {
    let n = 5;
    let (_c, seen) = observe_faults(&["--drop-states", "5"], 200, FAULT_AT + n + 5);
    let seqs: Vec<u64> = seen.iter().map(|s| s.seq).collect();
    assert!(
        seqs.windows(2).all(|w| w[0] < w[1]),
        "no state repeats: {seqs:?}"
    );
    assert!(
        !seqs.iter().any(|s| (FAULT_AT..FAULT_AT + n).contains(s)),
        "states {FAULT_AT}..{} should have been dropped: {seqs:?}",
        FAULT_AT + n
    );
    let before = seqs
        .iter()
        .position(|&s| s == FAULT_AT - 1)
        .expect("the last state before the fault");
    assert_eq!(
        seqs[before + 1],
        FAULT_AT + n,
        "the stream resumes right after the drop"
    );
    // Nobody could answer the dropped states: the simulator ticked on
    // without commands (after its lockstep timeout) and says so.
    let after = seen[before + 1];
    assert!(after.missed_commands >= n as u32, "{after:?}");
    assert!(!after.has(status::COMMUNICATION_STOP));
}

#[test]
fn freeze_states_repeats_the_same_state() {
    let n = 5;
    let (_c, seen) = observe_faults(&["--freeze-states", "5"], 200, FAULT_AT + n + 5);
    let frozen: Vec<&RobotState> = seen.iter().filter(|s| s.seq == FAULT_AT).collect();
    assert!(
        frozen.len() >= 2 && frozen.len() <= n as usize,
        "{} samples of seq {FAULT_AT}; expected the frozen state repeated (up to {n})",
        frozen.len()
    );
    for s in &frozen {
        assert_eq!(
            **s, *frozen[0],
            "a frozen stream repeats the same state, stamp included"
        );
    }
    let seqs: Vec<u64> = seen.iter().map(|s| s.seq).collect();
    assert!(
        !seqs
            .iter()
            .any(|s| (FAULT_AT + 1..FAULT_AT + n).contains(s)),
        "{seqs:?}"
    );
    let last_frozen = seqs.iter().rposition(|&s| s == FAULT_AT).unwrap();
    assert_eq!(
        seqs[last_frozen + 1],
        FAULT_AT + n,
        "the live stream resumes: {seqs:?}"
    );
    assert!(seqs.windows(2).all(|w| w[0] <= w[1]), "{seqs:?}");
}

/// Corrupting faults: exactly the states FAULT_AT..FAULT_AT+n are corrupted
/// as `corrupted` says, and only in the published copy (the state after the
/// window is healthy again).
fn corrupting_fault(flag: &str, corrupted: fn(&RobotState) -> bool) {
    let n = 10;
    let count = n.to_string();
    let (_c, seen) = observe_faults(&[flag, &count], 1000, FAULT_AT + n + 10);
    let seqs: Vec<u64> = seen.iter().map(|s| s.seq).collect();
    assert!(
        seqs.windows(2).all(|w| w[1] == w[0] + 1),
        "every state answered, none lost: {seqs:?}"
    );
    let bad: Vec<u64> = seen
        .iter()
        .filter(|s| corrupted(s))
        .map(|s| s.seq)
        .collect();
    assert_eq!(bad, (FAULT_AT..FAULT_AT + n).collect::<Vec<_>>(), "{flag}");
    for s in seen.iter().filter(|s| !corrupted(s)) {
        assert!(s.q[..2].iter().all(|v| v.is_finite()) && s.abi_version == wire::ABI_VERSION);
        assert_eq!(s.status_flags & STOPS, 0, "{s:?}");
        assert_eq!(s.q[..2], seen[0].q[..2], "the held arm did not move");
    }
}

#[test]
fn nan_states_publish_nan_joint_positions() {
    corrupting_fault("--nan-states", |s| s.q[0].is_nan());
}

#[test]
fn out_of_range_states_publish_impossible_joint_positions() {
    corrupting_fault("--out-of-range-states", |s| s.q[0] > 1e6);
}

#[test]
fn bad_abi_states_publish_a_wrong_abi_version() {
    corrupting_fault("--bad-abi-states", |s| s.abi_version != wire::ABI_VERSION);
}

// -------------------------------------------------- realtime communication

/// Streams commands, one per fresh state (as a daemon with
/// `loop.trigger = "state"` does): the k-th command is `plan[k]` (the last
/// entry once the plan runs out), until `count` are sent. Returns the states
/// seen.
fn stream(c: &mut Client, plan: &[(Joints, Joints)], count: usize) -> Vec<RobotState> {
    let mut seen = Vec::new();
    for k in 0..count {
        let s = c.fresh_state();
        c.proc.check(
            !s.has(status::REFLEX_STOP),
            &format!("reflex stop while streaming a smooth path: {s:?}"),
        );
        let (q, dq) = plan[k.min(plan.len() - 1)];
        c.answer(&s, q, dq);
        seen.push(s);
    }
    seen
}

#[test]
fn the_realtime_simulator_stops_the_arm_after_20_missed_commands() {
    let gantry = gantry2_path();
    let mut c = Client::start(&["--config", &gantry, "--realtime"], 300_000);
    let from = [0.2, 0.2];
    let plan = path(from, [0.25, 0.2], 2000, 0);

    // Command the arm until it moves under our commands. On a loaded machine
    // this client may fall 20 ticks behind by itself; then start over.
    let mut healthy = false;
    for _attempt in 0..5 {
        c.reset_to([0.4, 0.4, 0.0], from);
        let seen = stream(&mut c, &plan, 1000);
        let last = seen.last().unwrap();
        if !last.has(status::COMMUNICATION_STOP) && last.has(status::COMMAND_APPLIED) {
            healthy = true;
            break;
        }
    }
    assert!(healthy, "could not keep a realtime simulator commanded");

    // Stop commanding, mid-motion.
    let stop = c.states.wait_for(WAIT, "a communication stop", |s| {
        assert!(!s.has(status::REFLEX_STOP), "{s:?}");
        assert_eq!(
            s.has(status::COMMUNICATION_STOP),
            s.missed_commands >= 20,
            "the stop comes with the 20th missed command, not before: {s:?}"
        );
        s.has(status::COMMUNICATION_STOP)
    });
    assert_eq!(stop.missed_commands, 20);
    assert_eq!(stop.fault_code, fault::COMMUNICATION_CONSTRAINTS);

    // The arm brakes and then stays where it is.
    let rest = c
        .states
        .wait_for(WAIT, "the arm at rest", |s| s.dq[..2] == [0.0, 0.0]);
    for _ in 0..50 {
        let s = c.states.next(WAIT).expect("the stream goes on");
        assert!(s.has(status::COMMUNICATION_STOP) && s.seq > rest.seq);
        assert_eq!(s.q, rest.q, "a stopped arm stays still");
    }

    // Commands alone do not restart it; RECOVER does.
    let here: Joints = rest.q;
    let hold = vec![(here, ZERO)];
    let seen = stream(&mut c, &hold, 100);
    assert!(
        seen.iter()
            .all(|s| s.has(status::COMMUNICATION_STOP) && s.q == here)
    );
    let mut recovered = None;
    for _attempt in 0..5 {
        c.sim.recover();
        let seen = stream(&mut c, &hold, 200);
        let last = *seen.last().unwrap();
        if last.status_flags & STOPS == 0 && last.has(status::COMMAND_APPLIED) {
            recovered = Some(last);
            break;
        }
    }
    let s = recovered.expect("RECOVER clears the communication stop");
    assert_eq!(s.fault_code, fault::NONE);
    assert!(
        (s.q[0] - here[0]).abs() < 1e-9,
        "recovery holds the arm where it stopped"
    );
}

// ------------------------------------------------------------- lifecycle

#[test]
fn max_ticks_bounds_the_process_in_both_modes() {
    let gantry = gantry2_path();
    let instance = common::unique_instance();
    let mut p = spawn_sim(&gantry, &instance, "--realtime", 300);
    let status = p.expect_exit(WAIT);
    p.check(
        status.success(),
        &format!("realtime run ended with {}", common::describe(status)),
    );
    p.check(
        p.stderr().contains("stopped after 300 ticks"),
        "realtime run reports its ticks",
    );

    // Lockstep with nobody answering: every tick waits out the (short)
    // lockstep timeout, and the run still ends at --max-ticks.
    let dir = TempDir::new();
    let config = lockstep_config(&dir, 5);
    let instance = common::unique_instance();
    let mut p = spawn_sim(&config, &instance, "--lockstep", 50);
    let status = p.expect_exit(WAIT);
    p.check(
        status.success(),
        &format!("lockstep run ended with {}", common::describe(status)),
    );
    p.check(
        p.stderr().contains("stopped after 50 ticks"),
        "lockstep run reports its ticks",
    );
    assert!(
        common::existing_services(&instance, &common::SIM_SERVICES).is_empty(),
        "a clean exit removes the simulator's services"
    );
}

#[test]
fn sigterm_stops_the_simulator_cleanly_and_drop_always_stops_it() {
    let gantry = gantry2_path();
    let instance = common::unique_instance();
    let mut p = spawn_sim(&gantry, &instance, "--realtime", 600000);
    let bus = Bus::new(&instance);
    let states = bus.states();
    let s = states.wait_for(WAIT, "a state", |_| true);
    assert_eq!(s.n_joints, 2);
    let status = p.terminate(Proc::GRACE);
    p.check(
        status.success(),
        &format!("SIGTERM: {}", common::describe(status)),
    );
    p.check(p.stderr().contains("stopped after"), "a graceful stop");

    // The guard's Drop stops a running process.
    let p = spawn_sim(&gantry, &common::unique_instance(), "--realtime", 600000);
    let pid = p.pid() as libc::pid_t;
    drop(p);
    // SAFETY: signal 0 only checks whether the pid exists.
    let alive = unsafe { libc::kill(pid, 0) } == 0;
    assert!(!alive, "the child outlived its guard");
}
