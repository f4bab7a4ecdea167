use super::{ABI_VERSION, MAX_JOINTS};
use iceoryx2::prelude::ZeroCopySend;

/// Bits of [`JointCommand::mode_flags`].
pub mod mode {
    /// `q` and `dq` hold a joint position set-point to follow.
    pub const POSITION: u32 = 1 << 0;
    /// `gripper_width` and `gripper_speed` hold a gripper target.
    pub const GRIPPER: u32 = 1 << 1;
    /// The daemon is braking (informational: the set-point is still a valid
    /// position command, decelerating within limits).
    pub const BRAKING: u32 = 1 << 2;
}

/// A joint-space command, published every servo cycle on
/// `ndap/<instance>/command` by the daemon (the only publisher).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("ndap::JointCommand")]
#[repr(C)]
pub struct JointCommand {
    pub abi_version: u32,
    pub n_joints: u32,
    /// Increments by one per published command.
    pub seq: u64,
    /// Sender's CLOCK_MONOTONIC at publication, ns.
    pub stamp_ns: u64,
    /// `seq` of the RobotState this command answers.
    pub state_seq: u64,
    /// Position set-point: rad or m.
    pub q: [f64; MAX_JOINTS],
    /// Velocity feed-forward of the set-point: rad/s or m/s.
    pub dq: [f64; MAX_JOINTS],
    /// Gripper target opening, m.
    pub gripper_width: f64,
    /// Gripper speed, m/s (> 0).
    pub gripper_speed: f64,
    /// See [`mode`].
    pub mode_flags: u32,
    pub reserved: u32,
}

impl JointCommand {
    pub const fn zeroed() -> Self {
        Self {
            abi_version: ABI_VERSION,
            n_joints: 0,
            seq: 0,
            stamp_ns: 0,
            state_seq: 0,
            q: [0.0; MAX_JOINTS],
            dq: [0.0; MAX_JOINTS],
            gripper_width: 0.0,
            gripper_speed: 0.0,
            mode_flags: 0,
            reserved: 0,
        }
    }
}

impl Default for JointCommand {
    fn default() -> Self {
        Self::zeroed()
    }
}
