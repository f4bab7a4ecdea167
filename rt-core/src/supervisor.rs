//! The supervisor: the daemon's state machine, as a pure function of the
//! cycle's facts and the operator's requests.
//!
//! It does no I/O and reads no clock. The servo loop gathers what happened
//! this cycle into [`CycleFacts`], calls [`Supervisor::step`] once, applies
//! the pending `ndapctl` requests with [`Supervisor::handle_request`], and
//! then asks [`Supervisor::command_mode`] what kind of command to publish.
//! The struct is `Copy`, holds no heap data and never allocates, so it lives
//! in the loop's preallocated state, can be copied into the flight recorder,
//! and a recorded episode replays through it bit for bit.
//!
//! # States and transitions
//!
//! ```text
//!            first fresh state            GOTO / HOLD / START
//!   INIT ─────────────────────► IDLE ───────────────────────► GOTO | HOLD | RUN
//!                                ▲  ▲                              │
//!                   RESET /      │  │ stopped (STOP, SIGTERM)      │ STOP, SIGTERM, stale,
//!                   auto-recover │  └──────────── BRAKING ◄────────┘ smoothing error
//!                                │                  │ stopped (stale, smoothing error)
//!                              FAULT ◄──────────────┘
//!                                ▲
//!                                └── robot fault (reflex) from any state, at once
//! ```
//!
//! The full table, in priority order within one [`Supervisor::step`]
//! (the first matching row wins):
//!
//! | from                     | fact                                   | to                  | cause            |
//! |--------------------------|----------------------------------------|---------------------|------------------|
//! | any (not FAULT by robot) | fresh state with `robot_fault != 0`    | FAULT               | `Fault(RobotFault)` |
//! | INIT                     | fresh state                            | IDLE                | `FirstState`     |
//! | IDLE                     | stale                                  | FAULT               | `Fault(StaleState)` |
//! | IDLE                     | smoothing error                        | FAULT               | `Fault(SmoothingError)` |
//! | GOTO, HOLD, RUN          | stale                                  | BRAKING → FAULT     | `Fault(StaleState)` |
//! | GOTO, HOLD, RUN          | smoothing error                        | BRAKING → FAULT     | `Fault(SmoothingError)` |
//! | GOTO, HOLD, RUN          | terminate (SIGTERM)                    | BRAKING → IDLE      | `Terminate`      |
//! | GOTO                     | goal reached                           | HOLD                | `GoalReached`    |
//! | BRAKING                  | smoothing error (the brake failed)     | FAULT               | `Fault(SmoothingError)` |
//! | BRAKING                  | stale (while braking toward IDLE)      | BRAKING → FAULT     | `Fault(StaleState)` |
//! | BRAKING                  | stopped                                | IDLE or FAULT       | `Stopped` / `Fault(..)` |
//! | FAULT (stale only)       | fresh state, `auto_recover`, robot ok  | IDLE                | `AutoRecover`    |
//! | INIT, IDLE, FAULT        | terminate                              | (unchanged), exit   | `Terminate`      |
//!
//! Requests ([`Supervisor::handle_request`]):
//!
//! | request  | INIT    | IDLE | GOTO        | HOLD  | RUN         | BRAKING | FAULT                  |
//! |----------|---------|------|-------------|-------|-------------|---------|------------------------|
//! | GOTO xy  | NoState | GOTO | GOTO (new)  | GOTO  | Running     | Braking | InFault                |
//! | HOLD     | NoState | HOLD | HOLD        | (ok)  | HOLD        | Braking | InFault                |
//! | START    | NoState | RUN  | GotoActive  | RUN   | AlreadyRunning | Braking | InFault             |
//! | STOP     | (ok)    | (ok) | BRAKING     | BRAKING | BRAKING   | (ok)    | (ok)                   |
//! | RESET    | NotInFault | NotInFault | NotInFault | NotInFault | NotInFault | NotInFault | IDLE if healthy, else StateStale / RobotStillFaulted |
//!
//! After SIGTERM every request is refused with [`Refusal::ShuttingDown`]; a
//! non-finite GOTO target with [`Refusal::InvalidTarget`]. The controller
//! adds one refusal of its own, [`Refusal::NoObjectPose`] (START while the
//! newest state has no object pose), which the supervisor never returns.
//!
//! # Stale state
//! The supervisor counts the consecutive cycles without a fresh state itself
//! (a fresh state is one with a new sequence number that passed validation).
//! The stream is *stale* once that count reaches `stale_cycles`: with
//! `stale_cycles = 50`, 49 cycles without a new state are fine and the 50th
//! is stale. Each stale episode counts one stale event, however long it lasts.
//! Before the first state ever arrives nothing is stale (INIT publishes
//! nothing, so there is nothing to brake).
//!
//! # The contract with the daemon: invalid state never reaches a command
//! A state message that fails validation (NaN, Inf, out of range, stale or
//! regressed sequence) is reported as `state_rejected` and only *counted*
//! here; it never updates anything the daemon commands from. The daemon
//! keeps the last *accepted* state and uses only that one, for IK seeds,
//! observations and [`crate::limits::JointSmoother::sync_to`]. The
//! supervisor enforces the other half: with no accepted state yet (INIT)
//! [`Supervisor::output_allowed`] is false, and when the accepted state grows
//! old the stream goes stale and motion is braked. A rejected state also never
//! counts as fresh, so a stream of garbage goes stale like a silent one.
//!
//! # Braking and resynchronisation
//! `CycleFacts::stopped` is about the *commanded* motion (the daemon's
//! [`crate::limits::JointSmoother::brake`] returned `Finished`), not the
//! measured one, so braking completes even when the state stream is dead.
//! When the machine enters IDLE from INIT or FAULT, [`Transition::requires_resync`]
//! tells the daemon to re-synchronise its commanded state to the measured
//! joints (the arm may have been moved, restarted or stopped by a reflex).

use ndap_config::SafetyConfig;

use crate::codec::{Decoder, RestoreError, Sink, restore_bool};
use crate::wire::StatusSnapshot;

/// The supervisor's states. [`Self::code`] is the wire code in
/// [`StatusSnapshot::supervisor_state`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SupervisorState {
    /// Waiting for the first valid robot state; nothing is published.
    Init,
    /// At rest, holding the commanded position, ready for requests.
    Idle,
    /// Moving the pusher to an operator's target (`ndapctl goto X Y`).
    Goto,
    /// Braking to rest (if moving) and holding position (`ndapctl hold`).
    Hold,
    /// Running the policy (`ndapctl start TASK`).
    Run,
    /// Decelerating within limits; then IDLE, or FAULT when a fault caused it.
    Braking,
    /// Stopped after a fault; needs `ndapctl reset` (or auto-recovery).
    Fault,
}

impl SupervisorState {
    /// Every state, in code order.
    pub const ALL: [SupervisorState; 7] = [
        SupervisorState::Init,
        SupervisorState::Idle,
        SupervisorState::Goto,
        SupervisorState::Hold,
        SupervisorState::Run,
        SupervisorState::Braking,
        SupervisorState::Fault,
    ];

    /// Wire code: 0 INIT, 1 IDLE, 2 GOTO, 3 HOLD, 4 RUN, 5 BRAKING, 6 FAULT.
    pub const fn code(self) -> u32 {
        match self {
            SupervisorState::Init => 0,
            SupervisorState::Idle => 1,
            SupervisorState::Goto => 2,
            SupervisorState::Hold => 3,
            SupervisorState::Run => 4,
            SupervisorState::Braking => 5,
            SupervisorState::Fault => 6,
        }
    }

    /// The state for a wire code.
    pub const fn from_code(code: u32) -> Option<Self> {
        match code {
            0 => Some(SupervisorState::Init),
            1 => Some(SupervisorState::Idle),
            2 => Some(SupervisorState::Goto),
            3 => Some(SupervisorState::Hold),
            4 => Some(SupervisorState::Run),
            5 => Some(SupervisorState::Braking),
            6 => Some(SupervisorState::Fault),
            _ => None,
        }
    }

