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

use crate::codec::{Decoder, Sink};
use crate::wire::{JointCommand, MAX_JOINTS, RobotState};
use core::cell::UnsafeCell;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering, fence};

/// Operator requests kept per cycle (between two cycles; more are counted
/// in `requests_dropped`, and such a record cannot be replayed).
pub const MAX_REQUESTS: usize = 4;
/// Steps of a recorded action chunk (the planner's `MAX_CHUNK`).
pub const MAX_CHUNK_STEPS: usize = 16;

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
    pub chunk_targets_m: [[f64; 2]; MAX_CHUNK_STEPS],
    pub state: RobotState,
    pub command: JointCommand,
    /// Control periods since the previous cycle (1 on time; more when the
    /// loop woke late or overran): the controller advanced its trajectory,
    /// chunk schedule and command numbering by this much. Version 1 and 2
    /// files, whose controllers always advanced by one, read as 1.
    pub periods: u32,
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
            chunk_targets_m: [[0.0; 2]; MAX_CHUNK_STEPS],
            state: RobotState::zeroed(),
            command: JointCommand::zeroed(),
            periods: 1,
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

// ---------------------------------------------------------------------------
// The ring.

struct Slot<T> {
    /// `2·i + 1` while record `i` is being written, `2·i + 2` once it is.
    seq: AtomicU64,
    value: UnsafeCell<T>,
}

/// Single-writer ring of the last `capacity` values, all slots allocated
/// and written (so touched) at construction.
pub struct Ring<T: Copy> {
    slots: Box<[Slot<T>]>,
    /// Values written so far (the next value's index).
    written: AtomicU64,
}

// SAFETY: one writer by contract ([`RecordWriter`] enforces it for the
// flight recorder); readers copy a slot out and discard it unless its
// sequence word was the expected, even one before and after the copy.
unsafe impl<T: Copy + Send> Sync for Ring<T> {}

/// What a reader got: the contiguous newest window it could copy intact.
#[derive(Debug, Clone, PartialEq)]
pub struct Window<T> {
    pub values: Vec<T>,
    /// Index (in write order) of `values[0]`.
    pub first_index: u64,
    /// Values of the window the writer overwrote (or was writing) while
    /// they were copied: dropped from the front.
    pub dropped: u64,
}

impl<T: Copy> Ring<T> {
    /// A ring of `capacity` (at least 1) slots, each initialised to `fill`.
    pub fn new(capacity: usize, fill: T) -> Self {
        let slots: Vec<Slot<T>> = (0..capacity.max(1))
            .map(|_| Slot {
                seq: AtomicU64::new(0),
                value: UnsafeCell::new(fill),
            })
            .collect();
        Self {
            slots: slots.into_boxed_slice(),
            written: AtomicU64::new(0),
        }
    }

    pub fn capacity(&self) -> usize {
        self.slots.len()
    }

    /// Values written so far.
    pub fn written(&self) -> u64 {
        self.written.load(Ordering::Acquire)
    }

    /// Writer side: no allocation, no lock, no wait. Only one thread may
    /// ever call it.
    pub fn push(&self, value: &T) {
        let i = self.written.load(Ordering::Relaxed);
        let slot = &self.slots[(i % self.slots.len() as u64) as usize];
        slot.seq.store(2 * i + 1, Ordering::Relaxed);
        fence(Ordering::Release);
        // SAFETY: single writer; a reader that races this write sees the
        // odd (or a later) sequence word and drops its copy.
        unsafe { core::ptr::write_volatile(slot.value.get(), *value) };
        slot.seq.store(2 * i + 2, Ordering::Release);
        self.written.store(i + 1, Ordering::Release);
    }

    /// Reader side: copies the newest window (up to `capacity` values).
    /// Slots the writer laps while they are copied fail their sequence
    /// check; since the writer only overwrites the oldest, they are at the
    /// front, and everything up to the last failed one is dropped so the
    /// window stays contiguous.
    pub fn snapshot(&self) -> Window<T> {
        let mut values = Vec::with_capacity(self.slots.len());
        let (first_index, dropped) = self.snapshot_into(&mut values);
        Window {
            values,
            first_index,
            dropped,
        }
    }

    /// [`Self::snapshot`] into `values` (cleared first), returning
    /// `(first_index, dropped)`. With `values` sized to the capacity once,
    /// repeated dumps reuse its memory instead of growing the process's.
    pub fn snapshot_into(&self, values: &mut Vec<T>) -> (u64, u64) {
        values.clear();
        let end = self.written();
        let start = end.saturating_sub(self.slots.len() as u64);
        let mut first_index = start;
        for i in start..end {
            match self.read_slot(i) {
                Some(v) => values.push(v),
                None => {
                    values.clear();
                    first_index = i + 1;
                }
            }
        }
        (first_index, first_index - start)
    }

    /// Value `i` if its slot still holds it, intact.
    fn read_slot(&self, i: u64) -> Option<T> {
        let slot = &self.slots[(i % self.slots.len() as u64) as usize];
        let expected = 2 * i + 2;
        if slot.seq.load(Ordering::Acquire) != expected {
            return None;
        }
        // SAFETY: may race the writer; the copy is discarded if it did.
        let v = unsafe { core::ptr::read_volatile(slot.value.get()) };
        fence(Ordering::Acquire);
        (slot.seq.load(Ordering::Relaxed) == expected).then_some(v)
    }
}

