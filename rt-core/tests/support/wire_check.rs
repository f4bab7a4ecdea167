//! What the wire validation must do, stated independently of
//! `ndap_rt::wire::validate`: an oracle for the accept/reject verdict, and
//! checks that every error names a real field and tells the truth about it.
//!
//! Shared by `tests/wire_props.rs` (proptest, part of `cargo test`) and
//! `fuzz/fuzz_targets/wire_validation.rs` (cargo-fuzz, raw bytes), so both
//! check exactly the same properties. Each check returns `Err(description)`
//! instead of panicking, so proptest can shrink and libFuzzer can report.

#![allow(dead_code, reason = "each user calls a different subset")]

use ndap_rt::wire::{
    ABI_VERSION, FixedText, JointBounds, JointCommand, MAX_JOINTS, RobotState,
    STATE_POSITION_SLACK, WireError, mode, validate_command, validate_state,
};

/// The value a `(field, index)` pair of an error points at in a state.
fn state_field(s: &RobotState, field: &str, index: usize) -> Option<f64> {
    let v: &[f64] = match field {
        "q" => &s.q,
        "dq" => &s.dq,
        "tau" => &s.tau,
        "gripper_width" => core::slice::from_ref(&s.gripper_width),
        "gripper_force" => core::slice::from_ref(&s.gripper_force),
        "ee_xy" => &s.ee_xy,
        "object_pose" => &s.object_pose,
        _ => return None,
    };
    v.get(index).copied()
}

/// The value a `(field, index)` pair of an error points at in a command.
fn command_field(c: &JointCommand, field: &str, index: usize) -> Option<f64> {
    let v: &[f64] = match field {
        "q" => &c.q,
        "dq" => &c.dq,
        "gripper_width" => core::slice::from_ref(&c.gripper_width),
        "gripper_speed" => core::slice::from_ref(&c.gripper_speed),
        _ => return None,
    };
    v.get(index).copied()
}

/// The spec, written out: should `s` be accepted against `b`?
pub fn state_should_pass(s: &RobotState, b: &JointBounds) -> bool {
    if s.abi_version != ABI_VERSION || b.n_joints > MAX_JOINTS || s.n_joints as usize != b.n_joints
    {
        return false;
    }
    let n = b.n_joints;
    let all_finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    let finite = all_finite(&s.q[..n])
        && all_finite(&s.dq[..n])
        && all_finite(&s.tau[..n])
        && s.gripper_width.is_finite()
        && s.gripper_force.is_finite()
        && all_finite(&s.ee_xy)
        && (s.object_valid == 0 || all_finite(&s.object_pose));
    finite
        && (0..n).all(|i| {
            s.q[i] >= b.q_min[i] - STATE_POSITION_SLACK
                && s.q[i] <= b.q_max[i] + STATE_POSITION_SLACK
                && s.dq[i].abs() <= b.dq_max[i]
        })
}

/// The spec for commands.
pub fn command_should_pass(c: &JointCommand, b: &JointBounds, gripper: (f64, f64)) -> bool {
    if c.abi_version != ABI_VERSION || b.n_joints > MAX_JOINTS || c.n_joints as usize != b.n_joints
    {
        return false;
    }
    let n = b.n_joints;
    let finite = c.q[..n].iter().chain(&c.dq[..n]).all(|x| x.is_finite())
        && c.gripper_width.is_finite()
        && c.gripper_speed.is_finite();
    let in_range = (0..n)
        .all(|i| c.q[i] >= b.q_min[i] && c.q[i] <= b.q_max[i] && c.dq[i].abs() <= b.dq_max[i]);
    let gripper_ok = c.mode_flags & mode::GRIPPER == 0
        || (c.gripper_width >= gripper.0
            && c.gripper_width <= gripper.1
            && (0.0..=1.0).contains(&c.gripper_speed));
    finite && in_range && gripper_ok
}

/// The value at `(field, index)` of the message being checked.
type FieldLookup<'a> = &'a dyn Fn(&str, usize) -> Option<f64>;
/// The `min..=max` rule of `(field, index)`, if it has one.
type RangeRule<'a> = &'a dyn Fn(&str, usize) -> Option<(f64, f64)>;

