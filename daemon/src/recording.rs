//! The flight recorder off the real-time path: writing the ring to a dump
//! file (on FAULT, on `ndapctl dump`), and replaying a dump through a fresh
//! [`Controller`] to check that it reproduces every command bit for bit.
//!
//! Replay starts from `Controller::new(config)` when the window starts at
//! the controller's first cycle (cycle 0), and otherwise from the first
//! controller checkpoint inside the window (the daemon ran longer than
//! `recorder.seconds`): the checkpoint holds the controller's whole state,
//! ruckig's cached trajectory included, so the replay reproduces every
//! cycle from there on. Cycles before that checkpoint are reported as not
//! checked. A replay that passes a recorded checkpoint also compares its
//! own state with it, byte for byte.

use crate::controller::{Controller, ReplayRefusal};
use ndap_config::Config;
use ndap_rt::codec::RestoreError;
use ndap_rt::recorder::{
    Checkpoint, CycleRecord, Dump, DumpError, DumpHeader, FlightRecorder, MAX_REQUESTS,
    checkpoints_in_window, flags, reason, write_dump,
};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// File name extension of a dump.
pub const EXTENSION: &str = "ndaprec";

/// Writes a daemon's recorder ring to files in `recorder.dump_dir`.
pub struct Dumper {
    recorder: Arc<FlightRecorder>,
    /// The window's copy (records and checkpoints), sized to the rings and
    /// touched at start-up, so dumps never grow the daemon's memory (a soak
    /// measures RSS).
    scratch: std::sync::Mutex<(Vec<CycleRecord>, Vec<Checkpoint>)>,
    dir: PathBuf,
    instance: String,
    config_toml: String,
    profile: String,
    n_joints: u32,
    rate_hz: u32,
}

/// What one dump wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct DumpSummary {
    pub path: PathBuf,
    pub records: u64,
    pub first_cycle: u64,
    /// Records lost to the writer while the ring was copied.
    pub dropped: u64,
    /// The cycle replay starts from: 0, or the first checkpoint's (None:
    /// nothing to replay from).
    pub replay_from: Option<u64>,
}

impl DumpSummary {
    /// `ndap replay` can check it: the window starts at the controller's
    /// first cycle, or holds a checkpoint.
    pub fn replayable(&self) -> bool {
        self.records > 0 && self.replay_from.is_some()
    }

    /// One line for ndapctl and the log.
    pub fn describe(&self) -> String {
        self.describe_as(&self.path.display().to_string())
    }

    /// [`Self::describe`] with the file shown as `shown` (a shorter name
    /// where the full path does not fit).
    pub fn describe_as(&self, shown: &str) -> String {
        let window = if self.records == 0 {
            "no cycles recorded yet".to_string()
        } else {
            format!(
                "cycles {}..={}",
                self.first_cycle,
                self.first_cycle + self.records - 1
            )
        };
        let replay = match self.replay_from {
            _ if self.records == 0 => "nothing to replay".to_string(),
            Some(0) => "replayable".to_string(),
            Some(c) => format!("replayable from cycle {c}"),
            None => "mid-run, no checkpoint: not replayable".to_string(),
        };
        format!("{shown} ({window}, {replay})")
    }
}

impl Dumper {
    pub fn new(config: &Config, recorder: Arc<FlightRecorder>) -> Self {
        let mut records = vec![CycleRecord::zeroed(); recorder.capacity()];
        records.clear();
        let mut checkpoints = vec![Checkpoint::zeroed(); recorder.checkpoint_capacity()];
        checkpoints.clear();
        let scratch = (records, checkpoints);
        Self {
            recorder,
            scratch: std::sync::Mutex::new(scratch),
            dir: PathBuf::from(&config.recorder.dump_dir),
            instance: config.ipc.instance.clone(),
            config_toml: config.to_toml_string(),
            profile: config.robot.profile.name().to_string(),
            n_joints: ndap_rt::profile::kinematics_for(&config.robot).n_joints() as u32,
            rate_hz: config.servo_loop.rate_hz,
        }
    }

    pub fn recorder(&self) -> &Arc<FlightRecorder> {
        &self.recorder
    }

    /// Copies the ring (off the real-time path: this allocates) and writes
    /// it to `<dump_dir>/ndap-<instance>-<unix ms>-<reason>.ndaprec`.
    pub fn dump(&self, why: u32) -> Result<DumpSummary, DumpError> {
        // Dumps are rare and off the real-time path: a concurrent one waits.
        let mut scratch = self
            .scratch
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let (values, checkpoints) = &mut *scratch;
        let (_, dropped) = self.recorder.snapshot_into(values);
        self.recorder.checkpoints_into(checkpoints);
        checkpoints_in_window(checkpoints, values);
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        std::fs::create_dir_all(&self.dir).map_err(|error| DumpError::Io {
            file: self.dir.display().to_string(),
            error,
        })?;
        let path = self.dir.join(format!(
            "ndap-{}-{}-{}.{EXTENSION}",
            self.instance,
            now.as_millis(),
            reason::name(why)
        ));
        let header = DumpHeader {
            reason: why,
            capacity: self.recorder.capacity() as u64,
            dropped,
            written_unix_ns: now.as_nanos() as u64,
            profile: self.profile.clone(),
            n_joints: self.n_joints,
            rate_hz: self.rate_hz,
            config_toml: self.config_toml.clone(),
        };
        write_dump(&path, &header, values, checkpoints)?;
        let first_cycle = values.first().map_or(0, |r| r.cycle);
        Ok(DumpSummary {
            path,
            records: values.len() as u64,
            first_cycle,
            dropped,
            replay_from: replay_start(first_cycle, checkpoints),
        })
    }
}