/// Bytes a controller checkpoint may take. Its content is the
/// controller's business (daemon/src/controller.rs, documented in
/// docs/flight-recorder.md); the recorder only stores and files it.
pub const CHECKPOINT_BYTES: usize = 4096;

/// A checkpoint's window of the ring: one every `capacity / 10` cycles, so
/// that any full window holds at least nine of them.
pub const CHECKPOINTS_PER_RING: usize = 10;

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

/// The flight recorder of one controller: a [`Ring`] of [`CycleRecord`]s
/// and a smaller one of [`Checkpoint`]s, with at most one writer.
pub struct FlightRecorder {
    ring: Ring<CycleRecord>,
    checkpoints: Ring<Checkpoint>,
    checkpoint_every: u64,
    writer_taken: AtomicBool,
}

impl FlightRecorder {
    /// Allocates and touches `capacity` records and the checkpoints that
    /// cover them (call at start-up).
    pub fn new(capacity: usize) -> Arc<Self> {
        let capacity = capacity.max(1);
        let every = (capacity / CHECKPOINTS_PER_RING).max(1);
        Arc::new(Self {
            ring: Ring::new(capacity, CycleRecord::zeroed()),
            // The window's checkpoints, plus one the writer may be filling
            // and one at the window's very end.
            checkpoints: Ring::new(capacity.div_ceil(every) + 2, Checkpoint::zeroed()),
            checkpoint_every: every as u64,
            writer_taken: AtomicBool::new(false),
        })
    }

    /// The one writer; `None` if it was already taken.
    pub fn writer(self: &Arc<Self>) -> Option<RecordWriter> {
        (!self.writer_taken.swap(true, Ordering::AcqRel)).then(|| RecordWriter {
            recorder: self.clone(),
        })
    }

    pub fn capacity(&self) -> usize {
        self.ring.capacity()
    }

    /// Checkpoint slots.
    pub fn checkpoint_capacity(&self) -> usize {
        self.checkpoints.capacity()
    }

    /// Cycles between two checkpoints.
    pub fn checkpoint_every(&self) -> u64 {
        self.checkpoint_every
    }

    pub fn written(&self) -> u64 {
        self.ring.written()
    }

    /// The newest window (allocates: not for the real-time path).
    pub fn snapshot(&self) -> Window<CycleRecord> {
        self.ring.snapshot()
    }

    /// The newest window into a reused buffer: see [`Ring::snapshot_into`].
    pub fn snapshot_into(&self, values: &mut Vec<CycleRecord>) -> (u64, u64) {
        self.ring.snapshot_into(values)
    }

    /// The newest checkpoints into a reused buffer. Take them *after* the
    /// records: a checkpoint the writer adds in between lies past the
    /// records' window and is left out by [`checkpoints_in_window`].
    pub fn checkpoints_into(&self, values: &mut Vec<Checkpoint>) {
        self.checkpoints.snapshot_into(values);
    }
}

/// Keeps the checkpoints a replay of `records` can start from: those of
/// a cycle inside the window (a checkpoint of cycle `c` needs record `c`).
pub fn checkpoints_in_window(checkpoints: &mut Vec<Checkpoint>, records: &[CycleRecord]) {
    let (Some(first), Some(last)) = (records.first(), records.last()) else {
        checkpoints.clear();
        return;
    };
    checkpoints.retain(|c| (first.cycle..=last.cycle).contains(&c.cycle));
}

/// The unique write handle of a [`FlightRecorder`].
pub struct RecordWriter {
    recorder: Arc<FlightRecorder>,
}

impl RecordWriter {
    /// Real-time safe: one slot copy and three atomic stores.
    #[inline]
    pub fn write(&self, record: &CycleRecord) {
        self.recorder.ring.push(record);
    }

    /// A checkpoint is due before cycle `next_cycle` (never before cycle 0:
    /// replay builds that state from the config).
    #[inline]
    pub fn checkpoint_due(&self, next_cycle: u64) -> bool {
        next_cycle > 0 && next_cycle.is_multiple_of(self.recorder.checkpoint_every)
    }

    /// Real-time safe, like [`Self::write`] (a 4 KiB slot copy).
    #[inline]
    pub fn write_checkpoint(&self, checkpoint: &Checkpoint) {
        self.recorder.checkpoints.push(checkpoint);
    }
}

// ---------------------------------------------------------------------------
// The dump file.

pub const MAGIC: [u8; 8] = *b"NDAPFREC";
/// Version 2 adds the checkpoint section (version 1 files, which have
/// none, are still read); version 3 adds `periods` to each record
/// (versions 1 and 2 are read with `periods` = 1); version 4 records a
/// refused request's refusal code in its `result` (versions 1 to 3, which
/// wrote 1 for every refusal, are read as
/// [`outcome::REFUSED_UNRECORDED`]).
pub const FORMAT_VERSION: u32 = 4;
/// Bytes of the fixed part of the header (the config text follows).
pub const HEADER_FIXED_BYTES: usize = 104;
/// Bytes of one encoded [`CycleRecord`].
pub const RECORD_BYTES: usize = 888;
/// Bytes of a record in version 1 and 2 files (no `periods`).
const RECORD_BYTES_V2: usize = 880;

/// Bytes of one record in a file of `version`.
fn record_bytes(version: u32) -> usize {
    if version >= 3 {
        RECORD_BYTES
    } else {
        RECORD_BYTES_V2
    }
}
/// Bytes of one checkpoint in a file: `cycle` u64, `len` u32, reserved
/// u32, the payload's hash u64, then [`CHECKPOINT_BYTES`] of payload
/// (zero past `len`).
pub const CHECKPOINT_SLOT_BYTES: usize = 24 + CHECKPOINT_BYTES;

