//! What every message costs on receipt: validating a RobotState (daemon
//! side) and a JointCommand (simulator or driver side) against the joint
//! bounds, and the sequence check, for a valid message (the common case,
//! every check runs) and an invalid one (it stops at the first problem).
//!
//! `cargo bench -p ndap-rt --bench wire_validation`

use criterion::{Criterion, criterion_group, criterion_main};
use ndap_rt::kinematics::JointLimits;
use ndap_rt::profile::joint_bounds;
use ndap_rt::wire::{JointCommand, RobotState, check_sequence, validate_command, validate_state};
use std::hint::black_box;

fn panda_state() -> RobotState {
    RobotState {
        n_joints: 7,
        seq: 10,
        q: [0.0, -0.4, 0.0, -2.0, 0.0, 1.6, 0.8],
        dq: [0.1; 7],
        object_valid: 1,
        object_pose: [0.25, 0.25, 0.7],
        ..RobotState::zeroed()
    }
}

fn panda_command() -> JointCommand {
    JointCommand {
        n_joints: 7,
        seq: 10,
        q: [0.0, -0.4, 0.0, -2.0, 0.0, 1.6, 0.8],
        dq: [0.1; 7],
        gripper_width: 0.04,
        gripper_speed: 0.05,
        ..JointCommand::zeroed()
    }
}

fn wire(c: &mut Criterion) {
    let bounds = joint_bounds(&JointLimits::PANDA7, 1.5);
    let state = panda_state();
    assert!(validate_state(&state, &bounds).is_ok());
    let mut nan_state = state;
    nan_state.dq[6] = f64::NAN;
    assert!(validate_state(&nan_state, &bounds).is_err());
    c.bench_function("wire/validate_state/valid_panda7", |b| {
        b.iter(|| black_box(validate_state(black_box(&state), &bounds)))
    });
    c.bench_function("wire/validate_state/nan_in_last_joint", |b| {
        b.iter(|| black_box(validate_state(black_box(&nan_state), &bounds)))
    });
    let command = panda_command();
    assert!(validate_command(&command, &bounds, (0.0, 0.08)).is_ok());
    let mut far = command;
    far.q[3] = 1.0;
    assert!(validate_command(&far, &bounds, (0.0, 0.08)).is_err());
    c.bench_function("wire/validate_command/valid_panda7", |b| {
        b.iter(|| black_box(validate_command(black_box(&command), &bounds, (0.0, 0.08))))
    });
    c.bench_function("wire/validate_command/out_of_range", |b| {
        b.iter(|| black_box(validate_command(black_box(&far), &bounds, (0.0, 0.08))))
    });
    let mut seq = 0u64;
    c.bench_function("wire/check_sequence", |b| {
        b.iter(|| {
            seq += 1;
            black_box(check_sequence(black_box(seq), Some(seq - 1)))
        })
    });
}

criterion_group!(benches, wire);
criterion_main!(benches);
