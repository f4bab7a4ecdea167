//! The servo cycle's logic, free of I/O and clocks: one accepted (or absent)
//! RobotState in, at most one JointCommand out.
//!
//! Order per cycle (`docs/architecture.md`, "Data flow"): validate the newest state, step
//! the supervisor, pick the set-point for its state (IK for task-space
//! targets), smooth it with ruckig under the planning limits, enforce the
//! hardware limits, and emit the command. Because it holds no clock and does
//! no I/O, the same inputs always give the same commands, which is what the
//! allocation test and the flight-recorder replay rely on.
//!
//! Flight recorder: every input handed to the controller between two cycles
//! (operator requests, a state-source change, the exit request, a planner
//! chunk) and every cycle's received state and command are collected into
//! one [`CycleRecord`] per cycle, written to the attached recorder ring
//! (allocation-free), and [`Controller::replay`] re-applies such a record.
//! Replay applies a record's inputs in the canonical order (requests,
//! source change, exit, chunk, then the cycle), which is the order the
//! servo loop and the lockstep rig use; a caller that deviates is flagged
//! in the record (`ORDER_VIOLATED`) rather than replayed wrongly.
//!
//! `checkpoint` (`controller/checkpoint.rs`): the controller's whole state
//! as a flight-recorder checkpoint, and a controller restored from one.

use ndap_config::Config;
use ndap_rt::kinematics::{IkReport, Kinematics, MAX_DOF};
use ndap_rt::limits::{CommandReport, JointSmoother, TrackError};
use ndap_rt::plan::{ActionChunk, MAX_CHUNK, TaskState};
use ndap_rt::profile::{hardware_limits, joint_bounds, kinematics_for};
use ndap_rt::recorder::{
    Checkpoint, CycleRecord, MAX_REQUESTS, RecordWriter, RecordedRequest, flags as rec_flags,
    outcome,
};
use ndap_rt::smoothing::{SmoothingStatus, StagingCounters};
use ndap_rt::supervisor::{
    CommandMode, CycleFacts, Refusal, Request, Supervisor, SupervisorConfig, SupervisorState,
    Transition,
};
use ndap_rt::task::Pose2;
use ndap_rt::task::pusht::TABLE_SIZE;
use ndap_rt::wire::{
    Freshness, JointBounds, JointCommand, RobotState, WIRE_ERROR_KINDS, WireError, check_sequence,
    mode, status, validate_state,
};

/// Distance at which a GOTO counts as arrived, m.
pub const GOTO_TOLERANCE_M: f64 = 0.0005;

/// Counters the status report shows. Plain integers: the servo thread
/// increments them, the status snapshot copies them.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Counters {
    pub cycles: u64,
    pub rejected_states: u64,
    pub commands_published: u64,
    pub ik_failures: u64,
    pub smoothing_errors: u64,
    pub source_changes: u64,
}

/// What the state stream looked like: RUN's preconditions and the
/// rejected states by reason (status only).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StreamCounters {
    /// Accepted states with `object_valid = 0`.
    pub object_invalid_states: u64,
    /// Changes of the robot's `episode` (each one resynchronised the
    /// trajectory to the measured joints).
    pub episode_changes: u64,
    /// Rejected states by [`WireError::code`] (index `code - 1`). Their
    /// sum is `Counters::rejected_states`, except on a controller restored
    /// from a checkpoint, which starts these over.
    pub rejected_by_reason: [u64; WIRE_ERROR_KINDS],
}

/// Something worth a log line, recorded as plain data for the event ring.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    Transition {
        transition: Transition,
        cycle: u64,
    },
    Refused {
        refusal: Refusal,
        cycle: u64,
    },
    StateRejected {
        error: WireError,
        cycle: u64,
    },
    IkFailed {
        report: IkReport,
        cycle: u64,
    },
    SmoothingFailed {
        error: TrackError,
        cycle: u64,
    },
    StateSourceChanged {
        cycle: u64,
    },
    /// The planner's chunk ran out before a new one arrived: holding its
    /// last target.
    ChunkExhausted {
        cycle: u64,
    },
}

/// An IK answer [`Controller::stage_next_cycle`] computed for the next
/// cycle, with the inputs it was computed from. The solver's answer is a
/// function of its seed and target only (the kinematics are fixed at
/// start-up and `solve` changes none of their fields), so a cycle whose
/// seed and target are bit for bit these takes `out` and `report` instead
/// of solving again.
#[derive(Debug, Clone, Copy)]
struct StagedIk {
    seed: [f64; MAX_DOF],
    target: [f64; 2],
    out: [f64; MAX_DOF],
    report: IkReport,
}

impl StagedIk {
    /// Solved from exactly `seed` and `target` (bit for bit: signed zeros
    /// and NaN payloads included).
    fn solved_from(&self, seed: &[f64; MAX_DOF], target: [f64; 2]) -> bool {
        fn same(a: &[f64], b: &[f64]) -> bool {
            a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
        }
        same(&self.seed, seed) && same(&self.target, &target)
    }
}

/// What the cycles did with the IK answers [`Controller::stage_next_cycle`]
/// computed: answers staged, and answers a cycle used instead of solving
/// (not in the checkpoint: no command depends on them).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StagedIkCounters {
    pub staged: u64,
    pub used: u64,
}

/// Why a recorded cycle cannot be replayed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReplayRefusal {
    #[error(
        "cycle {cycle}: {dropped} operator requests arrived between two cycles beyond the {MAX_REQUESTS} a record keeps, so its inputs are incomplete"
    )]
    RequestsDropped { cycle: u64, dropped: u32 },
    #[error(
        "cycle {cycle}: its inputs were handed over out of the canonical order (requests, source change, exit, chunk)"
    )]
    OrderViolated { cycle: u64 },
    #[error("cycle {cycle}: request {index} has unknown op code {op}")]
    UnknownRequest { cycle: u64, index: usize, op: u32 },
}

/// Inputs handed over between two cycles, in the order they must come.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum InputStage {
    Requests,
    SourceChange,
    Exit,
    Chunk,
}

fn request_op(r: &Request) -> RecordedRequest {
    use ndap_rt::wire::control_op as op;
    let (code, [x, y]) = match *r {
        Request::Goto(t) => (op::GOTO, t),
        Request::Hold => (op::HOLD, [0.0; 2]),
        Request::Start => (op::START, [0.0; 2]),
        Request::Stop => (op::STOP, [0.0; 2]),
        Request::Reset => (op::RESET, [0.0; 2]),
    };
    RecordedRequest {
        op: code,
        result: outcome::OK,
        x,
        y,
    }
}

fn request_from(r: &RecordedRequest) -> Option<Request> {
    use ndap_rt::wire::control_op as op;
    Some(match r.op {
        op::GOTO => Request::Goto([r.x, r.y]),
        op::HOLD => Request::Hold,
        op::START => Request::Start,
        op::STOP => Request::Stop,
        op::RESET => Request::Reset,
        _ => return None,
    })
}

/// Why a chunk was not taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ChunkRefused {
    #[error("not in RUN")]
    NotRunning,
    #[error("the chunk is empty, too long, not finite or off the table")]
    Invalid,
}

/// The action chunk RUN executes: step `i` is the pusher target for the
/// `i`-th planner period after the state it was planned from.
#[derive(Debug, Clone, Copy)]
struct ChunkCursor {
    chunk: ActionChunk,
    /// The controller period its step 0 is due at: the cycle after the
    /// state the planner read, which is the cycle that took the chunk when
    /// the planner stepped right before it (lockstep), and earlier when
    /// the chunk arrived late (a planner thread that took 30 ms).
    started_period: u64,
    exhausted_reported: bool,
}

/// What the smoother does in a cycle that commands motion.
#[derive(Debug, Clone, Copy)]
enum Motion {
    Track,
    Brake,
}

/// Most periods one cycle catches up on (see [`MAX_CATCH_UP_PERIODS`]).
/// Catching up runs the smoother once per period (~0.4 µs each in
/// `benches/controller_cycle.rs`: 40.7 µs for 100), so this also bounds
/// the cycle's extra work.
pub use ndap_rt::clock::MAX_CATCH_UP_PERIODS;

mod checkpoint;
pub use checkpoint::CHECKPOINT_VERSION;

