//! Allocation-free jerk-limited smoothing over ruckig's C++ core.
//!
//! Every command goes through ruckig before it is published, so that the arm
//! never sees a velocity, acceleration or jerk limit violation. The `ruckig`
//! crate's own wrapper allocates about 15 times per update (it uses the
//! dynamic-DoF core and converts Vec <-> std::vector on each call), which the
//! real-time rules forbid. This module instead drives ruckig's fixed-DoF core
//! (`ruckig::Ruckig<7>` and `ruckig::Ruckig<2>`, std::array) through a small C
//! ABI of our own (`cpp/ruckig_shim.cpp`, built by `build.rs`).
//!
//! The API follows ruckig's input → update → output shape:
//!
//! ```no_run
//! use ndap_rt::smoothing::{Smoother, SmoothingInput, SmoothingOutput, SmoothingStatus};
//!
//! let mut smoother = Smoother::<2>::new(0.001)?; // allocates once, at start-up
//! let mut input = SmoothingInput::at_rest([0.0; 2], [0.5; 2], [2.0; 2], [20.0; 2]);
//! input.target_position = [0.1, -0.05];
//! let mut output = SmoothingOutput::default();
//! loop {
//!     // never allocates
//!     let status = smoother.update(&input, &mut output)?;
//!     // ... publish output.new_position / output.new_velocity ...
//!     output.pass_to_input(&mut input);
//!     if status == SmoothingStatus::Finished {
//!         break;
//!     }
//! }
//! # Ok::<(), ndap_rt::smoothing::SmoothingError>(())
//! ```
//!
//! # Stateless per call
//! The caller passes the whole current state every cycle (normally the
//! previous output, via [`SmoothingOutput::pass_to_input`]). The servo loop
//! owns the truth about the arm, can re-synchronise to measured joints at any
//! cycle without a separate "set state" call, and a recorded episode replays
//! from exactly these inputs. It costs nothing: ruckig caches the last input
//! and its trajectory, and only recalculates when the input changed, so
//! feeding back the previous output just samples the cached trajectory.
//!
//! # The cache, and bit-exact replay
//! A cache hit and a fresh calculation from the same state can differ in the
//! last bits, so a command depends on the input *and* on what ruckig has
//! cached. The smoother therefore keeps, on the Rust side, what the cache
//! holds: the input of the call that last computed a trajectory and how many
//! calls have sampled it since ([`CachedTrajectory`]). That is enough to
//! rebuild the C++ state exactly ([`Smoother::restore_cache`]: recompute from
//! that input, then sample it as often again), which is how the flight
//! recorder's checkpoints resume a replay in the middle of a run.
//!
//! # Braking
//! [`Smoother::brake`] stops within the acceleration and jerk limits using
//! ruckig's velocity-control interface with target velocity 0 and target
//! acceleration 0. That is the shortest admissible stop; a position target
//! equal to the current position would overshoot and come back instead. Call
//! it every cycle, feeding its output back, until it returns
//! [`SmoothingStatus::Finished`] (velocity and acceleration are then zero).
//!
//! # Staging: the next call's trajectory, computed ahead
//! [`Stage`] holds a second instance on which the trajectory of the *next*
//! call can be computed before that call is made (the servo loop does it
//! after publishing a cycle's command, when it already knows the next
//! cycle's input). The next call uses that result only if its input is
//! bit for bit the staged one and the live instance would have computed a
//! new trajectory for it ([`Smoother::would_recalculate`]); it then swaps
//! the two instances, so the live one holds exactly what it would have
//! computed itself, its [`CachedTrajectory`] included. Otherwise the staged
//! result is discarded and the call runs as always. See `staged.rs`.
//!
//! # Threads
//! [`Smoother`] is `Send` (the C++ object has no thread affinity) but not
//! `Sync` (an update mutates it); it is owned by the servo thread.

mod ffi;
mod staged;

pub use staged::{Stage, StagingCounters};

use crate::codec::{Decoder, Sink};
use std::ptr::NonNull;

/// Marker type that carries a DoF count; see [`SupportedDofs`].
pub struct Dofs<const N: usize>;

mod sealed {
    pub trait Sealed {
        const OPS: super::ffi::Ops;
    }
}

/// DoF counts for which the shim instantiates ruckig: 7 (the `panda7` arm) and
/// 2 (the `gantry2` XY stage). Sealed, because each count needs its own
/// compiled C++ instantiation.
pub trait SupportedDofs: sealed::Sealed {}

impl sealed::Sealed for Dofs<7> {
    const OPS: ffi::Ops = ffi::OPS7;
}
impl SupportedDofs for Dofs<7> {}

impl sealed::Sealed for Dofs<2> {
    const OPS: ffi::Ops = ffi::OPS2;
}
impl SupportedDofs for Dofs<2> {}

