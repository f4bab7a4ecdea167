use super::{ABI_VERSION, MAX_JOINTS};
use iceoryx2::prelude::ZeroCopySend;

/// Bits of [`RobotState::status_flags`].
pub mod status {
    /// The arm is stopped by a reflex (see `fault_code`); it ignores commands
    /// until the simulator is reset (a real arm: until error recovery).
    pub const REFLEX_STOP: u32 = 1 << 0;
    /// The arm stopped because too many consecutive commands were missed.
    pub const COMMUNICATION_STOP: u32 = 1 << 1;
    /// The last command was applied this tick (not extrapolated).
    pub const COMMAND_APPLIED: u32 = 1 << 2;
    /// The current episode reached the success coverage.
    pub const SUCCESS: u32 = 1 << 3;
    /// The current episode is over (success or time-out).
    pub const EPISODE_DONE: u32 = 1 << 4;
    /// The sender is a simulator (sim_time_ns, coverage and episode are meaningful).
    pub const SIMULATED: u32 = 1 << 5;
    /// The gripper is present (`gripper_*` fields are meaningful).
    pub const HAS_GRIPPER: u32 = 1 << 6;
}

/// Reason codes in [`RobotState::fault_code`] (0 = none). Modelled on the
/// Franka reflexes, so a driver for a real arm can map its errors onto them.
pub mod fault {
    pub const NONE: u32 = 0;
    pub const JOINT_POSITION_LIMIT: u32 = 1;
    pub const JOINT_VELOCITY_LIMIT: u32 = 2;
    pub const JOINT_ACCELERATION_LIMIT: u32 = 3;
    pub const JOINT_JERK_LIMIT: u32 = 4;
    /// `missed_command_limit` consecutive commands did not arrive.
    pub const COMMUNICATION_CONSTRAINTS: u32 = 5;
    pub const GRIPPER_LIMIT: u32 = 6;

    pub fn name(code: u32) -> &'static str {
        match code {
            NONE => "none",
            JOINT_POSITION_LIMIT => "joint_position_limit",
            JOINT_VELOCITY_LIMIT => "joint_velocity_limit",
            JOINT_ACCELERATION_LIMIT => "joint_acceleration_limit",
            JOINT_JERK_LIMIT => "joint_jerk_limit",
            COMMUNICATION_CONSTRAINTS => "communication_constraints_violation",
            GRIPPER_LIMIT => "gripper_limit",
            _ => "unknown",
        }
    }
}

/// The robot's (or simulator's) state, published every tick on
/// `ndap/<instance>/state`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("ndap::RobotState")]
#[repr(C)]
pub struct RobotState {
    pub abi_version: u32,
    /// Joints used in the arrays below (7 for panda7, 2 for gantry2).
    pub n_joints: u32,
    /// Increments by one per published state.
    pub seq: u64,
    /// Sender's CLOCK_MONOTONIC at publication, ns.
    pub stamp_ns: u64,
    /// Simulated time since the episode's reset, ns (0 on a real robot).
    pub sim_time_ns: u64,
    /// Joint positions: rad (revolute) or m (prismatic).
    pub q: [f64; MAX_JOINTS],
    /// Joint velocities: rad/s or m/s.
    pub dq: [f64; MAX_JOINTS],
    /// Joint efforts: N·m or N.
    pub tau: [f64; MAX_JOINTS],
    /// Gripper opening, m (0..0.08 for panda7).
    pub gripper_width: f64,
    /// Gripper grasp force, N.
    pub gripper_force: f64,
    /// Pusher (end effector) position in the table frame, m.
    pub ee_xy: [f64; 2],
    /// Object pose in the table frame: x m, y m, θ rad.
    pub object_pose: [f64; 3],
    /// Goal coverage of the current episode, 0..1 (simulator only).
    pub coverage: f64,
    /// Sequence number of the last command applied, so a client can measure
    /// the state → command round trip.
    pub last_command_seq: u64,
    /// Commands rejected by validation since start (NaN, range, ABI, sequence).
    pub rejected_commands: u32,
    /// Consecutive ticks without a new command, right now.
    pub missed_commands: u32,
    /// Ticks without a new command since start.
    pub total_missed_commands: u32,
    /// 1 when `object_pose` is a valid measurement.
    pub object_valid: u32,
    /// See [`status`].
    pub status_flags: u32,
    /// See [`fault`].
    pub fault_code: u32,
    /// Episode counter (increments on each simulator reset).
    pub episode: u32,
    pub reserved: u32,
}

impl RobotState {
    pub const fn zeroed() -> Self {
        Self {
            abi_version: ABI_VERSION,
            n_joints: 0,
            seq: 0,
            stamp_ns: 0,
            sim_time_ns: 0,
            q: [0.0; MAX_JOINTS],
            dq: [0.0; MAX_JOINTS],
            tau: [0.0; MAX_JOINTS],
            gripper_width: 0.0,
            gripper_force: 0.0,
            ee_xy: [0.0; 2],
            object_pose: [0.0; 3],
            coverage: 0.0,
            last_command_seq: 0,
            rejected_commands: 0,
            missed_commands: 0,
            total_missed_commands: 0,
            object_valid: 0,
            status_flags: 0,
            fault_code: 0,
            episode: 0,
            reserved: 0,
        }
    }

    pub fn has(&self, flag: u32) -> bool {
        self.status_flags & flag != 0
    }
}

impl Default for RobotState {
    fn default() -> Self {
        Self::zeroed()
    }
}