pub struct Controller {
    kin: Kinematics,
    smoother: JointSmoother,
    supervisor: Supervisor,
    bounds: JointBounds,
    n_joints: usize,
    last_seq: Option<u64>,
    /// The newest *accepted* state: the only state a command is ever built
    /// from. A rejected message never overwrites it.
    state: RobotState,
    have_state: bool,
    episode: u32,
    ik_q: [f64; MAX_DOF],
    command: JointCommand,
    counters: Counters,
    /// What the status shows about the state stream. Not in the checkpoint:
    /// no command depends on it.
    stream: StreamCounters,
    /// Facts learned while computing the previous command, fed to the next
    /// supervisor step (the supervisor steps before the command is made).
    smoothing_failed: bool,
    stopped: bool,
    goal_reached: bool,
    exit_requested: bool,
    /// The last GOTO target (shown while holding at it).
    last_target: [f64; 2],
    /// The target `ik_q` solves, and whether it converged on it.
    ik_target: [f64; 2],
    ik_converged: bool,
    /// The IK answer staged for the next cycle (taken by it, used or not).
    staged_ik: Option<StagedIk>,
    staged_ik_counters: StagedIkCounters,
    /// Servo cycles per planner period (one chunk step).
    cycles_per_step: u64,
    /// The controller's clock: control periods since start-up, the cycles
    /// plus the periods the loop slept through between them. Trajectory
    /// time, the chunk schedule and command numbers follow it, so that a
    /// stall does not leave the commanded motion behind real time (which
    /// the arm, extrapolating on its own clock, would feel as a jump back).
    period: u64,
    chunk: Option<ChunkCursor>,
    /// A chunk was taken since the last cycle, planned from a state this
    /// many periods old: the next cycle, less that age, is its step 0.
    chunk_taken: Option<u64>,
    /// Entries into RUN so far: tags the planner's chunks with their RUN.
    run_id: u64,
    /// Flight recorder: the inputs collected since the last cycle (becomes
    /// that cycle's record), the last finished record, and the ring.
    pending: CycleRecord,
    stage: InputStage,
    record: CycleRecord,
    recorder: Option<RecordWriter>,
    /// The checkpoint being written (allocated with the recorder, reused).
    checkpoint: Option<Box<Checkpoint>>,
}

impl Controller {
    pub fn new(config: &Config) -> Self {
        let limits = hardware_limits(config.robot.profile);
        let dt = 1.0 / f64::from(config.servo_loop.rate_hz);
        let kin = kinematics_for(&config.robot);
        let n_joints = kin.n_joints();
        let mut smoother = JointSmoother::new(limits, config.robot.limit_scale, dt)
            .expect("limit_scale and rate_hz are validated by the config");
        if config.servo_loop.stage_trajectories {
            smoother
                .enable_staging()
                .expect("a second ruckig instance (out of memory?)");
        }
        Self {
            smoother,
            supervisor: Supervisor::new(SupervisorConfig::from(&config.safety)),
            bounds: joint_bounds(limits, config.safety.state_velocity_tolerance),
            n_joints,
            last_seq: None,
            state: RobotState::zeroed(),
            have_state: false,
            episode: 0,
            ik_q: kin.ready(),
            command: JointCommand {
                n_joints: n_joints as u32,
                ..JointCommand::zeroed()
            },
            counters: Counters::default(),
            stream: StreamCounters::default(),
            smoothing_failed: false,
            stopped: false,
            goal_reached: false,
            exit_requested: false,
            last_target: [f64::NAN; 2],
            ik_target: [f64::NAN; 2],
            ik_converged: false,
            staged_ik: None,
            staged_ik_counters: StagedIkCounters::default(),
            cycles_per_step: u64::from(config.servo_loop.rate_hz / config.planner.rate_hz.max(1))
                .max(1),
            period: 0,
            chunk: None,
            chunk_taken: None,
            run_id: 0,
            pending: CycleRecord::zeroed(),
            stage: InputStage::Requests,
            record: CycleRecord::zeroed(),
            recorder: None,
            checkpoint: None,
            kin,
        }
    }

    /// Every cycle from now on is written to `writer`'s ring, and a
    /// checkpoint of the whole controller every
    /// `FlightRecorder::checkpoint_every` cycles. Attach at start-up (this
    /// allocates the checkpoint buffer); a replay starts from the first
    /// checkpoint in a dump's window, or from cycle 0.
    pub fn attach_recorder(&mut self, writer: RecordWriter) {
        self.recorder = Some(writer);
        self.checkpoint = Some(Box::new(Checkpoint::zeroed()));
    }

    /// The record of the last cycle (its inputs, command and mode).
    pub fn last_record(&self) -> &CycleRecord {
        &self.record
    }

    /// The control periods since the previous cycle (1 on time; see
    /// `Wakeup::periods`): the next cycle advances the trajectory, the chunk
    /// schedule and the command number by that much (by at most 1 +
    /// [`MAX_CATCH_UP_PERIODS`] for the trajectory). The stale window still
    /// counts cycles: on waking, the newest state decides, and the arm's own
    /// missed-command limit guards against a stalled loop. Without a
    /// call a cycle is one period, as in lockstep and state-triggered loops.
    pub fn note_periods(&mut self, periods: u64) {
        self.pending.periods = u32::try_from(periods.max(1)).unwrap_or(u32::MAX);
    }

    /// The next cycle's timings, for its record (the controller itself
    /// reads no clock).
    pub fn note_timing(&mut self, wake_ns: u64, latency_ns: u64, prev_compute_ns: u64) {
        self.pending.wake_ns = wake_ns;
        self.pending.latency_ns = latency_ns;
        self.pending.prev_compute_ns = prev_compute_ns;
    }

    /// Notes that an input of `stage` was handed over.
    fn input_stage(&mut self, stage: InputStage) {
        if stage < self.stage {
            self.pending.flags |= rec_flags::ORDER_VIOLATED;
        }
        self.stage = stage;
    }

    /// Re-runs one recorded cycle on this controller: its requests, source
    /// change, exit request and chunk in the canonical order, then the
    /// cycle on its recorded state. Returns the record this run made, to
    /// compare with the recorded one.
    pub fn replay(&mut self, rec: &CycleRecord) -> Result<&CycleRecord, ReplayRefusal> {
        let cycle = rec.cycle;
        if rec.requests_dropped > 0 {
            return Err(ReplayRefusal::RequestsDropped {
                cycle,
                dropped: rec.requests_dropped,
            });
        }
        if rec.has(rec_flags::ORDER_VIOLATED) {
            return Err(ReplayRefusal::OrderViolated { cycle });
        }
        let mut ignore = |_: Event| {};
        let n = (rec.n_requests as usize).min(MAX_REQUESTS);
        for (index, r) in rec.requests[..n].iter().enumerate() {
            let request = request_from(r).ok_or(ReplayRefusal::UnknownRequest {
                cycle,
                index,
                op: r.op,
            })?;
            let _ = self.request(request, &mut ignore);
        }
        if rec.has(rec_flags::SOURCE_CHANGED) {
            self.state_source_changed(&mut ignore);
        }
        if rec.has(rec_flags::EXIT_REQUESTED) {
            self.request_exit();
        }
        if rec.has(rec_flags::CHUNK_OFFERED) {
            let chunk = ActionChunk {
                len: rec.chunk_len as usize,
                targets_m: rec.chunk_targets_m,
            };
            let _ = self.set_chunk(&chunk, u64::from(rec.chunk_age));
        }
        self.note_timing(rec.wake_ns, rec.latency_ns, rec.prev_compute_ns);
        self.note_periods(u64::from(rec.periods));
        let received = rec.has(rec_flags::STATE_RECEIVED).then_some(&rec.state);
        self.cycle(received, &mut ignore);
        Ok(&self.record)
    }

    /// Hands RUN a new action chunk; it replaces the current one from this
    /// cycle on. Refused outside RUN and for a chunk that is not finite and
    /// on the table: a bad plan never reaches a command.
    ///
    /// `age_periods`: how many periods ago the planner read the state the
    /// chunk was planned from ([`Self::period`] now, less the period of
    /// that state). The chunk keeps the planner's schedule: its step 0 is
    /// due at that state's next period, so a chunk that took the planner
    /// 30 ms starts 30 ms into its first step, and steps whose time has
    /// passed are skipped, as they are when the planner steps in lockstep
    /// (age 0). Without it every late chunk would shift the whole plan by
    /// the planner's latency, and the pusher would reach each of its
    /// targets that much later than the plan assumed.
    pub fn set_chunk(&mut self, chunk: &ActionChunk, age_periods: u64) -> Result<(), ChunkRefused> {
        // The record keeps the age as u32; replay must see the same value.
        let age = age_periods.min(u64::from(u32::MAX));
        let result = self.take_chunk(chunk, age);
        self.input_stage(InputStage::Chunk);
        let p = &mut self.pending;
        p.flags |= rec_flags::CHUNK_OFFERED;
        p.chunk_age = age as u32;
        p.chunk_len = u32::try_from(chunk.len).unwrap_or(u32::MAX);
        p.chunk_targets_m = chunk.targets_m;
        p.chunk_result = match result {
            Ok(()) => outcome::OK,
            Err(ChunkRefused::NotRunning) => outcome::CHUNK_NOT_RUNNING,
            Err(ChunkRefused::Invalid) => outcome::CHUNK_INVALID,
        };
        result
    }