/// One control cycle's input, in the units of the caller (for joints: rad,
/// rad/s, rad/s², rad/s³; for the gantry: m, m/s, …).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmoothingInput<const N: usize> {
    pub current_position: [f64; N],
    pub current_velocity: [f64; N],
    pub current_acceleration: [f64; N],
    pub target_position: [f64; N],
    pub target_velocity: [f64; N],
    pub target_acceleration: [f64; N],
    /// Must be finite and > 0.
    pub max_velocity: [f64; N],
    /// Must be finite and > 0.
    pub max_acceleration: [f64; N],
    /// Must be finite and > 0.
    pub max_jerk: [f64; N],
    /// `None` means `-max_velocity`; otherwise finite and < 0.
    pub min_velocity: Option<[f64; N]>,
    /// `None` means `-max_acceleration`; otherwise finite and < 0.
    pub min_acceleration: Option<[f64; N]>,
}

impl<const N: usize> SmoothingInput<N> {
    /// At rest at `position`, with the target equal to it and symmetric limits.
    pub fn at_rest(
        position: [f64; N],
        max_velocity: [f64; N],
        max_acceleration: [f64; N],
        max_jerk: [f64; N],
    ) -> Self {
        Self {
            current_position: position,
            current_velocity: [0.0; N],
            current_acceleration: [0.0; N],
            target_position: position,
            target_velocity: [0.0; N],
            target_acceleration: [0.0; N],
            max_velocity,
            max_acceleration,
            max_jerk,
            min_velocity: None,
            min_acceleration: None,
        }
    }

    /// Checks everything ruckig would otherwise turn into NaN or a vague
    /// `ErrorInvalidInput`, naming the field and the DoF. O(N), no allocation.
    /// Whether the target velocity/acceleration are reachable within the
    /// limits is left to ruckig (it reports [`SmoothingError::InvalidInput`]).
    pub fn validate(&self) -> Result<(), SmoothingError> {
        finite("current_position", &self.current_position)?;
        finite("current_velocity", &self.current_velocity)?;
        finite("current_acceleration", &self.current_acceleration)?;
        finite("target_position", &self.target_position)?;
        finite("target_velocity", &self.target_velocity)?;
        finite("target_acceleration", &self.target_acceleration)?;
        positive_limit("max_velocity", &self.max_velocity)?;
        positive_limit("max_acceleration", &self.max_acceleration)?;
        positive_limit("max_jerk", &self.max_jerk)?;
        if let Some(v) = &self.min_velocity {
            negative_limit("min_velocity", v)?;
        }
        if let Some(a) = &self.min_acceleration {
            negative_limit("min_acceleration", a)?;
        }
        Ok(())
    }

    /// The subset of [`Self::validate`] that [`Smoother::brake`] depends on.
    fn validate_for_brake(&self) -> Result<(), SmoothingError> {
        finite("current_position", &self.current_position)?;
        finite("current_velocity", &self.current_velocity)?;
        finite("current_acceleration", &self.current_acceleration)?;
        positive_limit("max_acceleration", &self.max_acceleration)?;
        positive_limit("max_jerk", &self.max_jerk)?;
        if let Some(a) = &self.min_acceleration {
            negative_limit("min_acceleration", a)?;
        }
        Ok(())
    }

    /// Every field equal bit for bit (`0.0` and `-0.0` differ, unlike
    /// `==`): inputs for which ruckig computes the same trajectory.
    pub fn bits_eq(&self, other: &Self) -> bool {
        fn same<const N: usize>(a: &[f64; N], b: &[f64; N]) -> bool {
            a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
        }
        fn same_opt<const N: usize>(a: &Option<[f64; N]>, b: &Option<[f64; N]>) -> bool {
            match (a, b) {
                (None, None) => true,
                (Some(a), Some(b)) => same(a, b),
                _ => false,
            }
        }
        same(&self.current_position, &other.current_position)
            && same(&self.current_velocity, &other.current_velocity)
            && same(&self.current_acceleration, &other.current_acceleration)
            && same(&self.target_position, &other.target_position)
            && same(&self.target_velocity, &other.target_velocity)
            && same(&self.target_acceleration, &other.target_acceleration)
            && same(&self.max_velocity, &other.max_velocity)
            && same(&self.max_acceleration, &other.max_acceleration)
            && same(&self.max_jerk, &other.max_jerk)
            && same_opt(&self.min_velocity, &other.min_velocity)
            && same_opt(&self.min_acceleration, &other.min_acceleration)
    }
}

fn finite(field: &'static str, values: &[f64]) -> Result<(), SmoothingError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(dof) => Err(SmoothingError::NonFinite {
            field,
            dof,
            value: values[dof],
        }),
    }
}

