//! ndap real-time core: everything on the real-time path that is not a neural
//! network.
//!
//! - [`wire`]: the `#[repr(C)]` messages exchanged over iceoryx2 and their validation.
//! - [`plan`]: the planner contract (task state, action chunk, their sizes).
//! - [`task`]: task geometry (the Push-T block, keypoints, exact coverage).
//! - [`kinematics`]: forward/inverse kinematics for the robot profiles.
//! - [`smoothing`]: allocation-free jerk-limited smoothing over ruckig's C++ core.
//! - [`recorder`]: the flight recorder's ring and its dump file.
//! - [`alloc_count`]: a counting allocator that tests use to prove zero allocations.

pub mod alloc_count;
pub mod clock;
pub mod codec;
pub mod ipc;
pub mod kinematics;
pub mod limits;
pub mod plan;
pub mod profile;
pub mod recorder;
pub mod rt_alloc;
pub mod signals;
pub mod smoothing;
pub mod stats;
pub mod supervisor;
pub mod task;
pub mod wire;
