//! In-process tests of the simulator core ([`ndap_sim::Simulator`]): lockstep
//! determinism, the emulated arm's reflexes and communication stop, command
//! validation, the gripper, coverage and seeded resets.
//!
//! Every command sequence here is either deliberately limit-breaking or
//! smooth enough for the arm's finite-difference checks (see `arm.rs`): a
//! (1 − cos) blend starts and ends at rest, so its velocity, acceleration and
//! jerk stay far inside every limit. No test looks at wall-clock time.

use core::f64::consts::PI;
use ndap_config::{Config, ResetDistribution, SHIPPED_GANTRY2_TOML};
use ndap_rt::kinematics::MAX_DOF;
use ndap_rt::profile::{hardware_limits, kinematics_for};
use ndap_rt::task::{Pose2, pusht};
use ndap_rt::wire::{self, JointCommand, RobotState, fault, mode, status};
use ndap_sim::Simulator;
use ndap_sim::episode::sample_initial_state;
use ndap_sim::gripper::GRIPPER_MAX_WIDTH;
use proptest::prelude::*;

type Joints = [f64; MAX_DOF];
const ZERO: Joints = [0.0; MAX_DOF];

fn panda7() -> Config {
    Config::shipped_default()
}

fn gantry2() -> Config {
    Config::from_toml_str(SHIPPED_GANTRY2_TOML, "config/gantry2.toml").unwrap()
}

fn with_seed(mut config: Config, seed: u64) -> Config {
    config.sim.seed = seed;
    config
}

fn position_command(n_joints: usize, seq: u64, q: Joints, dq: Joints) -> JointCommand {
    JointCommand {
        n_joints: n_joints as u32,
        seq,
        q,
        dq,
        mode_flags: mode::POSITION,
        ..JointCommand::zeroed()
    }
}

/// A simulator plus the bookkeeping a daemon does: command numbering.
struct Driver {
    sim: Simulator,
    n: usize,
    seq: u64,
}

impl Driver {
    fn new(config: &Config) -> Self {
        Self {
            sim: Simulator::new(config).expect("the shipped config starts a simulator"),
            n: config.robot.profile.n_joints(),
            seq: 0,
        }
    }

    fn state(&self) -> RobotState {
        *self.sim.state()
    }

    /// The next position command (consumes a sequence number).
    fn next_command(&mut self, q: Joints, dq: Joints) -> JointCommand {
        self.seq += 1;
        let mut c = position_command(self.n, self.seq, q, dq);
        c.state_seq = self.sim.state().seq;
        c
    }

    fn send(&mut self, q: Joints, dq: Joints) -> RobotState {
        let c = self.next_command(q, dq);
        *self.sim.tick(Some(&c))
    }

    fn send_raw(&mut self, c: &JointCommand) -> RobotState {
        *self.sim.tick(Some(c))
    }

    fn idle(&mut self) -> RobotState {
        *self.sim.tick(None)
    }
}

/// Position and velocity at tick `k` of a (1 − cos) blend from `a` to `b`
/// that lasts `ticks` ticks; after that, `b` at rest.
fn blend(a: &Joints, b: &Joints, n: usize, k: u64, ticks: u64, dt: f64) -> (Joints, Joints) {
    let (mut q, mut dq) = (*b, ZERO);
    if k < ticks {
        let phase = PI * k as f64 / ticks as f64;
        let s = 0.5 * (1.0 - phase.cos());
        let ds = 0.5 * phase.sin() * PI / (ticks as f64 * dt);
        for i in 0..n {
            q[i] = a[i] + (b[i] - a[i]) * s;
            dq[i] = (b[i] - a[i]) * ds;
        }
    }
    (q, dq)
}

/// Every field of a state except `stamp_ns` (wall clock), as raw bits. The
/// destructuring has no `..`, so a new RobotState field fails to compile here
/// until it is added to the comparison.
fn state_bits(s: &RobotState) -> Vec<u64> {
    let RobotState {
        abi_version,
        n_joints,
        seq,
        stamp_ns: _,
        sim_time_ns,
        q,
        dq,
        tau,
        gripper_width,
        gripper_force,
        ee_xy,
        object_pose,
        coverage,
        last_command_seq,
        rejected_commands,
        missed_commands,
        total_missed_commands,
        object_valid,
        status_flags,
        fault_code,
        episode,
        reserved,
    } = *s;
    let mut v = vec![
        u64::from(abi_version),
        u64::from(n_joints),
        seq,
        sim_time_ns,
    ];
    for x in q
        .iter()
        .chain(&dq)
        .chain(&tau)
        .chain(&ee_xy)
        .chain(&object_pose)
    {
        v.push(x.to_bits());
    }
    for x in [gripper_width, gripper_force, coverage] {
        v.push(x.to_bits());
    }
    v.push(last_command_seq);
    for x in [
        rejected_commands,
        missed_commands,
        total_missed_commands,
        object_valid,
        status_flags,
        fault_code,
        episode,
        reserved,
    ] {
        v.push(u64::from(x));
    }
    v
}

