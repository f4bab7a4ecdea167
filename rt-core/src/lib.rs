//! ndap real-time core: everything on the real-time path that is not a neural
//! network.
//!
//! - [`wire`]: the `#[repr(C)]` messages exchanged over iceoryx2 and their validation.
//! - [`ipc`]: the canonical iceoryx2 service settings every process opens
//!   its ports with, and the newest-sample reader.
//! - [`rpc`]: numbered request-response calls; the simulator's client
//!   (offline tools and tests, not the real-time path).
//! - [`plan`]: the planner contract (task state, action chunk, their sizes).
//! - [`supervisor`]: the daemon's state machine, a pure function of the
//!   cycle's facts and the operator's requests.
//! - [`clock`]: periodic wake-ups on absolute CLOCK_MONOTONIC deadlines.
//! - [`stats`]: fixed-bucket latency histograms, percentiles without allocation.
//! - [`task`]: task geometry (the Push-T block, keypoints, exact coverage).
//! - [`kinematics`]: forward/inverse kinematics for the robot profiles.
//! - [`profile`]: a config's `[robot]` section as the kinematics and limits
//!   both the daemon and the simulator use.
//! - [`smoothing`]: allocation-free jerk-limited smoothing over ruckig's C++ core.
//! - [`limits`]: the command limiter and the joint smoother, between IK and
//!   publication.
//! - [`recorder`]: the flight recorder's ring and its dump file.
//! - [`codec`]: the little-endian field encoding of the dump file and the
//!   controller checkpoints.
//! - [`signals`]: process signals as flags a loop polls.
//! - [`rt_alloc`]: the global allocator of processes with a real-time thread.
//! - [`heap`]: the real-time malloc recipe (no mmap, no trim, a touched reserve).
//! - [`cpus`]: CPU placement of the calling thread (pinning, the online CPUs).
//! - [`alloc_count`]: a counting allocator that tests use to prove zero allocations.

pub mod alloc_count;
pub mod clock;
pub mod codec;
pub mod cpus;
pub mod heap;
pub mod ipc;
pub mod kinematics;
pub mod limits;
pub mod plan;
pub mod profile;
pub mod recorder;
pub mod rpc;
pub mod rt_alloc;
pub mod signals;
pub mod smoothing;
pub mod stats;
pub mod supervisor;
pub mod task;
pub mod wire;