    /// Upper-case name, as `ndapctl status` prints it.
    pub const fn name(self) -> &'static str {
        match self {
            SupervisorState::Init => "INIT",
            SupervisorState::Idle => "IDLE",
            SupervisorState::Goto => "GOTO",
            SupervisorState::Hold => "HOLD",
            SupervisorState::Run => "RUN",
            SupervisorState::Braking => "BRAKING",
            SupervisorState::Fault => "FAULT",
        }
    }

    /// The daemon is commanding motion toward a target (GOTO, HOLD, RUN).
    const fn is_active(self) -> bool {
        matches!(
            self,
            SupervisorState::Goto | SupervisorState::Hold | SupervisorState::Run
        )
    }
}

impl std::fmt::Display for SupervisorState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Why the supervisor faulted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FaultReason {
    /// No fresh, valid state for `safety.stale_cycles` cycles.
    StaleState,
    /// The robot reported a fault (a reflex stop); the code is
    /// `RobotState::fault_code` (see [`crate::wire::fault`]).
    RobotFault(u32),
    /// The smoothing/limits stage rejected a target (NaN/Inf) or ruckig
    /// failed; the daemon braked instead of following the target.
    SmoothingError,
}

impl FaultReason {
    /// Small stable code for counters, event rings and
    /// [`StatusSnapshot::last_fault`]: 1 stale, 2 robot fault, 3 smoothing.
    /// (0 is "none".)
    pub const fn code(self) -> u32 {
        match self {
            FaultReason::StaleState => 1,
            FaultReason::RobotFault(_) => 2,
            FaultReason::SmoothingError => 3,
        }
    }

    /// The robot's fault code for [`FaultReason::RobotFault`], else 0.
    pub const fn robot_fault_code(self) -> u32 {
        match self {
            FaultReason::RobotFault(c) => c,
            _ => 0,
        }
    }

    /// Short snake_case name.
    pub const fn name(self) -> &'static str {
        match self {
            FaultReason::StaleState => "stale_state",
            FaultReason::RobotFault(_) => "robot_fault",
            FaultReason::SmoothingError => "smoothing_error",
        }
    }

    /// One line for the operator (fits `StatusSnapshot::last_fault_reason`).
    pub const fn description(self) -> &'static str {
        match self {
            FaultReason::StaleState => "no fresh robot state for safety.stale_cycles cycles",
            FaultReason::RobotFault(_) => "the robot stopped itself (reflex); see robot_fault_code",
            FaultReason::SmoothingError => "invalid target or smoothing failure; braked",
        }
    }
}

/// An `ndapctl` request, already parsed into the supervisor's terms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Request {
    /// Move the pusher to `(x, y)` in the table frame, m.
    Goto([f64; 2]),
    Hold,
    /// Run the policy (the task itself is the daemon's business).
    Start,
    Stop,
    Reset,
}

impl Request {
    pub const fn kind(&self) -> RequestKind {
        match self {
            Request::Goto(_) => RequestKind::Goto,
            Request::Hold => RequestKind::Hold,
            Request::Start => RequestKind::Start,
            Request::Stop => RequestKind::Stop,
            Request::Reset => RequestKind::Reset,
        }
    }
}

/// [`Request`] without its payload, for causes and event records.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RequestKind {
    Goto,
    Hold,
    Start,
    Stop,
    Reset,
}

impl RequestKind {
    pub const fn name(self) -> &'static str {
        match self {
            RequestKind::Goto => "goto",
            RequestKind::Hold => "hold",
            RequestKind::Start => "start",
            RequestKind::Stop => "stop",
            RequestKind::Reset => "reset",
        }
    }
}

/// Why a request was refused. [`Self::reason`] is the text `ndapctl` shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Refusal {
    /// No valid robot state has arrived yet (INIT).
    NoState,
    /// GOTO/HOLD/START in FAULT.
    InFault,
    /// GOTO/HOLD/START while braking.
    Braking,
    /// GOTO while the policy runs.
    Running,
    /// START while the policy already runs.
    AlreadyRunning,
    /// START while a GOTO is under way.
    GotoActive,
    /// RESET outside FAULT.
    NotInFault,
    /// RESET while the state stream is not fresh within `stale_cycles`.
    StateStale,
    /// RESET while the latest robot state still reports a fault.
    RobotStillFaulted,
    /// RESET while the arm reports a communication stop.
    RobotStopped,
    /// Any request after SIGTERM.
    ShuttingDown,
    /// A GOTO target with NaN or Inf.
    InvalidTarget,
    /// START while the newest accepted state has `object_valid = 0`: RUN
    /// would hold still, since the planner only runs on a valid pose.
    /// Refused by the controller (`daemon/src/controller/mod.rs`), which knows
    /// the state; [`Supervisor::handle_request`] never returns it.
    NoObjectPose,
}

impl Refusal {
    /// Every refusal, in code order.
    pub const ALL: [Refusal; 13] = [
        Refusal::NoState,
        Refusal::InFault,
        Refusal::Braking,
        Refusal::Running,
        Refusal::AlreadyRunning,
        Refusal::GotoActive,
        Refusal::NotInFault,
        Refusal::StateStale,
        Refusal::RobotStillFaulted,
        Refusal::ShuttingDown,
        Refusal::InvalidTarget,
        Refusal::RobotStopped,
        Refusal::NoObjectPose,
    ];

    /// Small stable code (1..=13, never 0) for the control reply's
    /// `refusal` field and the flight record's request `result`
    /// (docs/wire.md, docs/flight-recorder.md).
    pub const fn code(self) -> u32 {
        match self {
            Refusal::NoState => 1,
            Refusal::InFault => 2,
            Refusal::Braking => 3,
            Refusal::Running => 4,
            Refusal::AlreadyRunning => 5,
            Refusal::GotoActive => 6,
            Refusal::NotInFault => 7,
            Refusal::StateStale => 8,
            Refusal::RobotStillFaulted => 9,
            Refusal::ShuttingDown => 10,
            Refusal::InvalidTarget => 11,
            Refusal::RobotStopped => 12,
            Refusal::NoObjectPose => 13,
        }
    }

    /// The refusal of [`Self::code`] `code`, if there is one.
    pub fn from_code(code: u32) -> Option<Refusal> {
        Self::ALL.into_iter().find(|r| r.code() == code)
    }

    /// A stable identifier for scripts and logs (`ndapctl` prints it with
    /// the code).
    pub const fn name(self) -> &'static str {
        match self {
            Refusal::NoState => "no_state",
            Refusal::InFault => "in_fault",
            Refusal::Braking => "braking",
            Refusal::Running => "running",
            Refusal::AlreadyRunning => "already_running",
            Refusal::GotoActive => "goto_active",
            Refusal::NotInFault => "not_in_fault",
            Refusal::StateStale => "state_stale",
            Refusal::RobotStillFaulted => "robot_still_faulted",
            Refusal::ShuttingDown => "shutting_down",
            Refusal::InvalidTarget => "invalid_target",
            Refusal::RobotStopped => "robot_stopped",
            Refusal::NoObjectPose => "no_object_pose",
        }
    }

    /// What the operator should know and do (fits `ControlResponse::message`).
    pub const fn reason(self) -> &'static str {
        match self {
            Refusal::NoState => {
                "in INIT: no valid robot state yet; is the robot driver or ndap-sim running?"
            }
            Refusal::InFault => "in FAULT: run `ndapctl reset` first",
            Refusal::Braking => "BRAKING: wait until the arm has stopped",
            Refusal::Running => "in RUN: `ndapctl hold` or `ndapctl stop` first",
            Refusal::AlreadyRunning => "already in RUN: `ndapctl stop` first",
            Refusal::GotoActive => "GOTO in progress: wait for it or `ndapctl hold` first",
            Refusal::NotInFault => "not in FAULT: nothing to reset",
            Refusal::StateStale => {
                "robot state is stale: reset needs fresh state within safety.stale_cycles"
            }
            Refusal::RobotStillFaulted => {
                "the robot still reports a fault: recover the robot first, then reset"
            }
            Refusal::ShuttingDown => "shutting down (SIGTERM): requests are refused",
            Refusal::InvalidTarget => "goto target is not finite",
            Refusal::RobotStopped => {
                "the arm reports a communication stop: run its error recovery (ndap-sim: recover), then reset"
            }
            Refusal::NoObjectPose => {
                "no valid object pose (RobotState.object_valid = 0): the planner cannot run; send the object's pose (docs/wire.md)"
            }
        }
    }
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.reason())
    }
}