fn planar_distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

// ---------------------------------------------------------------- determinism

/// gantry2 from its seeded initial state: the pusher drives in a straight
/// (1 − cos) line through a point inside the block's stem and 60 mm beyond,
/// then holds. The target depends on the seed's block pose, so the seed
/// matters to the whole run.
fn gantry_push_through_block(sim: &Simulator, ticks: u64, hold: u64) -> Vec<JointCommand> {
    let s = sim.state();
    let block = Pose2::new(s.object_pose[0], s.object_pose[1], s.object_pose[2]);
    let p0 = s.q;
    let inside = block.transform_point([0.0, 0.045]);
    let d = [inside[0] - p0[0], inside[1] - p0[1]];
    let len = d[0].hypot(d[1]);
    let mut end = p0;
    for i in 0..2 {
        end[i] = (inside[i] + 0.06 * d[i] / len).clamp(0.03, 0.48);
    }
    (0..ticks + hold)
        .map(|k| {
            let (q, dq) = blend(&p0, &end, 2, k, ticks, sim.tick_dt());
            position_command(2, k + 1, q, dq)
        })
        .collect()
}

/// panda7: joint 1 (the base) swings with a (1 − cos) profile, and the block
/// sits on the pusher's arc, so the swing sweeps through it twice.
fn panda_sweep_setup(sim: &mut Simulator, ticks: u64) -> Vec<JointCommand> {
    let kin = kinematics_for(&panda7().robot);
    let start = [0.200, 0.200];
    sim.reset_to(Pose2::new(0.4, 0.4, 0.0), start).unwrap();
    let q0 = sim.state().q;
    let amplitude = 0.3;
    let mut q_mid = q0;
    q_mid[0] += amplitude;
    let on_arc = kin.ee_xy_table(&q_mid);
    let block = Pose2::new(on_arc[0], on_arc[1], 0.3);
    sim.reset_to(block, start).unwrap();
    assert_eq!(
        sim.state().q,
        q0,
        "resets to the same pusher start give the same joints"
    );
    assert!(pusht::distance_to_block(&block, sim.state().ee_xy) > pusht::PUSHER_RADIUS);
    let omega = 2.0 * PI / 4.0;
    let dt = sim.tick_dt();
    (0..ticks)
        .map(|k| {
            let t = k as f64 * dt;
            let (mut q, mut dq) = (q0, ZERO);
            q[0] += amplitude * (1.0 - (omega * t).cos());
            dq[0] = amplitude * omega * (omega * t).sin();
            position_command(7, k + 1, q, dq)
        })
        .collect()
}

fn run(sim: &mut Simulator, commands: &[JointCommand]) -> Vec<RobotState> {
    commands.iter().map(|c| *sim.tick(Some(c))).collect()
}

fn assert_bit_identical(a: &[RobotState], b: &[RobotState]) {
    assert_eq!(a.len(), b.len());
    for (k, (x, y)) in a.iter().zip(b).enumerate() {
        assert_eq!(
            state_bits(x),
            state_bits(y),
            "tick {k}: the two simulators diverged\n{x:?}\n{y:?}"
        );
    }
}

/// Healthy run: every command applied, no stop, and the block really moved
/// (so the physics' contact path is part of what was compared).
fn assert_pushed_cleanly(states: &[RobotState], start_pose: [f64; 3], min_move: f64) {
    for (k, s) in states.iter().enumerate() {
        assert!(
            s.has(status::COMMAND_APPLIED) && s.fault_code == fault::NONE,
            "tick {k}: {s:?}"
        );
        assert_eq!(
            s.status_flags & (status::REFLEX_STOP | status::COMMUNICATION_STOP),
            0
        );
    }
    let end = states.last().unwrap().object_pose;
    let moved = planar_distance(start_pose, end);
    assert!(
        moved > min_move,
        "the block moved only {:.1} mm: the push never made contact",
        moved * 1e3
    );
}

#[test]
fn lockstep_is_bit_deterministic_gantry2_from_the_seeded_reset() {
    let config = with_seed(gantry2(), 1234);
    let mut a = Simulator::new(&config).unwrap();
    let mut b = Simulator::new(&config).unwrap();
    assert_eq!(state_bits(a.state()), state_bits(b.state()));
    let start_pose = a.state().object_pose;
    let commands = gantry_push_through_block(&a, 3000, 500);
    let sa = run(&mut a, &commands);
    let sb = run(&mut b, &commands);
    assert_eq!(sa.len(), 3500);
    assert_bit_identical(&sa, &sb);
    assert_pushed_cleanly(&sa, start_pose, 0.02);

    // Another seed starts elsewhere: the seed is what the runs had in common.
    let c = Simulator::new(&with_seed(gantry2(), 1235)).unwrap();
    assert_ne!(c.state().object_pose, start_pose);
}

