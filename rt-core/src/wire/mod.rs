//! The wire ABI: `#[repr(C)]` plain-old-data messages exchanged over iceoryx2
//! shared memory, and the validation both sides apply.
//!
//! Every message starts with the same header fields (`abi_version`, a
//! sequence number and a CLOCK_MONOTONIC timestamp) so that any client can
//! check compatibility and freshness before it trusts the payload. Layouts
//! are padded explicitly (no implicit padding), and `docs/wire.md` lists
//! every field with its offset; a test parses that document and compares it
//! with `core::mem::offset_of!`, so the two cannot drift apart.
//!
//! Units are SI: metres, radians, seconds (nanoseconds for timestamps),
//! newtons and newton-metres.

mod command;
mod control;
mod sim;
mod state;
mod text;
mod validate;

pub use command::*;
pub use control::*;
pub use sim::*;
pub use state::*;
pub use text::FixedText;
pub use validate::*;

/// Version of this ABI. Bumped on any layout or meaning change; receivers
/// reject messages that carry another version.
pub const ABI_VERSION: u32 = 1;

/// Joint arrays hold up to this many joints; `n_joints` says how many are used.
pub const MAX_JOINTS: usize = 7;

/// Leaf names of the services under `ndap/<instance>/`.
pub mod service {
    /// RobotState, robot or simulator → daemon (publish-subscribe).
    pub const STATE: &str = "state";
    /// JointCommand, daemon → robot or simulator (publish-subscribe, one publisher).
    pub const COMMAND: &str = "command";
    /// ControlRequest/ControlResponse, ndapctl ↔ daemon (request-response).
    pub const CONTROL: &str = "control";
    /// SimRequest/SimResponse, tests and evaluation ↔ simulator (request-response).
    pub const SIM: &str = "sim";
    /// Event service the simulator notifies after each published state, so
    /// a daemon with `loop.trigger = "state"` wakes without polling.
    pub const STATE_EVENT: &str = "state-event";
    /// Event service the daemon notifies after each published command, so a
    /// lockstep simulator waits for it without spinning.
    pub const COMMAND_EVENT: &str = "command-event";

    /// Full service name for `instance`, e.g. `ndap/default/state`.
    pub fn name(instance: &str, leaf: &str) -> String {
        format!("ndap/{instance}/{leaf}")
    }
}

/// Reads CLOCK_MONOTONIC in nanoseconds: the timestamp every message carries.
/// `clock_gettime` is a vDSO call: no syscall, no allocation.
pub fn monotonic_ns() -> u64 {
    clock_ns(libc::CLOCK_MONOTONIC)
}

/// CPU time the calling thread has run so far, ns
/// (`CLOCK_THREAD_CPUTIME_ID`: a system call, no allocation, no I/O).
/// Beside a wall-clock interval it tells working from waiting for the CPU.
pub fn thread_cpu_ns() -> u64 {
    clock_ns(libc::CLOCK_THREAD_CPUTIME_ID)
}

fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec.
    unsafe { libc::clock_gettime(clock, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}