/// What made a [`Transition`] happen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Cause {
    /// Nothing happened this cycle.
    None,
    /// The first fresh, valid state arrived (INIT → IDLE).
    FirstState,
    /// An accepted `ndapctl` request.
    Request(RequestKind),
    /// The GOTO target was reached (GOTO → HOLD).
    GoalReached,
    /// The braking motion came to rest (BRAKING → IDLE).
    Stopped,
    /// A fault: entering FAULT, or braking toward it.
    Fault(FaultReason),
    /// SIGTERM: braking before exit, or exit from a resting state.
    Terminate,
    /// `safety.auto_recover`: FAULT → IDLE after a stale fault.
    AutoRecover,
}

impl Cause {
    /// Small stable code for event rings: 0 none, 1 first state, 2..=6 the
    /// requests goto/hold/start/stop/reset, 7 goal reached, 8 stopped,
    /// 9..=11 faults stale/robot/smoothing, 12 terminate, 13 auto-recover.
    pub const fn code(self) -> u32 {
        match self {
            Cause::None => 0,
            Cause::FirstState => 1,
            Cause::Request(RequestKind::Goto) => 2,
            Cause::Request(RequestKind::Hold) => 3,
            Cause::Request(RequestKind::Start) => 4,
            Cause::Request(RequestKind::Stop) => 5,
            Cause::Request(RequestKind::Reset) => 6,
            Cause::GoalReached => 7,
            Cause::Stopped => 8,
            Cause::Fault(r) => 8 + r.code(),
            Cause::Terminate => 12,
            Cause::AutoRecover => 13,
        }
    }

    /// Extra detail for the event record: the robot fault code, else 0.
    pub const fn detail(self) -> u32 {
        match self {
            Cause::Fault(r) => r.robot_fault_code(),
            _ => 0,
        }
    }

    pub const fn name(self) -> &'static str {
        match self {
            Cause::None => "none",
            Cause::FirstState => "first_state",
            Cause::Request(k) => k.name(),
            Cause::GoalReached => "goal_reached",
            Cause::Stopped => "stopped",
            Cause::Fault(r) => r.name(),
            Cause::Terminate => "terminate",
            Cause::AutoRecover => "auto_recover",
        }
    }
}

/// The outcome of one [`Supervisor::step`] or accepted request: plain data
/// that fits a fixed-size event ring.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Transition {
    pub from: SupervisorState,
    pub to: SupervisorState,
    pub cause: Cause,
}

impl Transition {
    /// The state changed.
    pub fn changed(&self) -> bool {
        self.from != self.to
    }

    /// Worth an event record: the state changed, or something notable
    /// happened without a change (a new GOTO target, a braking target
    /// upgraded to FAULT, SIGTERM in a resting state).
    pub fn is_event(&self) -> bool {
        self.cause != Cause::None
    }

    /// The daemon must re-synchronise its commanded joints to the last
    /// accepted measured state ([`crate::limits::JointSmoother::sync_to`])
    /// before the next command: on INIT → IDLE and FAULT → IDLE, because the
    /// arm may have been moved, restarted, or stopped by its own reflex.
    pub fn requires_resync(&self) -> bool {
        self.to == SupervisorState::Idle
            && matches!(self.from, SupervisorState::Init | SupervisorState::Fault)
    }
}

/// What happened in one servo cycle, as the daemon saw it. All `false` /
/// 0 is a quiet cycle with no new state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CycleFacts {
    /// A state with a new sequence number arrived and passed validation.
    pub state_fresh: bool,
    /// A state arrived and was rejected (invalid values, regressed
    /// sequence, wrong ABI). Wins over `state_fresh` if both are set.
    pub state_rejected: bool,
    /// `RobotState::fault_code` of the fresh state (ignored unless fresh).
    pub robot_fault: u32,
    /// The fresh state says the arm has stopped itself for lack of commands
    /// (a communication stop): it ignores commands until its own error
    /// recovery. Not a fault by itself (an arm shows it before any
    /// controller has commanded it), but no reset or auto-recovery may
    /// leave FAULT while it lasts, or GOTO/RUN would wait on an arm that
    /// never moves.
    pub robot_stopped: bool,
    /// The smoothing/limits stage rejected the target or failed this cycle.
    pub smoothing_error: bool,
    /// The GOTO target has been reached (commanded motion at rest on it).
    pub goal_reached: bool,
    /// The commanded braking motion has come to rest.
    pub stopped: bool,
    /// SIGTERM was received (latched by the supervisor).
    pub terminate: bool,
}

/// The supervisor's configuration: the `[safety]` fields it uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SupervisorConfig {
    /// Consecutive cycles without a fresh state after which the stream is
    /// stale (≥ 1; 0 is treated as 1).
    pub stale_cycles: u32,
    /// Leave a *stale* FAULT for IDLE by itself once fresh state returns.
    /// Robot (reflex) and smoothing faults always need `ndapctl reset`.
    pub auto_recover: bool,
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        Self::from(&SafetyConfig::default())
    }
}

impl From<&SafetyConfig> for SupervisorConfig {
    fn from(s: &SafetyConfig) -> Self {
        Self {
            stale_cycles: s.stale_cycles,
            auto_recover: s.auto_recover,
        }
    }
}

/// Monotonic counters, for `ndapctl status` / `stats`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SupervisorCounters {
    /// Calls to [`Supervisor::step`].
    pub cycles: u64,
    /// State changes (from != to), by steps and requests.
    pub transitions: u64,
    /// Entries into FAULT (including a robot fault replacing another reason).
    pub faults: u64,
    /// Stale episodes (the stream went stale; counted once per episode).
    pub stale_events: u64,
    /// Rejected state messages.
    pub rejected_states: u64,
    /// Refused requests.
    pub refusals: u64,
}

/// What the daemon should publish in the current state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandMode {
    /// Publish nothing (INIT: no accepted state to command from).
    Silent,
    /// Track the current target (GOTO target or policy set-point) through
    /// IK and [`crate::limits::JointSmoother::track`].
    Track,
    /// [`crate::limits::JointSmoother::brake`] every cycle: it decelerates
    /// within limits and, once at rest, keeps publishing the rest position
    /// (BRAKING, HOLD, IDLE, and FAULT after a stale or smoothing fault).
    Brake,
    /// After a robot reflex fault: the arm ignores commands and stops by
    /// itself, so the daemon re-syncs to the last accepted measured joints
    /// every cycle and publishes them. When the arm recovers, the commands
    /// already start where it stands.
    FollowMeasured,
}

/// The supervisor state machine. See the module docs for the tables.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Supervisor {
    config: SupervisorConfig,
    state: SupervisorState,
    /// In BRAKING: the fault to enter once stopped (None: IDLE).
    brake_then: Option<FaultReason>,
    /// In FAULT: why.
    fault: Option<FaultReason>,
    last_fault: Option<FaultReason>,
    goto_target: [f64; 2],
    /// At least one fresh state has been accepted.
    seen_state: bool,
    cycles_since_fresh: u32,
    /// Inside a stale episode (cleared by a fresh state).
    stale: bool,
    /// `fault_code` of the last accepted state.
    robot_fault: u32,
    /// The latest fresh state's `robot_stopped`.
    robot_stopped: bool,
    exit_requested: bool,
    counters: SupervisorCounters,
}

impl Default for Supervisor {
    fn default() -> Self {
        Self::new(SupervisorConfig::default())
    }
}