/// Why a dump was written.
pub mod reason {
    pub const MANUAL: u32 = 0;
    pub const FAULT: u32 = 1;
    pub const TEST: u32 = 2;
    /// The arm stopped by itself (a reflex or a communication stop) while
    /// the daemon was not in FAULT.
    pub const ROBOT_STOP: u32 = 3;

    pub fn name(code: u32) -> &'static str {
        match code {
            MANUAL => "manual",
            FAULT => "fault",
            TEST => "test",
            ROBOT_STOP => "robot-stop",
            _ => "unknown",
        }
    }
}

/// The header's fields (the record count and window come from the records).
#[derive(Debug, Clone, PartialEq)]
pub struct DumpHeader {
    pub reason: u32,
    /// Ring capacity, records.
    pub capacity: u64,
    /// Records lost to the writer while the dump copied the ring.
    pub dropped: u64,
    /// CLOCK_REALTIME when the dump was taken, ns since the Unix epoch.
    pub written_unix_ns: u64,
    /// Robot profile name (`panda7`, `gantry2`).
    pub profile: String,
    pub n_joints: u32,
    pub rate_hz: u32,
    /// The daemon's config, as TOML (what replay rebuilds the controller from).
    pub config_toml: String,
}

/// A dump read back.
#[derive(Debug, Clone, PartialEq)]
pub struct Dump {
    pub header: DumpHeader,
    pub records: Vec<CycleRecord>,
    /// Checkpoints inside the records' window, oldest first.
    pub checkpoints: Vec<Checkpoint>,
}

impl Dump {
    /// The first record's cycle (`None` for an empty dump).
    pub fn first_cycle(&self) -> Option<u64> {
        self.records.first().map(|r| r.cycle)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum DumpError {
    // The I/O error is part of the message (not a `source`), so a report
    // that prints the error chain does not print it twice.
    #[error("{file}: {error}")]
    Io { file: String, error: std::io::Error },
    #[error("{file}: {problem}")]
    Format { file: String, problem: String },
}

/// 64-bit FNV-1a of the config text: identifies the config a dump was
/// recorded with (not a cryptographic hash).
pub fn config_hash(text: &str) -> u64 {
    bytes_hash(text.as_bytes())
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

/// Writes `records` (contiguous cycles) and `checkpoints` (inside their
/// window, oldest first) under `header` to `path`, through a temporary
/// file renamed into place, so a reader never sees half a dump.
pub fn write_dump(
    path: &Path,
    header: &DumpHeader,
    records: &[CycleRecord],
    checkpoints: &[Checkpoint],
) -> Result<(), DumpError> {
    let io = |error| DumpError::Io {
        file: path.display().to_string(),
        error,
    };
    // Streamed record by record through one small buffer: a dump of the
    // whole ring must not need a second ring's worth of memory (a daemon's
    // RSS would step up by it at the first FAULT and stay there).
    let tmp = tmp_path(path);
    let mut f =
        std::io::BufWriter::with_capacity(64 * 1024, std::fs::File::create(&tmp).map_err(io)?);
    encode_dump(&mut f, header, records, checkpoints).map_err(io)?;
    let f = f.into_inner().map_err(|e| io(e.into_error()))?;
    f.sync_all().map_err(io)?;
    drop(f);
    std::fs::rename(&tmp, path).map_err(io)
}

/// The dump's bytes, streamed into `out` (what [`write_dump`] writes).
pub fn encode_dump(
    out: &mut impl Write,
    header: &DumpHeader,
    records: &[CycleRecord],
    checkpoints: &[Checkpoint],
) -> std::io::Result<()> {
    let mut bytes = Vec::with_capacity(HEADER_FIXED_BYTES + header.config_toml.len());
    encode_header(&mut bytes, header, records, checkpoints.len());
    out.write_all(&bytes)?;
    for r in records {
        bytes.clear();
        encode_record(&mut bytes, r);
        out.write_all(&bytes)?;
    }
    for c in checkpoints {
        bytes.clear();
        encode_checkpoint(&mut bytes, c);
        out.write_all(&bytes)?;
    }
    Ok(())
}

fn tmp_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".partial");
    path.with_file_name(name)
}

/// Reads and checks a dump: magic, version, sizes, the config hash, that
/// the records are consecutive cycles, and that every checkpoint is intact
/// and inside the window.
pub fn read_dump(path: &Path) -> Result<Dump, DumpError> {
    let file = path.display().to_string();
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|error| DumpError::Io {
            file: file.clone(),
            error,
        })?;
    parse_dump(&bytes).map_err(|problem| DumpError::Format { file, problem })
}

fn encode_header(
    out: &mut Vec<u8>,
    h: &DumpHeader,
    records: &[CycleRecord],
    checkpoint_count: usize,
) {
    out.extend_from_slice(&MAGIC);
    out.put_u32(FORMAT_VERSION);
    out.put_u32((HEADER_FIXED_BYTES + h.config_toml.len()) as u32);
    out.put_u32(RECORD_BYTES as u32);
    out.put_u32(h.reason);
    out.put_u64(records.len() as u64);
    out.put_u64(records.first().map_or(0, |r| r.cycle));
    out.put_u64(h.capacity);
    out.put_u64(h.dropped);
    out.put_u64(h.written_unix_ns);
    let mut profile = [0u8; 16];
    let name = h.profile.as_bytes();
    let n = name.len().min(15);
    profile[..n].copy_from_slice(&name[..n]);
    out.extend_from_slice(&profile);
    out.put_u32(h.n_joints);
    out.put_u32(h.rate_hz);
    out.put_u64(config_hash(&h.config_toml));
    out.put_u32(h.config_toml.len() as u32);
    out.put_u32(checkpoint_count as u32);
    debug_assert_eq!(out.len(), HEADER_FIXED_BYTES);
    out.extend_from_slice(h.config_toml.as_bytes());
}