#[test]
fn lockstep_is_bit_deterministic_panda7_sweep() {
    let config = with_seed(panda7(), 99);
    let mut a = Simulator::new(&config).unwrap();
    let mut b = Simulator::new(&config).unwrap();
    let commands = panda_sweep_setup(&mut a, 3500);
    let commands_b = panda_sweep_setup(&mut b, 3500);
    assert_eq!(commands, commands_b);
    let start_pose = a.state().object_pose;
    let sa = run(&mut a, &commands);
    let sb = run(&mut b, &commands);
    assert_bit_identical(&sa, &sb);
    assert_pushed_cleanly(&sa, start_pose, 0.005);

    let other = Simulator::new(&with_seed(panda7(), 100)).unwrap();
    let first = Simulator::new(&config).unwrap();
    assert_ne!(other.state().object_pose, first.state().object_pose);
    assert_ne!(other.state().q, first.state().q);
}

// ------------------------------------------------------------------- reflexes

fn reflex_stop_on_a_position_step(config: Config) {
    let limits = *hardware_limits(config.robot.profile);
    let mut d = Driver::new(&config);
    let dt = d.sim.tick_dt();
    let q0 = d.state().q;
    // Start a smooth 0.02 m (gantry) / 0.02 rad (panda) move on joint 1, so
    // the step arrives while the arm is moving.
    let mut q1 = q0;
    let dir = if q0[0] + 0.1 < limits.q_max[0] {
        1.0
    } else {
        -1.0
    };
    q1[0] += dir * 0.02;
    let mut last = d.state();
    for k in 0..250 {
        let (q, dq) = blend(&q0, &q1, d.n, k, 500, dt);
        last = d.send(q, dq);
        assert!(last.has(status::COMMAND_APPLIED), "tick {k}: {last:?}");
    }
    assert!(last.dq[0].abs() > 0.01, "mid-blend the joint is moving");

    // A 50 mm (or 50 mrad) step in one tick: 50 m/s (rad/s), far beyond dq_max.
    let mut step = last.q;
    step[0] += dir * 0.05;
    let s = d.send(step, ZERO);
    assert!(s.has(status::REFLEX_STOP), "{s:?}");
    assert_eq!(
        s.fault_code,
        fault::JOINT_VELOCITY_LIMIT,
        "{}",
        fault::name(s.fault_code)
    );
    assert!(!s.has(status::COMMAND_APPLIED));

    // The arm brakes within its acceleration limit, comes to rest, and stays
    // there whatever it is sent (it ignores commands until recovery).
    let mut prev = s;
    let mut states = Vec::new();
    for _ in 0..1000 {
        let s = d.send(step, ZERO);
        assert!(s.has(status::REFLEX_STOP) && !s.has(status::COMMAND_APPLIED));
        assert_eq!(s.fault_code, fault::JOINT_VELOCITY_LIMIT);
        for i in 0..d.n {
            let acc = (s.dq[i] - prev.dq[i]) / dt;
            assert!(
                acc.abs() <= limits.ddq_max[i] * (1.0 + 1e-9),
                "joint {i} brakes at {acc}"
            );
        }
        prev = s;
        states.push(s);
    }
    let rest = states[100];
    assert!(
        rest.dq[..d.n].iter().all(|&v| v == 0.0),
        "at rest: {rest:?}"
    );
    for s in &states[100..] {
        assert_eq!(s.q, rest.q, "a stopped arm stays still");
        assert_eq!(s.dq, ZERO);
    }
    assert!(
        (rest.q[0] - step[0]).abs() > 0.04,
        "the step was never followed"
    );

    // Error recovery clears the stop; commands from the arm's current
    // position are followed again.
    d.sim.recover();
    let here = rest.q;
    let s = d.send(here, ZERO);
    assert_eq!(
        s.status_flags & (status::REFLEX_STOP | status::COMMUNICATION_STOP),
        0
    );
    assert_eq!(s.fault_code, fault::NONE);
    assert!(s.has(status::COMMAND_APPLIED));
    let mut target = here;
    target[0] -= dir * 0.01;
    let mut s = s;
    for k in 0..800 {
        let (q, dq) = blend(&here, &target, d.n, k, 500, dt);
        s = d.send(q, dq);
        assert!(
            s.has(status::COMMAND_APPLIED),
            "after recovery, tick {k}: {s:?}"
        );
    }
    assert!(
        (s.q[0] - target[0]).abs() < 1e-4,
        "{} vs {}",
        s.q[0],
        target[0]
    );
}

#[test]
fn position_step_reflex_stops_panda7_until_recovery() {
    reflex_stop_on_a_position_step(panda7());
}

#[test]
fn position_step_reflex_stops_gantry2_until_recovery() {
    reflex_stop_on_a_position_step(gantry2());
}

// ------------------------------------------------------- late commands