impl Supervisor {
    /// A supervisor in INIT.
    pub fn new(config: SupervisorConfig) -> Self {
        Self {
            config: SupervisorConfig {
                stale_cycles: config.stale_cycles.max(1),
                ..config
            },
            state: SupervisorState::Init,
            brake_then: None,
            fault: None,
            last_fault: None,
            goto_target: [0.0; 2],
            seen_state: false,
            cycles_since_fresh: 0,
            stale: false,
            robot_fault: 0,
            robot_stopped: false,
            exit_requested: false,
            counters: SupervisorCounters::default(),
        }
    }

    pub fn config(&self) -> &SupervisorConfig {
        &self.config
    }

    pub fn state(&self) -> SupervisorState {
        self.state
    }

    pub fn counters(&self) -> &SupervisorCounters {
        &self.counters
    }

    /// The most recent fault (kept after a reset, for `ndapctl status`).
    pub fn last_fault(&self) -> Option<FaultReason> {
        self.last_fault
    }

    /// The fault the supervisor is in (FAULT), or braking toward (BRAKING).
    pub fn active_fault(&self) -> Option<FaultReason> {
        match self.state {
            SupervisorState::Fault => self.fault,
            SupervisorState::Braking => self.brake_then,
            _ => None,
        }
    }

    /// The GOTO target, while in GOTO.
    pub fn goto_target(&self) -> Option<[f64; 2]> {
        (self.state == SupervisorState::Goto).then_some(self.goto_target)
    }

    /// Cycles since the last fresh, valid state.
    pub fn cycles_since_fresh(&self) -> u32 {
        self.cycles_since_fresh
    }

    /// A fresh, valid state arrived within the last `stale_cycles` cycles.
    pub fn state_healthy(&self) -> bool {
        self.seen_state && self.cycles_since_fresh < self.config.stale_cycles
    }

    /// `fault_code` of the last accepted state.
    pub fn robot_fault_code(&self) -> u32 {
        self.robot_fault
    }

    /// SIGTERM has been seen.
    pub fn exit_requested(&self) -> bool {
        self.exit_requested
    }

    /// SIGTERM has been seen and the commanded motion is at rest: the
    /// daemon may exit now.
    pub fn wants_exit(&self) -> bool {
        self.exit_requested
            && matches!(
                self.state,
                SupervisorState::Init | SupervisorState::Idle | SupervisorState::Fault
            )
    }

    /// What to publish this cycle. See [`CommandMode`].
    pub fn command_mode(&self) -> CommandMode {
        match self.state {
            SupervisorState::Init => CommandMode::Silent,
            SupervisorState::Goto | SupervisorState::Run => CommandMode::Track,
            SupervisorState::Fault if matches!(self.fault, Some(FaultReason::RobotFault(_))) => {
                CommandMode::FollowMeasured
            }
            SupervisorState::Idle
            | SupervisorState::Hold
            | SupervisorState::Braking
            | SupervisorState::Fault => CommandMode::Brake,
        }
    }

    /// Whether the daemon may publish commands at all. False only in INIT,
    /// before any state was accepted: every published command derives from
    /// the last *accepted* state (see the module docs).
    pub fn output_allowed(&self) -> bool {
        self.command_mode() != CommandMode::Silent
    }

    /// Fills the supervisor's fields of a status snapshot:
    /// `supervisor_state`, `rejected_states`, `stale_events`, `last_fault`
    /// ([`FaultReason::code`], 0 = none), `robot_fault_code` and
    /// `last_fault_reason`. No allocation.
    pub fn fill_status(&self, s: &mut StatusSnapshot) {
        s.supervisor_state = self.state.code();
        s.rejected_states = self.counters.rejected_states;
        s.stale_events = self.counters.stale_events;
        s.last_fault = self.last_fault.map_or(0, FaultReason::code);
        s.robot_fault_code = self.robot_fault;
        s.last_fault_reason
            .set(self.last_fault.map_or("", FaultReason::description));
    }

    /// Advances the machine by one servo cycle. Call exactly once per cycle,
    /// before applying requests.
    pub fn step(&mut self, facts: &CycleFacts) -> Transition {
        self.counters.cycles += 1;
        let fresh = facts.state_fresh && !facts.state_rejected;
        if facts.state_rejected {
            self.counters.rejected_states += 1;
        }
        if fresh {
            self.seen_state = true;
            self.cycles_since_fresh = 0;
            self.stale = false;
            self.robot_fault = facts.robot_fault;
            self.robot_stopped = facts.robot_stopped;
        } else {
            self.cycles_since_fresh = self.cycles_since_fresh.saturating_add(1);
        }
        let stale = self.seen_state && self.cycles_since_fresh >= self.config.stale_cycles;
        if stale && !self.stale && self.state != SupervisorState::Init {
            self.stale = true;
            self.counters.stale_events += 1;
        }
        let new_terminate = facts.terminate && !self.exit_requested;
        self.exit_requested |= facts.terminate;

        let from = self.state;
        let cause = self.decide(fresh, stale, new_terminate, facts);
        let t = Transition {
            from,
            to: self.state,
            cause,
        };
        if t.changed() {
            self.counters.transitions += 1;
        }
        t
    }

    fn decide(
        &mut self,
        fresh: bool,
        stale: bool,
        new_terminate: bool,
        facts: &CycleFacts,
    ) -> Cause {
        use SupervisorState as S;

        // A robot that stopped itself is in FAULT at once, whatever we were
        // doing: it ignores commands until its own error recovery. The first
        // robot fault code is kept; one replaces any other reason.
        if fresh && facts.robot_fault != 0 {
            let already = matches!(
                (self.state, self.fault),
                (S::Fault, Some(FaultReason::RobotFault(_)))
            );
            if !already {
                let r = FaultReason::RobotFault(facts.robot_fault);
                self.enter_fault(r);
                return Cause::Fault(r);
            }
        }

        match self.state {
            S::Init => {
                if fresh {
                    self.state = S::Idle;
                    return Cause::FirstState;
                }
            }
            S::Idle => {
                if stale {
                    self.enter_fault(FaultReason::StaleState);
                    return Cause::Fault(FaultReason::StaleState);
                }
                if facts.smoothing_error {
                    self.enter_fault(FaultReason::SmoothingError);
                    return Cause::Fault(FaultReason::SmoothingError);
                }
            }
            S::Goto | S::Hold | S::Run => {
                if stale {
                    self.start_braking(Some(FaultReason::StaleState));
                    return Cause::Fault(FaultReason::StaleState);
                }
                if facts.smoothing_error {
                    self.start_braking(Some(FaultReason::SmoothingError));
                    return Cause::Fault(FaultReason::SmoothingError);
                }
                if self.exit_requested {
                    self.start_braking(None);
                    return Cause::Terminate;
                }
                if self.state == S::Goto && facts.goal_reached {
                    self.state = S::Hold;
                    return Cause::GoalReached;
                }
            }
            S::Braking => {
                if facts.smoothing_error {
                    // The brake itself failed: nothing smoother is left.
                    self.enter_fault(FaultReason::SmoothingError);
                    return Cause::Fault(FaultReason::SmoothingError);
                }
                let mut cause = Cause::None;
                if stale && self.brake_then.is_none() {
                    self.brake_then = Some(FaultReason::StaleState);
                    cause = Cause::Fault(FaultReason::StaleState);
                }
                if facts.stopped {
                    return match self.brake_then {
                        None => {
                            self.state = S::Idle;
                            Cause::Stopped
                        }
                        Some(r) => {
                            self.enter_fault(r);
                            Cause::Fault(r)
                        }
                    };
                }
                return cause;
            }
            S::Fault => {
                if self.config.auto_recover
                    && fresh
                    && self.fault == Some(FaultReason::StaleState)
                    && self.robot_fault == 0
                    && !self.robot_stopped
                    && !self.exit_requested
                {
                    self.state = S::Idle;
                    self.fault = None;
                    return Cause::AutoRecover;
                }
            }
        }
        if new_terminate {
            Cause::Terminate
        } else {
            Cause::None
        }
    }