/// [`read_dump`] on bytes already in memory; the error is the problem
/// (without a file name).
pub fn parse_dump(bytes: &[u8]) -> Result<Dump, String> {
    if bytes.len() < HEADER_FIXED_BYTES {
        return Err(format!(
            "truncated header: {} bytes (the file ends at byte {}), a flight-recorder dump starts with a {HEADER_FIXED_BYTES}-byte header",
            bytes.len(),
            bytes.len()
        ));
    }
    if bytes[..8] != MAGIC {
        return Err(format!(
            "not a flight-recorder dump: magic {:?} at byte 0, expected {:?}",
            String::from_utf8_lossy(&bytes[..8]),
            String::from_utf8_lossy(&MAGIC)
        ));
    }
    let mut d = Decoder::at(bytes, 8);
    let version = d.u32();
    if !(1..=FORMAT_VERSION).contains(&version) {
        return Err(format!(
            "format version {version} (byte 8); this build reads versions 1 to {FORMAT_VERSION}"
        ));
    }
    let header_len = d.u32() as usize;
    let record_size = d.u32() as usize;
    if record_size != record_bytes(version) {
        return Err(format!(
            "record size {record_size} bytes (byte 16); version {version} records are {} bytes",
            record_bytes(version)
        ));
    }
    let reason = d.u32();
    let count = d.u64();
    let first_cycle = d.u64();
    let capacity = d.u64();
    let dropped = d.u64();
    let written_unix_ns = d.u64();
    let profile_raw = d.take(16);
    // NUL-padded text of at most 15 bytes, as the writer puts it: anything
    // else is not a name this build wrote (and a lossy conversion would
    // turn it into a different name on the next write).
    let profile = profile_raw
        .iter()
        .position(|&b| b == 0)
        .and_then(|n| std::str::from_utf8(&profile_raw[..n]).ok())
        .ok_or_else(|| {
            format!(
                "the profile field {:02x?} (bytes 64..80) is not NUL-terminated UTF-8 text of at most 15 bytes",
                profile_raw
            )
        })?
        .to_string();
    let n_joints = d.u32();
    let rate_hz = d.u32();
    let hash = d.u64();
    let config_len = d.u32() as usize;
    // Reserved (0) in version 1.
    let checkpoint_count = u64::from(d.u32());
    if header_len != HEADER_FIXED_BYTES + config_len {
        return Err(format!(
            "header length {header_len} (byte 12) does not match {HEADER_FIXED_BYTES} + config length {config_len} (byte 96)"
        ));
    }
    let expected = (header_len as u64)
        .saturating_add(count.saturating_mul(record_size as u64))
        .saturating_add(checkpoint_count * CHECKPOINT_SLOT_BYTES as u64);
    if bytes.len() as u64 != expected {
        let len = bytes.len() as u64;
        return Err(format!(
            "{len} bytes, but the header promises {count} records of {record_size} bytes and {checkpoint_count} checkpoints of {CHECKPOINT_SLOT_BYTES} bytes after a {header_len}-byte header ({expected} bytes): {}",
            if len < expected {
                format!(
                    "the file is truncated at byte {len}, {}",
                    where_in_dump(len, header_len as u64, record_size as u64, count)
                )
            } else {
                format!("trailing bytes from byte {expected} on")
            }
        ));
    }
    let config_toml = std::str::from_utf8(d.take(config_len))
        .map_err(|e| {
            format!(
                "the embedded config is not UTF-8 at byte {}: {e}",
                HEADER_FIXED_BYTES + e.valid_up_to()
            )
        })?
        .to_string();
    if config_hash(&config_toml) != hash {
        return Err(format!(
            "config hash {hash:016x} (byte 88) does not match the embedded config at bytes {HEADER_FIXED_BYTES}..{header_len} ({:016x}): the header or the config is corrupt",
            config_hash(&config_toml)
        ));
    }
    let mut records = Vec::with_capacity(count as usize);
    for k in 0..count {
        let at = d.position();
        let r = decode_record(&mut d, version);
        let want = first_cycle + k;
        if r.cycle != want {
            return Err(format!(
                "record {k} is cycle {}, expected {want} (the record at byte {at}): records must be consecutive cycles",
                r.cycle
            ));
        }
        records.push(r);
    }
    let last_cycle = (first_cycle + count).saturating_sub(1);
    let mut checkpoints: Vec<Checkpoint> = Vec::with_capacity(checkpoint_count as usize);
    for k in 0..checkpoint_count {
        let at = d.position();
        let c = decode_checkpoint(&mut d)
            .map_err(|e| format!("checkpoint {k}: {e} (the checkpoint at byte {at})"))?;
        if count == 0 || !(first_cycle..=last_cycle).contains(&c.cycle) {
            return Err(format!(
                "checkpoint {k} is of cycle {}, outside the records' window {first_cycle}..={last_cycle} (the checkpoint at byte {at})",
                c.cycle
            ));
        }
        if let Some(prev) = checkpoints.last()
            && c.cycle <= prev.cycle
        {
            return Err(format!(
                "checkpoint {k} is of cycle {} after one of cycle {}: checkpoints must be in cycle order (the checkpoint at byte {at})",
                c.cycle, prev.cycle
            ));
        }
        checkpoints.push(c);
    }
    debug_assert!(!d.overran(), "the length check covers every field");
    Ok(Dump {
        header: DumpHeader {
            reason,
            capacity,
            dropped,
            written_unix_ns,
            profile,
            n_joints,
            rate_hz,
            config_toml,
        },
        records,
        checkpoints,
    })
}