    fn take_chunk(&mut self, chunk: &ActionChunk, age: u64) -> Result<(), ChunkRefused> {
        if self.supervisor.state() != SupervisorState::Run {
            return Err(ChunkRefused::NotRunning);
        }
        if !chunk.is_valid(TABLE_SIZE, 0.0) || chunk.len > MAX_CHUNK {
            return Err(ChunkRefused::Invalid);
        }
        self.chunk = Some(ChunkCursor {
            chunk: *chunk,
            // Set by the next cycle, from its period less `age`.
            started_period: self.period,
            exhausted_reported: false,
        });
        self.chunk_taken = Some(age);
        Ok(())
    }

    /// What the accepted states said about RUN's preconditions.
    pub fn stream_counters(&self) -> &StreamCounters {
        &self.stream
    }

    /// The newest accepted state's `episode` and `object_valid`.
    pub fn episode_and_object_valid(&self) -> (u32, u32) {
        (self.episode, self.state.object_valid)
    }

    /// Why RUN's pusher is not moving right now, as
    /// [`ndap_rt::wire::run_blocker`] bits (0: nothing is missing).
    pub fn run_blockers(&self) -> u32 {
        use ndap_rt::wire::run_blocker;
        let mut bits = 0;
        if !self.have_state {
            bits |= run_blocker::NO_STATE;
        } else if self.state.object_valid == 0 {
            bits |= run_blocker::NO_OBJECT_POSE;
        }
        if self.supervisor.state() == SupervisorState::Run && self.chunk.is_none() {
            bits |= run_blocker::NO_CHUNK;
        }
        bits
    }

    /// The controller's period clock (see the field): what a planner input
    /// is stamped with, so a chunk's age can be told when it arrives.
    pub fn period(&self) -> u64 {
        self.period
    }

    /// Entries into RUN so far (the current RUN's number while in RUN).
    pub fn run_id(&self) -> u64 {
        self.run_id
    }

    /// What the planner sees: the newest accepted state's object pose and
    /// pusher, if the object pose is valid.
    pub fn task_state(&self) -> Option<TaskState> {
        if !self.have_state || self.state.object_valid == 0 {
            return None;
        }
        let [x, y, theta] = self.state.object_pose;
        Some(TaskState {
            block: Pose2::new(x, y, theta),
            pusher_xy: self.state.ee_xy,
        })
    }

    /// The target Track follows: the chunk's in RUN, the operator's in GOTO.
    fn track_target(&mut self, events: &mut impl FnMut(Event)) -> Option<[f64; 2]> {
        if self.supervisor.state() == SupervisorState::Run {
            self.run_target(events)
        } else {
            self.supervisor.goto_target()
        }
    }

    /// The chunk target the next cycle will track in RUN (None before the
    /// first chunk of the RUN): what an episode recording labels the
    /// planner period with.
    pub fn next_chunk_target(&self) -> Option<[f64; 2]> {
        let cursor = self.chunk.as_ref()?;
        let next = self.period + u64::from(self.pending.periods.max(1));
        // A chunk taken since the last cycle: its step 0 is the next
        // cycle's period less its age.
        let started = match self.chunk_taken {
            Some(age) => next.saturating_sub(age),
            None => cursor.started_period,
        };
        let step = (next.saturating_sub(started) / self.cycles_per_step) as usize;
        Some(cursor.chunk.targets_m[step.min(cursor.chunk.len - 1)])
    }

    /// RUN's current set-point: the chunk step for this planner period,
    /// the last step once the chunk ran out, None before the first chunk.
    fn run_target(&mut self, events: &mut impl FnMut(Event)) -> Option<[f64; 2]> {
        let cycle = self.counters.cycles;
        let cursor = self.chunk.as_mut()?;
        let step =
            (self.period.saturating_sub(cursor.started_period) / self.cycles_per_step) as usize;
        if step >= cursor.chunk.len && !cursor.exhausted_reported {
            cursor.exhausted_reported = true;
            events(Event::ChunkExhausted { cycle });
        }
        Some(cursor.chunk.targets_m[step.min(cursor.chunk.len - 1)])
    }

    pub fn supervisor(&self) -> &Supervisor {
        &self.supervisor
    }
    pub fn counters(&self) -> &Counters {
        &self.counters
    }
    /// The smoothing stage's own counters (tracks, brakes, guard brakes,
    /// ruckig errors).
    pub fn smoother_counters(&self) -> &ndap_rt::limits::SmootherCounters {
        self.smoother.counters()
    }
    /// What [`Self::stage_next_cycle`] did: trajectories staged, used,
    /// discarded (all zero with `loop.stage_trajectories = false`).
    pub fn staging_counters(&self) -> StagingCounters {
        self.smoother.staging_counters()
    }
    /// IK answers [`Self::stage_next_cycle`] computed, and those a cycle
    /// used instead of solving (all zero without staging).
    pub fn staged_ik_counters(&self) -> StagedIkCounters {
        self.staged_ik_counters
    }
    pub fn last_state(&self) -> Option<&RobotState> {
        self.have_state.then_some(&self.state)
    }
    /// The current task-space target, m: the GOTO target while moving and
    /// while holding at it; NaN when there is none.
    pub fn target_xy(&self) -> [f64; 2] {
        match self.supervisor.state() {
            SupervisorState::Goto | SupervisorState::Hold => self.last_target,
            _ => [f64::NAN; 2],
        }
    }
    /// Pusher position from the newest accepted state, m.
    pub fn ee_xy(&self) -> [f64; 2] {
        self.state.ee_xy
    }

    /// An operator request (from ndapctl, via the non-real-time thread).
    /// Applied after the cycle's supervisor step; takes effect next cycle.
    pub fn request(
        &mut self,
        request: Request,
        events: &mut impl FnMut(Event),
    ) -> Result<(), Refusal> {
        let result = self.apply_request(request, events);
        self.input_stage(InputStage::Requests);
        let p = &mut self.pending;
        let n = p.n_requests as usize;
        if n < MAX_REQUESTS {
            p.requests[n] = RecordedRequest {
                result: outcome::request_result(result),
                ..request_op(&request)
            };
            p.n_requests += 1;
        } else {
            p.requests_dropped += 1;
        }
        result
    }

    fn apply_request(
        &mut self,
        request: Request,
        events: &mut impl FnMut(Event),
    ) -> Result<(), Refusal> {
        let cycle = self.counters.cycles;
        // RUN would be accepted and then hold still: the planner only runs
        // on a valid pose (`Self::task_state`).
        if matches!(request, Request::Start) && self.have_state && self.state.object_valid == 0 {
            let refusal = Refusal::NoObjectPose;
            events(Event::Refused { refusal, cycle });
            return Err(refusal);
        }
        match self.supervisor.handle_request(request) {
            Ok(transition) => {
                match request {
                    // An explicit hold keeps the current position, not a target.
                    Request::Hold => self.last_target = [f64::NAN; 2],
                    // The accepted target shows at once (in the reply and the
                    // snapshot written right after a request), not only from
                    // the next tracking cycle on.
                    Request::Goto(_) => {
                        if let Some(target) = self.supervisor.goto_target() {
                            self.last_target = target;
                        }
                    }
                    _ => {}
                }
                if transition.is_event() {
                    events(Event::Transition { transition, cycle });
                }
                self.after_transition(&transition);
                Ok(())
            }
            Err(refusal) => {
                events(Event::Refused { refusal, cycle });
                Err(refusal)
            }
        }
    }

    /// SIGTERM: brake to a stop, then [`Self::wants_exit`] turns true.
    pub fn request_exit(&mut self) {
        self.input_stage(InputStage::Exit);
        self.pending.flags |= rec_flags::EXIT_REQUESTED;
        self.exit_requested = true;
    }

    pub fn wants_exit(&self) -> bool {
        self.supervisor.wants_exit()
    }

