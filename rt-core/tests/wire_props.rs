//! Property tests of the wire validation (`ndap_rt::wire::validate`).
//!
//! Values are drawn around each joint's real bounds (the `panda7` and
//! `gantry2` profiles, with the configurable velocity tolerance): inside,
//! exactly on a bound, one ulp past it, far outside, NaN and ±Inf, plus wrong
//! ABI versions and joint counts. Every verdict is compared with the spec
//! written out independently in `support/wire_check.rs`, and every error
//! must name a real field and quote its true value and rule. The same
//! checks run on raw bytes in `fuzz/fuzz_targets/wire_validation.rs`.

use ndap_config::RobotProfile;
use ndap_rt::profile::{hardware_limits, joint_bounds};
use ndap_rt::wire::{
    ABI_VERSION, FixedText, Freshness, JointBounds, JointCommand, MAX_JOINTS, RobotState,
    STATE_POSITION_SLACK, WireError, check_sequence, mode, validate_state,
};
use proptest::prelude::*;

#[path = "support/wire_check.rs"]
mod wire_check;

/// The panda7 gripper opening, m (what ndap-sim validates commands with).
const GRIPPER: (f64, f64) = (0.0, 0.08);

fn bounds(gantry: bool, velocity_tolerance: f64) -> JointBounds {
    let profile = if gantry {
        RobotProfile::Gantry2
    } else {
        RobotProfile::Panda7
    };
    joint_bounds(hardware_limits(profile), velocity_tolerance)
}

/// A value relative to the interval `lo..=hi`: usually inside it, sometimes
/// exactly on an end, one ulp outside, far outside, or not finite.
fn around(lo: f64, hi: f64, pick: u8, frac: f64) -> f64 {
    match pick % 48 {
        0 => lo,
        1 => hi,
        2 => lo.next_down(),
        3 => hi.next_up(),
        4 => f64::NAN,
        5 => f64::INFINITY,
        6 => f64::NEG_INFINITY,
        7 => hi + 1e300,
        8 => -0.0,
        _ => lo + frac * (hi - lo),
    }
}

type Picks = [(u8, f64); MAX_JOINTS];

fn picks() -> impl Strategy<Value = Picks> {
    prop::array::uniform7((any::<u8>(), 0.0f64..=1.0))
}

