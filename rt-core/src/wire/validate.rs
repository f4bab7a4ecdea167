//! Validation shared by both ends of the wire. Everything here is
//! allocation-free and returns small `Copy` errors, so the real-time loop can
//! call it every cycle and count the result; formatting the error text
//! happens later, off the real-time path.

use super::{ABI_VERSION, JointCommand, MAX_JOINTS, RobotState};

/// The joint-space box a message must lie in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointBounds {
    pub n_joints: usize,
    pub q_min: [f64; MAX_JOINTS],
    pub q_max: [f64; MAX_JOINTS],
    /// Largest accepted |velocity| per joint.
    pub dq_max: [f64; MAX_JOINTS],
}

/// Why a message was rejected.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum WireError {
    #[error("abi_version is {got}, this build speaks {expected}")]
    AbiVersion { got: u32, expected: u32 },
    #[error("n_joints is {got}, the configured robot has {expected}")]
    JointCount { got: u32, expected: u32 },
    #[error("{field}[{index}] is not finite")]
    NonFinite { field: &'static str, index: u32 },
    #[error("{field}[{index}] = {value} is outside {min}..={max}")]
    OutOfRange {
        field: &'static str,
        index: u32,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error("sequence number {got} is older than the last accepted {last}")]
    SequenceRegressed { got: u64, last: u64 },
}

/// Kinds of [`WireError`]: [`WireError::code`] runs 1..=`WIRE_ERROR_KINDS`.
pub const WIRE_ERROR_KINDS: usize = 5;

/// [`WireError::name`] of each code, at index `code - 1` (the finding
/// names `ndapctl check-driver` uses for the same rules).
pub const WIRE_ERROR_NAMES: [&str; WIRE_ERROR_KINDS] = [
    "abi_version",
    "n_joints",
    "not_finite",
    "out_of_range",
    "seq_regressed",
];

impl WireError {
    /// A stable identifier of the kind, e.g. `not_finite`.
    pub fn name(&self) -> &'static str {
        WIRE_ERROR_NAMES[self.code() as usize - 1]
    }

    /// A stable small code (1..=[`WIRE_ERROR_KINDS`]) for counters and
    /// fixed-size event records.
    pub fn code(&self) -> u32 {
        match self {
            WireError::AbiVersion { .. } => 1,
            WireError::JointCount { .. } => 2,
            WireError::NonFinite { .. } => 3,
            WireError::OutOfRange { .. } => 4,
            WireError::SequenceRegressed { .. } => 5,
        }
    }
}

/// How a sequence number relates to the last accepted one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Freshness {
    /// Newer than anything seen: use it.
    New,
    /// The same message again (a frozen stream): not an error, but not fresh.
    Repeat,
}

/// Checks `seq` against `last` (None before the first message).
pub fn check_sequence(seq: u64, last: Option<u64>) -> Result<Freshness, WireError> {
    match last {
        None => Ok(Freshness::New),
        Some(last) if seq > last => Ok(Freshness::New),
        Some(last) if seq == last => Ok(Freshness::Repeat),
        Some(last) => Err(WireError::SequenceRegressed { got: seq, last }),
    }
}

fn check_abi(got: u32) -> Result<(), WireError> {
    if got == ABI_VERSION {
        Ok(())
    } else {
        Err(WireError::AbiVersion {
            got,
            expected: ABI_VERSION,
        })
    }
}

fn check_joints(got: u32, bounds: &JointBounds) -> Result<usize, WireError> {
    if got as usize == bounds.n_joints && bounds.n_joints <= MAX_JOINTS {
        Ok(bounds.n_joints)
    } else {
        Err(WireError::JointCount {
            got,
            expected: bounds.n_joints as u32,
        })
    }
}

fn check_finite(field: &'static str, values: &[f64]) -> Result<(), WireError> {
    for (i, v) in values.iter().enumerate() {
        if !v.is_finite() {
            return Err(WireError::NonFinite {
                field,
                index: i as u32,
            });
        }
    }
    Ok(())
}

fn check_range(
    field: &'static str,
    index: usize,
    value: f64,
    min: f64,
    max: f64,
) -> Result<(), WireError> {
    if (min..=max).contains(&value) {
        Ok(())
    } else {
        Err(WireError::OutOfRange {
            field,
            index: index as u32,
            value,
            min,
            max,
        })
    }
}

/// Position slack accepted in a *state*: a real arm's encoders may read a
/// hair past a limit it was braked at, which is not corruption.
pub const STATE_POSITION_SLACK: f64 = 0.05;