// Zero or infinite limits are rejected even though ruckig accepts some of
// them: a zero limit freezes a joint (ruckig then fails with ErrorZeroLimits
// or never finishes), and an infinite one silently drops the jerk or
// acceleration bound that protects the arm.
fn positive_limit(field: &'static str, values: &[f64]) -> Result<(), SmoothingError> {
    match values.iter().position(|v| !(v.is_finite() && *v > 0.0)) {
        None => Ok(()),
        Some(dof) => Err(SmoothingError::InvalidLimit {
            field,
            dof,
            value: values[dof],
            requirement: "finite and > 0",
        }),
    }
}

fn negative_limit(field: &'static str, values: &[f64]) -> Result<(), SmoothingError> {
    match values.iter().position(|v| !(v.is_finite() && *v < 0.0)) {
        None => Ok(()),
        Some(dof) => Err(SmoothingError::InvalidLimit {
            field,
            dof,
            value: values[dof],
            requirement: "finite and < 0",
        }),
    }
}

/// One control cycle's output: the state to command for the next cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmoothingOutput<const N: usize> {
    pub new_position: [f64; N],
    pub new_velocity: [f64; N],
    pub new_acceleration: [f64; N],
    /// Duration of the trajectory being followed [s].
    pub trajectory_duration: f64,
    /// Time along that trajectory after this cycle [s].
    pub time: f64,
    /// This cycle computed a new trajectory (the input changed).
    pub new_calculation: bool,
}

impl<const N: usize> Default for SmoothingOutput<N> {
    fn default() -> Self {
        Self {
            new_position: [0.0; N],
            new_velocity: [0.0; N],
            new_acceleration: [0.0; N],
            trajectory_duration: 0.0,
            time: 0.0,
            new_calculation: false,
        }
    }
}

impl<const N: usize> SmoothingOutput<N> {
    /// ruckig's `pass_to_input`: the new state becomes the next cycle's
    /// current state.
    pub fn pass_to_input(&self, input: &mut SmoothingInput<N>) {
        input.current_position = self.new_position;
        input.current_velocity = self.new_velocity;
        input.current_acceleration = self.new_acceleration;
    }
}

/// The trajectory is still running, or has reached its target.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SmoothingStatus {
    /// ruckig's `Result::Working`.
    Working,
    /// ruckig's `Result::Finished`: the target state has been reached (the
    /// output then continues from the target state, so with zero target
    /// velocity and acceleration it holds the target).
    Finished,
}

/// Why a smoothing step produced no output. The output is left untouched on
/// every error, so a caller can never forward a half-computed command.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum SmoothingError {
    #[error("control cycle delta_time = {0} s must be finite and > 0")]
    InvalidDeltaTime(f64),
    #[error("could not create the ruckig instance (out of memory)")]
    CreateFailed,
    #[error("{field}[{dof}] = {value} is not a finite number")]
    NonFinite {
        field: &'static str,
        dof: usize,
        value: f64,
    },
    #[error("{field}[{dof}] = {value} is not a valid limit: it must be {requirement}")]
    InvalidLimit {
        field: &'static str,
        dof: usize,
        value: f64,
        requirement: &'static str,
    },
    #[error(
        "ruckig rejected the input (ErrorInvalidInput, -100), e.g. a target velocity or acceleration outside the limits"
    )]
    InvalidInput,
    #[error(
        "ruckig: the trajectory duration exceeds its numerical limits (ErrorTrajectoryDuration, -101)"
    )]
    TrajectoryDuration,
    #[error("ruckig: the trajectory exceeds the positional limits (ErrorPositionalLimits, -102)")]
    PositionalLimits,
    #[error("ruckig: conflict with zero limits (ErrorZeroLimits, -104)")]
    ZeroLimits,
    #[error(
        "ruckig: error in the execution time calculation, step 1 (ErrorExecutionTimeCalculation, -110)"
    )]
    ExecutionTimeCalculation,
    #[error(
        "ruckig: error in the synchronization calculation, step 2 (ErrorSynchronizationCalculation, -111)"
    )]
    SynchronizationCalculation,
    #[error("ruckig: unclassified error (Error, -1)")]
    Unclassified,
    #[error("ruckig threw a C++ exception (caught in the shim)")]
    Exception,
    #[error("ruckig shim returned unknown code {0}")]
    UnknownCode(i32),
    #[error(
        "rebuilding ruckig's cached trajectory: call {call} of {calls} did not behave as when it was cached (a checkpoint that does not match this build of ruckig)"
    )]
    CacheRebuild { call: u64, calls: u64 },
}

