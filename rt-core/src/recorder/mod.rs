//! Flight recorder: a preallocated ring of the last N servo cycles, and the
//! dump file it is written to (format: docs/flight-recorder.md).
//!
//! - [`Ring`]: single writer (the servo thread), any number of readers (the
//!   dumper, off the real-time path). Every slot carries its own sequence
//!   word, so the writer never waits and a reader detects a slot that was
//!   overwritten (or half-written) while it copied it, and drops it.
//! - [`CycleRecord`]: everything one controller cycle depended on (the
//!   received state, operator requests, the planner's chunk, source changes,
//!   the exit request) and what it produced (command, supervisor state),
//!   plus its timings.
//! - [`write_dump`] / [`read_dump`]: a header (magic, version, profile,
//!   rate, the config text and its hash) and fixed-size little-endian
//!   records, encoded field by field (no in-memory layout, no padding),
//!   then the controller [`Checkpoint`]s that fall inside the window.
//! - [`Checkpoint`]: the controller's whole state before a cycle, as
//!   opaque bytes (the controller defines their content), written into a
//!   second, smaller ring every [`FlightRecorder::checkpoint_every`]
//!   cycles, so that a window that starts mid-run can still be replayed
//!   from its first checkpoint on.
//!
//! The ring, the checkpoint ring and their single writer are in
//! `recorder/ring.rs` (real-time side); the dump file's codec is in
//! `recorder/dump.rs` (off the real-time path). The record types both
//! share are here.

use crate::plan::MAX_CHUNK;
use crate::wire::{JointCommand, RobotState};

mod dump;
mod ring;

pub use dump::*;
pub use ring::*;

/// Operator requests kept per cycle (between two cycles; more are counted
/// in `requests_dropped`, and such a record cannot be replayed).
pub const MAX_REQUESTS: usize = 4;

/// Bits of [`CycleRecord::flags`].
pub mod flags {
    /// `state` holds a state that arrived for this cycle (else none came).
    pub const STATE_RECEIVED: u32 = 1 << 0;
    /// A new publisher appeared on the state service before this cycle.
    pub const SOURCE_CHANGED: u32 = 1 << 1;
    /// The exit request (SIGTERM) was handed to the controller.
    pub const EXIT_REQUESTED: u32 = 1 << 2;
    /// A planner chunk was offered (`chunk_*`, result in `chunk_result`).
    pub const CHUNK_OFFERED: u32 = 1 << 3;
    /// The cycle produced a command (`command` is valid).
    pub const COMMAND: u32 = 1 << 4;
    /// The caller handed inputs over in another order than the canonical
    /// one (requests, source change, exit, chunk): replay would apply them
    /// in the canonical order, so it refuses such a record.
    pub const ORDER_VIOLATED: u32 = 1 << 5;
}

/// Result codes of a recorded request or chunk.
///
/// A request's `result` is [`OK`] or the code of the
/// [`Refusal`](crate::supervisor::Refusal) that refused it (1..=13;
/// [`request_result`], [`request_outcome`]). Files before version 4 kept
/// only "refused" (1): they are read as [`REFUSED_UNRECORDED`].
pub mod outcome {
    use crate::supervisor::Refusal;

    pub const OK: u32 = 0;
    /// Request refused, the reason not recorded (a version 1 to 3 file).
    pub const REFUSED_UNRECORDED: u32 = u32::MAX;
    /// Chunk refused: not in RUN.
    pub const CHUNK_NOT_RUNNING: u32 = 2;
    /// Chunk refused: empty, too long, not finite or off the table.
    pub const CHUNK_INVALID: u32 = 3;

    /// A request's recorded result.
    pub fn request_result(result: Result<(), Refusal>) -> u32 {
        result.map_or_else(Refusal::code, |()| OK)
    }

    /// What a request's recorded `result` says.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum RequestOutcome {
        Accepted,
        Refused(Refusal),
        /// Refused; the file's version did not record why.
        RefusedUnrecorded,
    }

    /// The outcome a recorded request `result` stands for (None: no
    /// outcome has that code).
    pub fn request_outcome(result: u32) -> Option<RequestOutcome> {
        match result {
            OK => Some(RequestOutcome::Accepted),
            REFUSED_UNRECORDED => Some(RequestOutcome::RefusedUnrecorded),
            code => Refusal::from_code(code).map(RequestOutcome::Refused),
        }
    }
}

/// One operator request, as `control_op` code (GOTO=3, HOLD=4, START=5,
/// STOP=6, RESET=7) with its GOTO target, and its outcome.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RecordedRequest {
    pub op: u32,
    /// See [`outcome`]: 0 accepted, else the refusal's code.
    pub result: u32,
    pub x: f64,
    pub y: f64,
}