/// Cruises joint 1 at `speed` (with smooth ramps at both ends), while the
/// command stream hiccups the two ways a real one does. The ABI numbers
/// commands one per publication, so a command that misses its tick arrives
/// later with the next seq ("late"), and commands superseded before a tick
/// leave a gap in seq ("skipped"). Neither is a jump in the commanded
/// trajectory (differences are taken over seq spacing), so neither may trip
/// a reflex; the arm extrapolates in between.
fn late_and_skipped_commands_are_not_jumps(config: Config, speed: f64) {
    let limits = *hardware_limits(config.robot.profile);
    let mut d = Driver::new(&config);
    let dt = d.sim.tick_dt();
    let q0 = d.state().q;
    let dir = if q0[0] < 0.5 * (limits.q_min[0] + limits.q_max[0]) {
        1.0
    } else {
        -1.0
    };
    let (ramp, total) = (500u64, 3000u64);
    let velocity = |k: u64| {
        let r = |j: u64| 0.5 * (1.0 - (PI * j.min(ramp) as f64 / ramp as f64).cos());
        dir * speed * r(k).min(r(total.saturating_sub(k)))
    };
    // hiccups: at command k, (ticks the command is late, commands skipped)
    let hiccups = [
        (1000, (1, 0)),
        (1200, (3, 0)),
        (1400, (10, 0)),
        (1600, (0, 1)),
        (1800, (0, 5)),
        (2000, (2, 2)),
    ];
    let mut q = q0;
    let mut k = 0;
    while k <= total + 300 {
        if let Some(&(_, (late, skip))) = hiccups.iter().find(|(at, _)| *at == k) {
            for _ in 0..late {
                let s = d.idle();
                assert_eq!(s.status_flags & STOPS, 0, "while late at {k}: {s:?}");
            }
            for _ in 0..skip {
                // The skipped commands are numbered and their motion is
                // part of the trajectory; they just never arrive.
                q[0] += velocity(k) * dt;
                let _ = d.next_command(q, ZERO);
                k += 1;
                let s = d.idle();
                assert_eq!(s.status_flags & STOPS, 0, "while skipping at {k}: {s:?}");
            }
        }
        q[0] += velocity(k) * dt;
        let mut dq = ZERO;
        dq[0] = velocity(k);
        let s = d.send(q, dq);
        assert!(
            s.has(status::COMMAND_APPLIED) && s.status_flags & STOPS == 0,
            "command {k} at {:.3} (rad|m)/s: {} {s:?}",
            velocity(k),
            fault::name(s.fault_code)
        );
        k += 1;
    }
    assert!(
        (d.state().q[0] - q[0]).abs() < 1e-4,
        "{} vs {}",
        d.state().q[0],
        q[0]
    );
    assert!((q[0] - q0[0]).abs() > 1.5 * speed, "it did cruise");
}

const STOPS: u32 = status::REFLEX_STOP | status::COMMUNICATION_STOP;

#[test]
fn late_and_skipped_commands_are_not_jumps_gantry2() {
    // Up to 0.08 m/s: 0.2 m of travel, which fits from anywhere on the table.
    for speed in [0.002, 0.05, 0.08] {
        late_and_skipped_commands_are_not_jumps(gantry2(), speed);
    }
}

#[test]
fn late_and_skipped_commands_are_not_jumps_panda7() {
    for speed in [0.01, 0.3] {
        late_and_skipped_commands_are_not_jumps(panda7(), speed);
    }
}

// -------------------------------------------------------------------- gripper

fn gripper_command(d: &mut Driver, q: Joints, width: f64, speed: f64) -> JointCommand {
    let mut c = d.next_command(q, ZERO);
    c.mode_flags |= mode::GRIPPER;
    c.gripper_width = width;
    c.gripper_speed = speed;
    c
}