impl SmoothingError {
    /// ruckig's `Result` value for errors that came from ruckig.
    pub fn ruckig_code(&self) -> Option<i32> {
        match self {
            Self::InvalidInput => Some(ffi::ERROR_INVALID_INPUT),
            Self::TrajectoryDuration => Some(ffi::ERROR_TRAJECTORY_DURATION),
            Self::PositionalLimits => Some(ffi::ERROR_POSITIONAL_LIMITS),
            Self::ZeroLimits => Some(ffi::ERROR_ZERO_LIMITS),
            Self::ExecutionTimeCalculation => Some(ffi::ERROR_EXECUTION_TIME_CALCULATION),
            Self::SynchronizationCalculation => Some(ffi::ERROR_SYNCHRONIZATION_CALCULATION),
            Self::Unclassified => Some(ffi::ERROR),
            _ => None,
        }
    }
}

fn status_from_code(code: i32) -> Result<SmoothingStatus, SmoothingError> {
    match code {
        ffi::WORKING => Ok(SmoothingStatus::Working),
        ffi::FINISHED => Ok(SmoothingStatus::Finished),
        ffi::ERROR => Err(SmoothingError::Unclassified),
        ffi::ERROR_INVALID_INPUT => Err(SmoothingError::InvalidInput),
        ffi::ERROR_TRAJECTORY_DURATION => Err(SmoothingError::TrajectoryDuration),
        ffi::ERROR_POSITIONAL_LIMITS => Err(SmoothingError::PositionalLimits),
        ffi::ERROR_ZERO_LIMITS => Err(SmoothingError::ZeroLimits),
        ffi::ERROR_EXECUTION_TIME_CALCULATION => Err(SmoothingError::ExecutionTimeCalculation),
        ffi::ERROR_SYNCHRONIZATION_CALCULATION => Err(SmoothingError::SynchronizationCalculation),
        ffi::EXCEPTION => Err(SmoothingError::Exception),
        // NULL_ARGUMENT cannot happen from the safe layer (it passes only
        // references), so it lands here with any other surprise.
        other => Err(SmoothingError::UnknownCode(other)),
    }
}

/// Which call computed a trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SmoothingCall {
    /// [`Smoother::update`]: position control toward the target.
    Update,
    /// [`Smoother::brake`]: velocity control to rest.
    Brake,
}

/// What ruckig has cached: the trajectory computed by `call` on `input`,
/// sampled by `calls` calls so far (the computing one included). ruckig
/// then holds `input` with its current state advanced to the last output,
/// and its trajectory time at `calls` control cycles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CachedTrajectory<const N: usize> {
    pub call: SmoothingCall,
    pub input: SmoothingInput<N>,
    pub calls: u64,
}

impl<const N: usize> CachedTrajectory<N> {
    /// Field by field: `call` u32 (0 update, 1 brake), `calls` u64, then
    /// the input (see [`SmoothingInput::encode`]).
    pub fn encode(&self, out: &mut impl Sink) {
        out.put_u32(match self.call {
            SmoothingCall::Update => 0,
            SmoothingCall::Brake => 1,
        });
        out.put_u64(self.calls);
        self.input.encode(out);
    }

    /// Reads what [`Self::encode`] wrote; `None` for an unknown call code or
    /// a bad option flag.
    pub fn decode(d: &mut Decoder<'_>) -> Option<Self> {
        let call = match d.u32() {
            0 => SmoothingCall::Update,
            1 => SmoothingCall::Brake,
            _ => return None,
        };
        let calls = d.u64();
        let input = SmoothingInput::decode(d)?;
        Some(Self { call, input, calls })
    }
}

impl<const N: usize> SmoothingInput<N> {
    /// The nine arrays in declaration order, then `min_velocity` and
    /// `min_acceleration` each as a bool and N values (zero when `None`).
    pub fn encode(&self, out: &mut impl Sink) {
        for a in [
            &self.current_position,
            &self.current_velocity,
            &self.current_acceleration,
            &self.target_position,
            &self.target_velocity,
            &self.target_acceleration,
            &self.max_velocity,
            &self.max_acceleration,
            &self.max_jerk,
        ] {
            out.put_f64s(a);
        }
        for o in [&self.min_velocity, &self.min_acceleration] {
            out.put_bool(o.is_some());
            out.put_f64s(o.as_ref().unwrap_or(&[0.0; N]));
        }
    }

    /// Reads what [`Self::encode`] wrote; `None` for a bad option flag.
    pub fn decode(d: &mut Decoder<'_>) -> Option<Self> {
        let mut i = Self::at_rest([0.0; N], [0.0; N], [0.0; N], [0.0; N]);
        for a in [
            &mut i.current_position,
            &mut i.current_velocity,
            &mut i.current_acceleration,
            &mut i.target_position,
            &mut i.target_velocity,
            &mut i.target_acceleration,
            &mut i.max_velocity,
            &mut i.max_acceleration,
            &mut i.max_jerk,
        ] {
            d.f64s(a);
        }
        for o in [&mut i.min_velocity, &mut i.min_acceleration] {
            let some = d.bool()?;
            let mut v = [0.0; N];
            d.f64s(&mut v);
            *o = some.then_some(v);
        }
        Some(i)
    }
}