    fn enter_fault(&mut self, reason: FaultReason) {
        self.state = SupervisorState::Fault;
        self.fault = Some(reason);
        self.last_fault = Some(reason);
        self.brake_then = None;
        self.counters.faults += 1;
    }

    fn start_braking(&mut self, then: Option<FaultReason>) {
        self.state = SupervisorState::Braking;
        self.brake_then = then;
    }

    /// Applies an operator request. `Ok` carries the transition (possibly
    /// unchanged, e.g. STOP in IDLE); `Err` says why it was refused, and the
    /// state is then untouched (only the refusal counter moves).
    pub fn handle_request(&mut self, request: Request) -> Result<Transition, Refusal> {
        let from = self.state;
        let r = self.apply(request);
        match r {
            Ok(cause) => {
                let t = Transition {
                    from,
                    to: self.state,
                    cause,
                };
                if t.changed() {
                    self.counters.transitions += 1;
                }
                Ok(t)
            }
            Err(e) => {
                self.counters.refusals += 1;
                Err(e)
            }
        }
    }

    fn apply(&mut self, request: Request) -> Result<Cause, Refusal> {
        use SupervisorState as S;
        if self.exit_requested {
            return Err(Refusal::ShuttingDown);
        }
        let accepted = Cause::Request(request.kind());
        // Refusals every motion request shares.
        let motion_refusal = |s: S| match s {
            S::Init => Some(Refusal::NoState),
            S::Braking => Some(Refusal::Braking),
            S::Fault => Some(Refusal::InFault),
            _ => None,
        };
        match request {
            Request::Goto(xy) => {
                if !(xy[0].is_finite() && xy[1].is_finite()) {
                    return Err(Refusal::InvalidTarget);
                }
                if let Some(r) = motion_refusal(self.state) {
                    return Err(r);
                }
                if self.state == S::Run {
                    return Err(Refusal::Running);
                }
                self.goto_target = xy;
                self.state = S::Goto;
                Ok(accepted)
            }
            Request::Hold => {
                if let Some(r) = motion_refusal(self.state) {
                    return Err(r);
                }
                if self.state == S::Hold {
                    return Ok(Cause::None);
                }
                self.state = S::Hold;
                Ok(accepted)
            }
            Request::Start => {
                if let Some(r) = motion_refusal(self.state) {
                    return Err(r);
                }
                match self.state {
                    S::Run => Err(Refusal::AlreadyRunning),
                    S::Goto => Err(Refusal::GotoActive),
                    _ => {
                        self.state = S::Run;
                        Ok(accepted)
                    }
                }
            }
            Request::Stop => {
                if self.state.is_active() {
                    self.start_braking(None);
                    Ok(accepted)
                } else {
                    // Already at rest, stopping, or stopped by a fault.
                    Ok(Cause::None)
                }
            }
            Request::Reset => {
                if self.state != S::Fault {
                    return Err(Refusal::NotInFault);
                }
                if !self.state_healthy() {
                    return Err(Refusal::StateStale);
                }
                if self.robot_fault != 0 {
                    return Err(Refusal::RobotStillFaulted);
                }
                if self.robot_stopped {
                    return Err(Refusal::RobotStopped);
                }
                self.state = S::Idle;
                self.fault = None;
                Ok(accepted)
            }
        }
    }
}

fn save_fault(out: &mut impl Sink, f: Option<FaultReason>) {
    out.put_u32(f.map_or(0, FaultReason::code));
    out.put_u32(f.map_or(0, FaultReason::robot_fault_code));
}

fn restore_fault(d: &mut Decoder<'_>, field: &str) -> Result<Option<FaultReason>, RestoreError> {
    let (code, robot) = (d.u32(), d.u32());
    Ok(match code {
        0 => None,
        1 => Some(FaultReason::StaleState),
        2 => Some(FaultReason::RobotFault(robot)),
        3 => Some(FaultReason::SmoothingError),
        other => {
            return Err(RestoreError::new(
                "supervisor",
                format!("{field} has fault code {other}; valid are 0 (none) to 3"),
            ));
        }
    })
}

impl Supervisor {
    /// Its mutable state, for a controller checkpoint (no allocation), in
    /// declaration order: state code, the three fault reasons (code u32 and
    /// robot fault code u32 each), the GOTO target, the stale tracking,
    /// the robot's fault and stop, the exit request, the six counters. The
    /// configuration comes from the config.
    pub fn save_state(&self, out: &mut impl Sink) {
        out.put_u32(self.state.code());
        save_fault(out, self.brake_then);
        save_fault(out, self.fault);
        save_fault(out, self.last_fault);
        out.put_f64s(&self.goto_target);
        out.put_bool(self.seen_state);
        out.put_u32(self.cycles_since_fresh);
        out.put_bool(self.stale);
        out.put_u32(self.robot_fault);
        out.put_bool(self.robot_stopped);
        out.put_bool(self.exit_requested);
        let c = &self.counters;
        for v in [
            c.cycles,
            c.transitions,
            c.faults,
            c.stale_events,
            c.rejected_states,
            c.refusals,
        ] {
            out.put_u64(v);
        }
    }

