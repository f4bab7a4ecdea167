use super::{FixedText, WIRE_ERROR_KINDS};
use iceoryx2::prelude::ZeroCopySend;

/// Version of the control messages ([`ControlRequest`], [`ControlResponse`]
/// and the [`StatusSnapshot`] inside it), carried in their `abi_version`.
/// Separate from [`super::ABI_VERSION`], which the robot and simulator
/// streams carry: a change between ndapctl and ndapd does not make every
/// robot driver change too. Version 2 adds the refusal code, the
/// rejected states by reason, the servo thread's allocation and page-fault
/// counters and the statistics window; version 3 the planner's CPU time
/// per step; version 4 the servo thread's work after the publish and the
/// ruckig recalculation and staging counters (docs/wire.md).
pub const CONTROL_ABI_VERSION: u32 = 4;

/// What a [`ControlRequest`] asks the daemon to do.
pub mod control_op {
    pub const STATUS: u32 = 1;
    pub const STATS: u32 = 2;
    /// Move the pusher to (`x`, `y`) in the table frame, m.
    pub const GOTO: u32 = 3;
    pub const HOLD: u32 = 4;
    /// Run the policy on task `text`.
    pub const START: u32 = 5;
    pub const STOP: u32 = 6;
    /// Leave FAULT for IDLE once the state stream is healthy.
    pub const RESET: u32 = 7;
    /// Write the flight recorder to a file.
    pub const DUMP: u32 = 8;
    /// Start the timing statistics over (`ndapctl stats --reset`); the
    /// reply carries the status of the window that ended.
    pub const RESET_STATS: u32 = 9;
}

/// Result codes of a [`ControlResponse`].
pub mod control_result {
    pub const OK: u32 = 0;
    /// The request was well formed but not allowed now (e.g. GOTO in FAULT).
    pub const REFUSED: u32 = 1;
    /// A field was invalid; `message` names it.
    pub const INVALID_ARGUMENT: u32 = 2;
    /// The ABI version or operation is unknown.
    pub const UNSUPPORTED: u32 = 3;
}

/// ndapctl → daemon, on `ndap/<instance>/control` (request-response).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("ndap::ControlRequest")]
#[repr(C)]
pub struct ControlRequest {
    pub abi_version: u32,
    /// See [`control_op`].
    pub op: u32,
    pub seq: u64,
    pub stamp_ns: u64,
    /// GOTO target in the table frame, m.
    pub x: f64,
    pub y: f64,
    /// START: task or method name.
    pub text: FixedText<32>,
}

impl ControlRequest {
    pub fn new(op: u32) -> Self {
        Self {
            abi_version: CONTROL_ABI_VERSION,
            op,
            seq: 0,
            stamp_ns: super::monotonic_ns(),
            x: 0.0,
            y: 0.0,
            text: FixedText::EMPTY,
        }
    }
}

/// Percentiles of one fixed-bucket histogram, ns.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
pub struct LatencySummary {
    pub count: u64,
    pub p50_ns: u64,
    pub p99_ns: u64,
    pub p999_ns: u64,
    pub max_ns: u64,
}