/// A ruckig instance for N DoFs with a fixed control cycle.
///
/// Construction allocates the C++ object once; [`Self::update`],
/// [`Self::brake`] and [`Self::reset`] never allocate.
pub struct Smoother<const N: usize>
where
    Dofs<N>: SupportedDofs,
{
    handle: NonNull<ffi::Handle>,
    delta_time: f64,
    /// What the C++ object has cached (None: nothing, or forgotten).
    cache: Option<CachedTrajectory<N>>,
    /// The state of the last successful call's output (position,
    /// velocity, acceleration): ruckig's cached input carries it as its
    /// current state (`OutputParameter::pass_to_input`), so a call hits
    /// the cache only if it presents this state.
    fed_back: [[f64; N]; 3],
}

/// The `panda7` arm.
pub type Smoother7 = Smoother<7>;
/// The `gantry2` XY stage.
pub type Smoother2 = Smoother<2>;

// SAFETY: the handle is uniquely owned by this value and the C++ object it
// points to has no thread affinity (no thread-locals, no locks), so moving it
// to another thread is sound. It is deliberately not `Sync`: update() mutates
// the C++ object, and `&mut self` already prevents concurrent use.
unsafe impl<const N: usize> Send for Smoother<N> where Dofs<N>: SupportedDofs {}