/// Which part of a dump byte `at` falls in (for a truncated file: where it
/// was cut), e.g. "inside record 12 (bytes 11_200..12_088)".
fn where_in_dump(at: u64, header_len: u64, record_size: u64, count: u64) -> String {
    if at < HEADER_FIXED_BYTES as u64 {
        format!("inside the fixed header (bytes 0..{HEADER_FIXED_BYTES})")
    } else if at < header_len {
        format!("inside the config text (bytes {HEADER_FIXED_BYTES}..{header_len})")
    } else if at < header_len + count * record_size {
        let k = (at - header_len) / record_size;
        let start = header_len + k * record_size;
        format!(
            "inside record {k} of {count} (bytes {start}..{})",
            start + record_size
        )
    } else {
        let records_end = header_len + count * record_size;
        let k = (at - records_end) / CHECKPOINT_SLOT_BYTES as u64;
        let start = records_end + k * CHECKPOINT_SLOT_BYTES as u64;
        format!(
            "inside checkpoint {k} (bytes {start}..{})",
            start + CHECKPOINT_SLOT_BYTES as u64
        )
    }
}

fn encode_checkpoint(out: &mut Vec<u8>, c: &Checkpoint) {
    let start = out.len();
    out.put_u64(c.cycle);
    out.put_u32(c.len);
    out.put_u32(0);
    out.put_u64(bytes_hash(c.payload()));
    out.put_bytes(&c.bytes);
    debug_assert_eq!(out.len() - start, CHECKPOINT_SLOT_BYTES);
}

fn decode_checkpoint(d: &mut Decoder<'_>) -> Result<Checkpoint, String> {
    let mut c = Checkpoint::zeroed();
    c.cycle = d.u64();
    c.len = d.u32();
    let _reserved = d.u32();
    let hash = d.u64();
    c.bytes.copy_from_slice(d.take(CHECKPOINT_BYTES));
    if c.len as usize > CHECKPOINT_BYTES {
        return Err(format!(
            "length {} is more than the {CHECKPOINT_BYTES} bytes a checkpoint holds",
            c.len
        ));
    }
    if bytes_hash(c.payload()) != hash {
        return Err(format!(
            "cycle {}: hash {hash:016x} does not match its {} bytes ({:016x}): the checkpoint is corrupt",
            c.cycle,
            c.len,
            bytes_hash(c.payload())
        ));
    }
    Ok(c)
}

/// Encodes one record in the documented field order.
pub fn encode_record(out: &mut Vec<u8>, r: &CycleRecord) {
    let start = out.len();
    out.put_u64(r.cycle);
    out.put_u64(r.wake_ns);
    out.put_u64(r.latency_ns);
    out.put_u64(r.prev_compute_ns);
    out.put_u32(r.flags);
    out.put_u32(r.supervisor_state);
    out.put_u32(r.n_requests);
    out.put_u32(r.requests_dropped);
    out.put_u32(r.chunk_result);
    out.put_u32(r.chunk_len);
    for q in &r.requests {
        out.put_u32(q.op);
        out.put_u32(q.result);
        out.put_f64(q.x);
        out.put_f64(q.y);
    }
    for t in &r.chunk_targets_m {
        out.put_f64s(t);
    }
    encode_state(out, &r.state);
    encode_command(out, &r.command);
    out.put_u32(r.periods);
    out.put_u32(0);
    debug_assert_eq!(out.len() - start, RECORD_BYTES);
}

/// A [`RobotState`] in wire.md's field order (304 bytes).
pub fn encode_state(out: &mut impl Sink, s: &RobotState) {
    out.put_u32(s.abi_version);
    out.put_u32(s.n_joints);
    out.put_u64(s.seq);
    out.put_u64(s.stamp_ns);
    out.put_u64(s.sim_time_ns);
    out.put_f64s(&s.q);
    out.put_f64s(&s.dq);
    out.put_f64s(&s.tau);
    out.put_f64(s.gripper_width);
    out.put_f64(s.gripper_force);
    out.put_f64s(&s.ee_xy);
    out.put_f64s(&s.object_pose);
    out.put_f64(s.coverage);
    out.put_u64(s.last_command_seq);
    for v in [
        s.rejected_commands,
        s.missed_commands,
        s.total_missed_commands,
        s.object_valid,
        s.status_flags,
        s.fault_code,
        s.episode,
        s.reserved,
    ] {
        out.put_u32(v);
    }
}

/// A [`JointCommand`] in wire.md's field order (168 bytes).
pub fn encode_command(out: &mut impl Sink, c: &JointCommand) {
    out.put_u32(c.abi_version);
    out.put_u32(c.n_joints);
    out.put_u64(c.seq);
    out.put_u64(c.stamp_ns);
    out.put_u64(c.state_seq);
    out.put_f64s(&c.q);
    out.put_f64s(&c.dq);
    out.put_f64(c.gripper_width);
    out.put_f64(c.gripper_speed);
    out.put_u32(c.mode_flags);
    out.put_u32(c.reserved);
}