/// Where a replay of a window starting at `first_cycle` starts.
fn replay_start(first_cycle: u64, checkpoints: &[Checkpoint]) -> Option<u64> {
    if first_cycle == 0 {
        Some(0)
    } else {
        checkpoints.first().map(|c| c.cycle)
    }
}

/// The header of a dump of `records` taken from a controller built from
/// `config` (tests and tools that record without a daemon).
pub fn header_for(config: &Config, capacity: usize, why: u32) -> DumpHeader {
    DumpHeader {
        reason: why,
        capacity: capacity as u64,
        dropped: 0,
        written_unix_ns: 0,
        profile: config.robot.profile.name().to_string(),
        n_joints: ndap_rt::profile::kinematics_for(&config.robot).n_joints() as u32,
        rate_hz: config.servo_loop.rate_hz,
        config_toml: config.to_toml_string(),
    }
}

/// The first field where a replayed cycle differs from its record.
#[derive(Debug, Clone, PartialEq)]
pub struct Mismatch {
    pub cycle: u64,
    pub field: String,
    pub recorded: String,
    pub replayed: String,
}

impl std::fmt::Display for Mismatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "cycle {}: {} recorded {} but replayed {}",
            self.cycle, self.field, self.recorded, self.replayed
        )
    }
}

/// The outcome of a replay that ran.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayReport {
    /// The cycle the replay started at: 0 (a controller built from the
    /// config) or a checkpoint's.
    pub from_cycle: u64,
    /// Records before `from_cycle`, not checked (the window started before
    /// its first checkpoint).
    pub skipped: u64,
    /// Recorded checkpoints the replay passed and matched byte for byte.
    pub checkpoints_matched: u64,
    /// Cycles replayed (up to and including the first mismatch).
    pub cycles: u64,
    /// Cycles whose record holds a command (all compared).
    pub commands: u64,
    pub mismatch: Option<Mismatch>,
}

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("the dump holds no cycles")]
    Empty,
    #[error(
        "the window starts at cycle {0}, mid-run, and holds no controller checkpoint to start from (one is written every FlightRecorder::checkpoint_every cycles; a window shorter than that, or a version-1 file, has none)"
    )]
    NoCheckpoint(u64),
    #[error("the checkpoint at cycle {cycle} does not restore: {error}")]
    Checkpoint { cycle: u64, error: RestoreError },
    #[error("the embedded config does not load: {0}")]
    Config(String),
    #[error(
        "the header says {what} {header}, but the embedded config gives {config}: the header is inconsistent"
    )]
    HeaderMismatch {
        what: &'static str,
        header: String,
        config: String,
    },
    #[error(transparent)]
    Refused(#[from] ReplayRefusal),
}

/// Rebuilds the controller from the dump's config and replays every cycle,
/// stopping at the first mismatch.
pub fn replay(dump: &Dump, origin: &str) -> Result<ReplayReport, ReplayError> {
    let first = dump.first_cycle().ok_or(ReplayError::Empty)?;
    let config = Config::from_toml_str(
        &dump.header.config_toml,
        &format!("{origin} (embedded config)"),
    )
    .map_err(|e| ReplayError::Config(e.to_string()))?;
    let profile = config.robot.profile.name();
    if dump.header.profile != profile {
        return Err(ReplayError::HeaderMismatch {
            what: "profile",
            header: dump.header.profile.clone(),
            config: profile.into(),
        });
    }
    if dump.header.rate_hz != config.servo_loop.rate_hz {
        return Err(ReplayError::HeaderMismatch {
            what: "loop rate",
            header: dump.header.rate_hz.to_string(),
            config: config.servo_loop.rate_hz.to_string(),
        });
    }
    let from_cycle =
        replay_start(first, &dump.checkpoints).ok_or(ReplayError::NoCheckpoint(first))?;
    let mut controller = if from_cycle == 0 {
        Controller::new(&config)
    } else {
        let checkpoint = &dump.checkpoints[0];
        Controller::from_checkpoint(&config, checkpoint).map_err(|error| {
            ReplayError::Checkpoint {
                cycle: checkpoint.cycle,
                error,
            }
        })?
    };
    let skipped = from_cycle - first;
    let mut report = ReplayReport {
        from_cycle,
        skipped,
        checkpoints_matched: 0,
        cycles: 0,
        commands: 0,
        mismatch: None,
    };
    // Checkpoints after the one the replay started from: each must equal
    // the replayed controller's own state at that cycle.
    let mut ahead = dump
        .checkpoints
        .iter()
        .filter(|c| c.cycle > from_cycle)
        .peekable();
    let mut mine = Box::new(Checkpoint::zeroed());
    for rec in &dump.records[skipped as usize..] {
        if let Some(c) = ahead.next_if(|c| c.cycle == rec.cycle) {
            if let Some(m) = compare_checkpoint(&controller, c, &mut mine) {
                report.mismatch = Some(m);
                break;
            }
            report.checkpoints_matched += 1;
        }
        let replayed = controller.replay(rec)?;
        report.cycles += 1;
        if rec.has(flags::COMMAND) {
            report.commands += 1;
        }
        if let Some(m) = compare(rec, replayed) {
            report.mismatch = Some(m);
            break;
        }
    }
    Ok(report)
}