/// The daemon's state at a glance: what `ndapctl status` prints.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
pub struct StatusSnapshot {
    /// Supervisor state code (INIT, IDLE, GOTO, HOLD, RUN, BRAKING, FAULT).
    pub supervisor_state: u32,
    /// Active planner mode code.
    pub mode: u32,
    pub uptime_ns: u64,
    pub cycles: u64,
    /// Cycles per second over the last reporting window.
    pub achieved_rate_hz: f64,
    pub configured_rate_hz: f64,
    pub wakeup_latency: LatencySummary,
    pub cycle_time: LatencySummary,
    pub planner_latency: LatencySummary,
    /// Overrun events, and the cycles they skipped.
    pub overruns: u64,
    pub missed_cycles: u64,
    pub rejected_states: u64,
    pub stale_events: u64,
    /// Age of the newest accepted state at snapshot time, ns (u64::MAX: none yet).
    pub state_age_ns: u64,
    pub commands_published: u64,
    pub last_fault: u32,
    pub robot_fault_code: u32,
    /// Pusher position and the current target, table frame, m.
    pub ee_xy: [f64; 2],
    pub target_xy: [f64; 2],
    pub mode_switches: u64,
    /// NDAP: MPPI → policy hand-offs, and policy → MPPI fallbacks (the
    /// block left the demonstrations' state tube), since start-up.
    pub handoffs: u64,
    pub fallbacks: u64,
    pub last_fault_reason: FixedText<64>,
    /// Why RUN's pusher is not moving right now, as [`run_blocker`] bits
    /// (0: nothing is missing). Set outside RUN too, so `start` can be
    /// judged before it is asked.
    pub run_blockers: u32,
    /// `object_valid` of the newest accepted state (0 before the first).
    pub object_valid: u32,
    /// `episode` of the newest accepted state.
    pub episode: u32,
    pub reserved: u32,
    /// Accepted states with `object_valid = 0`.
    pub object_invalid_states: u64,
    /// Changes of the robot's `episode` seen (each resynchronised the
    /// trajectory to the measured joints).
    pub episode_changes: u64,
    /// `rejected_states` by reason: index `code - 1` of
    /// [`super::WireError::code`] (names in [`super::WIRE_ERROR_NAMES`]).
    pub rejected_by_reason: [u64; WIRE_ERROR_KINDS],
    /// The servo thread's allocations since its loop started: from the
    /// system allocator (the real-time rule says 0), and from the
    /// real-time pool (`ndap_rt::rt_alloc`; iceoryx2's one cell per
    /// published command). 0 where the process does not install the
    /// counting allocator.
    pub servo_system_allocations: u64,
    pub servo_pool_allocations: u64,
    /// The servo thread's minor and major page faults since its loop
    /// started (u64::MAX: not known, e.g. no servo thread yet).
    pub servo_minor_faults: u64,
    pub servo_major_faults: u64,
    /// Times the timing statistics were started over (`RESET_STATS`), and
    /// how long the current window is, ns (the uptime until a reset).
    pub stats_resets: u64,
    pub stats_window_ns: u64,
    /// The planner thread's own CPU time per step
    /// (`CLOCK_THREAD_CPUTIME_ID`), beside `planner_latency`'s wall time
    /// of the same steps: where the two differ, the planner was waiting
    /// for the CPU, not working.
    pub planner_cpu_time: LatencySummary,
    /// The servo thread's work after each cycle's compute time (command
    /// published, requests applied): the status hand-off and the staging
    /// of the next cycle's ruckig trajectory (`loop.stage_trajectories`).
    pub after_publish_time: LatencySummary,
    /// ruckig calls that computed a new trajectory since start-up, in a
    /// cycle or staged after one.
    pub ruckig_recalculations: u64,
    /// Trajectories computed ahead after a cycle's publish, of which used
    /// by the next cycle (hits) and thrown away (misses), since start-up.
    pub staged_trajectories: u64,
    pub staged_hits: u64,
    pub staged_misses: u64,
}

/// Bits of [`StatusSnapshot::run_blockers`]: a precondition of RUN that the
/// robot's state stream or the planner does not meet right now.
pub mod run_blocker {
    /// The newest accepted state has `object_valid = 0`: the planner gets
    /// no task state, so it does not run, and RUN holds still.
    pub const NO_OBJECT_POSE: u32 = 1 << 0;
    /// In RUN, and the planner has not delivered a chunk for this RUN yet
    /// (its first replan is still running, or every step failed).
    pub const NO_CHUNK: u32 = 1 << 1;
    /// No state has been accepted yet (the robot driver is silent, or every
    /// state was rejected).
    pub const NO_STATE: u32 = 1 << 2;

    /// One line per set bit, for `ndapctl status` and refusals.
    pub fn describe(bits: u32) -> impl Iterator<Item = &'static str> {
        [
            (
                NO_STATE,
                "no robot state accepted yet (see `rejected states`)",
            ),
            (
                NO_OBJECT_POSE,
                "no valid object pose (RobotState.object_valid = 0): the planner does not run",
            ),
            (
                NO_CHUNK,
                "no action chunk from the planner yet for this RUN",
            ),
        ]
        .into_iter()
        .filter(move |(bit, _)| bits & bit != 0)
        .map(|(_, text)| text)
    }
}

/// daemon → ndapctl.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("ndap::ControlResponse")]
#[repr(C)]
pub struct ControlResponse {
    pub abi_version: u32,
    /// See [`control_result`].
    pub result: u32,
    /// `seq` of the request this answers.
    pub seq: u64,
    pub stamp_ns: u64,
    pub status: StatusSnapshot,
    /// Human-readable detail: what was refused and why.
    pub message: FixedText<128>,
    /// With `result` = REFUSED by the controller: the refusal's code
    /// (`ndap_rt::supervisor::Refusal::code`, 1..=13); 0 otherwise (also
    /// for a refusal of the daemon's own, e.g. a full request queue).
    pub refusal: u32,
    pub reserved: u32,
}

impl ControlResponse {
    pub fn new(seq: u64, result: u32, message: &str, status: StatusSnapshot) -> Self {
        Self {
            abi_version: CONTROL_ABI_VERSION,
            result,
            seq,
            stamp_ns: super::monotonic_ns(),
            status,
            message: FixedText::new(message),
            refusal: 0,
            reserved: 0,
        }
    }
}
