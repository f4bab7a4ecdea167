use super::{ABI_VERSION, FixedText};
use iceoryx2::prelude::ZeroCopySend;

/// What a [`SimRequest`] asks the simulator to do.
pub mod sim_op {
    /// Start a new episode. With `use_pose = 1` the object starts at `pose`
    /// and the pusher at `pusher_xy`; otherwise both are drawn from the
    /// task's reset distribution with `seed`.
    pub const RESET: u32 = 1;
    /// Report the current episode without changing anything.
    pub const QUERY: u32 = 2;
    /// Change fault injection (see [`super::SimRequest::fault`]).
    pub const INJECT_FAULT: u32 = 3;
    /// Error recovery on the emulated arm: clears a reflex or communication
    /// stop (libfranka's `automaticErrorRecovery`).
    pub const RECOVER: u32 = 4;
}

/// Fault injection kinds for [`sim_op::INJECT_FAULT`].
pub mod sim_fault {
    pub const NONE: u32 = 0;
    /// Do not publish the next `count` states.
    pub const DROP: u32 = 1;
    /// Keep publishing the same state (same seq) for `count` ticks.
    pub const FREEZE: u32 = 2;
    /// Delay each state by `count` µs for the next 1000 ticks.
    pub const DELAY: u32 = 3;
    /// Publish NaN joint positions for `count` ticks.
    pub const NAN: u32 = 4;
    /// Publish out-of-range joint positions for `count` ticks.
    pub const OUT_OF_RANGE: u32 = 5;
    /// Exit the process immediately (no clean-up), like a crash.
    pub const CRASH: u32 = 6;
    /// Publish states with a wrong `abi_version` for `count` ticks.
    pub const BAD_ABI: u32 = 7;
    /// Publish +Inf joint positions for `count` ticks.
    pub const INF: u32 = 8;
    /// Hold back the next `count` states (at most [`MAX_BURST`]), then
    /// publish them back to back in one tick, as a driver flushing a backlog.
    pub const BURST: u32 = 9;
    /// After [`REPLAY_WARMUP`] normal ticks, re-publish the state of the
    /// tick the fault began at (an older sequence number) for `count` ticks,
    /// as a delayed duplicate would arrive.
    pub const REPLAY: u32 = 10;
    /// The largest kind; kinds above it are refused.
    pub const LAST: u32 = REPLAY;

    /// The longest [`BURST`] the simulator holds back.
    pub const MAX_BURST: u64 = 256;
    /// Normal ticks between capturing the state a [`REPLAY`] re-publishes
    /// and the first replay, so a reader has seen newer states by then.
    pub const REPLAY_WARMUP: u64 = 20;
}

/// tests/evaluation → simulator, on `ndap/<instance>/sim` (request-response).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("ndap::SimRequest")]
#[repr(C)]
pub struct SimRequest {
    pub abi_version: u32,
    /// See [`sim_op`].
    pub op: u32,
    pub seq: u64,
    pub stamp_ns: u64,
    pub seed: u64,
    /// Object pose x m, y m, θ rad (RESET with `use_pose = 1`).
    pub pose: [f64; 3],
    /// Pusher start, table frame, m (RESET with `use_pose = 1`).
    pub pusher_xy: [f64; 2],
    pub use_pose: u32,
    /// See [`sim_fault`].
    pub fault: u32,
    pub fault_count: u64,
}

impl SimRequest {
    pub fn new(op: u32) -> Self {
        Self {
            abi_version: ABI_VERSION,
            op,
            seq: 0,
            stamp_ns: super::monotonic_ns(),
            seed: 0,
            pose: [0.0; 3],
            pusher_xy: [0.0; 2],
            use_pose: 0,
            fault: 0,
            fault_count: 0,
        }
    }
}

/// simulator → tests/evaluation.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("ndap::SimResponse")]
#[repr(C)]
pub struct SimResponse {
    pub abi_version: u32,
    /// 0 = ok, otherwise a [`super::control_result`] code.
    pub result: u32,
    pub seq: u64,
    pub stamp_ns: u64,
    /// Simulator tick count since start.
    pub tick: u64,
    pub sim_time_ns: u64,
    pub object_pose: [f64; 3],
    pub coverage: f64,
    /// Highest coverage reached in this episode.
    pub max_coverage: f64,
    pub episode: u32,
    /// 1 once the episode reached the success coverage.
    pub success: u32,
    pub message: FixedText<64>,
}

impl SimResponse {
    pub fn empty(seq: u64) -> Self {
        Self {
            abi_version: ABI_VERSION,
            result: 0,
            seq,
            stamp_ns: super::monotonic_ns(),
            tick: 0,
            sim_time_ns: 0,
            object_pose: [0.0; 3],
            coverage: 0.0,
            max_coverage: 0.0,
            episode: 0,
            success: 0,
            message: FixedText::EMPTY,
        }
    }
}