#[test]
fn gripper_rejects_widths_outside_0_to_80_mm_and_moves_at_bounded_speed() {
    let config = panda7();
    let max_speed = config.sim.gripper_speed_mm_s * 1e-3;
    let mut d = Driver::new(&config);
    let dt = d.sim.tick_dt();
    let q0 = d.state().q;
    let s = d.state();
    assert!(s.has(status::HAS_GRIPPER));
    assert_eq!(s.gripper_width, GRIPPER_MAX_WIDTH);
    assert_eq!(GRIPPER_MAX_WIDTH, 0.08);

    // Out of range (and non-finite) targets: rejected and counted; the
    // fingers do not move and the arm does not take the command.
    let mut rejected = s.rejected_commands;
    for (width, speed) in [
        (0.0801, 0.05),
        (0.5, 0.05),
        (-0.001, 0.05),
        (-1e9, 0.05),
        (f64::NAN, 0.05),
        (f64::INFINITY, 0.05),
        (0.04, f64::NAN),
        (0.04, -0.1),
    ] {
        let c = gripper_command(&mut d, q0, width, speed);
        let s = d.send_raw(&c);
        rejected += 1;
        assert_eq!(
            s.rejected_commands, rejected,
            "width {width}, speed {speed}"
        );
        assert!(!s.has(status::COMMAND_APPLIED));
        assert_eq!(s.gripper_width, GRIPPER_MAX_WIDTH);
        // Hold position in between, so the rejections never add up to a
        // communication stop.
        let s = d.send(q0, ZERO);
        assert!(s.has(status::COMMAND_APPLIED));
    }

    // A valid target, asked for faster than the hardware can go: followed at
    // exactly gripper_speed_mm_s.
    let target = 0.02;
    let c = gripper_command(&mut d, q0, target, 1.0);
    let mut s = d.send_raw(&c);
    assert_eq!(s.rejected_commands, rejected);
    let step = max_speed * dt;
    assert!((GRIPPER_MAX_WIDTH - s.gripper_width - step).abs() < 1e-12);
    let mut ticks = 1;
    while s.gripper_width > target {
        let prev = s.gripper_width;
        s = d.send(q0, ZERO);
        ticks += 1;
        let moved = prev - s.gripper_width;
        assert!(
            moved > 0.0 && moved <= step * (1.0 + 1e-9),
            "moved {moved} in one tick"
        );
        assert!((0.0..=GRIPPER_MAX_WIDTH).contains(&s.gripper_width));
        assert!(ticks <= 2000, "the gripper never arrived");
    }
    let expected = ((GRIPPER_MAX_WIDTH - target) / step).round() as i64;
    assert!(
        (ticks - expected).abs() <= 1,
        "{ticks} ticks for 60 mm, expected {expected}"
    );
    assert_eq!(s.gripper_width, target);
    for _ in 0..10 {
        assert_eq!(
            d.send(q0, ZERO).gripper_width,
            target,
            "it stays at its target"
        );
    }

    // A slower requested speed is honoured.
    let slow = 0.01;
    let c = gripper_command(&mut d, q0, GRIPPER_MAX_WIDTH, slow);
    let mut prev = d.send_raw(&c).gripper_width;
    for _ in 0..100 {
        let w = d.send(q0, ZERO).gripper_width;
        assert!((w - prev - slow * dt).abs() < 1e-12, "{w} after {prev}");
        prev = w;
    }

    // The range ends are valid, and the width never leaves 0..=80 mm.
    for width in [0.0, GRIPPER_MAX_WIDTH] {
        let c = gripper_command(&mut d, q0, width, 1.0);
        let s = d.send_raw(&c);
        assert_eq!(s.rejected_commands, rejected, "width {width} is valid");
        for _ in 0..2000 {
            let w = d.send(q0, ZERO).gripper_width;
            assert!((0.0..=GRIPPER_MAX_WIDTH).contains(&w), "{w}");
        }
        assert_eq!(d.state().gripper_width, width);
    }
    assert_eq!(
        d.state().status_flags & (status::REFLEX_STOP | status::COMMUNICATION_STOP),
        0
    );
}

#[test]
fn gantry2_reports_no_gripper() {
    let d = Driver::new(&gantry2());
    let s = d.state();
    assert!(!s.has(status::HAS_GRIPPER));
    assert_eq!(s.gripper_width, 0.0);
    assert_eq!(s.n_joints, 2);
}

// ------------------------------------------------------- communication stop

fn communication_stop_after_missed_commands(config: Config) {
    let limit = config.sim.missed_command_limit;
    assert_eq!(
        limit, 20,
        "the shipped configs use the design's 20 missed commands"
    );
    let mut d = Driver::new(&config);
    let q0 = d.state().q;
    let total0 = d.state().total_missed_commands;
    assert!(d.send(q0, ZERO).has(status::COMMAND_APPLIED));

    // limit − 1 misses: still running. A command resets the count.
    for round in 0..2 {
        for i in 1..limit {
            let s = d.idle();
            assert_eq!(s.missed_commands, i, "round {round}");
            assert!(
                !s.has(status::COMMUNICATION_STOP),
                "stopped after only {i} misses"
            );
            assert_eq!(s.fault_code, fault::NONE);
        }
        let s = d.send(q0, ZERO);
        assert!(s.has(status::COMMAND_APPLIED) && !s.has(status::COMMUNICATION_STOP));
        assert_eq!(s.missed_commands, 0);
    }

    for _ in 1..limit {
        d.idle();
    }
    let s = d.idle();
    assert!(s.has(status::COMMUNICATION_STOP), "{s:?}");
    assert!(!s.has(status::REFLEX_STOP));
    assert_eq!(s.fault_code, fault::COMMUNICATION_CONSTRAINTS);
    assert_eq!(s.missed_commands, limit);
    assert_eq!(s.total_missed_commands - total0, 3 * (limit - 1) + 1);

    // Stopped: commands are ignored and the arm holds still.
    let mut away = q0;
    away[0] += 0.001;
    for _ in 0..50 {
        let s = d.send(away, ZERO);
        assert!(s.has(status::COMMUNICATION_STOP) && !s.has(status::COMMAND_APPLIED));
        assert_eq!(s.q, q0);
    }

    d.sim.recover();
    let s = d.send(q0, ZERO);
    assert_eq!(
        s.status_flags & (status::REFLEX_STOP | status::COMMUNICATION_STOP),
        0
    );
    assert_eq!(s.fault_code, fault::NONE);
    assert_eq!(s.missed_commands, 0);
    assert!(s.has(status::COMMAND_APPLIED));
}

