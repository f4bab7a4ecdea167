//! Property tests of the ruckig shim and of the servo loop's smoothing path,
//! on random but physically valid states, targets and limits (see
//! `support/ruckig_check.rs` for the properties). proptest draws the bytes
//! each case is built from, and shrinks a failure to a short byte string;
//! the same checks run under cargo-fuzz in `fuzz/fuzz_targets/ruckig_shim.rs`.
//!
//! `tests/smoothing.rs` already checks the shim's continuous outputs on
//! seeded random trajectories, and `tests/limits_property.rs` checks
//! `JointSmoother` on the two shipped profiles. What is added here: states
//! *on* the limits, asymmetric limits, position finite differences (the
//! arm's view) on the raw shim, the brake after a ruckig error, and
//! `JointSmoother` on random hardware limits, scales and cycle times.

use proptest::prelude::*;

#[path = "support/ruckig_check.rs"]
mod ruckig_check;
use ruckig_check::{Units, check_joint_smoother, check_shim, check_shim_raw};

fn bytes() -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec(any::<u8>(), 0..600)
}

fn fail(why: String) -> TestCaseError {
    TestCaseError::fail(why)
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 256,
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn shim_7dof_stays_within_limits(b in bytes()) {
        check_shim::<7>(&mut Units::new(&b), 3000).map_err(fail)?;
    }

    #[test]
    fn shim_2dof_stays_within_limits(b in bytes()) {
        check_shim::<2>(&mut Units::new(&b), 3000).map_err(fail)?;
    }

    #[test]
    fn shim_never_returns_nan_for_any_input(b in prop::collection::vec(any::<u8>(), 0..1200)) {
        check_shim_raw::<7>(&mut Units::new(&b)).map_err(fail)?;
        check_shim_raw::<2>(&mut Units::new(&b)).map_err(fail)?;
    }
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 48,
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn joint_smoother_7dof_commands_pass_the_arm_check(b in bytes()) {
        check_joint_smoother(&mut Units::new(&b), 7, 2500).map_err(fail)?;
    }

    #[test]
    fn joint_smoother_2dof_commands_pass_the_arm_check(b in bytes()) {
        check_joint_smoother(&mut Units::new(&b), 2, 2500).map_err(fail)?;
    }
}

/// The generators reach the paths the properties are about: ruckig errors
/// followed by a brake, rejected NaN targets, re-syncs, finished motions.
#[test]
fn generators_reach_errors_brakes_and_resyncs() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0xF022);
    let mut shim = ruckig_check::ShimStats::default();
    for _ in 0..300 {
        let b: Vec<u8> = (0..600).map(|_| rng.random()).collect();
        let s = check_shim::<2>(&mut Units::new(&b), 3000).unwrap();
        shim.cycles += s.cycles;
        shim.finished += s.finished;
        shim.errors += s.errors;
        shim.brake_cycles += s.brake_cycles;
    }
    println!("shim, 300 cases: {shim:?}");
    assert!(shim.errors > 0 && shim.brake_cycles > 0 && shim.finished > 0);
    let mut js = ruckig_check::SmootherStats::default();
    for _ in 0..30 {
        let b: Vec<u8> = (0..600).map(|_| rng.random()).collect();
        let s = check_joint_smoother(&mut Units::new(&b), 2, 2500).unwrap();
        js.cycles += s.cycles;
        js.rejected_targets += s.rejected_targets;
        js.resyncs += s.resyncs;
        js.guard_brakes += s.guard_brakes;
        js.fallbacks += s.fallbacks;
        js.reported_errors += s.reported_errors;
    }
    println!("JointSmoother, 30 cases: {js:?}");
    assert!(js.rejected_targets > 0 && js.resyncs > 0 && js.cycles > 10_000);
}

/// The finite-difference check can fail: a position step that is too fast.
#[test]
fn the_arm_check_catches_a_velocity_step() {
    let mut fd = ruckig_check::FiniteDifferences::new(1, 0.001);
    let v = ([-1.0], [1.0]);
    let a = ([-10.0], [10.0]);
    fd.push(&[0.0], (&v.0, &v.1), (&a.0, &a.1), &[100.0])
        .unwrap();
    fd.push(&[0.002], (&v.0, &v.1), (&a.0, &a.1), &[100.0])
        .unwrap_err();
}