    /// A new publisher appeared on the state service (robot driver or
    /// simulator restarted): its sequence numbers start again.
    pub fn state_source_changed(&mut self, events: &mut impl FnMut(Event)) {
        self.input_stage(InputStage::SourceChange);
        self.pending.flags |= rec_flags::SOURCE_CHANGED;
        self.last_seq = None;
        self.counters.source_changes += 1;
        events(Event::StateSourceChanged {
            cycle: self.counters.cycles,
        });
    }

    /// One servo cycle. `received` is the newest state that arrived since the
    /// last cycle, if any. Returns the command to publish, if any.
    pub fn cycle(
        &mut self,
        received: Option<&RobotState>,
        events: &mut impl FnMut(Event),
    ) -> Option<&JointCommand> {
        let cycle = self.counters.cycles;
        let produced = self.step(received, events);
        self.finish_record(cycle, received, produced);
        produced.then_some(&self.command)
    }

    /// Closes this cycle's record and hands it to the ring (no allocation:
    /// a few hundred bytes copied).
    fn finish_record(&mut self, cycle: u64, received: Option<&RobotState>, produced: bool) {
        let p = &mut self.pending;
        p.cycle = cycle;
        if let Some(s) = received {
            p.flags |= rec_flags::STATE_RECEIVED;
            p.state = *s;
        }
        if produced {
            p.flags |= rec_flags::COMMAND;
            p.command = self.command;
        }
        p.supervisor_state = self.supervisor.state().code();
        if let Some(w) = &self.recorder {
            w.write(p);
        }
        self.record = *p;
        self.pending = CycleRecord::zeroed();
        self.stage = InputStage::Requests;
        if self
            .recorder
            .as_ref()
            .is_some_and(|w| w.checkpoint_due(self.counters.cycles))
            && let Some(mut buf) = self.checkpoint.take()
        {
            // A state too big for a checkpoint is a build error that the
            // unit tests catch (both profiles); the slot is left out then.
            if self.encode_checkpoint(&mut buf)
                && let Some(w) = &self.recorder
            {
                w.write_checkpoint(&buf);
            }
            self.checkpoint = Some(buf);
        }
    }

    /// The cycle proper; true if it produced a command.
    fn step(&mut self, received: Option<&RobotState>, events: &mut impl FnMut(Event)) -> bool {
        let cycle = self.counters.cycles;
        self.counters.cycles += 1;
        // Staged for this cycle only: used below if its inputs match.
        let staged_ik = self.staged_ik.take();
        let periods = u64::from(self.pending.periods.max(1));
        self.period += periods;
        if let Some(age) = self.chunk_taken.take()
            && let Some(cursor) = &mut self.chunk
        {
            cursor.started_period = self.period.saturating_sub(age);
        }
        // Periods the loop slept through, which the trajectory catches up on.
        let catch_up = (periods - 1).min(MAX_CATCH_UP_PERIODS);

        // 1. Validate. Only an accepted state replaces `self.state`.
        let mut fresh = false;
        let mut rejected = false;
        if let Some(s) = received {
            let verdict =
                validate_state(s, &self.bounds).and_then(|()| check_sequence(s.seq, self.last_seq));
            match verdict {
                Ok(Freshness::New) => {
                    fresh = true;
                    self.last_seq = Some(s.seq);
                    self.accept(s);
                }
                Ok(Freshness::Repeat) => {}
                Err(error) => {
                    rejected = true;
                    self.counters.rejected_states += 1;
                    // `code` is 1..=WIRE_ERROR_KINDS: no bounds failure.
                    if let Some(n) = self
                        .stream
                        .rejected_by_reason
                        .get_mut(error.code() as usize - 1)
                    {
                        *n += 1;
                    }
                    events(Event::StateRejected { error, cycle });
                }
            }
        }
        // 2. Supervisor.
        let facts = self.facts(fresh, rejected);
        // Learned from the previous command; this cycle's learns them anew.
        (self.smoothing_failed, self.goal_reached, self.stopped) = (false, false, false);
        let transition = self.supervisor.step(&facts);
        if transition.is_event() {
            events(Event::Transition { transition, cycle });
        }
        self.after_transition(&transition);

        // 3. Set-point, IK, smoothing and limits.
        let mut q = [0.0; MAX_DOF];
        let mut dq = [0.0; MAX_DOF];
        let result = match self.supervisor.command_mode() {
            // INIT: nothing to command from. FAULT after a reflex: the arm
            // ignores commands; follow it so a recovery starts where it
            // stands, but publish nothing.
            CommandMode::Silent => return false,
            CommandMode::FollowMeasured => {
                let _ = self.smoother.sync_to(&self.state.q);
                self.ik_q = self.state.q;
                self.ik_converged = false;
                return false;
            }
            // FAULT after a stale stream or a smoothing failure: the
            // braking already came to rest. A faulted daemon commands
            // nothing; the arm holds by itself and stops after its
            // missed-command limit.
            CommandMode::Brake if self.supervisor.state() == SupervisorState::Fault => {
                return false;
            }
            CommandMode::Brake => self.smooth_over(Motion::Brake, catch_up, &mut q, &mut dq),
            CommandMode::Track => match self.track_target(events) {
                Some(target) => {
                    self.last_target = target;
                    // Once IK has converged on an unchanged target, its
                    // answer stands: re-solving would only let the nullspace
                    // term nudge the joints every cycle, which makes ruckig
                    // replan every cycle (~8 µs) instead of sampling its
                    // trajectory (~0.2 µs).
                    if !self.ik_settled(target) {
                        let mut ik_out = self.ik_q;
                        // The staged answer, if it was solved from this very
                        // seed and target: the same bits a solve would give.
                        let report = match staged_ik {
                            Some(s) if s.solved_from(&self.ik_q, target) => {
                                self.staged_ik_counters.used += 1;
                                ik_out = s.out;
                                s.report
                            }
                            _ => self.kin.solve(&self.ik_q, target, &mut ik_out),
                        };
                        if report.input_valid {
                            self.ik_q = ik_out;
                        }
                        self.ik_target = target;
                        self.ik_converged = report.is_ok();
                        if !report.is_ok() && report.pos_err_m > 0.005 {
                            self.counters.ik_failures += 1;
                            events(Event::IkFailed { report, cycle });
                        }
                    }
                    let r = self.smooth_over(Motion::Track, catch_up, &mut q, &mut dq);
                    if let Ok(rep) = &r {
                        let [x, y] = self.state.ee_xy;
                        let d = ((x - target[0]).powi(2) + (y - target[1]).powi(2)).sqrt();
                        self.goal_reached =
                            rep.status == SmoothingStatus::Finished && d < GOTO_TOLERANCE_M;
                    }
                    r
                }
                // RUN before the planner's first chunk: hold still.
                None => self.smooth_over(Motion::Brake, catch_up, &mut q, &mut dq),
            },
        };
        let mut flags = mode::POSITION;
        match result {
            Ok(report) => {
                if self.supervisor.state() == SupervisorState::Braking
                    || self.supervisor.command_mode() == CommandMode::Brake
                {
                    self.stopped = report.status == SmoothingStatus::Finished;
                }
            }
            Err(TrackError::NotSynced) => return false,
            Err(error) => {
                // The outputs already hold a braking command.
                self.counters.smoothing_errors += 1;
                self.smoothing_failed = true;
                flags |= mode::BRAKING;
                events(Event::SmoothingFailed { error, cycle });
            }
        }
        if self.supervisor.state() == SupervisorState::Braking {
            flags |= mode::BRAKING;
        }

        // 4. The command.
        // Numbered by period: the arm differences a command against the last
        // one over their seq spacing, which then spans the periods between.
        let c = &mut self.command;
        c.seq += periods;
        c.state_seq = self.state.seq;
        c.n_joints = self.n_joints as u32;
        c.q = q;
        c.dq = dq;
        c.mode_flags = flags;
        self.counters.commands_published += 1;
        true
    }

    /// The supervisor's facts for a cycle whose state was `fresh` (a new,
    /// valid one, now `self.state`) or `rejected`; the rest was learned
    /// while computing the previous command.
    fn facts(&self, fresh: bool, rejected: bool) -> CycleFacts {
        // A reflex stop is a robot fault; a communication stop is not (it
        // is what an arm shows before any controller has commanded it).
        let robot_fault = if fresh && self.state.has(status::REFLEX_STOP) {
            self.state.fault_code.max(1)
        } else {
            0
        };
        CycleFacts {
            state_fresh: fresh,
            state_rejected: rejected,
            robot_fault,
            robot_stopped: fresh && self.state.has(status::COMMUNICATION_STOP),
            smoothing_error: self.smoothing_failed,
            goal_reached: self.goal_reached,
            stopped: self.stopped,
            terminate: self.exit_requested,
        }
    }