/// An error must describe the message truthfully: the header values it
/// quotes are the message's, the field it names exists and holds a value
/// that really breaks the rule, and its text names the field.
fn check_error(
    e: &WireError,
    abi: u32,
    n_joints: u32,
    b: &JointBounds,
    lookup: FieldLookup,
    expected_range: RangeRule,
) -> Result<(), String> {
    let text = e.to_string();
    match *e {
        WireError::AbiVersion { got, expected } => {
            if got != abi || expected != ABI_VERSION || got == expected {
                return Err(format!("{e:?}: message has abi_version {abi}"));
            }
            if !text.contains("abi_version") {
                return Err(format!("{text:?} does not name abi_version"));
            }
        }
        WireError::JointCount { got, expected } => {
            if got != n_joints || expected as usize != b.n_joints {
                return Err(format!(
                    "{e:?}: message has n_joints {n_joints}, bounds {}",
                    b.n_joints
                ));
            }
            if !text.contains("n_joints") {
                return Err(format!("{text:?} does not name n_joints"));
            }
        }
        WireError::NonFinite { field, index } => {
            let v = lookup(field, index as usize)
                .ok_or_else(|| format!("{e:?} names no field of the message"))?;
            if v.is_finite() {
                return Err(format!("{e:?}, but {field}[{index}] = {v} is finite"));
            }
            if !text.contains(field) {
                return Err(format!("{text:?} does not name {field}"));
            }
        }
        WireError::OutOfRange {
            field,
            index,
            value,
            min,
            max,
        } => {
            let v = lookup(field, index as usize)
                .ok_or_else(|| format!("{e:?} names no field of the message"))?;
            if v.to_bits() != value.to_bits() {
                return Err(format!("{e:?} quotes {value}, the field holds {v}"));
            }
            if (min..=max).contains(&value) {
                return Err(format!("{e:?}, but {value} is inside {min}..={max}"));
            }
            let (lo, hi) = expected_range(field, index as usize)
                .ok_or_else(|| format!("{e:?}: {field} has no range rule"))?;
            if lo.to_bits() != min.to_bits() || hi.to_bits() != max.to_bits() {
                return Err(format!(
                    "{e:?} quotes {min}..={max}, the rule is {lo}..={hi}"
                ));
            }
            if !text.contains(field) {
                return Err(format!("{text:?} does not name {field}"));
            }
        }
        WireError::SequenceRegressed { .. } => {
            return Err(format!("{e:?} from a check that never sees sequences"));
        }
    }
    Ok(())
}

/// `validate_state` agrees with the spec, and its error (if any) is truthful.
pub fn check_state(s: &RobotState, b: &JointBounds) -> Result<(), String> {
    let verdict = validate_state(s, b);
    let expected = state_should_pass(s, b);
    match verdict {
        Ok(()) if expected => Ok(()),
        Ok(()) => Err(format!("accepted a state the spec rejects: {s:?}")),
        Err(e) if !expected => {
            let lookup = |f: &str, i: usize| state_field(s, f, i);
            let range = |f: &str, i: usize| match f {
                "q" => Some((
                    b.q_min[i] - STATE_POSITION_SLACK,
                    b.q_max[i] + STATE_POSITION_SLACK,
                )),
                "dq" => Some((-b.dq_max[i], b.dq_max[i])),
                _ => None,
            };
            check_error(&e, s.abi_version, s.n_joints, b, &lookup, &range)
        }
        Err(e) => Err(format!("rejected ({e}) a state the spec accepts: {s:?}")),
    }
}

/// `validate_command` agrees with the spec, and its error is truthful.
pub fn check_command(c: &JointCommand, b: &JointBounds, gripper: (f64, f64)) -> Result<(), String> {
    let verdict = validate_command(c, b, gripper);
    let expected = command_should_pass(c, b, gripper);
    match verdict {
        Ok(()) if expected => Ok(()),
        Ok(()) => Err(format!("accepted a command the spec rejects: {c:?}")),
        Err(e) if !expected => {
            let lookup = |f: &str, i: usize| command_field(c, f, i);
            let range = |f: &str, i: usize| match f {
                "q" => Some((b.q_min[i], b.q_max[i])),
                "dq" => Some((-b.dq_max[i], b.dq_max[i])),
                "gripper_width" => Some(gripper),
                "gripper_speed" => Some((0.0, 1.0)),
                _ => None,
            };
            check_error(&e, c.abi_version, c.n_joints, b, &lookup, &range)
        }
        Err(e) => Err(format!("rejected ({e}) a command the spec accepts: {c:?}")),
    }
}

/// `FixedText::as_str` on arbitrary bytes (a foreign client's text field):
/// the longest valid UTF-8 prefix before the first NUL, never a panic.
pub fn check_text<const N: usize>(bytes: [u8; N]) -> Result<(), String> {
    // SAFETY: FixedText<N> is #[repr(C)] around exactly `[u8; N]`, and every
    // byte pattern is a valid value of it (that is what a foreign client can
    // put in shared memory).
    let text: FixedText<N> = unsafe { core::mem::transmute_copy(&bytes) };
    let s = text.as_str();
    let until_nul = &bytes[..bytes.iter().position(|&b| b == 0).unwrap_or(N)];
    let longest = match core::str::from_utf8(until_nul) {
        Ok(all) => all.len(),
        Err(e) => e.valid_up_to(),
    };
    if s.as_bytes() != &until_nul[..longest] {
        return Err(format!(
            "as_str() = {s:?} from {bytes:?}, expected the first {longest} bytes"
        ));
    }
    Ok(())
}