fn decode_record(d: &mut Decoder<'_>, version: u32) -> CycleRecord {
    let mut r = CycleRecord::zeroed();
    r.cycle = d.u64();
    r.wake_ns = d.u64();
    r.latency_ns = d.u64();
    r.prev_compute_ns = d.u64();
    r.flags = d.u32();
    r.supervisor_state = d.u32();
    r.n_requests = d.u32();
    r.requests_dropped = d.u32();
    r.chunk_result = d.u32();
    r.chunk_len = d.u32();
    for q in &mut r.requests {
        q.op = d.u32();
        q.result = d.u32();
        if version < 4 && q.result != outcome::OK {
            q.result = outcome::REFUSED_UNRECORDED;
        }
        q.x = d.f64();
        q.y = d.f64();
    }
    for t in &mut r.chunk_targets_m {
        d.f64s(t);
    }
    r.state = decode_state(d);
    r.command = decode_command(d);
    if version >= 3 {
        r.periods = d.u32();
        let _reserved = d.u32();
    }
    r
}

/// Reads what [`encode_state`] wrote.
pub fn decode_state(d: &mut Decoder<'_>) -> RobotState {
    let mut s = RobotState::zeroed();
    s.abi_version = d.u32();
    s.n_joints = d.u32();
    s.seq = d.u64();
    s.stamp_ns = d.u64();
    s.sim_time_ns = d.u64();
    d.f64s(&mut s.q);
    d.f64s(&mut s.dq);
    d.f64s(&mut s.tau);
    s.gripper_width = d.f64();
    s.gripper_force = d.f64();
    d.f64s(&mut s.ee_xy);
    d.f64s(&mut s.object_pose);
    s.coverage = d.f64();
    s.last_command_seq = d.u64();
    s.rejected_commands = d.u32();
    s.missed_commands = d.u32();
    s.total_missed_commands = d.u32();
    s.object_valid = d.u32();
    s.status_flags = d.u32();
    s.fault_code = d.u32();
    s.episode = d.u32();
    s.reserved = d.u32();
    s
}

/// Reads what [`encode_command`] wrote.
pub fn decode_command(d: &mut Decoder<'_>) -> JointCommand {
    let mut c = JointCommand::zeroed();
    c.abi_version = d.u32();
    c.n_joints = d.u32();
    c.seq = d.u64();
    c.stamp_ns = d.u64();
    c.state_seq = d.u64();
    d.f64s(&mut c.q);
    d.f64s(&mut c.dq);
    c.gripper_width = d.f64();
    c.gripper_speed = d.f64();
    c.mode_flags = d.u32();
    c.reserved = d.u32();
    c
}

const _: () = assert!(MAX_JOINTS == 7, "RECORD_BYTES assumes 7 joints");

#[cfg(test)]
mod tests {
    use super::*;

    fn record(cycle: u64) -> CycleRecord {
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
        r
    }

    #[test]
    fn the_ring_keeps_the_newest_window_across_wraparound() {
        let ring = Ring::new(5, 0u64);
        assert_eq!(ring.snapshot().values, Vec::<u64>::new());
        for i in 0..3 {
            ring.push(&i);
        }
        let w = ring.snapshot();
        assert_eq!((w.values, w.first_index, w.dropped), (vec![0, 1, 2], 0, 0));
        for i in 3..13 {
            ring.push(&i);
        }
        let w = ring.snapshot();
        assert_eq!(w.values, vec![8, 9, 10, 11, 12]);
        assert_eq!(w.first_index, 8);
        assert_eq!(ring.written(), 13);
    }

    #[test]
    fn a_lapped_or_half_written_slot_is_detected_and_dropped() {
        let ring = Ring::new(4, 0u64);
        for i in 0..6 {
            ring.push(&i);
        }
        // As if the writer were in the middle of writing value 6 into the
        // slot of value 2 (the oldest): odd sequence word.
        let slot = &ring.slots[2];
        slot.seq.store(2 * 6 + 1, Ordering::Relaxed);
        let w = ring.snapshot();
        assert_eq!((w.values, w.first_index, w.dropped), (vec![3, 4, 5], 3, 1));
        // A slot holding a later value than the window expects (lapped).
        slot.seq.store(2 * 6 + 2, Ordering::Relaxed);
        let w = ring.snapshot();
        assert_eq!(w.values, vec![3, 4, 5]);
    }

    #[test]
    fn concurrent_readers_never_see_a_torn_or_out_of_order_record() {
        let ring = Arc::new(Ring::new(64, [0u64; 32]));
        let writer = {
            let ring = ring.clone();
            std::thread::spawn(move || {
                for i in 0..300_000u64 {
                    ring.push(&[i; 32]);
                }
            })
        };
        let mut windows = 0;
        let mut dropped = 0;
        while ring.written() < 300_000 {
            let w = ring.snapshot();
            for (k, v) in w.values.iter().enumerate() {
                assert!(v.iter().all(|&x| x == v[0]), "torn record {v:?}");
                assert_eq!(v[0], w.first_index + k as u64, "window not contiguous");
            }
            windows += 1;
            dropped += w.dropped;
        }
        writer.join().unwrap();
        assert!(windows > 0);
        println!("{windows} windows read while writing, {dropped} lapped records dropped");
    }