    /// IK has converged on `target`: its answer stands.
    fn ik_settled(&self, target: [f64; 2]) -> bool {
        self.ik_converged && target == self.ik_target
    }

    /// Between cycles, after this cycle's command is published and the
    /// requests that followed it are applied: if the next cycle's smoother
    /// call is already known and would make ruckig compute a new
    /// trajectory, computes that trajectory now, on the smoother's staging
    /// instance ([`JointSmoother::stage_track`]). This is the servo
    /// thread's work after the publish, off the receive → publish path.
    ///
    /// The next cycle is foreseen as the usual one: on time, with a fresh
    /// state like the last accepted one. Then the supervisor's step is
    /// known (a copy of it takes that step here: GOTO → HOLD on arrival, a
    /// STOP's braking), and so is the target it tracks: the GOTO target
    /// just requested, or the chunk step due next period; and the IK
    /// answer for it (IK is a function of its seed and target), which is
    /// kept for the next cycle: if that cycle solves from the same seed
    /// toward the same target (bit for bit), it takes this answer instead
    /// of solving again. What it
    /// cannot foresee (a chunk taken at the start of the next cycle, a
    /// late cycle, a stale or faulted state, a re-sync) makes the next
    /// cycle's input differ, and that cycle computes its own trajectory,
    /// as it always did. Either way the commands are bit for bit those of
    /// a controller that never stages: only the smoother's staging
    /// instance and [`Self::staging_counters`] change here, nothing that a
    /// command, a record or a checkpoint depends on.
    pub fn stage_next_cycle(&mut self) {
        if !self.smoother.staging_enabled() || !self.have_state {
            return;
        }
        let mut supervisor = self.supervisor;
        let transition = supervisor.step(&self.facts(true, false));
        if transition.requires_resync() {
            return;
        }
        let target = match supervisor.command_mode() {
            CommandMode::Track if supervisor.state() == SupervisorState::Run => {
                self.next_chunk_target()
            }
            CommandMode::Track => supervisor.goto_target(),
            CommandMode::Brake if supervisor.state() != SupervisorState::Fault => None,
            // Nothing is smoothed (FAULT, INIT, following the arm).
            _ => return,
        };
        match target {
            Some(target) => {
                let mut q = self.ik_q;
                if !self.ik_settled(target) {
                    let report = self.kin.solve(&self.ik_q, target, &mut q);
                    // Kept for the next cycle, which uses it if it solves
                    // from the same seed toward the same target.
                    self.staged_ik = Some(StagedIk {
                        seed: self.ik_q,
                        target,
                        out: q,
                        report,
                    });
                    self.staged_ik_counters.staged += 1;
                    if !report.input_valid {
                        q = self.ik_q;
                    }
                }
                self.smoother.stage_track(&q);
            }
            // Braking or holding, or RUN before its first chunk.
            None => {
                self.smoother.stage_brake();
            }
        }
    }

    /// Runs the smoother for `motion` over `catch_up` periods the loop
    /// missed (their commands are not published), then over this cycle's,
    /// whose command `q`/`dq` get. The first error stops it, with the
    /// braking command it leaves in `q`/`dq`.
    fn smooth_over(
        &mut self,
        motion: Motion,
        catch_up: u64,
        q: &mut [f64; MAX_DOF],
        dq: &mut [f64; MAX_DOF],
    ) -> Result<CommandReport, TrackError> {
        let mut remaining = catch_up;
        loop {
            let report = match motion {
                Motion::Track => self.smoother.track(&self.ik_q, q, dq),
                Motion::Brake => self.smoother.brake(q, dq),
            };
            if remaining == 0 || report.is_err() {
                return report;
            }
            remaining -= 1;
        }
    }

    fn after_transition(&mut self, t: &Transition) {
        // A chunk belongs to one RUN; a later RUN waits for a fresh plan.
        if t.changed() && t.to != SupervisorState::Run {
            self.chunk = None;
        }
        if t.changed() && t.to == SupervisorState::Run {
            self.run_id += 1;
        }
        if t.requires_resync() {
            self.resync();
        }
    }

    fn accept(&mut self, s: &RobotState) {
        let new_episode = self.have_state && s.episode != self.episode;
        if new_episode {
            self.stream.episode_changes += 1;
        }
        if s.object_valid == 0 {
            self.stream.object_invalid_states += 1;
        }
        self.state = *s;
        self.have_state = true;
        self.episode = s.episode;
        if new_episode && self.smoother.is_synced() {
            // The arm was placed anew (a simulator reset): continue from the
            // measured joints, or the next command would jump.
            self.resync();
        }
    }

