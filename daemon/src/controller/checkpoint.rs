//! The controller's checkpoint: everything the next cycles depend on
//! besides the config, encoded into a [`Checkpoint`] (the flight recorder
//! stores it; docs/flight-recorder.md, "Checkpoints"), and a controller
//! restored from one, ruckig's cache included, so that replaying the
//! records from its cycle on reproduces the original run bit for bit.

// ActionChunk and MAX_CHUNK come through the controller's imports: the
// planner contract is imported in one place.
use super::{ActionChunk, ChunkCursor, Controller, MAX_CATCH_UP_PERIODS, MAX_CHUNK};
use ndap_config::Config;
use ndap_rt::codec::{Decoder, FixedSink, RestoreError, Sink, restore_bool};
use ndap_rt::recorder::{Checkpoint, decode_command, decode_state, encode_command, encode_state};

/// Version of the controller checkpoint's encoding (its first u32).
/// Version 2 adds the period clock; version 1 (period = cycle) is read.
pub const CHECKPOINT_VERSION: u32 = 2;

impl Controller {
    /// The controller as a checkpoint before cycle `counters.cycles` holds
    /// it. Call between cycles, with no inputs handed over since the last
    /// one. No allocation.
    pub fn save_checkpoint(&self, into: &mut Checkpoint) -> Result<(), RestoreError> {
        if self.encode_checkpoint(into) {
            Ok(())
        } else {
            Err(RestoreError::new(
                "controller",
                "the state does not fit in a checkpoint",
            ))
        }
    }

    /// [`Self::save_checkpoint`] without building an error (which
    /// allocates): the servo thread's form. False if the state did not fit.
    pub(super) fn encode_checkpoint(&self, into: &mut Checkpoint) -> bool {
        into.cycle = self.counters.cycles;
        let mut sink = FixedSink::new(&mut into.bytes);
        self.save_state(&mut sink);
        let fits = !sink.overflowed();
        into.len = if fits { sink.len() as u32 } else { 0 };
        fits
    }

    /// A controller built from `config` and put into the state `checkpoint`
    /// holds, ruckig's cache included, so that replaying the records from
    /// `checkpoint.cycle` on reproduces the original run bit for bit.
    pub fn from_checkpoint(config: &Config, checkpoint: &Checkpoint) -> Result<Self, RestoreError> {
        let mut c = Self::new(config);
        let mut d = Decoder::new(checkpoint.payload());
        c.restore_state(&mut d, checkpoint.cycle)?;
        if d.overran() {
            return Err(RestoreError::new("controller", "the checkpoint ends early"));
        }
        if d.remaining() != 0 {
            return Err(RestoreError::new(
                "controller",
                format!("{} bytes left over after the state", d.remaining()),
            ));
        }
        if c.counters.cycles != checkpoint.cycle {
            return Err(RestoreError::new(
                "controller",
                format!(
                    "the state is of cycle {}, but the checkpoint says {}",
                    c.counters.cycles, checkpoint.cycle
                ),
            ));
        }
        Ok(c)
    }

    /// Everything the next cycles depend on besides the config, in a fixed
    /// order (docs/flight-recorder.md, "Checkpoints").
    fn save_state(&self, out: &mut impl Sink) {
        out.put_u32(CHECKPOINT_VERSION);
        out.put_u64(self.period);
        self.smoother.save_state(out);
        self.supervisor.save_state(out);
        out.put_bool(self.last_seq.is_some());
        out.put_u64(self.last_seq.unwrap_or(0));
        encode_state(out, &self.state);
        out.put_bool(self.have_state);
        out.put_u32(self.episode);
        out.put_f64s(&self.ik_q);
        encode_command(out, &self.command);
        let c = &self.counters;
        for v in [
            c.cycles,
            c.rejected_states,
            c.commands_published,
            c.ik_failures,
            c.smoothing_errors,
            c.source_changes,
        ] {
            out.put_u64(v);
        }
        for b in [
            self.smoothing_failed,
            self.stopped,
            self.goal_reached,
            self.exit_requested,
        ] {
            out.put_bool(b);
        }
        out.put_f64s(&self.last_target);
        out.put_f64s(&self.ik_target);
        out.put_bool(self.ik_converged);
        out.put_bool(self.chunk.is_some());
        let cursor = self.chunk.unwrap_or(ChunkCursor {
            chunk: ActionChunk::default(),
            started_period: 0,
            exhausted_reported: false,
        });
        out.put_u32(cursor.chunk.len as u32);
        for t in &cursor.chunk.targets_m {
            out.put_f64s(t);
        }
        out.put_u64(cursor.started_period);
        out.put_bool(cursor.exhausted_reported);
        out.put_u64(self.run_id);
    }