    /// Puts back what [`Self::save_state`] wrote.
    pub fn restore_state(&mut self, d: &mut Decoder<'_>) -> Result<(), RestoreError> {
        const PART: &str = "supervisor";
        let code = d.u32();
        self.state = SupervisorState::from_code(code).ok_or_else(|| {
            RestoreError::new(PART, format!("state code {code}; valid are 0 to 6"))
        })?;
        self.brake_then = restore_fault(d, "brake_then")?;
        self.fault = restore_fault(d, "fault")?;
        self.last_fault = restore_fault(d, "last_fault")?;
        d.f64s(&mut self.goto_target);
        self.seen_state = restore_bool(d, PART, "seen_state")?;
        self.cycles_since_fresh = d.u32();
        self.stale = restore_bool(d, PART, "stale")?;
        self.robot_fault = d.u32();
        self.robot_stopped = restore_bool(d, PART, "robot_stopped")?;
        self.exit_requested = restore_bool(d, PART, "exit_requested")?;
        let c = &mut self.counters;
        for v in [
            &mut c.cycles,
            &mut c.transitions,
            &mut c.faults,
            &mut c.stale_events,
            &mut c.rejected_states,
            &mut c.refusals,
        ] {
            *v = d.u64();
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use SupervisorState as S;

    const STALE: u32 = 5;

    fn sup(auto_recover: bool) -> Supervisor {
        Supervisor::new(SupervisorConfig {
            stale_cycles: STALE,
            auto_recover,
        })
    }

    fn fresh() -> CycleFacts {
        CycleFacts {
            state_fresh: true,
            ..Default::default()
        }
    }

    fn quiet() -> CycleFacts {
        CycleFacts::default()
    }

    fn robot_fault(code: u32) -> CycleFacts {
        CycleFacts {
            robot_fault: code,
            ..fresh()
        }
    }

    #[test]
    fn a_stopped_arm_keeps_a_stale_fault_until_it_is_recovered() {
        for auto_recover in [false, true] {
            let mut s = idle(auto_recover);
            for _ in 0..STALE {
                s.step(&quiet());
            }
            assert_eq!(s.state(), S::Fault);
            // The arm stopped itself while nothing was commanded.
            let arm_stopped = CycleFacts {
                robot_stopped: true,
                ..fresh()
            };
            for _ in 0..10 {
                s.step(&arm_stopped);
            }
            assert_eq!(s.state(), S::Fault, "auto_recover {auto_recover}");
            assert_eq!(s.handle_request(Request::Reset), Err(Refusal::RobotStopped));
            // Its error recovery done, the fault can end.
            s.step(&fresh());
            if !auto_recover {
                s.handle_request(Request::Reset).unwrap();
            }
            assert_eq!(s.state(), S::Idle, "auto_recover {auto_recover}");
        }
    }

    fn stopped() -> CycleFacts {
        CycleFacts {
            stopped: true,
            ..fresh()
        }
    }

    /// A supervisor in IDLE after the first state.
    fn idle(auto_recover: bool) -> Supervisor {
        let mut s = sup(auto_recover);
        let t = s.step(&fresh());
        assert_eq!(
            t,
            Transition {
                from: S::Init,
                to: S::Idle,
                cause: Cause::FirstState
            }
        );
        assert!(t.requires_resync());
        s
    }

    fn in_state(target: S) -> Supervisor {
        let mut s = idle(false);
        match target {
            S::Init => return sup(false),
            S::Idle => {}
            S::Goto => {
                s.handle_request(Request::Goto([0.2, 0.3])).unwrap();
            }
            S::Hold => {
                s.handle_request(Request::Hold).unwrap();
            }
            S::Run => {
                s.handle_request(Request::Start).unwrap();
            }
            S::Braking => {
                s.handle_request(Request::Start).unwrap();
                s.handle_request(Request::Stop).unwrap();
            }
            S::Fault => {
                s.step(&robot_fault(3));
                s.step(&fresh()); // robot recovered
            }
        }
        assert_eq!(s.state(), target);
        s
    }

    #[test]
    fn codes_and_names_match_the_wire() {
        let names = ["INIT", "IDLE", "GOTO", "HOLD", "RUN", "BRAKING", "FAULT"];
        for (i, st) in S::ALL.iter().enumerate() {
            assert_eq!(st.code(), i as u32);
            assert_eq!(st.name(), names[i]);
            assert_eq!(S::from_code(i as u32), Some(*st));
        }
        assert_eq!(S::from_code(7), None);
    }

    #[test]
    fn supervisor_is_copy_and_small() {
        fn is_copy<T: Copy>() {}
        is_copy::<Supervisor>();
        assert!(std::mem::size_of::<Supervisor>() <= 160);
    }

    #[test]
    fn init_waits_for_a_fresh_valid_state() {
        let mut s = sup(false);
        assert_eq!(s.command_mode(), CommandMode::Silent);
        assert!(!s.output_allowed());
        // Quiet cycles and rejected states never leave INIT, and never stale.
        for _ in 0..100 {
            assert_eq!(s.step(&quiet()).cause, Cause::None);
        }
        let rejected = CycleFacts {
            state_fresh: true,
            state_rejected: true,
            ..Default::default()
        };
        assert_eq!(s.step(&rejected).to, S::Init);
        assert_eq!(s.counters().rejected_states, 1);
        assert_eq!(s.counters().stale_events, 0);
        let t = s.step(&fresh());
        assert_eq!(
            (t.from, t.to, t.cause),
            (S::Init, S::Idle, Cause::FirstState)
        );
        assert!(s.output_allowed());
        assert_eq!(s.command_mode(), CommandMode::Brake);
    }

    #[test]
    fn init_with_a_faulted_robot_goes_to_fault() {
        let mut s = sup(false);
        let t = s.step(&robot_fault(2));
        assert_eq!(t.to, S::Fault);
        assert_eq!(t.cause, Cause::Fault(FaultReason::RobotFault(2)));
        assert_eq!(t.cause.detail(), 2);
        assert_eq!(s.command_mode(), CommandMode::FollowMeasured);
    }

    #[test]
    fn requests_move_between_idle_goto_hold_run() {
        let mut s = idle(false);
        let t = s.handle_request(Request::Goto([0.1, 0.2])).unwrap();
        assert_eq!((t.from, t.to), (S::Idle, S::Goto));
        assert_eq!(t.cause, Cause::Request(RequestKind::Goto));
        assert_eq!(s.goto_target(), Some([0.1, 0.2]));
        assert_eq!(s.command_mode(), CommandMode::Track);
        // Retarget while in GOTO: an event without a state change.
        let t = s.handle_request(Request::Goto([0.3, 0.2])).unwrap();
        assert!(!t.changed() && t.is_event());
        assert_eq!(s.goto_target(), Some([0.3, 0.2]));
        // GOTO → HOLD when reached.
        let t = s.step(&CycleFacts {
            goal_reached: true,
            ..fresh()
        });
        assert_eq!(
            (t.from, t.to, t.cause),
            (S::Goto, S::Hold, Cause::GoalReached)
        );
        assert_eq!(s.goto_target(), None);
        assert_eq!(s.command_mode(), CommandMode::Brake);
        // goal_reached outside GOTO means nothing.
        assert_eq!(
            s.step(&CycleFacts {
                goal_reached: true,
                ..fresh()
            })
            .cause,
            Cause::None
        );
        // HOLD → HOLD is accepted, no event.
        let t = s.handle_request(Request::Hold).unwrap();
        assert!(!t.is_event());
        // HOLD → GOTO, HOLD → RUN.
        assert_eq!(
            s.handle_request(Request::Goto([0.2, 0.2])).unwrap().to,
            S::Goto
        );
        assert_eq!(s.handle_request(Request::Hold).unwrap().to, S::Hold);
        assert_eq!(s.handle_request(Request::Start).unwrap().to, S::Run);
        assert_eq!(s.command_mode(), CommandMode::Track);
        // RUN → HOLD.
        assert_eq!(s.handle_request(Request::Hold).unwrap().to, S::Hold);
        // IDLE → HOLD, IDLE → RUN.
        let mut s = idle(false);
        assert_eq!(s.handle_request(Request::Hold).unwrap().to, S::Hold);
        let mut s = idle(false);
        assert_eq!(s.handle_request(Request::Start).unwrap().to, S::Run);
        // GOTO → HOLD by request.
        let mut s = in_state(S::Goto);
        assert_eq!(s.handle_request(Request::Hold).unwrap().to, S::Hold);
        assert_eq!(s.counters().refusals, 0);
    }

    #[test]
    fn stop_brakes_to_idle() {
        for st in [S::Goto, S::Hold, S::Run] {
            let mut s = in_state(st);
            let t = s.handle_request(Request::Stop).unwrap();
            assert_eq!((t.from, t.to), (st, S::Braking));
            assert_eq!(s.command_mode(), CommandMode::Brake);
            assert_eq!(s.active_fault(), None);
            // Still moving: stays BRAKING.
            assert_eq!(s.step(&fresh()).cause, Cause::None);
            assert_eq!(s.state(), S::Braking);
            let t = s.step(&stopped());
            assert_eq!(
                (t.from, t.to, t.cause),
                (S::Braking, S::Idle, Cause::Stopped)
            );
            assert!(!t.requires_resync());
            assert_eq!(s.counters().faults, 0);
        }
        // STOP where nothing moves is accepted and changes nothing.
        for st in [S::Init, S::Idle, S::Braking, S::Fault] {
            let mut s = in_state(st);
            let t = s.handle_request(Request::Stop).unwrap();
            assert_eq!((t.from, t.to, t.cause), (st, st, Cause::None));
        }
    }

    #[test]
    fn every_refusal() {
        use Refusal as R;
        let goto = Request::Goto([0.1, 0.1]);
        let cases: &[(S, Request, Refusal)] = &[
            (S::Init, goto, R::NoState),
            (S::Init, Request::Hold, R::NoState),
            (S::Init, Request::Start, R::NoState),
            (S::Init, Request::Reset, R::NotInFault),
            (S::Idle, Request::Reset, R::NotInFault),
            (S::Goto, Request::Start, R::GotoActive),
            (S::Goto, Request::Reset, R::NotInFault),
            (S::Hold, Request::Reset, R::NotInFault),
            (S::Run, goto, R::Running),
            (S::Run, Request::Start, R::AlreadyRunning),
            (S::Run, Request::Reset, R::NotInFault),
            (S::Braking, goto, R::Braking),
            (S::Braking, Request::Hold, R::Braking),
            (S::Braking, Request::Start, R::Braking),
            (S::Braking, Request::Reset, R::NotInFault),
            (S::Fault, goto, R::InFault),
            (S::Fault, Request::Hold, R::InFault),
            (S::Fault, Request::Start, R::InFault),
            (S::Idle, Request::Goto([f64::NAN, 0.1]), R::InvalidTarget),
            (
                S::Idle,
                Request::Goto([0.1, f64::INFINITY]),
                R::InvalidTarget,
            ),
        ];
        for (i, &(st, req, refusal)) in cases.iter().enumerate() {
            let mut s = in_state(st);
            let before = s;
            assert_eq!(s.handle_request(req), Err(refusal), "case {i}");
            assert_eq!(s.state(), st);
            assert_eq!(s.counters().refusals, before.counters().refusals + 1);
            assert!(!refusal.reason().is_empty());
            assert!(
                refusal.reason().len() <= 127,
                "fits ControlResponse::message"
            );
        }
        assert_eq!(R::InFault.reason(), "in FAULT: run `ndapctl reset` first");
        // Codes and names are distinct, non-zero, and read back.
        let all = R::ALL;
        assert_eq!(R::from_code(0), None);
        assert_eq!(R::from_code(14), None);
        for (i, a) in all.iter().enumerate() {
            assert_eq!(a.code(), i as u32 + 1, "{a:?}: codes in order");
            assert_eq!(R::from_code(a.code()), Some(*a));
            assert!(
                a.reason().len() <= 127,
                "{a:?}: fits ControlResponse::message"
            );
            for b in &all[i + 1..] {
                assert_ne!(a.code(), b.code());
                assert_ne!(a.name(), b.name());
            }
        }
    }

    #[test]
    fn stale_window_is_exactly_stale_cycles() {
        for st in [S::Goto, S::Hold, S::Run] {
            let mut s = in_state(st);
            for k in 1..STALE {
                assert_eq!(s.step(&quiet()).cause, Cause::None, "cycle {k}");
                assert_eq!(s.state(), st);
                assert!(s.state_healthy());
            }
            let t = s.step(&quiet());
            assert_eq!(
                (t.from, t.to, t.cause),
                (st, S::Braking, Cause::Fault(FaultReason::StaleState))
            );
            assert!(!s.state_healthy());
            assert_eq!(s.counters().stale_events, 1);
            assert_eq!(s.active_fault(), Some(FaultReason::StaleState));
            // Braking continues while stale; one episode counts once.
            for _ in 0..10 {
                assert_eq!(s.step(&quiet()).cause, Cause::None);
            }
            assert_eq!(s.counters().stale_events, 1);
            let t = s.step(&CycleFacts {
                stopped: true,
                ..quiet()
            });
            assert_eq!(
                (t.from, t.to, t.cause),
                (S::Braking, S::Fault, Cause::Fault(FaultReason::StaleState))
            );
            assert_eq!(s.last_fault(), Some(FaultReason::StaleState));
            assert_eq!(s.counters().faults, 1);
            assert_eq!(s.command_mode(), CommandMode::Brake);
        }
    }

    #[test]
    fn a_fresh_state_restarts_the_stale_window() {
        let mut s = in_state(S::Run);
        for _ in 0..3 {
            for _ in 1..STALE {
                s.step(&quiet());
            }
            s.step(&fresh());
        }
        assert_eq!(s.state(), S::Run);
        // Rejected states do not count as fresh.
        let rejected = CycleFacts {
            state_fresh: true,
            state_rejected: true,
            ..Default::default()
        };
        for _ in 1..STALE {
            s.step(&rejected);
        }
        assert_eq!(s.state(), S::Run);
        assert_eq!(s.step(&rejected).to, S::Braking);
        assert_eq!(s.counters().rejected_states, STALE as u64);
    }

    #[test]
    fn stale_in_idle_faults_at_once() {
        let mut s = idle(false);
        for _ in 1..STALE {
            s.step(&quiet());
        }
        assert_eq!(s.state(), S::Idle);
        let t = s.step(&quiet());
        assert_eq!(
            (t.from, t.to, t.cause),
            (S::Idle, S::Fault, Cause::Fault(FaultReason::StaleState))
        );
    }

    #[test]
    fn stale_while_braking_to_idle_upgrades_to_fault() {
        let mut s = in_state(S::Braking);
        for _ in 1..STALE {
            s.step(&quiet());
        }
        let t = s.step(&quiet());
        assert_eq!(
            (t.from, t.to, t.cause),
            (
                S::Braking,
                S::Braking,
                Cause::Fault(FaultReason::StaleState)
            )
        );
        assert!(t.is_event() && !t.changed());
        let t = s.step(&CycleFacts {
            stopped: true,
            ..quiet()
        });
        assert_eq!(t.to, S::Fault);
        assert_eq!(s.last_fault(), Some(FaultReason::StaleState));
    }

    #[test]
    fn stale_and_stopped_in_the_same_cycle_faults() {
        let mut s = in_state(S::Braking);
        for _ in 1..STALE {
            s.step(&quiet());
        }
        let t = s.step(&CycleFacts {
            stopped: true,
            ..quiet()
        });
        assert_eq!(t.to, S::Fault);
        assert_eq!(t.cause, Cause::Fault(FaultReason::StaleState));
    }

    #[test]
    fn robot_fault_faults_from_every_state_at_once() {
        for st in [S::Idle, S::Goto, S::Hold, S::Run, S::Braking] {
            let mut s = in_state(st);
            let t = s.step(&robot_fault(4));
            assert_eq!(
                (t.from, t.to, t.cause),
                (st, S::Fault, Cause::Fault(FaultReason::RobotFault(4)))
            );
            assert_eq!(s.command_mode(), CommandMode::FollowMeasured);
            // Repeating the same report changes nothing.
            assert_eq!(s.step(&robot_fault(4)).cause, Cause::None);
            assert_eq!(s.step(&robot_fault(2)).cause, Cause::None);
            assert_eq!(s.last_fault(), Some(FaultReason::RobotFault(4)));
            assert_eq!(s.counters().faults, 1);
        }
        // A robot fault replaces a stale fault (it needs a reset).
        let mut s = in_state(S::Idle);
        for _ in 0..STALE {
            s.step(&quiet());
        }
        assert_eq!(s.active_fault(), Some(FaultReason::StaleState));
        let t = s.step(&robot_fault(5));
        assert_eq!((t.from, t.to), (S::Fault, S::Fault));
        assert_eq!(s.active_fault(), Some(FaultReason::RobotFault(5)));
        assert_eq!(s.counters().faults, 2);
        // A robot fault code in a rejected state is not believed.
        let mut s = in_state(S::Run);
        let t = s.step(&CycleFacts {
            state_rejected: true,
            ..robot_fault(1)
        });
        assert_eq!(t.to, S::Run);
    }

    #[test]
    fn smoothing_error_brakes_then_faults() {
        for st in [S::Goto, S::Hold, S::Run] {
            let mut s = in_state(st);
            let err = CycleFacts {
                smoothing_error: true,
                ..fresh()
            };
            let t = s.step(&err);
            assert_eq!(
                (t.from, t.to, t.cause),
                (st, S::Braking, Cause::Fault(FaultReason::SmoothingError))
            );
            let t = s.step(&stopped());
            assert_eq!(t.to, S::Fault);
            assert_eq!(t.cause, Cause::Fault(FaultReason::SmoothingError));
            assert_eq!(s.command_mode(), CommandMode::Brake);
        }
        // In IDLE or while braking (the brake itself failed): FAULT at once.
        for st in [S::Idle, S::Braking] {
            let mut s = in_state(st);
            let t = s.step(&CycleFacts {
                smoothing_error: true,
                ..fresh()
            });
            assert_eq!((t.from, t.to), (st, S::Fault));
            assert_eq!(t.cause, Cause::Fault(FaultReason::SmoothingError));
        }
    }

    #[test]
    fn reset_needs_a_healthy_stream_and_a_recovered_robot() {
        // Stale fault: refused while stale, accepted once fresh.
        let mut s = idle(false);
        for _ in 0..STALE {
            s.step(&quiet());
        }
        assert_eq!(s.state(), S::Fault);
        assert_eq!(s.handle_request(Request::Reset), Err(Refusal::StateStale));
        // No auto-recovery without the flag.
        s.step(&fresh());
        assert_eq!(s.state(), S::Fault);
        let t = s.handle_request(Request::Reset).unwrap();
        assert_eq!((t.from, t.to), (S::Fault, S::Idle));
        assert_eq!(t.cause, Cause::Request(RequestKind::Reset));
        assert!(t.requires_resync());
        assert_eq!(s.last_fault(), Some(FaultReason::StaleState), "kept");
        assert_eq!(s.active_fault(), None);

        // Healthy means fresh within the window: STALE - 1 quiet cycles ok.
        let mut s = in_state(S::Fault);
        for _ in 1..STALE {
            s.step(&quiet());
        }
        assert!(s.state_healthy());
        assert_eq!(s.handle_request(Request::Reset).unwrap().to, S::Idle);
        let mut s = in_state(S::Fault);
        for _ in 0..STALE {
            s.step(&quiet());
        }
        assert_eq!(s.handle_request(Request::Reset), Err(Refusal::StateStale));

        // Robot fault: refused while the robot still reports it.
        let mut s = in_state(S::Run);
        s.step(&robot_fault(3));
        assert_eq!(
            s.handle_request(Request::Reset),
            Err(Refusal::RobotStillFaulted)
        );
        s.step(&fresh());
        assert_eq!(s.handle_request(Request::Reset).unwrap().to, S::Idle);

        // Smoothing fault: reset when healthy.
        let mut s = in_state(S::Idle);
        s.step(&CycleFacts {
            smoothing_error: true,
            ..fresh()
        });
        assert_eq!(s.handle_request(Request::Reset).unwrap().to, S::Idle);
    }

    #[test]
    fn auto_recover_only_for_stale_faults() {
        let mut s = idle(true);
        s.handle_request(Request::Start).unwrap();
        for _ in 0..STALE {
            s.step(&quiet());
        }
        assert_eq!(s.state(), S::Braking);
        // Fresh state during braking does not cancel the fault.
        s.step(&fresh());
        let t = s.step(&stopped());
        assert_eq!(t.to, S::Fault);
        // Still healthy, but auto-recovery needs fresh state *in FAULT*.
        let t = s.step(&fresh());
        assert_eq!(
            (t.from, t.to, t.cause),
            (S::Fault, S::Idle, Cause::AutoRecover)
        );
        assert!(t.requires_resync());

        // Stale fault, then the stream returns with a robot fault: no.
        let mut s = idle(true);
        for _ in 0..STALE {
            s.step(&quiet());
        }
        s.step(&robot_fault(5));
        s.step(&robot_fault(5));
        assert_eq!(s.state(), S::Fault);
        s.step(&fresh());
        assert_eq!(s.state(), S::Fault, "robot faults need a reset");

        // Smoothing faults need a reset too.
        let mut s = idle(true);
        s.step(&CycleFacts {
            smoothing_error: true,
            ..fresh()
        });
        s.step(&fresh());
        assert_eq!(s.state(), S::Fault);
    }

    #[test]
    fn terminate_brakes_then_exits() {
        for st in [S::Goto, S::Hold, S::Run] {
            let mut s = in_state(st);
            let term = CycleFacts {
                terminate: true,
                ..fresh()
            };
            let t = s.step(&term);
            assert_eq!((t.from, t.to, t.cause), (st, S::Braking, Cause::Terminate));
            assert!(s.exit_requested() && !s.wants_exit());
            assert_eq!(
                s.handle_request(Request::Goto([0.1, 0.1])),
                Err(Refusal::ShuttingDown)
            );
            assert_eq!(s.handle_request(Request::Stop), Err(Refusal::ShuttingDown));
            s.step(&fresh()); // latched: the fact need not repeat
            assert!(!s.wants_exit());
            let t = s.step(&stopped());
            assert_eq!(t.to, S::Idle);
            assert!(s.wants_exit());
        }
        // Resting states exit at once.
        for st in [S::Init, S::Idle, S::Fault] {
            let mut s = in_state(st);
            let t = s.step(&CycleFacts {
                terminate: true,
                ..quiet()
            });
            assert_eq!((t.from, t.to, t.cause), (st, st, Cause::Terminate));
            assert!(s.wants_exit());
            assert_eq!(s.step(&quiet()).cause, Cause::None, "reported once");
        }
        // Braking (to IDLE) continues, then exits.
        let mut s = in_state(S::Braking);
        s.step(&CycleFacts {
            terminate: true,
            ..fresh()
        });
        assert_eq!(s.state(), S::Braking);
        s.step(&stopped());
        assert!(s.wants_exit());
        // A stale fault during shutdown braking still ends in FAULT, and
        // exits from there; no auto-recovery while shutting down.
        let mut s = idle(true);
        s.handle_request(Request::Start).unwrap();
        s.step(&CycleFacts {
            terminate: true,
            ..fresh()
        });
        for _ in 0..STALE {
            s.step(&quiet());
        }
        s.step(&CycleFacts {
            stopped: true,
            ..quiet()
        });
        assert_eq!(s.state(), S::Fault);
        assert!(s.wants_exit());
        s.step(&fresh());
        assert_eq!(s.state(), S::Fault);
    }

    #[test]
    fn counters_count() {
        let mut s = idle(false);
        s.handle_request(Request::Start).unwrap();
        s.handle_request(Request::Stop).unwrap();
        s.step(&stopped());
        let _ = s.handle_request(Request::Reset);
        s.step(&robot_fault(1));
        let c = *s.counters();
        assert_eq!(c.cycles, 3);
        // INIT→IDLE, IDLE→RUN, RUN→BRAKING, BRAKING→IDLE, IDLE→FAULT.
        assert_eq!(c.transitions, 5);
        assert_eq!(c.faults, 1);
        assert_eq!(c.refusals, 1);
    }

    #[test]
    fn status_snapshot_fields() {
        let mut s = idle(false);
        for _ in 0..STALE {
            s.step(&quiet());
        }
        let mut snap = StatusSnapshot::default();
        s.fill_status(&mut snap);
        assert_eq!(snap.supervisor_state, 6);
        assert_eq!(snap.stale_events, 1);
        assert_eq!(snap.last_fault, FaultReason::StaleState.code());
        assert_eq!(
            snap.last_fault_reason.as_str(),
            FaultReason::StaleState.description()
        );
    }

    #[test]
    fn fault_descriptions_fit_the_status_snapshot() {
        for r in [
            FaultReason::StaleState,
            FaultReason::RobotFault(1),
            FaultReason::SmoothingError,
        ] {
            assert!(r.description().len() < 64, "{}", r.description());
        }
    }

    #[test]
    fn cause_codes_are_distinct() {
        let causes = [
            Cause::None,
            Cause::FirstState,
            Cause::Request(RequestKind::Goto),
            Cause::Request(RequestKind::Hold),
            Cause::Request(RequestKind::Start),
            Cause::Request(RequestKind::Stop),
            Cause::Request(RequestKind::Reset),
            Cause::GoalReached,
            Cause::Stopped,
            Cause::Fault(FaultReason::StaleState),
            Cause::Fault(FaultReason::RobotFault(3)),
            Cause::Fault(FaultReason::SmoothingError),
            Cause::Terminate,
            Cause::AutoRecover,
        ];
        for (i, a) in causes.iter().enumerate() {
            assert_eq!(a.code(), i as u32);
            assert!(!a.name().is_empty());
        }
    }

    #[test]
    fn config_from_safety_section() {
        let c = SupervisorConfig::from(&SafetyConfig {
            stale_cycles: 7,
            auto_recover: true,
            ..SafetyConfig::default()
        });
        assert_eq!(c.stale_cycles, 7);
        assert!(c.auto_recover);
        // 0 would make every cycle stale before any state: treated as 1.
        let s = Supervisor::new(SupervisorConfig {
            stale_cycles: 0,
            auto_recover: false,
        });
        assert_eq!(s.config().stale_cycles, 1);
    }
}