/// Header fields: mostly right, sometimes wrong.
fn header() -> impl Strategy<Value = (u32, Option<u32>)> {
    (
        prop_oneof![8 => Just(ABI_VERSION), 1 => any::<u32>()],
        prop_oneof![8 => Just(None), 1 => Just(Some(7)), 1 => Just(Some(2)), 1 => any::<u32>().prop_map(Some)],
    )
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 3000,
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    /// validate_state accepts exactly what the spec accepts, and explains
    /// each rejection truthfully.
    #[test]
    fn state_validation_matches_the_spec(
        gantry in any::<bool>(),
        tolerance in 1.0f64..=10.0,
        (abi, n_joints) in header(),
        q in picks(),
        dq in picks(),
        tau in picks(),
        extras in prop::array::uniform8((any::<u8>(), 0.0f64..=1.0)),
        object_valid in prop_oneof![Just(0u32), Just(1u32), any::<u32>()],
    ) {
        let b = bounds(gantry, tolerance);
        let mut s = RobotState::zeroed();
        s.abi_version = abi;
        s.n_joints = n_joints.unwrap_or(b.n_joints as u32);
        for i in 0..MAX_JOINTS {
            // Joints past n_joints get arbitrary values too: they must be ignored.
            let (lo, hi) = if i < b.n_joints {
                (b.q_min[i] - STATE_POSITION_SLACK, b.q_max[i] + STATE_POSITION_SLACK)
            } else {
                (-1.0, 1.0)
            };
            s.q[i] = around(lo, hi, q[i].0, q[i].1);
            let v = b.dq_max[i].max(1.0);
            s.dq[i] = around(-v, v, dq[i].0, dq[i].1);
            s.tau[i] = around(-100.0, 100.0, tau[i].0, tau[i].1);
        }
        let e = |k: usize| around(-1.0, 1.0, extras[k].0, extras[k].1);
        s.gripper_width = e(0);
        s.gripper_force = e(1);
        s.ee_xy = [e(2), e(3)];
        s.object_pose = [e(4), e(5), e(6)];
        s.coverage = e(7);
        s.object_valid = object_valid;
        if let Err(why) = wire_check::check_state(&s, &b) {
            return Err(TestCaseError::fail(why));
        }
    }

    /// validate_command accepts exactly what the spec accepts (gripper
    /// target only when flagged), and explains each rejection truthfully.
    #[test]
    fn command_validation_matches_the_spec(
        gantry in any::<bool>(),
        (abi, n_joints) in header(),
        q in picks(),
        dq in picks(),
        width in (any::<u8>(), 0.0f64..=1.0),
        speed in (any::<u8>(), 0.0f64..=1.0),
        flags in prop_oneof![Just(mode::POSITION), Just(mode::POSITION | mode::GRIPPER), any::<u32>()],
    ) {
        let b = bounds(gantry, 1.0);
        let mut c = JointCommand::zeroed();
        c.abi_version = abi;
        c.n_joints = n_joints.unwrap_or(b.n_joints as u32);
        for i in 0..MAX_JOINTS {
            let (lo, hi) = if i < b.n_joints { (b.q_min[i], b.q_max[i]) } else { (-1.0, 1.0) };
            c.q[i] = around(lo, hi, q[i].0, q[i].1);
            let v = b.dq_max[i].max(1.0);
            c.dq[i] = around(-v, v, dq[i].0, dq[i].1);
        }
        c.gripper_width = around(GRIPPER.0, GRIPPER.1, width.0, width.1);
        c.gripper_speed = around(0.0, 1.0, speed.0, speed.1);
        c.mode_flags = flags;
        if let Err(why) = wire_check::check_command(&c, &b, GRIPPER) {
            return Err(TestCaseError::fail(why));
        }
    }

    /// Any bytes in a text field (a foreign client) read back as the longest
    /// valid UTF-8 prefix before the first NUL.
    #[test]
    fn fixed_text_reads_any_bytes(
        bytes in prop::array::uniform32(prop_oneof![
            4 => 0x20u8..0x7f, 1 => Just(0u8), 2 => 0x80u8..=0xff,
        ]),
        text in ".{0,40}",
    ) {
        if let Err(why) = wire_check::check_text(bytes) {
            return Err(TestCaseError::fail(why));
        }
        // Our own writer: a prefix of the input, cut at a char boundary,
        // losing less than one char (at most 3 bytes) when too long.
        let got = FixedText::<32>::new(&text);
        let got = got.as_str();
        prop_assert!(text.starts_with(got));
        if !text.contains('\0') {
            if text.len() <= 32 {
                prop_assert_eq!(got, text.as_str());
            } else {
                prop_assert!(got.len() >= 29 && got.len() <= 32, "{} bytes kept", got.len());
            }
        }
    }

    /// Sequence numbers: newer is New, equal is Repeat, older is an error
    /// that quotes both numbers.
    #[test]
    fn sequence_rules(seq in any::<u64>(), last in prop::option::of(any::<u64>()), near in any::<bool>()) {
        // Half the cases within ±1 of `last`, where the rule changes.
        let seq = match (near, last) {
            (true, Some(l)) => l.wrapping_add(seq % 3).wrapping_sub(1),
            _ => seq,
        };
        let r = check_sequence(seq, last);
        match last {
            None => prop_assert_eq!(r, Ok(Freshness::New)),
            Some(l) if seq > l => prop_assert_eq!(r, Ok(Freshness::New)),
            Some(l) if seq == l => prop_assert_eq!(r, Ok(Freshness::Repeat)),
            Some(l) => prop_assert_eq!(r, Err(WireError::SequenceRegressed { got: seq, last: l })),
        }
    }
}

/// The spec itself must be able to say no: hand-made cases on each rule.
#[test]
fn the_spec_rejects_what_it_should() {
    let b = bounds(true, 1.0);
    let mut s = RobotState::zeroed();
    s.n_joints = 2;
    s.q = [0.1; MAX_JOINTS];
    assert!(wire_check::state_should_pass(&s, &b));
    type Defect = fn(&mut RobotState, &JointBounds);
    let defects: [Defect; 6] = [
        |s, b| s.dq[1] = b.dq_max[1].next_up(),
        |s, b| s.q[0] = (b.q_max[0] + STATE_POSITION_SLACK).next_up(),
        |s, _| s.tau[1] = f64::NAN,
        |s, _| s.n_joints = 7,
        |s, _| s.abi_version = ABI_VERSION + 1,
        |s, _| {
            s.object_valid = 1;
            s.object_pose[2] = f64::INFINITY
        },
    ];
    for (k, defect) in defects.iter().enumerate() {
        let mut bad = s;
        defect(&mut bad, &b);
        assert!(!wire_check::state_should_pass(&bad, &b), "defect {k}");
        assert!(wire_check::check_state(&bad, &b).is_ok(), "defect {k}");
    }
}

/// Regression, found while writing the spec in `support/wire_check.rs`
/// (its "the named field holds the bad value" check cannot pass on it): a
/// NaN gripper force was reported as `gripper_width[1]`, and a NaN command
/// gripper speed as `gripper_width[1]`; each is now named for itself.
#[test]
fn gripper_errors_name_their_own_field() {
    let b = bounds(true, 1.0);
    let mut s = RobotState::zeroed();
    s.n_joints = 2;
    s.gripper_force = f64::NAN;
    assert_eq!(
        validate_state(&s, &b),
        Err(WireError::NonFinite {
            field: "gripper_force",
            index: 0
        })
    );
    let mut c = JointCommand::zeroed();
    c.n_joints = 2;
    c.gripper_speed = f64::INFINITY;
    assert_eq!(
        ndap_rt::wire::validate_command(&c, &b, GRIPPER),
        Err(WireError::NonFinite {
            field: "gripper_speed",
            index: 0
        })
    );
}