/// One servo cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleRecord {
    /// The controller's cycle index (0 = the first cycle after start-up).
    pub cycle: u64,
    /// CLOCK_MONOTONIC at wake-up, the wake-up latency, and the compute time
    /// of the previous cycle, ns (diagnostic: the controller reads no clock).
    pub wake_ns: u64,
    pub latency_ns: u64,
    pub prev_compute_ns: u64,
    /// See [`flags`].
    pub flags: u32,
    /// Supervisor state code after the cycle.
    pub supervisor_state: u32,
    pub n_requests: u32,
    pub requests_dropped: u32,
    /// See [`outcome`]; valid with [`flags::CHUNK_OFFERED`].
    pub chunk_result: u32,
    pub chunk_len: u32,
    /// Requests applied since the previous cycle, oldest first.
    pub requests: [RecordedRequest; MAX_REQUESTS],
    pub chunk_targets_m: [[f64; 2]; MAX_CHUNK],
    pub state: RobotState,
    pub command: JointCommand,
    /// Control periods since the previous cycle (1 on time; more when the
    /// loop woke late or overran): the controller advanced its trajectory,
    /// chunk schedule and command numbering by this much. Version 1 and 2
    /// files, whose controllers always advanced by one, read as 1.
    pub periods: u32,
    /// With [`flags::CHUNK_OFFERED`]: how many control periods before this
    /// cycle the planner read the state the chunk was planned from (its
    /// step 0 is due at that state's period; 0 when the planner stepped in
    /// the cycle before, as in lockstep). Files before version 5 read 0.
    pub chunk_age: u32,
}

impl CycleRecord {
    pub const fn zeroed() -> Self {
        Self {
            cycle: 0,
            wake_ns: 0,
            latency_ns: 0,
            prev_compute_ns: 0,
            flags: 0,
            supervisor_state: 0,
            n_requests: 0,
            requests_dropped: 0,
            chunk_result: 0,
            chunk_len: 0,
            requests: [RecordedRequest {
                op: 0,
                result: 0,
                x: 0.0,
                y: 0.0,
            }; MAX_REQUESTS],
            chunk_targets_m: [[0.0; 2]; MAX_CHUNK],
            state: RobotState::zeroed(),
            command: JointCommand::zeroed(),
            periods: 1,
            chunk_age: 0,
        }
    }

    pub fn has(&self, flag: u32) -> bool {
        self.flags & flag != 0
    }
}

impl Default for CycleRecord {
    fn default() -> Self {
        Self::zeroed()
    }
}

/// Bytes a controller checkpoint may take. Its content is the
/// controller's business (daemon/src/controller/checkpoint.rs, documented in
/// docs/flight-recorder.md); the recorder only stores and files it.
pub const CHECKPOINT_BYTES: usize = 4096;

/// The controller's state just before cycle `cycle` (after cycle
/// `cycle - 1` closed its record, before any input of `cycle`), encoded.
#[derive(Clone, Copy, PartialEq)]
pub struct Checkpoint {
    pub cycle: u64,
    /// Bytes of `bytes` in use.
    pub len: u32,
    pub bytes: [u8; CHECKPOINT_BYTES],
}

impl Checkpoint {
    pub const fn zeroed() -> Self {
        Self {
            cycle: 0,
            len: 0,
            bytes: [0; CHECKPOINT_BYTES],
        }
    }

    /// The encoded state.
    pub fn payload(&self) -> &[u8] {
        &self.bytes[..(self.len as usize).min(CHECKPOINT_BYTES)]
    }
}

impl std::fmt::Debug for Checkpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Checkpoint")
            .field("cycle", &self.cycle)
            .field("len", &self.len)
            .field("hash", &format_args!("{:016x}", bytes_hash(self.payload())))
            .finish()
    }
}

/// 64-bit FNV-1a (not a cryptographic hash): catches a corrupted
/// checkpoint before replay would start from it.
pub fn bytes_hash(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

#[cfg(test)]
mod testing {
    //! Records and checkpoints for the ring's and the codec's tests.
    use super::*;

    pub fn record(cycle: u64) -> CycleRecord {
        let mut r = CycleRecord::zeroed();
        r.cycle = cycle;
        r.flags = flags::STATE_RECEIVED | flags::COMMAND;
        r.state.seq = cycle + 10;
        r.state.q = [cycle as f64 * 0.001; 7];
        r.state.q[3] = -0.0;
        r.state.dq[1] = f64::from_bits(0x7ff8_0000_dead_beef); // a NaN payload
        r.command.seq = cycle;
        r.command.q = [1.0 / (cycle as f64 + 3.0); 7];
        r.requests[0] = RecordedRequest {
            op: 3,
            result: 1,
            x: 0.25,
            y: 0.125,
        };
        r.n_requests = 1;
        r.chunk_targets_m[15] = [0.5, 0.1];
        r.periods = 1 + (cycle % 3) as u32;
        r.chunk_age = (cycle % 41) as u32;
        r
    }

    pub fn checkpoint(cycle: u64, len: u32) -> Checkpoint {
        let mut c = Checkpoint::zeroed();
        c.cycle = cycle;
        c.len = len;
        for (i, b) in c.bytes[..len as usize].iter_mut().enumerate() {
            *b = (i as u64 * 31 + cycle) as u8;
        }
        c
    }
}
