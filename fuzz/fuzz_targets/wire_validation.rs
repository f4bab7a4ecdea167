//! Wire validation on raw bytes, as a foreign client could write them into
//! shared memory: every bit pattern of a RobotState / JointCommand /
//! ControlRequest text field.
//!
//! Properties (shared with the proptests, `rt-core/tests/support/wire_check.rs`):
//! validation never panics; it accepts exactly what the spec accepts (ABI,
//! joint count, finite values, joints in range); every rejection names a
//! real field and quotes its true value and rule; text fields read back as
//! their longest valid UTF-8 prefix.
//!
//! Input layout: one control byte (profile, velocity tolerance, and whether
//! to force a valid header so the fuzzer spends its time on the payload),
//! then the message bytes (zero-padded when short).

#![no_main]

use libfuzzer_sys::fuzz_target;
use ndap_config::RobotProfile;
use ndap_rt::profile::{hardware_limits, joint_bounds};
use ndap_rt::wire::{ABI_VERSION, JointCommand, RobotState};

#[path = "../../rt-core/tests/support/wire_check.rs"]
mod wire_check;

const GRIPPER: (f64, f64) = (0.0, 0.08);

/// A plain-old-data wire message from (zero-padded) bytes.
fn from_bytes<T: Copy>(bytes: &[u8]) -> T {
    let mut buf = vec![0u8; size_of::<T>()];
    let n = bytes.len().min(buf.len());
    buf[..n].copy_from_slice(&bytes[..n]);
    // SAFETY: only instantiated with RobotState and JointCommand: #[repr(C)]
    // structs of u32/u64/f64 with no implicit padding (tests/wire_layout.rs),
    // for which every bit pattern is a valid value; read_unaligned because
    // the buffer has byte alignment.
    unsafe { core::ptr::read_unaligned(buf.as_ptr().cast::<T>()) }
}

fuzz_target!(|data: &[u8]| {
    let Some((&control, payload)) = data.split_first() else {
        return;
    };
    let profile = if control & 1 == 0 {
        RobotProfile::Panda7
    } else {
        RobotProfile::Gantry2
    };
    // The config's safety.state_velocity_tolerance range, 1..=10.
    let tolerance = 1.0 + f64::from((control >> 4) & 0x0f) * 0.6;
    let bounds = joint_bounds(hardware_limits(profile), tolerance);
    let fix_header = control & 2 != 0;

    let mut state: RobotState = from_bytes(payload);
    let mut command: JointCommand = from_bytes(payload);
    if fix_header {
        state.abi_version = ABI_VERSION;
        state.n_joints = bounds.n_joints as u32;
        command.abi_version = ABI_VERSION;
        command.n_joints = bounds.n_joints as u32;
    }
    if let Err(why) = wire_check::check_state(&state, &bounds) {
        panic!("state: {why}");
    }
    if let Err(why) = wire_check::check_command(&command, &bounds, GRIPPER) {
        panic!("command: {why}");
    }
    let mut text = [0u8; 32];
    let n = payload.len().min(32);
    text[..n].copy_from_slice(&payload[..n]);
    if let Err(why) = wire_check::check_text(text) {
        panic!("text: {why}");
    }
});