impl<const N: usize> Smoother<N>
where
    Dofs<N>: SupportedDofs,
{
    const OPS: ffi::Ops = <Dofs<N> as sealed::Sealed>::OPS;

    /// Creates the instance for a control cycle of `delta_time` seconds.
    /// Call at start-up: this allocates.
    pub fn new(delta_time: f64) -> Result<Self, SmoothingError> {
        if !(delta_time.is_finite() && delta_time > 0.0) {
            return Err(SmoothingError::InvalidDeltaTime(delta_time));
        }
        // SAFETY: plain call; the shim returns NULL on failure.
        let raw = unsafe { (Self::OPS.create)(delta_time) };
        let handle = NonNull::new(raw).ok_or(SmoothingError::CreateFailed)?;
        Ok(Self {
            handle,
            delta_time,
            cache: None,
            fed_back: [[0.0; N]; 3],
        })
    }

    /// The control cycle [s] this instance was created with.
    pub fn delta_time(&self) -> f64 {
        self.delta_time
    }

    /// Forgets the cached trajectory: the next update recalculates from its
    /// input even if the input did not change.
    pub fn reset(&mut self) {
        self.cache = None;
        // SAFETY: the handle is live and exclusively borrowed.
        unsafe { (Self::OPS.reset)(self.handle.as_ptr()) }
    }

    /// What ruckig has cached, as a checkpoint stores it.
    pub fn cached(&self) -> Option<&CachedTrajectory<N>> {
        self.cache.as_ref()
    }

    /// Whether `call` on `input` would compute a new trajectory rather
    /// than sample the cached one. This is ruckig's own test
    /// (`Ruckig::update`: nothing cached, or an input unequal to the
    /// cached one, whose current state is the last output) on the fields
    /// the shim passes for `call` (a brake passes only the current state
    /// and the acceleration and jerk limits, and keeps the rest constant),
    /// with C++'s floating-point equality (`0.0 == -0.0`). Exact, so a
    /// caller may rely on it either way ([`Stage`] does).
    pub fn would_recalculate(&self, call: SmoothingCall, input: &SmoothingInput<N>) -> bool {
        let Some(c) = &self.cache else {
            return true;
        };
        if c.call != call {
            // The shim switches the control interface: the inputs differ.
            return true;
        }
        let [p, v, a] = &self.fed_back;
        let state = input.current_position == *p
            && input.current_velocity == *v
            && input.current_acceleration == *a;
        let c = &c.input;
        let rest = match call {
            SmoothingCall::Update => {
                input.target_position == c.target_position
                    && input.target_velocity == c.target_velocity
                    && input.target_acceleration == c.target_acceleration
                    && input.max_velocity == c.max_velocity
                    && input.max_acceleration == c.max_acceleration
                    && input.max_jerk == c.max_jerk
                    && input.min_velocity == c.min_velocity
                    && input.min_acceleration == c.min_acceleration
            }
            SmoothingCall::Brake => {
                input.max_acceleration == c.max_acceleration
                    && input.max_jerk == c.max_jerk
                    && input.min_acceleration == c.min_acceleration
            }
        };
        !(state && rest)
    }

    /// [`Self::update`] or [`Self::brake`], as `call` says.
    pub fn call(
        &mut self,
        call: SmoothingCall,
        input: &SmoothingInput<N>,
        output: &mut SmoothingOutput<N>,
    ) -> Result<SmoothingStatus, SmoothingError> {
        match call {
            SmoothingCall::Update => self.update(input, output),
            SmoothingCall::Brake => self.brake(input, output),
        }
    }

    /// Rebuilds ruckig's cache as `cached` describes it: recomputes the
    /// trajectory from its input, then samples it `calls - 1` more times
    /// feeding each output back, exactly as the calls that built it did.
    /// Afterwards every call gives the same bits as it would have on the
    /// original instance. Costs one sample (~0.1 µs) per cached call; off
    /// the real-time path only.
    pub fn restore_cache(
        &mut self,
        cached: Option<&CachedTrajectory<N>>,
    ) -> Result<(), SmoothingError> {
        self.reset();
        let Some(c) = cached else {
            return Ok(());
        };
        if c.calls == 0 {
            return Err(SmoothingError::CacheRebuild { call: 0, calls: 0 });
        }
        let mut input = c.input;
        let mut output = SmoothingOutput::default();
        for k in 0..c.calls {
            self.call(c.call, &input, &mut output)?;
            if output.new_calculation != (k == 0) {
                self.reset();
                return Err(SmoothingError::CacheRebuild {
                    call: k + 1,
                    calls: c.calls,
                });
            }
            output.pass_to_input(&mut input);
        }
        Ok(())
    }

    /// Keeps [`Self::cached`] in step with the C++ object after a call.
    fn note_call(
        &mut self,
        call: SmoothingCall,
        input: &SmoothingInput<N>,
        code: i32,
        output: &mut SmoothingOutput<N>,
        info: &ffi::Info,
    ) -> Result<SmoothingStatus, SmoothingError> {
        match status_from_code(code) {
            Ok(status) => {
                output.apply_info(info);
                self.fed_back = [
                    output.new_position,
                    output.new_velocity,
                    output.new_acceleration,
                ];
                if output.new_calculation {
                    self.cache = Some(CachedTrajectory {
                        call,
                        input: *input,
                        calls: 1,
                    });
                } else if let Some(c) = &mut self.cache {
                    c.calls += 1;
                }
                Ok(status)
            }
            Err(e) => {
                // A failed calculation may have overwritten part of ruckig's
                // cached trajectory while keeping its old input: never
                // sample that; the next call recalculates.
                self.reset();
                Err(e)
            }
        }
    }

    /// One control cycle towards `input`'s target state.
    ///
    /// On success `output` holds the state to command for the next cycle; on
    /// error it is left untouched.
    pub fn update(
        &mut self,
        input: &SmoothingInput<N>,
        output: &mut SmoothingOutput<N>,
    ) -> Result<SmoothingStatus, SmoothingError> {
        input.validate()?;
        let mut info = ffi::Info::default();
        // SAFETY: the handle is live and exclusively borrowed; every array
        // pointer refers to an [f64; N] that outlives the call, and N matches
        // the DoF count of OPS (both come from the same `Dofs<N>` impl).
        let code = unsafe {
            (Self::OPS.update)(
                self.handle.as_ptr(),
                input.current_position.as_ptr(),
                input.current_velocity.as_ptr(),
                input.current_acceleration.as_ptr(),
                input.target_position.as_ptr(),
                input.target_velocity.as_ptr(),
                input.target_acceleration.as_ptr(),
                input.max_velocity.as_ptr(),
                input.max_acceleration.as_ptr(),
                input.max_jerk.as_ptr(),
                opt_ptr(&input.min_velocity),
                opt_ptr(&input.min_acceleration),
                output.new_position.as_mut_ptr(),
                output.new_velocity.as_mut_ptr(),
                output.new_acceleration.as_mut_ptr(),
                &mut info,
            )
        };
        self.note_call(SmoothingCall::Update, input, code, output, &info)
    }

    /// One control cycle of a stop within limits, from `input`'s current
    /// state, using only its `max_acceleration`, `max_jerk` and
    /// `min_acceleration` (targets and velocity limits are ignored).
    ///
    /// Returns [`SmoothingStatus::Finished`] once velocity and acceleration
    /// are zero. On error `output` is left untouched.
    pub fn brake(
        &mut self,
        input: &SmoothingInput<N>,
        output: &mut SmoothingOutput<N>,
    ) -> Result<SmoothingStatus, SmoothingError> {
        input.validate_for_brake()?;
        let mut info = ffi::Info::default();
        // SAFETY: as in `update`.
        let code = unsafe {
            (Self::OPS.brake)(
                self.handle.as_ptr(),
                input.current_position.as_ptr(),
                input.current_velocity.as_ptr(),
                input.current_acceleration.as_ptr(),
                input.max_acceleration.as_ptr(),
                input.max_jerk.as_ptr(),
                opt_ptr(&input.min_acceleration),
                output.new_position.as_mut_ptr(),
                output.new_velocity.as_mut_ptr(),
                output.new_acceleration.as_mut_ptr(),
                &mut info,
            )
        };
        self.note_call(SmoothingCall::Brake, input, code, output, &info)
    }
}