    #[test]
    fn only_one_writer() {
        let rec = FlightRecorder::new(8);
        let w = rec.writer().expect("first writer");
        assert!(rec.writer().is_none());
        w.write(&record(0));
        assert_eq!(rec.written(), 1);
    }

    fn header() -> DumpHeader {
        DumpHeader {
            reason: reason::TEST,
            capacity: 10,
            dropped: 0,
            written_unix_ns: 1_700_000_000_000_000_000,
            profile: "panda7".into(),
            n_joints: 7,
            rate_hz: 1000,
            config_toml: "[loop]\nrate_hz = 1000\n".into(),
        }
    }

    fn tmp(name: &str) -> PathBuf {
        std::env::temp_dir().join(format!("ndap-rec-{}-{name}", std::process::id()))
    }

    #[test]
    fn a_dump_reads_back_bit_for_bit() {
        let records: Vec<_> = (5..12).map(record).collect();
        let mut one = Vec::new();
        encode_record(&mut one, &records[0]);
        assert_eq!(one.len(), RECORD_BYTES);
        let path = tmp("roundtrip");
        let checkpoints = [checkpoint(6, 3), checkpoint(11, 4000)];
        write_dump(&path, &header(), &records, &checkpoints).unwrap();
        let back = read_dump(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        assert_eq!(back.header, header());
        assert_eq!(back.first_cycle(), Some(5));
        assert_eq!(back.records.len(), records.len());
        for (a, b) in records.iter().zip(&back.records) {
            let (mut ea, mut eb) = (Vec::new(), Vec::new());
            encode_record(&mut ea, a);
            encode_record(&mut eb, b);
            assert_eq!(ea, eb, "cycle {}", a.cycle);
        }
        assert_eq!(back.records[0].state.dq[1].to_bits(), 0x7ff8_0000_dead_beef);
        assert!(back.records[0].state.q[3].is_sign_negative());
        assert_eq!(back.checkpoints, checkpoints);
    }

    fn checkpoint(cycle: u64, len: u32) -> Checkpoint {
        let mut c = Checkpoint::zeroed();
        c.cycle = cycle;
        c.len = len;
        for (i, b) in c.bytes[..len as usize].iter_mut().enumerate() {
            *b = (i as u64 * 31 + cycle) as u8;
        }
        c
    }

    #[test]
    fn the_recorder_keeps_the_checkpoints_that_cover_its_window() {
        let rec = FlightRecorder::new(100);
        assert_eq!(rec.checkpoint_every(), 10);
        let w = rec.writer().unwrap();
        for cycle in 0..1000u64 {
            w.write(&record(cycle));
            if w.checkpoint_due(cycle + 1) {
                w.write_checkpoint(&checkpoint(cycle + 1, 8));
            }
        }
        let window = rec.snapshot();
        let mut cps = Vec::new();
        rec.checkpoints_into(&mut cps);
        checkpoints_in_window(&mut cps, &window.values);
        let cycles: Vec<u64> = cps.iter().map(|c| c.cycle).collect();
        assert_eq!(window.values[0].cycle, 900);
        assert_eq!(cycles, (90..=99).map(|k| k * 10).collect::<Vec<_>>());
    }

    /// A version-3 file of `records` rewritten as an older `version`: each
    /// record without its trailing `periods` and reserved word.
    fn as_older_version(b: &[u8], version: u32, n_records: usize, header_len: usize) -> Vec<u8> {
        let mut out = b[..header_len].to_vec();
        out[8..12].copy_from_slice(&version.to_le_bytes());
        out[16..20].copy_from_slice(&(RECORD_BYTES_V2 as u32).to_le_bytes());
        for k in 0..n_records {
            let at = header_len + k * RECORD_BYTES;
            out.extend_from_slice(&b[at..at + RECORD_BYTES_V2]);
        }
        out.extend_from_slice(&b[header_len + n_records * RECORD_BYTES..]);
        out
    }

    #[test]
    fn version_1_and_2_files_read_with_one_period_per_cycle() {
        let records: Vec<_> = (0..3).map(record).collect();
        let header_len = HEADER_FIXED_BYTES + header().config_toml.len();
        let path = tmp("v1");
        write_dump(&path, &header(), &records, &[checkpoint(1, 9)]).unwrap();
        let v3 = std::fs::read(&path).unwrap();
        for version in [1u32, 2] {
            let mut b = as_older_version(&v3, version, records.len(), header_len);
            if version == 1 {
                // Version 1 had no checkpoints (the count was reserved, 0).
                b.truncate(header_len + records.len() * RECORD_BYTES_V2);
                b[100..104].copy_from_slice(&0u32.to_le_bytes());
            }
            std::fs::write(&path, &b).unwrap();
            let back = read_dump(&path).unwrap();
            assert_eq!(back.records.len(), 3);
            assert_eq!(back.checkpoints.len(), usize::from(version == 2));
            for (a, r) in records.iter().zip(&back.records) {
                assert_eq!(r.periods, 1);
                assert_eq!(r.command.q[0].to_bits(), a.command.q[0].to_bits());
                assert_eq!(r.requests[0].result, outcome::REFUSED_UNRECORDED);
            }
            // An old file with new-size records is refused by name.
            let mut wrong = b.clone();
            wrong[16..20].copy_from_slice(&(RECORD_BYTES as u32).to_le_bytes());
            std::fs::write(&path, &wrong).unwrap();
            let e = read_dump(&path).unwrap_err().to_string();
            assert!(
                e.contains(&format!("version {version} records are 880 bytes")),
                "{e}"
            );
        }
        std::fs::remove_file(&path).unwrap();
    }

    /// Version 4 keeps a refusal's code; a version 3 file, whose `result`
    /// was 1 for every refusal, reads as "refused, reason not recorded".
    #[test]
    fn refusal_codes_are_kept_and_older_refusals_read_as_unrecorded() {
        use crate::supervisor::Refusal;
        let mut records: Vec<_> = (0..2).map(record).collect();
        records[0].requests[0].result = outcome::request_result(Err(Refusal::NoObjectPose));
        records[1].requests[0].result = outcome::request_result(Ok(()));
        let path = tmp("v4");
        write_dump(&path, &header(), &records, &[]).unwrap();
        let back = read_dump(&path).unwrap();
        use outcome::RequestOutcome as O;
        assert_eq!(
            outcome::request_outcome(back.records[0].requests[0].result),
            Some(O::Refused(Refusal::NoObjectPose))
        );
        assert_eq!(
            outcome::request_outcome(back.records[1].requests[0].result),
            Some(O::Accepted)
        );
        assert_eq!(outcome::request_outcome(14), None);
        let mut b = std::fs::read(&path).unwrap();
        b[8..12].copy_from_slice(&3u32.to_le_bytes());
        std::fs::write(&path, &b).unwrap();
        let back = read_dump(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        assert_eq!(
            back.records[0].requests[0].result,
            outcome::REFUSED_UNRECORDED
        );
        assert_eq!(
            outcome::request_outcome(outcome::REFUSED_UNRECORDED),
            Some(O::RefusedUnrecorded)
        );
        assert_eq!(back.records[1].requests[0].result, outcome::OK);
    }

    #[test]
    fn bad_checkpoints_are_named() {
        let records: Vec<_> = (0..5).map(record).collect();
        let path = tmp("badcp");
        let check = |cps: &[Checkpoint], patch: &dyn Fn(&mut Vec<u8>), want: &str| {
            write_dump(&path, &header(), &records, cps).unwrap();
            let mut b = std::fs::read(&path).unwrap();
            patch(&mut b);
            std::fs::write(&path, &b).unwrap();
            let e = read_dump(&path).unwrap_err().to_string();
            assert!(e.contains(want), "{e:?} lacks {want:?}");
        };
        let at = HEADER_FIXED_BYTES + header().config_toml.len() + 5 * RECORD_BYTES;
        check(
            &[checkpoint(2, 50)],
            &|b| b[at + 24 + 10] ^= 1,
            "checkpoint 0: cycle 2: hash",
        );
        check(
            &[checkpoint(9, 5)],
            &|_| {},
            "checkpoint 0 is of cycle 9, outside",
        );
        check(
            &[checkpoint(3, 5), checkpoint(1, 5)],
            &|_| {},
            "checkpoint 1 is of cycle 1 after one of cycle 3",
        );
        check(
            &[checkpoint(2, 5)],
            &|b| b.truncate(b.len() - 1),
            "truncated",
        );
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn bad_files_get_errors_that_name_the_file_and_the_problem() {
        let records: Vec<_> = (0..3).map(record).collect();
        let path = tmp("bad");
        write_dump(&path, &header(), &records, &[]).unwrap();
        let good = std::fs::read(&path).unwrap();
        let check = |bytes: &[u8], want: &str| {
            std::fs::write(&path, bytes).unwrap();
            let e = read_dump(&path).unwrap_err().to_string();
            assert!(e.contains(&path.display().to_string()), "{e}");
            assert!(e.contains(want), "{e:?} lacks {want:?}");
        };
        // A cut file names the byte it ends at and the part it cuts short.
        let header_len = HEADER_FIXED_BYTES + header().config_toml.len();
        let cut = good.len() - 100;
        check(
            &good[..cut],
            &format!(
                "truncated at byte {cut}, inside record 2 of 3 (bytes {}..{})",
                header_len + 2 * RECORD_BYTES,
                header_len + 3 * RECORD_BYTES
            ),
        );
        check(
            &good[..50],
            "truncated header: 50 bytes (the file ends at byte 50)",
        );
        let mut b = good.clone();
        b.extend_from_slice(&[0; 3]);
        check(&b, &format!("trailing bytes from byte {} on", good.len()));
        let mut b = good.clone();
        b[0] = b'X';
        check(&b, "not a flight-recorder dump");
        let mut b = good.clone();
        b[8] = 9;
        check(&b, "format version 9");
        let mut b = good.clone();
        b[HEADER_FIXED_BYTES + 3] ^= 1;
        check(&b, "config hash");
        // Found by the flight_dump fuzz target: a profile name that is not
        // UTF-8 (or fills all 16 bytes) was converted lossily.
        let mut b = good.clone();
        b[64 + 6..80].fill(0xff);
        check(&b, "the profile field");
        let mut b = good.clone();
        let second = HEADER_FIXED_BYTES + header().config_toml.len() + RECORD_BYTES;
        b[second] = 7;
        check(
            &b,
            &format!("record 1 is cycle 7, expected 1 (the record at byte {second})"),
        );
        std::fs::remove_file(&path).unwrap();
        let missing = read_dump(Path::new("/nonexistent/x.ndaprec")).unwrap_err();
        assert!(missing.to_string().contains("/nonexistent/x.ndaprec"));
    }
}