/// The replayed controller's state before `recorded.cycle`, against the
/// recorded checkpoint of that cycle.
fn compare_checkpoint(
    controller: &Controller,
    recorded: &Checkpoint,
    mine: &mut Checkpoint,
) -> Option<Mismatch> {
    let mismatch = |replayed: String| Mismatch {
        cycle: recorded.cycle,
        field: "checkpoint".into(),
        recorded: format!("{} bytes", recorded.len),
        replayed,
    };
    if let Err(e) = controller.save_checkpoint(mine) {
        return Some(mismatch(e.to_string()));
    }
    let (a, b) = (recorded.payload(), mine.payload());
    if a == b {
        return None;
    }
    let at = a
        .iter()
        .zip(b)
        .position(|(x, y)| x != y)
        .unwrap_or(a.len().min(b.len()));
    Some(mismatch(format!(
        "{} bytes, first different at byte {at}",
        b.len()
    )))
}

/// Compares a record's outputs (request and chunk outcomes, the command,
/// the supervisor state) bit for bit.
pub fn compare(recorded: &CycleRecord, replayed: &CycleRecord) -> Option<Mismatch> {
    let cycle = recorded.cycle;
    let mismatch = |field: String, a: String, b: String| {
        Some(Mismatch {
            cycle,
            field,
            recorded: a,
            replayed: b,
        })
    };
    let ints = |field: &str, a: u64, b: u64| {
        (a != b).then(|| mismatch(field.to_string(), a.to_string(), b.to_string()))?
    };
    let float = |field: String, a: f64, b: f64| {
        (a.to_bits() != b.to_bits()).then(|| {
            mismatch(
                field,
                format!("{a:e} (bits {:016x})", a.to_bits()),
                format!("{b:e} (bits {:016x})", b.to_bits()),
            )
        })?
    };
    let m = ints("cycle", recorded.cycle, replayed.cycle)
        .or_else(|| {
            (0..MAX_REQUESTS.min(recorded.n_requests as usize)).find_map(|i| {
                ints(
                    &format!("request[{i}].result"),
                    recorded.requests[i].result.into(),
                    replayed.requests[i].result.into(),
                )
            })
        })
        .or_else(|| {
            ints(
                "chunk_result",
                recorded.chunk_result.into(),
                replayed.chunk_result.into(),
            )
        })
        .or_else(|| {
            ints(
                "supervisor_state",
                recorded.supervisor_state.into(),
                replayed.supervisor_state.into(),
            )
        })
        .or_else(|| {
            ints(
                "command present",
                recorded.has(flags::COMMAND).into(),
                replayed.has(flags::COMMAND).into(),
            )
        });
    if m.is_some() || !recorded.has(flags::COMMAND) {
        return m;
    }
    let (a, b) = (&recorded.command, &replayed.command);
    ints(
        "command.abi_version",
        a.abi_version.into(),
        b.abi_version.into(),
    )
    .or_else(|| ints("command.n_joints", a.n_joints.into(), b.n_joints.into()))
    .or_else(|| ints("command.seq", a.seq, b.seq))
    .or_else(|| ints("command.stamp_ns", a.stamp_ns, b.stamp_ns))
    .or_else(|| ints("command.state_seq", a.state_seq, b.state_seq))
    .or_else(|| (0..a.q.len()).find_map(|i| float(format!("command.q[{i}]"), a.q[i], b.q[i])))
    .or_else(|| (0..a.dq.len()).find_map(|i| float(format!("command.dq[{i}]"), a.dq[i], b.dq[i])))
    .or_else(|| {
        float(
            "command.gripper_width".into(),
            a.gripper_width,
            b.gripper_width,
        )
    })
    .or_else(|| {
        float(
            "command.gripper_speed".into(),
            a.gripper_speed,
            b.gripper_speed,
        )
    })
    .or_else(|| {
        ints(
            "command.mode_flags",
            a.mode_flags.into(),
            b.mode_flags.into(),
        )
    })
}

/// Reads and replays a dump file: what `ndap replay PATH` does.
pub fn replay_file(path: &Path) -> anyhow::Result<(Dump, ReplayReport)> {
    let dump = ndap_rt::recorder::read_dump(path)?;
    let origin = path.display().to_string();
    let report = replay(&dump, &origin).map_err(|e| anyhow::anyhow!("{origin}: {e}"))?;
    Ok((dump, report))
}