impl<const N: usize> SmoothingOutput<N> {
    fn apply_info(&mut self, info: &ffi::Info) {
        self.trajectory_duration = info.trajectory_duration;
        self.time = info.time;
        self.new_calculation = info.new_calculation != 0;
    }
}

impl<const N: usize> Drop for Smoother<N>
where
    Dofs<N>: SupportedDofs,
{
    fn drop(&mut self) {
        // SAFETY: the handle came from OPS.create and is destroyed only here.
        unsafe { (Self::OPS.destroy)(self.handle.as_ptr()) }
    }
}

impl<const N: usize> std::fmt::Debug for Smoother<N>
where
    Dofs<N>: SupportedDofs,
{
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Smoother")
            .field("dofs", &N)
            .field("delta_time", &self.delta_time)
            .finish_non_exhaustive()
    }
}

/// NULL for `None`, which the shim reads as "use the negated maximum".
fn opt_ptr<const N: usize>(v: &Option<[f64; N]>) -> *const f64 {
    v.as_ref().map_or(std::ptr::null(), |a| a.as_ptr())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn input2() -> SmoothingInput<2> {
        let mut i = SmoothingInput::at_rest([0.0; 2], [1.0; 2], [2.0; 2], [10.0; 2]);
        i.target_position = [0.3, -0.2];
        i
    }

    #[test]
    fn rejects_bad_delta_time() {
        for dt in [0.0, -1e-3, f64::NAN, f64::INFINITY] {
            assert!(matches!(
                Smoother::<7>::new(dt),
                Err(SmoothingError::InvalidDeltaTime(_))
            ));
        }
    }

    #[test]
    fn reaches_target_and_finishes() {
        let mut s = Smoother2::new(0.001).unwrap();
        let mut input = input2();
        let mut out = SmoothingOutput::default();
        let mut cycles = 0;
        while s.update(&input, &mut out).unwrap() == SmoothingStatus::Working {
            out.pass_to_input(&mut input);
            cycles += 1;
            assert!(cycles < 100_000);
        }
        for d in 0..2 {
            assert!((out.new_position[d] - input.target_position[d]).abs() < 1e-9);
            assert!(out.new_velocity[d].abs() < 1e-9);
        }
        assert!(out.trajectory_duration > 0.0);
    }

    #[test]
    fn names_the_bad_field() {
        let mut s = Smoother2::new(0.001).unwrap();
        let mut out = SmoothingOutput::default();
        let mut input = input2();
        input.target_velocity[1] = f64::NAN;
        let err = s.update(&input, &mut out).unwrap_err();
        assert!(matches!(
            err,
            SmoothingError::NonFinite {
                field: "target_velocity",
                dof: 1,
                ..
            }
        ));
        assert_eq!(out, SmoothingOutput::default(), "output untouched on error");

        let mut input = input2();
        input.max_jerk[0] = 0.0;
        assert!(matches!(
            s.update(&input, &mut out),
            Err(SmoothingError::InvalidLimit {
                field: "max_jerk",
                dof: 0,
                ..
            })
        ));
    }

    #[test]
    fn ruckig_rejects_unreachable_target_velocity() {
        let mut s = Smoother2::new(0.001).unwrap();
        let mut out = SmoothingOutput::default();
        let mut input = input2();
        input.target_velocity = [5.0, 0.0]; // above max_velocity = 1
        let err = s.update(&input, &mut out).unwrap_err();
        assert_eq!(err, SmoothingError::InvalidInput);
        assert_eq!(err.ruckig_code(), Some(-100));
    }

    #[test]
    fn brake_stops_within_limits() {
        let mut s = Smoother7::new(0.001).unwrap();
        let mut input = SmoothingInput::at_rest([0.0; 7], [2.0; 7], [5.0; 7], [50.0; 7]);
        input.current_velocity = [1.5, -1.0, 0.5, 0.0, 0.2, -0.3, 1.9];
        input.current_acceleration = [1.0, 0.0, -2.0, 0.0, 0.0, 4.0, 0.0];
        let mut out = SmoothingOutput::default();
        let mut prev_acc = input.current_acceleration;
        let mut cycles = 0;
        loop {
            let status = s.brake(&input, &mut out).unwrap();
            for (a, a_prev) in out.new_acceleration.iter().zip(prev_acc) {
                assert!(a.abs() <= 5.0 + 1e-9);
                let jerk = (a - a_prev) / 0.001;
                assert!(jerk.abs() <= 50.0 + 1e-6, "jerk {jerk}");
            }
            prev_acc = out.new_acceleration;
            out.pass_to_input(&mut input);
            cycles += 1;
            if status == SmoothingStatus::Finished {
                break;
            }
            assert!(cycles < 10_000);
        }
        for d in 0..7 {
            assert!(out.new_velocity[d].abs() < 1e-9);
            assert!(out.new_acceleration[d].abs() < 1e-9);
        }
    }

    /// The input of cycle `k` of a run that re-targets and brakes now and
    /// then, continuing from `prev` (the previous output, fed back).
    fn scripted_call(k: u64, input: &mut SmoothingInput<7>) -> SmoothingCall {
        let targets = [0.4, -0.3, 0.1];
        input.target_position = [targets[(k / 700) as usize % 3]; 7];
        input.target_position[2] = -0.2;
        if (k / 350) % 4 == 3 {
            SmoothingCall::Brake
        } else {
            SmoothingCall::Update
        }
    }

    fn call(
        s: &mut Smoother7,
        c: SmoothingCall,
        i: &SmoothingInput<7>,
        o: &mut SmoothingOutput<7>,
    ) {
        s.call(c, i, o).unwrap();
    }

    #[test]
    fn a_restored_cache_continues_bit_for_bit() {
        let limits = |i: &mut SmoothingInput<7>| {
            i.max_velocity = [1.0; 7];
            i.max_acceleration = [3.0; 7];
            i.max_jerk = [30.0; 7];
        };
        let mut original = Smoother7::new(0.001).unwrap();
        let mut input = SmoothingInput::at_rest([0.0; 7], [1.0; 7], [3.0; 7], [30.0; 7]);
        limits(&mut input);
        let mut out = SmoothingOutput::default();
        let mut recalculations = 0;
        // Resume from a checkpoint at several points: mid-trajectory, just
        // after a re-target, mid-brake, after the trajectory finished.
        for resume_at in [1u64, 333, 700, 701, 1100, 2000, 2799] {
            let mut s = Smoother7::new(0.001).unwrap();
            let mut i = SmoothingInput::at_rest([0.0; 7], [1.0; 7], [3.0; 7], [30.0; 7]);
            let mut o = SmoothingOutput::default();
            for k in 0..resume_at {
                let c = scripted_call(k, &mut i);
                call(&mut s, c, &i, &mut o);
                o.pass_to_input(&mut i);
            }
            let cached = *s.cached().unwrap();
            let mut resumed = Smoother7::new(0.001).unwrap();
            resumed.restore_cache(Some(&cached)).unwrap();
            assert_eq!(resumed.cached(), Some(&cached));
            let mut i2 = i;
            let mut o2 = o;
            for k in resume_at..2800 {
                let c = scripted_call(k, &mut i);
                scripted_call(k, &mut i2);
                call(&mut s, c, &i, &mut o);
                call(&mut resumed, c, &i2, &mut o2);
                for d in 0..7 {
                    assert_eq!(
                        (o.new_position[d].to_bits(), o.new_velocity[d].to_bits()),
                        (o2.new_position[d].to_bits(), o2.new_velocity[d].to_bits()),
                        "resumed at {resume_at}: cycle {k}, dof {d}"
                    );
                }
                assert_eq!(o.time.to_bits(), o2.time.to_bits());
                o.pass_to_input(&mut i);
                o2.pass_to_input(&mut i2);
            }
        }
        // The scripted run does exercise the cache: most calls are hits.
        for k in 0..2800 {
            let c = scripted_call(k, &mut input);
            call(&mut original, c, &input, &mut out);
            recalculations += u32::from(out.new_calculation);
            out.pass_to_input(&mut input);
        }
        assert!((4..100).contains(&recalculations), "{recalculations}");
    }

    #[test]
    fn a_cache_survives_its_encoding() {
        let mut s = Smoother2::new(0.001).unwrap();
        let mut input = input2();
        input.min_acceleration = Some([-1.5, -0.75]);
        let mut out = SmoothingOutput::default();
        for _ in 0..10 {
            s.update(&input, &mut out).unwrap();
            out.pass_to_input(&mut input);
        }
        let cached = *s.cached().unwrap();
        assert_eq!(cached.calls, 10);
        let mut bytes = Vec::new();
        cached.encode(&mut bytes);
        let back = CachedTrajectory::<2>::decode(&mut Decoder::new(&bytes)).unwrap();
        assert_eq!(back, cached);
        s.reset();
        assert_eq!(s.cached(), None, "a reset forgets the cache");
    }

    #[test]
    fn smoother_is_send() {
        fn assert_send<T: Send>() {}
        assert_send::<Smoother7>();
        assert_send::<Smoother2>();
    }
}