/// Validates a received state: ABI, joint count, every float finite,
/// joints within bounds (with [`STATE_POSITION_SLACK`]) and velocities within
/// `dq_max`. The sequence is checked separately with [`check_sequence`],
/// because only the receiver knows what it saw last.
pub fn validate_state(s: &RobotState, bounds: &JointBounds) -> Result<(), WireError> {
    check_abi(s.abi_version)?;
    let n = check_joints(s.n_joints, bounds)?;
    check_finite("q", &s.q[..n])?;
    check_finite("dq", &s.dq[..n])?;
    check_finite("tau", &s.tau[..n])?;
    check_finite("gripper_width", &[s.gripper_width])?;
    check_finite("gripper_force", &[s.gripper_force])?;
    check_finite("ee_xy", &s.ee_xy)?;
    if s.object_valid != 0 {
        check_finite("object_pose", &s.object_pose)?;
    }
    for i in 0..n {
        check_range(
            "q",
            i,
            s.q[i],
            bounds.q_min[i] - STATE_POSITION_SLACK,
            bounds.q_max[i] + STATE_POSITION_SLACK,
        )?;
        check_range("dq", i, s.dq[i], -bounds.dq_max[i], bounds.dq_max[i])?;
    }
    Ok(())
}

/// Validates a received command: ABI, joint count, finite values, positions
/// inside the joint limits, velocities inside `dq_max`, and (when the
/// gripper flag is set) a gripper target inside `gripper_range`.
pub fn validate_command(
    c: &JointCommand,
    bounds: &JointBounds,
    gripper_range: (f64, f64),
) -> Result<(), WireError> {
    check_abi(c.abi_version)?;
    let n = check_joints(c.n_joints, bounds)?;
    check_finite("q", &c.q[..n])?;
    check_finite("dq", &c.dq[..n])?;
    check_finite("gripper_width", &[c.gripper_width])?;
    check_finite("gripper_speed", &[c.gripper_speed])?;
    for i in 0..n {
        check_range("q", i, c.q[i], bounds.q_min[i], bounds.q_max[i])?;
        check_range("dq", i, c.dq[i], -bounds.dq_max[i], bounds.dq_max[i])?;
    }
    if c.mode_flags & super::mode::GRIPPER != 0 {
        check_range(
            "gripper_width",
            0,
            c.gripper_width,
            gripper_range.0,
            gripper_range.1,
        )?;
        check_range("gripper_speed", 0, c.gripper_speed, 0.0, 1.0)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bounds() -> JointBounds {
        JointBounds {
            n_joints: 2,
            q_min: [0.0; MAX_JOINTS],
            q_max: [0.5; MAX_JOINTS],
            dq_max: [1.0; MAX_JOINTS],
        }
    }

    fn good_state() -> RobotState {
        let mut s = RobotState::zeroed();
        s.n_joints = 2;
        s.q[0] = 0.1;
        s.q[1] = 0.2;
        s
    }

    #[test]
    fn good_state_passes() {
        assert_eq!(validate_state(&good_state(), &bounds()), Ok(()));
    }

    #[test]
    fn each_state_defect_is_named() {
        let b = bounds();
        let mut s = good_state();
        s.abi_version = 99;
        assert_eq!(
            validate_state(&s, &b),
            Err(WireError::AbiVersion {
                got: 99,
                expected: ABI_VERSION
            })
        );
        let mut s = good_state();
        s.n_joints = 7;
        assert!(matches!(
            validate_state(&s, &b),
            Err(WireError::JointCount { got: 7, .. })
        ));
        let mut s = good_state();
        s.dq[1] = f64::NAN;
        assert_eq!(
            validate_state(&s, &b),
            Err(WireError::NonFinite {
                field: "dq",
                index: 1
            })
        );
        let mut s = good_state();
        s.q[0] = 1e300;
        assert!(matches!(
            validate_state(&s, &b),
            Err(WireError::OutOfRange {
                field: "q",
                index: 0,
                ..
            })
        ));
        // Joints beyond n_joints are ignored, whatever they hold.
        let mut s = good_state();
        s.q[5] = f64::INFINITY;
        assert_eq!(validate_state(&s, &b), Ok(()));
        // An invalid object pose only matters when it claims to be valid.
        let mut s = good_state();
        s.object_pose[2] = f64::NAN;
        assert_eq!(validate_state(&s, &b), Ok(()));
        s.object_valid = 1;
        assert!(validate_state(&s, &b).is_err());
    }

    #[test]
    fn sequence_rules() {
        assert_eq!(check_sequence(0, None), Ok(Freshness::New));
        assert_eq!(check_sequence(5, Some(4)), Ok(Freshness::New));
        assert_eq!(check_sequence(4, Some(4)), Ok(Freshness::Repeat));
        assert_eq!(
            check_sequence(3, Some(4)),
            Err(WireError::SequenceRegressed { got: 3, last: 4 })
        );
    }

    #[test]
    fn command_checks_gripper_only_when_flagged() {
        let b = bounds();
        let mut c = JointCommand::zeroed();
        c.n_joints = 2;
        c.gripper_width = 5.0;
        assert_eq!(validate_command(&c, &b, (0.0, 0.08)), Ok(()));
        c.mode_flags = super::super::mode::GRIPPER;
        assert!(matches!(
            validate_command(&c, &b, (0.0, 0.08)),
            Err(WireError::OutOfRange {
                field: "gripper_width",
                ..
            })
        ));
        c.gripper_width = 0.04;
        c.gripper_speed = 0.05;
        assert_eq!(validate_command(&c, &b, (0.0, 0.08)), Ok(()));
        c.q[1] = -0.1;
        assert!(validate_command(&c, &b, (0.0, 0.08)).is_err());
    }
}