#[test]
fn panda7_stops_after_20_missed_commands_not_19() {
    communication_stop_after_missed_commands(panda7());
}

#[test]
fn gantry2_stops_after_20_missed_commands_not_19() {
    communication_stop_after_missed_commands(gantry2());
}

// ---------------------------------------------------------- invalid commands

/// One way to break a command. Each one also carries a 50 mm/mrad jump on
/// joint 1, so if it were applied the arm would visibly move (or reflex).
type Corruption = (&'static str, fn(&mut JointCommand, &Config, u64));

fn corruptions() -> Vec<Corruption> {
    vec![
        ("q NaN", |c, _, _| c.q[0] = f64::NAN),
        ("q +Inf", |c, _, _| c.q[1] = f64::INFINITY),
        ("q -Inf on the last joint", |c, cfg, _| {
            c.q[cfg.robot.profile.n_joints() - 1] = f64::NEG_INFINITY
        }),
        ("dq NaN", |c, _, _| c.dq[0] = f64::NAN),
        ("dq -Inf", |c, _, _| c.dq[1] = f64::NEG_INFINITY),
        ("q above the limit", |c, cfg, _| {
            c.q[0] = hardware_limits(cfg.robot.profile).q_max[0] + 0.01
        }),
        ("q below the limit", |c, cfg, _| {
            let n = cfg.robot.profile.n_joints();
            c.q[n - 1] = hardware_limits(cfg.robot.profile).q_min[n - 1] - 0.01
        }),
        ("q = 1e300", |c, _, _| c.q[0] = 1e300),
        ("dq beyond dq_max", |c, cfg, _| {
            c.dq[0] = 1.5 * hardware_limits(cfg.robot.profile).dq_max[0]
        }),
        ("abi_version + 1", |c, _, _| {
            c.abi_version = wire::ABI_VERSION + 1
        }),
        ("abi_version 0", |c, _, _| c.abi_version = 0),
        ("n_joints + 1", |c, _, _| c.n_joints += 1),
        ("n_joints - 1", |c, _, _| c.n_joints -= 1),
        ("n_joints 0", |c, _, _| c.n_joints = 0),
        ("n_joints u32::MAX", |c, _, _| c.n_joints = u32::MAX),
        ("older seq", |c, _, last| c.seq = last - 1),
        ("seq 0", |c, _, _| c.seq = 0),
        ("gripper width NaN", |c, _, _| {
            c.mode_flags |= mode::GRIPPER;
            c.gripper_width = f64::NAN;
            c.gripper_speed = 0.05;
        }),
    ]
}

/// Twin simulators follow the same smooth motion; at each corruption tick
/// `a` receives the corrupted command and `b` receives nothing. A rejected
/// command must be exactly a missing one: the two stay bit-identical except
/// for `a`'s rejection counter, which counts each one.
fn invalid_commands_are_rejected_counted_and_never_move_the_arm(config: Config) {
    let mut a = Driver::new(&config);
    let mut b = Driver::new(&config);
    let dt = a.sim.tick_dt();
    let n = a.n;
    let q0 = a.state().q;
    let mut q1 = q0;
    let limits = hardware_limits(config.robot.profile);
    let dir = if q0[0] + 0.1 < limits.q_max[0] {
        1.0
    } else {
        -1.0
    };
    q1[0] += dir * 0.03;
    let bad = corruptions();
    let gap = 40; // valid ticks between two corrupted ones
    let ticks = (bad.len() as u64 + 2) * gap;
    let mut rejected = 0;
    let mut last_accepted = 0;
    for k in 0..ticks {
        let (q, dq) = blend(&q0, &q1, n, k, ticks - gap, dt);
        let ca = a.next_command(q, dq);
        let cb = b.next_command(q, dq);
        assert_eq!(ca, cb);
        let index = (k / gap) as usize;
        let (sa, sb) = if k % gap == gap / 2 && (1..=bad.len()).contains(&index) {
            let (what, corrupt) = bad[index - 1];
            let mut c = ca;
            c.q[0] += dir * 0.05;
            corrupt(&mut c, &config, last_accepted);
            rejected += 1;
            let sa = a.send_raw(&c);
            assert_eq!(sa.rejected_commands, rejected, "{what} was not counted");
            assert!(!sa.has(status::COMMAND_APPLIED), "{what} was applied");
            (sa, b.idle())
        } else {
            last_accepted = ca.seq;
            (a.send_raw(&ca), b.send_raw(&cb))
        };
        assert_eq!(sa.rejected_commands, rejected);
        let mut sa_bits = sa;
        sa_bits.rejected_commands = 0;
        assert_eq!(
            state_bits(&sa_bits),
            state_bits(&sb),
            "tick {k}: a rejected command changed the arm\n{sa:?}\n{sb:?}"
        );
        assert!(sa.q[..n].iter().all(|v| v.is_finite()));
        assert_eq!(
            sa.status_flags & (status::REFLEX_STOP | status::COMMUNICATION_STOP),
            0
        );
    }
    assert_eq!(rejected as usize, bad.len());
    assert_eq!(b.state().rejected_commands, 0);
    assert!(
        (a.state().q[0] - q1[0]).abs() < 1e-4,
        "the valid motion was followed"
    );

    // A repeated seq (a frozen command stream) is not an error, but not a
    // new command either.
    let s = a.state();
    let mut c = a.next_command(s.q, ZERO);
    c.seq = last_accepted;
    let s = a.send_raw(&c);
    assert_eq!(s.rejected_commands, rejected);
    assert!(!s.has(status::COMMAND_APPLIED));
    assert_eq!(s.missed_commands, 1);
}

#[test]
fn panda7_rejects_and_counts_invalid_commands() {
    invalid_commands_are_rejected_counted_and_never_move_the_arm(panda7());
}

#[test]
fn gantry2_rejects_and_counts_invalid_commands() {
    invalid_commands_are_rejected_counted_and_never_move_the_arm(gantry2());
}

fn any_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(f64::MAX),
        Just(-0.0),
        -1.0..1.0f64,
        -4.0..4.0f64,
        any::<f64>(),
    ]
}