    fn resync(&mut self) {
        if self.have_state {
            let _ = self.smoother.sync_to(&self.state.q);
            self.ik_q = self.state.q;
            self.ik_converged = false;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndap_config::RobotProfile;
    use ndap_rt::profile::settle_ik;

    /// A controller (gantry2 unless told) and a perfect robot that
    /// follows every command.
    struct Rig {
        config: Config,
        controller: Controller,
        state: RobotState,
        events: Vec<Event>,
        kin: Kinematics,
    }

    impl Rig {
        fn new() -> Self {
            Self::with(RobotProfile::Gantry2, true)
        }

        /// For `profile`, with `loop.stage_trajectories = stage`.
        fn with(profile: RobotProfile, stage: bool) -> Self {
            let mut config = Config::shipped_default();
            config.robot.profile = profile;
            config.servo_loop.stage_trajectories = stage;
            let mut kin = kinematics_for(&config.robot);
            let mut state = RobotState::zeroed();
            state.n_joints = kin.n_joints() as u32;
            state.q = settle_ik(&mut kin, [0.2, 0.2]).unwrap();
            state.ee_xy = kin.ee_xy_table(&state.q);
            // A tracked object, as RUN needs (`Refusal::NoObjectPose`).
            state.object_valid = 1;
            state.object_pose = [0.3, 0.3, 0.5];
            Self {
                controller: Controller::new(&config),
                config,
                state,
                events: Vec::new(),
                kin,
            }
        }

        /// One cycle with a fresh state (or `corrupt` applied to a copy).
        fn cycle(&mut self, corrupt: Option<fn(&mut RobotState)>) -> Option<JointCommand> {
            self.state.seq += 1;
            let mut sent = self.state;
            if let Some(f) = corrupt {
                f(&mut sent);
            }
            let events = &mut self.events;
            let c = self
                .controller
                .cycle(Some(&sent), &mut |e| events.push(e))
                .copied();
            if let Some(c) = c {
                self.state.q = c.q;
                self.state.dq = c.dq;
                self.state.ee_xy = self.kin.ee_xy_table(&c.q);
            }
            c
        }

        fn silent_cycle(&mut self) -> Option<JointCommand> {
            let events = &mut self.events;
            self.controller
                .cycle(None, &mut |e| events.push(e))
                .copied()
        }

        fn request(&mut self, r: Request) -> Result<(), Refusal> {
            let events = &mut self.events;
            self.controller.request(r, &mut |e| events.push(e))
        }
    }

    #[test]
    fn a_checkpoint_taken_at_any_cycle_restores_a_controller_that_continues_bit_for_bit() {
        let mut rig = Rig::new();
        let rec = ndap_rt::recorder::FlightRecorder::new(4000);
        rig.controller.attach_recorder(rec.writer().unwrap());
        // Checkpoints every 13 cycles (a stride coprime with the script's
        // events), taken between cycles as the recorder takes them.
        let mut checkpoints = Vec::new();
        for k in 0..3600u64 {
            if k % 13 == 0 {
                let mut c = Box::new(Checkpoint::zeroed());
                rig.controller.save_checkpoint(&mut c).unwrap();
                checkpoints.push(c);
            }
            scripted_run_step(&mut rig, k);
        }
        let records = rec.snapshot().values;
        assert_eq!(records.len(), 3600);
        let mut seen = [false; 7];
        for r in &records {
            seen[r.supervisor_state as usize] = true;
        }
        assert_eq!(
            seen,
            [false, true, true, true, true, true, true],
            "every state but INIT"
        );
        assert!(rig.controller.smoother_counters().brakes > 0);
        // The recorder's own checkpoints are the controller's bytes too.
        let mut own = Vec::new();
        rec.checkpoints_into(&mut own);
        ndap_rt::recorder::checkpoints_in_window(&mut own, &records);
        assert!(own.len() >= 8, "{}", own.len());

        let mut again = Box::new(Checkpoint::zeroed());
        for cp in &checkpoints {
            let mut c = Controller::from_checkpoint(&rig.config, cp)
                .unwrap_or_else(|e| panic!("cycle {}: {e}", cp.cycle));
            c.save_checkpoint(&mut again).unwrap();
            assert!(
                again.payload() == cp.payload(),
                "cycle {}: restore round trip",
                cp.cycle
            );
            for r in &records[cp.cycle as usize..] {
                let replayed = c.replay(r).unwrap();
                if let Some(m) = crate::recording::compare(r, replayed) {
                    panic!("restored at cycle {}: {m}", cp.cycle);
                }
            }
        }
        for cp in &own {
            let mut c = Controller::from_checkpoint(&rig.config, cp).unwrap();
            for r in &records[cp.cycle as usize..] {
                assert_eq!(crate::recording::compare(r, c.replay(r).unwrap()), None);
            }
        }
    }

    /// Cycle `k` of a run through every supervisor state, every kind of
    /// input and both kinds of ruckig call: GOTO, a HOLD mid-motion, RUN on
    /// chunks, STOP, a stale stream into FAULT, RESET, a new episode, a
    /// rejected state.
    fn scripted_run_step(rig: &mut Rig, k: u64) {
        let chunk = |k: u64| {
            let mut c = ActionChunk {
                len: 8,
                ..ActionChunk::default()
            };
            for (i, t) in c.targets_m.iter_mut().enumerate().take(8) {
                let a = (k + i as u64) as f64 * 0.01;
                *t = [0.25 + 0.05 * a.cos(), 0.25 + 0.05 * a.sin()];
            }
            c
        };
        match k {
            10 => rig.request(Request::Goto([0.35, 0.3])).unwrap(),
            400 => rig.request(Request::Hold).unwrap(),
            700 => rig.request(Request::Goto([0.15, 0.2])).unwrap(),
            1500 => rig.request(Request::Start).unwrap(),
            2300 => rig.request(Request::Stop).unwrap(),
            2850 => rig.request(Request::Reset).unwrap(),
            2900 => rig.request(Request::Goto([0.3, 0.35])).unwrap(),
            3200 => rig.state.episode += 1,
            _ => {}
        }
        if (1510..2300).contains(&k) && k % 100 == 10 {
            rig.controller.set_chunk(&chunk(k), 0).unwrap();
        }
        scripted_cycle(rig, k, 2600..2800, 3300);
    }

    /// The cycle of a scripted step: now and then the loop was held up, 2
    /// to 7 periods in one cycle (in GOTO, HOLD, RUN, braking and FAULT
    /// alike); no state in the cycles of `silent` (a stale stream); a
    /// rejected state in cycle `bad`; a good one otherwise.
    fn scripted_cycle(rig: &mut Rig, k: u64, silent: std::ops::Range<u64>, bad: u64) {
        if k % 97 == 5 {
            rig.controller.note_periods(2 + k % 6);
        }
        if silent.contains(&k) {
            rig.silent_cycle();
        } else if k == bad {
            rig.cycle(Some(|s| s.q[0] = f64::NAN));
        } else {
            rig.cycle(None);
        }
    }

    /// Cycle `k` of a run for the staging test: the inputs between cycles
    /// first (requests, the robot's state changes), then `between` (where
    /// the servo loop stages the next cycle's trajectory: after the
    /// requests, before the next cycle's chunk hand-off), then the cycle
    /// with its chunk. GOTO targets given while moving and while holding,
    /// a HOLD mid-motion, RUN on chunks that keep their schedule for a few
    /// steps and chunks that replace them early (planned 0 to 45 periods
    /// ago), STOP, a stale stream into FAULT, RESET, late cycles, a new
    /// episode (a re-sync), a rejected state, and the exit's braking.
    fn staging_run_step(rig: &mut Rig, k: u64, between: impl FnOnce(&mut Rig)) {
        let chunk = |k: u64| {
            let mut c = ActionChunk {
                len: 8,
                ..ActionChunk::default()
            };
            for (i, t) in c.targets_m.iter_mut().enumerate().take(8) {
                let a = (k + 3 * i as u64) as f64 * 0.013;
                *t = [0.26 + 0.06 * a.cos(), 0.24 + 0.05 * a.sin()];
            }
            c
        };
        match k {
            10 => rig.request(Request::Goto([0.35, 0.3])).unwrap(),
            // A new target while moving toward the first.
            150 => rig.request(Request::Goto([0.3, 0.22])).unwrap(),
            400 => rig.request(Request::Hold).unwrap(),
            700 => rig.request(Request::Goto([0.15, 0.2])).unwrap(),
            1100 => rig.request(Request::Goto([0.2, 0.3])).unwrap(),
            1450 => rig.request(Request::Hold).unwrap(),
            1500 => rig.request(Request::Start).unwrap(),
            2600 => rig.request(Request::Stop).unwrap(),
            3150 => rig.request(Request::Reset).unwrap(),
            3200 => rig.request(Request::Goto([0.3, 0.35])).unwrap(),
            3500 => rig.state.episode += 1,
            3700 => rig.request(Request::Goto([0.25, 0.25])).unwrap(),
            3900 => rig.controller.request_exit(),
            _ => {}
        }
        between(rig);
        // Chunks at uneven times: some run through several of their
        // 100-cycle steps, some are replaced within their first.
        const CHUNKS: [(u64, u64); 7] = [
            (1510, 0),
            (1870, 12),
            (1905, 45),
            (2240, 3),
            (2300, 30),
            (2301, 0),
            (2444, 7),
        ];
        if let Some(&(_, age)) = CHUNKS.iter().find(|(at, _)| *at == k) {
            rig.controller.set_chunk(&chunk(k), age).unwrap();
        }
        // And a chunk just when the current one's next step is due: the
        // trajectory staged for that step is thrown away.
        let c = &rig.controller;
        if (2000..2200).contains(&k) && c.next_chunk_target() != Some(c.last_target) {
            rig.controller.set_chunk(&chunk(k + 500), 0).unwrap();
        }
        scripted_cycle(rig, k, 2900..3100, 3600);
    }

    #[test]
    fn staging_the_next_trajectory_changes_no_command_record_or_checkpoint() {
        for profile in [RobotProfile::Gantry2, RobotProfile::Panda7] {
            let mut staged = Rig::with(profile, true);
            let mut plain = Rig::with(profile, false);
            let (mut a, mut b) = (
                Box::new(Checkpoint::zeroed()),
                Box::new(Checkpoint::zeroed()),
            );
            let mut in_cycle = 0u64;
            for k in 0..4000u64 {
                // Between cycles, the checkpoint a recorder would take.
                staged.controller.save_checkpoint(&mut a).unwrap();
                plain.controller.save_checkpoint(&mut b).unwrap();
                assert!(
                    a.payload() == b.payload(),
                    "{profile:?}: checkpoint before cycle {k}"
                );
                let hits = staged.controller.staging_counters().hits;
                let recalculations = staged.controller.smoother_counters().recalculations;
                staging_run_step(&mut staged, k, |r| r.controller.stage_next_cycle());
                staging_run_step(&mut plain, k, |r| r.controller.stage_next_cycle());
                let (rs, rp) = (
                    staged.controller.last_record(),
                    plain.controller.last_record(),
                );
                if let Some(m) = crate::recording::compare(rp, rs) {
                    panic!("{profile:?}: {m}");
                }
                assert!(
                    rs.command == rp.command,
                    "{profile:?}: command of cycle {k}"
                );
                for j in 0..MAX_DOF {
                    assert_eq!(rs.command.q[j].to_bits(), rp.command.q[j].to_bits());
                    assert_eq!(rs.command.dq[j].to_bits(), rp.command.dq[j].to_bits());
                }
                // Events too (an IK failure's report among them).
                assert!(
                    staged.events == plain.events,
                    "{profile:?}: events up to cycle {k}"
                );
                let staged_hits = staged.controller.staging_counters().hits - hits;
                let recalculated =
                    staged.controller.smoother_counters().recalculations - recalculations;
                in_cycle += recalculated.saturating_sub(staged_hits);
            }
            assert_eq!(
                staged.controller.smoother_counters(),
                plain.controller.smoother_counters(),
                "{profile:?}"
            );
            assert_eq!(
                plain.controller.staging_counters(),
                StagingCounters::default()
            );
            assert_eq!(
                plain.controller.staged_ik_counters(),
                StagedIkCounters::default()
            );
            let c = staged.controller.staging_counters();
            let ik = staged.controller.staged_ik_counters();
            let recalculations = staged.controller.smoother_counters().recalculations;
            println!(
                "{profile:?}: {recalculations} recalculations, {in_cycle} of them in the cycle; staging {c:?}; IK {ik:?}"
            );
            // The cycles took staged IK answers (every cycle that used a
            // staged trajectory toward a new target did), and some staged
            // answers went unused (a chunk replaced, a re-sync, late cycles).
            assert!(ik.used > 0 && ik.used < ik.staged, "{profile:?}: {ik:?}");
            // Every state was visited, the exit braked to rest.
            assert!(staged.controller.wants_exit(), "{profile:?}");
            // At most one staged trajectory is still waiting.
            assert!(c.staged - c.hits - c.misses <= 1, "{profile:?}: {c:?}");
            assert_eq!(c.hits + in_cycle, recalculations, "{profile:?}");
            // Most recalculations came staged; the unforeseen ones (new
            // chunks, the re-sync, late cycles) were computed in the cycle.
            assert!(c.hits > recalculations / 2, "{profile:?}: {c:?}");
            assert!(c.misses > 0 && in_cycle > 0, "{profile:?}: {c:?}");
        }
    }

    #[test]
    fn a_checkpoint_fits_for_both_profiles_and_refuses_another_profile() {
        let mut config = Config::shipped_default();
        let mut sizes = Vec::new();
        for profile in [RobotProfile::Panda7, RobotProfile::Gantry2] {
            config.robot.profile = profile;
            let c = Controller::new(&config);
            let mut cp = Box::new(Checkpoint::zeroed());
            c.save_checkpoint(&mut cp).unwrap();
            sizes.push(cp.len);
            assert!(Controller::from_checkpoint(&config, &cp).is_ok());
        }
        println!(
            "checkpoint bytes: panda7 {}, gantry2 {}",
            sizes[0], sizes[1]
        );
        // The panda7 state, restored on a gantry2 controller.
        config.robot.profile = RobotProfile::Panda7;
        let mut cp = Box::new(Checkpoint::zeroed());
        Controller::new(&config).save_checkpoint(&mut cp).unwrap();
        config.robot.profile = RobotProfile::Gantry2;
        let e = Controller::from_checkpoint(&config, &cp).err().unwrap();
        assert!(e.to_string().contains("saved for 7 joints"), "{e}");
        // A truncated one says so.
        cp.len -= 8;
        config.robot.profile = RobotProfile::Panda7;
        let e = Controller::from_checkpoint(&config, &cp).err().unwrap();
        assert!(e.to_string().contains("ends early"), "{e}");
    }

    #[test]
    fn goto_reaches_the_target_and_holds() {
        let mut rig = Rig::new();
        assert!(rig.cycle(None).is_some(), "IDLE publishes a hold");
        assert_eq!(rig.controller.supervisor().state(), SupervisorState::Idle);
        rig.request(Request::Goto([0.3, 0.25])).unwrap();
        for _ in 0..3000 {
            rig.cycle(None).unwrap();
        }
        assert_eq!(rig.controller.supervisor().state(), SupervisorState::Hold);
        assert!((rig.state.q[0] - 0.3).abs() < 1e-6 && (rig.state.q[1] - 0.25).abs() < 1e-6);
        assert_eq!(rig.controller.target_xy(), [0.3, 0.25]);
    }

    #[test]
    fn a_bad_state_never_reaches_a_command() {
        let mut rig = Rig::new();
        rig.cycle(None);
        rig.request(Request::Goto([0.3, 0.3])).unwrap();
        for _ in 0..100 {
            rig.cycle(None);
        }
        let before = rig.controller.counters().rejected_states;
        let good_seq = rig.state.seq;
        let corruptions: [fn(&mut RobotState); 5] = [
            |s| s.q[0] = f64::NAN,
            |s| s.q[1] = 1e12,
            |s| s.dq[0] = f64::INFINITY,
            |s| s.abi_version = 99,
            |s| s.n_joints = 7,
        ];
        for corrupt in corruptions {
            let c = rig
                .cycle(Some(corrupt))
                .expect("still moving on the last good state");
            // The command answers the last *accepted* state and is finite.
            assert_eq!(c.state_seq, good_seq);
            assert!(c.q.iter().chain(c.dq.iter()).all(|v| v.is_finite()));
            assert!(c.q[..2].iter().all(|v| (-0.01..=0.522).contains(v)));
        }
        assert_eq!(rig.controller.counters().rejected_states, before + 5);
        // By reason: abi_version, n_joints, not_finite, out_of_range, seq_regressed.
        assert_eq!(before, 0);
        assert_eq!(
            rig.controller.stream_counters().rejected_by_reason,
            [1, 1, 2, 1, 0]
        );
        assert!(
            rig.events
                .iter()
                .filter(|e| matches!(e, Event::StateRejected { .. }))
                .count()
                >= 5
        );
        // A regressed sequence number is rejected too.
        rig.state.seq -= 10;
        let c = rig.cycle(None).unwrap();
        assert_eq!(c.state_seq, good_seq);
        assert_eq!(
            rig.controller.stream_counters().rejected_by_reason,
            [1, 1, 2, 1, 1]
        );
    }

    #[test]
    fn stale_state_brakes_then_faults_and_goes_silent() {
        let mut rig = Rig::new();
        rig.cycle(None);
        rig.request(Request::Goto([0.45, 0.45])).unwrap();
        for _ in 0..200 {
            rig.cycle(None);
        }
        let mut saw_braking = false;
        let mut silent_at = None;
        for k in 0..2000 {
            let c = rig.silent_cycle();
            if let Some(c) = c {
                assert!(silent_at.is_none(), "published after going silent");
                saw_braking |= c.mode_flags & mode::BRAKING != 0;
                rig.state.q = c.q;
            } else if silent_at.is_none() {
                silent_at = Some(k);
            }
        }
        assert!(saw_braking, "it braked before faulting");
        assert_eq!(rig.controller.supervisor().state(), SupervisorState::Fault);
        assert!(
            silent_at.unwrap() >= 50,
            "stale only after safety.stale_cycles"
        );
        assert!(rig.request(Request::Goto([0.1, 0.1])).is_err());
        // Fresh state again: reset brings it back to IDLE, commanding from
        // where the arm is.
        rig.cycle(None);
        rig.request(Request::Reset).unwrap();
        let c = rig.cycle(None).unwrap();
        assert_eq!(rig.controller.supervisor().state(), SupervisorState::Idle);
        assert!((c.q[0] - rig.state.q[0]).abs() < 1e-9);
    }

    /// Records of a run through GOTO, rejected states, a stale FAULT and a
    /// reset replay bit for bit on a fresh controller.
    #[test]
    fn records_replay_bit_for_bit_on_a_fresh_controller() {
        let mut rig = Rig::new();
        let mut records = Vec::new();
        let mut keep = |rig: &Rig| records.push(*rig.controller.last_record());
        rig.cycle(None);
        keep(&rig);
        rig.request(Request::Goto([0.3, 0.35])).unwrap();
        for k in 0..400 {
            let corrupt: Option<fn(&mut RobotState)> =
                (k % 97 == 5).then_some(|s| s.q[0] = f64::NAN);
            rig.cycle(corrupt);
            keep(&rig);
        }
        for _ in 0..300 {
            if let Some(c) = rig.silent_cycle() {
                rig.state.q = c.q;
            }
            keep(&rig);
        }
        assert_eq!(rig.controller.supervisor().state(), SupervisorState::Fault);
        assert!(
            rig.request(Request::Goto([0.1, 0.1])).is_err(),
            "refused in FAULT"
        );
        rig.cycle(None);
        keep(&rig);
        rig.request(Request::Reset).unwrap();
        rig.request(Request::Goto([0.2, 0.3])).unwrap();
        for _ in 0..300 {
            rig.cycle(None);
            keep(&rig);
        }
        assert!(records.iter().any(|r| r.n_requests == 2));
        assert!(
            records
                .iter()
                .any(|r| r.requests[0].result == Refusal::InFault.code())
        );

        let mut config = Config::shipped_default();
        config.robot.profile = RobotProfile::Gantry2;
        let mut fresh = Controller::new(&config);
        for r in &records {
            let replayed = fresh.replay(r).unwrap();
            assert_eq!(crate::recording::compare(r, replayed), None);
        }
        // And a changed input is noticed: a state made invalid is rejected
        // on replay, so that cycle's command answers the previous state.
        let mut fresh = Controller::new(&config);
        let mut bad = records.clone();
        assert!(bad[150].has(rec_flags::STATE_RECEIVED) && bad[150].state.q[0].is_finite());
        bad[150].state.q[0] = f64::NAN;
        let first = bad
            .iter()
            .find_map(|r| crate::recording::compare(r, fresh.replay(r).unwrap()))
            .expect("a mismatch");
        assert_eq!(
            (first.cycle, first.field.as_str()),
            (150, "command.state_seq")
        );
    }

    #[test]
    fn start_is_refused_without_an_object_pose_and_the_blockers_say_why() {
        use ndap_rt::wire::run_blocker;
        let mut rig = Rig::new();
        assert_eq!(rig.controller.run_blockers(), run_blocker::NO_STATE);
        rig.state.object_valid = 0;
        rig.cycle(None);
        assert_eq!(rig.controller.run_blockers(), run_blocker::NO_OBJECT_POSE);
        assert_eq!(rig.request(Request::Start), Err(Refusal::NoObjectPose));
        assert!(rig.events.contains(&Event::Refused {
            refusal: Refusal::NoObjectPose,
            cycle: 1
        }));
        rig.cycle(None);
        assert_eq!(
            rig.controller.last_record().requests[0].result,
            Refusal::NoObjectPose.code(),
            "the flight record keeps the refusal's code"
        );
        assert_eq!(rig.controller.supervisor().state(), SupervisorState::Idle);
        assert_eq!(rig.controller.stream_counters().object_invalid_states, 2);
        // With a pose, RUN is entered and waits only for its first chunk.
        rig.state.object_valid = 1;
        rig.cycle(None);
        assert_eq!(rig.controller.run_blockers(), 0);
        rig.request(Request::Start).unwrap();
        rig.cycle(None);
        assert_eq!(rig.controller.supervisor().state(), SupervisorState::Run);
        assert_eq!(rig.controller.run_blockers(), run_blocker::NO_CHUNK);
        let chunk = ActionChunk {
            len: 1,
            ..ActionChunk::default()
        };
        rig.controller.set_chunk(&chunk, 0).unwrap();
        rig.cycle(None);
        assert_eq!(rig.controller.run_blockers(), 0);
        // The pose lost mid-RUN: RUN stays, and the status says why it waits.
        rig.state.object_valid = 0;
        rig.cycle(None);
        assert_eq!(rig.controller.supervisor().state(), SupervisorState::Run);
        assert_eq!(rig.controller.run_blockers(), run_blocker::NO_OBJECT_POSE);
        assert_eq!(rig.controller.task_state(), None);
    }

    #[test]
    fn an_episode_change_is_counted_and_shown() {
        let mut rig = Rig::new();
        rig.cycle(None);
        assert_eq!(rig.controller.episode_and_object_valid(), (0, 1));
        rig.state.episode = 7;
        rig.cycle(None);
        rig.cycle(None);
        assert_eq!(rig.controller.episode_and_object_valid(), (7, 1));
        assert_eq!(rig.controller.stream_counters().episode_changes, 1);
    }

    #[test]
    fn inputs_out_of_canonical_order_are_flagged_and_not_replayed() {
        let mut rig = Rig::new();
        rig.cycle(None);
        rig.request(Request::Start).unwrap();
        rig.cycle(None);
        let chunk = ActionChunk {
            len: 1,
            ..ActionChunk::default()
        };
        let _ = rig.controller.set_chunk(&chunk, 0);
        rig.request(Request::Stop).unwrap();
        rig.cycle(None);
        let r = *rig.controller.last_record();
        assert!(r.has(rec_flags::ORDER_VIOLATED));
        let mut config = Config::shipped_default();
        config.robot.profile = RobotProfile::Gantry2;
        assert_eq!(
            Controller::new(&config).replay(&r).unwrap_err(),
            ReplayRefusal::OrderViolated { cycle: r.cycle }
        );
    }

    #[test]
    fn missed_periods_advance_the_chunk_schedule_and_the_command_numbers() {
        let mut rig = Rig::new();
        rig.cycle(None);
        rig.request(Request::Start).unwrap();
        rig.cycle(None);
        let per_step = rig.controller.cycles_per_step;
        // A chunk whose steps are far apart, so the target names its step.
        let mut chunk = ActionChunk {
            len: 4,
            ..ActionChunk::default()
        };
        for (i, t) in chunk.targets_m.iter_mut().enumerate().take(4) {
            *t = [0.1 + 0.05 * i as f64, 0.2];
        }
        rig.controller.set_chunk(&chunk, 0).unwrap();
        let seq0 = rig.cycle(None).unwrap().seq;
        assert_eq!(
            rig.controller.run_target(&mut |_| {}),
            Some(chunk.targets_m[0])
        );
        // Held up for one and a half planner steps: the next cycle is step 1
        // (not still step 0), and its command is numbered for its period.
        let periods = per_step * 3 / 2;
        rig.controller.note_periods(periods);
        let c = rig.cycle(None).unwrap();
        assert_eq!(c.seq, seq0 + periods);
        assert_eq!(rig.controller.last_record().periods, periods as u32);
        assert_eq!(
            rig.controller.run_target(&mut |_| {}),
            Some(chunk.targets_m[1])
        );
        // Back on time: one period a cycle.
        for _ in 0..per_step {
            rig.cycle(None);
        }
        assert_eq!(
            rig.controller.run_target(&mut |_| {}),
            Some(chunk.targets_m[2])
        );
        assert_eq!(rig.controller.last_record().periods, 1);
    }

    #[test]
    fn a_late_chunk_keeps_the_planners_schedule() {
        let mut rig = Rig::new();
        rig.cycle(None);
        rig.request(Request::Start).unwrap();
        let per_step = rig.controller.cycles_per_step;
        // Far enough into the RUN that every age below is a real one (a
        // chunk cannot be older than the controller's clock).
        for _ in 0..10 * per_step {
            rig.cycle(None);
        }
        let mut chunk = ActionChunk {
            len: 4,
            ..ActionChunk::default()
        };
        for (i, t) in chunk.targets_m.iter_mut().enumerate().take(4) {
            *t = [0.1 + 0.05 * i as f64, 0.2];
        }
        // Planned from a state 30 % of a step old: still step 0, and step 1
        // comes that much sooner than for a chunk planned just now.
        let age = per_step * 3 / 10;
        rig.controller.set_chunk(&chunk, age).unwrap();
        assert_eq!(rig.controller.next_chunk_target(), Some(chunk.targets_m[0]));
        rig.cycle(None);
        assert_eq!(rig.controller.last_record().chunk_age, age as u32);
        let target = |rig: &mut Rig| rig.controller.run_target(&mut |_| {});
        assert_eq!(target(&mut rig), Some(chunk.targets_m[0]));
        for _ in 1..per_step - age {
            rig.cycle(None);
        }
        assert_eq!(target(&mut rig), Some(chunk.targets_m[0]));
        rig.cycle(None);
        assert_eq!(target(&mut rig), Some(chunk.targets_m[1]));
        // Planned 2.5 steps ago: its first two steps' time has passed.
        rig.controller.set_chunk(&chunk, per_step * 5 / 2).unwrap();
        rig.cycle(None);
        assert_eq!(target(&mut rig), Some(chunk.targets_m[2]));
        // Older than the whole chunk: it holds its last target at once, and
        // says so.
        let exhausted = |rig: &Rig| {
            rig.events
                .iter()
                .filter(|e| matches!(e, Event::ChunkExhausted { .. }))
                .count()
        };
        let before = exhausted(&rig);
        rig.controller.set_chunk(&chunk, per_step * 9).unwrap();
        rig.cycle(None);
        assert_eq!(exhausted(&rig), before + 1);
        assert_eq!(target(&mut rig), Some(chunk.targets_m[3]));
    }

    #[test]
    fn same_inputs_give_bit_identical_commands() {
        let run = || {
            let mut rig = Rig::new();
            let mut out = Vec::new();
            rig.cycle(None);
            rig.request(Request::Goto([0.1, 0.4])).unwrap();
            for _ in 0..1500 {
                let c = rig.cycle(None).unwrap();
                out.push((c.q[0].to_bits(), c.q[1].to_bits(), c.dq[0].to_bits()));
            }
            out
        };
        assert_eq!(run(), run());
    }
}
