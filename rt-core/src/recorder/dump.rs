//! The flight recorder's dump file (format: docs/flight-recorder.md): a
//! header, fixed-size little-endian records encoded field by field, then
//! the checkpoints inside the window. Off the real-time path.

use super::{CHECKPOINT_BYTES, Checkpoint, CycleRecord, bytes_hash, outcome};
use crate::codec::{Decoder, Sink};
use crate::wire::{JointCommand, MAX_JOINTS, RobotState};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

pub const MAGIC: [u8; 8] = *b"NDAPFREC";
/// Version 2 adds the checkpoint section (version 1 files, which have
/// none, are still read); version 3 adds `periods` to each record
/// (versions 1 and 2 are read with `periods` = 1); version 4 records a
/// refused request's refusal code in its `result` (versions 1 to 3, which
/// wrote 1 for every refusal, are read as
/// [`outcome::REFUSED_UNRECORDED`]); version 5 writes an offered chunk's
/// `chunk_age` in what was the record's reserved word (older files read
/// 0, which is what their controllers did: a chunk's step 0 was the cycle
/// that took it).
pub const FORMAT_VERSION: u32 = 5;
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
    out.put_u32(r.chunk_age);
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
        // Reserved (0) before version 5.
        let chunk_age = d.u32();
        if version >= 5 {
            r.chunk_age = chunk_age;
        }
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
    use super::super::testing::{checkpoint, record};
    use super::*;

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

    /// Version 5 keeps an offered chunk's age; in older files that word was
    /// reserved, and reads as 0 (a chunk's step 0 was the cycle that took
    /// it, which is what age 0 replays).
    #[test]
    fn chunk_ages_are_kept_and_older_files_read_zero() {
        let records: Vec<_> = (1..4).map(record).collect();
        assert!(records.iter().all(|r| r.chunk_age != 0));
        let path = tmp("v5");
        write_dump(&path, &header(), &records, &[]).unwrap();
        let back = read_dump(&path).unwrap();
        let ages: Vec<_> = back.records.iter().map(|r| r.chunk_age).collect();
        assert_eq!(ages, [1, 2, 3]);
        let mut b = std::fs::read(&path).unwrap();
        b[8..12].copy_from_slice(&4u32.to_le_bytes());
        std::fs::write(&path, &b).unwrap();
        let back = read_dump(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        assert!(back.records.iter().all(|r| r.chunk_age == 0));
        assert_eq!(back.records[2].periods, records[2].periods);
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