fn any_command() -> impl Strategy<Value = JointCommand> {
    (
        prop_oneof![Just(wire::ABI_VERSION), any::<u32>()],
        prop_oneof![Just(2u32), Just(7u32), 0u32..10, any::<u32>()],
        prop_oneof![0u64..50, any::<u64>()],
        proptest::array::uniform7(any_f64()),
        proptest::array::uniform7(any_f64()),
        (any_f64(), any_f64(), 0u32..8),
    )
        .prop_map(|(abi, n, seq, q, dq, (w, v, m))| JointCommand {
            abi_version: abi,
            n_joints: n,
            seq,
            q,
            dq,
            gripper_width: w,
            gripper_speed: v,
            mode_flags: m,
            ..JointCommand::zeroed()
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    /// Whatever arrives, the simulator does not panic, its state stays finite
    /// and inside the joint and gripper limits, and a non-finite joint value
    /// is always rejected.
    #[test]
    fn garbage_commands_never_break_the_simulator(
        panda in any::<bool>(),
        commands in proptest::collection::vec(proptest::option::of(any_command()), 1..60),
    ) {
        let config = if panda { panda7() } else { gantry2() };
        let limits = hardware_limits(config.robot.profile);
        let mut sim = Simulator::new(&config).unwrap();
        let n = config.robot.profile.n_joints();
        let mut rejected = sim.state().rejected_commands;
        for c in &commands {
            let s = *sim.tick(c.as_ref());
            prop_assert!(s.q.iter().chain(&s.dq).chain(&s.tau).all(|v| v.is_finite()));
            prop_assert!(s.object_pose.iter().chain(&s.ee_xy).all(|v| v.is_finite()));
            for i in 0..n {
                prop_assert!(s.q[i] >= limits.q_min[i] - 1e-6 && s.q[i] <= limits.q_max[i] + 1e-6);
            }
            prop_assert!((0.0..=GRIPPER_MAX_WIDTH).contains(&s.gripper_width));
            prop_assert!(s.rejected_commands == rejected || s.rejected_commands == rejected + 1);
            if let Some(c) = c {
                let k = (c.n_joints as usize).min(n);
                if c.q[..k].iter().chain(&c.dq[..k]).any(|v| !v.is_finite()) {
                    prop_assert_eq!(s.rejected_commands, rejected + 1);
                    prop_assert!(!s.has(status::COMMAND_APPLIED));
                }
            } else {
                prop_assert_eq!(s.rejected_commands, rejected);
            }
            rejected = s.rejected_commands;
        }
    }
}

// ------------------------------------------------------------------- coverage

#[test]
fn coverage_in_the_state_is_one_at_the_goal_and_zero_far_away() {
    let mut sim = Simulator::new(&gantry2()).unwrap();
    let far_pusher = [0.06, 0.45];

    sim.reset_to(pusht::GOAL_POSE, far_pusher).unwrap();
    let s = *sim.state();
    assert!(
        s.coverage > 0.999 && s.coverage <= 1.0,
        "coverage at the goal: {}",
        s.coverage
    );
    assert!(
        s.has(status::SUCCESS) && s.has(status::EPISODE_DONE),
        "{s:?}"
    );
    let r = sim.response(1, wire::control_result::OK, "");
    assert_eq!(r.coverage, s.coverage);
    assert_eq!(r.success, 1);
    // The block rests where it was put: coverage still 1 a while later.
    for _ in 0..10 {
        let s = *sim.tick(None);
        assert!(s.coverage > 0.999 && s.has(status::SUCCESS));
    }

    // Far from the goal: no overlap at all.
    sim.reset_to(Pose2::new(0.1, 0.1, 0.0), far_pusher).unwrap();
    let s = *sim.state();
    assert_eq!(s.coverage, 0.0);
    assert!(
        !s.has(status::SUCCESS) && !s.has(status::EPISODE_DONE),
        "{s:?}"
    );
    assert_eq!(sim.response(2, 0, "").success, 0);

    // Partly on the goal: in between, and below the success threshold.
    let g = pusht::GOAL_POSE;
    sim.reset_to(Pose2::new(g.x + 0.02, g.y, g.theta), far_pusher)
        .unwrap();
    let s = *sim.state();
    assert!(
        s.coverage > 0.3 && s.coverage < 0.95,
        "coverage {}",
        s.coverage
    );
    assert!(!s.has(status::SUCCESS));
    // Same answer as the task geometry computes.
    let p = s.object_pose;
    assert!((s.coverage - pusht::coverage(&Pose2::new(p[0], p[1], p[2]))).abs() < 1e-12);
}

// ------------------------------------------------------------------ seeds

#[test]
fn seeded_resets_are_reproducible_and_differ_by_seed() {
    for config in [panda7(), gantry2()] {
        let mut a = Simulator::new(&config).unwrap();
        let mut b = Simulator::new(&config).unwrap();
        let mut poses = Vec::new();
        for seed in [3u64, 4, 5, 1 << 40] {
            let episode = a.state().episode;
            let seq = a.state().seq;
            a.reset_seeded(seed).unwrap();
            b.reset_seeded(seed).unwrap();
            let (sa, sb) = (*a.state(), *b.state());
            assert_eq!(state_bits(&sa), state_bits(&sb), "seed {seed}");
            assert_eq!(sa.episode, episode + 1, "each reset starts a new episode");
            assert_eq!(sa.seq, seq + 1, "a reset publishes a new state");
            assert_eq!(sa.sim_time_ns, 0);

            // The state is the sampled initial state (rapier holds f32).
            let init = sample_initial_state(&config.task, seed);
            assert!((sa.object_pose[0] - init.block.x).abs() < 1e-6);
            assert!((sa.object_pose[1] - init.block.y).abs() < 1e-6);
            assert!((sa.object_pose[2] - init.block.theta).abs() < 1e-6);
            assert!(
                planar_distance(
                    [sa.ee_xy[0], sa.ee_xy[1], 0.0],
                    [init.pusher_xy[0], init.pusher_xy[1], 0.0]
                ) < 1e-3
            );
            poses.push((sa.object_pose, sa.ee_xy));
        }
        for i in 0..poses.len() {
            for j in i + 1..poses.len() {
                assert_ne!(
                    poses[i].0, poses[j].0,
                    "seeds {i} and {j} gave the same block"
                );
                assert_ne!(
                    poses[i].1, poses[j].1,
                    "seeds {i} and {j} gave the same pusher"
                );
            }
        }
    }

    // The region distribution: seeded too, and inside the region.
    let mut config = gantry2();
    config.task.reset = ResetDistribution::Region;
    let r = config.task.region.clone();
    let mut seen = Vec::new();
    for seed in 0..20 {
        let s = *Simulator::new(&with_seed(config.clone(), seed))
            .unwrap()
            .state();
        let again = *Simulator::new(&with_seed(config.clone(), seed))
            .unwrap()
            .state();
        assert_eq!(s.object_pose, again.object_pose);
        assert!((s.object_pose[0] * 1e3 - r.x_mm).abs() <= r.half_width_x_mm + 1e-3);
        assert!((s.object_pose[1] * 1e3 - r.y_mm).abs() <= r.half_width_y_mm + 1e-3);
        seen.push(s.object_pose);
    }
    for i in 0..seen.len() {
        for j in i + 1..seen.len() {
            assert_ne!(
                seen[i], seen[j],
                "region seeds {i} and {j} gave the same start"
            );
        }
    }
}

#[test]
fn resets_are_validated() {
    let mut sim = Simulator::new(&gantry2()).unwrap();
    let before = *sim.state();
    assert!(
        sim.reset_to(Pose2::new(f64::NAN, 0.2, 0.0), [0.1, 0.1])
            .is_err()
    );
    assert!(
        sim.reset_to(Pose2::new(0.2, 0.2, 0.0), [f64::INFINITY, 0.1])
            .is_err()
    );
    assert_eq!(
        state_bits(sim.state()),
        state_bits(&before),
        "a refused reset changes nothing"
    );
}