    /// `cycle`: the checkpoint's cycle, which bounds the period clock and
    /// with it ruckig's cache (one smoother call per period).
    fn restore_state(&mut self, d: &mut Decoder<'_>, cycle: u64) -> Result<(), RestoreError> {
        const PART: &str = "controller";
        let version = d.u32();
        self.period = match version {
            // Version-1 controllers advanced one period per cycle.
            1 => cycle,
            CHECKPOINT_VERSION => d.u64(),
            _ => {
                return Err(RestoreError::new(
                    PART,
                    format!(
                        "checkpoint version {version}; this build reads 1 to {CHECKPOINT_VERSION}"
                    ),
                ));
            }
        };
        let most = cycle.saturating_mul(MAX_CATCH_UP_PERIODS + 1);
        if self.period < cycle || self.period > most {
            return Err(RestoreError::new(
                PART,
                format!(
                    "period {} at cycle {cycle}; valid are {cycle} to {most} (1 to {} periods a cycle)",
                    self.period,
                    MAX_CATCH_UP_PERIODS + 1
                ),
            ));
        }
        self.smoother.restore_state(d, self.period)?;
        self.supervisor.restore_state(d)?;
        let has_seq = restore_bool(d, PART, "last_seq present")?;
        let seq = d.u64();
        self.last_seq = has_seq.then_some(seq);
        self.state = decode_state(d);
        self.have_state = restore_bool(d, PART, "have_state")?;
        self.episode = d.u32();
        d.f64s(&mut self.ik_q);
        self.command = decode_command(d);
        let c = &mut self.counters;
        for v in [
            &mut c.cycles,
            &mut c.rejected_states,
            &mut c.commands_published,
            &mut c.ik_failures,
            &mut c.smoothing_errors,
            &mut c.source_changes,
        ] {
            *v = d.u64();
        }
        self.smoothing_failed = restore_bool(d, PART, "smoothing_failed")?;
        self.stopped = restore_bool(d, PART, "stopped")?;
        self.goal_reached = restore_bool(d, PART, "goal_reached")?;
        self.exit_requested = restore_bool(d, PART, "exit_requested")?;
        d.f64s(&mut self.last_target);
        d.f64s(&mut self.ik_target);
        self.ik_converged = restore_bool(d, PART, "ik_converged")?;
        let has_chunk = restore_bool(d, PART, "chunk present")?;
        let mut chunk = ActionChunk {
            len: d.u32() as usize,
            ..ActionChunk::default()
        };
        for t in &mut chunk.targets_m {
            d.f64s(t);
        }
        let started_period = d.u64();
        let exhausted_reported = restore_bool(d, PART, "chunk exhausted_reported")?;
        if has_chunk && !(1..=MAX_CHUNK).contains(&chunk.len) {
            return Err(RestoreError::new(
                PART,
                format!("chunk length {}; valid are 1 to {MAX_CHUNK}", chunk.len),
            ));
        }
        self.chunk = has_chunk.then_some(ChunkCursor {
            chunk,
            started_period,
            exhausted_reported,
        });
        self.run_id = d.u64();
        Ok(())
    }
}
