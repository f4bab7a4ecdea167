//! [`JointSmoother`]: ruckig smoothing under the limits of a
//! [`CommandLimiter`], and its checkpoint encoding (see the module docs of
//! [`crate::limits`]).

use super::{
    ClampReport, CommandLimiter, LimitsError, NonFiniteJoint, PlanningLimits,
    SMOOTHING_FAILURE_LIMIT,
};
use crate::codec::{Decoder, RestoreError, Sink, restore_bool};
use crate::kinematics::{JointLimits, MAX_DOF};
use crate::smoothing::{
    CachedTrajectory, Dofs, Smoother, SmoothingCall, SmoothingError, SmoothingInput,
    SmoothingOutput, SmoothingStatus, Stage, StagingCounters, SupportedDofs,
};

/// What one [`JointSmoother::track`] or [`JointSmoother::brake`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CommandReport {
    /// `Finished`: at rest on the (clamped) target, or braked to rest.
    pub status: SmoothingStatus,
    /// Joints whose target was clamped into the position box.
    pub target_clamped: u8,
    /// Joints whose ruckig plan would have left the position box (its
    /// stopping range did): this cycle braked instead (see
    /// [`CommandLimiter::stopping_violations`]).
    pub guarded: u8,
    /// What the final clamp changed (nothing, in normal operation).
    pub clamp: ClampReport,
    /// Non-zero: ruckig failed on this cycle's input (its error code, see
    /// [`SmoothingError::ruckig_code`]; -1 for a non-ruckig error) and the
    /// cycle braked instead. Fewer than [`SMOOTHING_FAILURE_LIMIT`]
    /// failures in a row are absorbed this way; more are an `Err`.
    pub fallback: i32,
}

/// Why [`JointSmoother`] did not follow the target.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum TrackError {
    #[error("the smoother has not been synchronised to the measured joints (call sync_to)")]
    NotSynced,
    #[error("target joint {0} is not finite")]
    NonFiniteTarget(usize),
    #[error("measured joint {0} is not finite")]
    NonFiniteState(usize),
    #[error(transparent)]
    Smoothing(#[from] SmoothingError),
}

/// Counters of a [`JointSmoother`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SmootherCounters {
    pub tracks: u64,
    pub brakes: u64,
    pub syncs: u64,
    /// Non-finite targets rejected (each answered by a brake cycle).
    pub rejected_targets: u64,
    /// ruckig errors (each answered by a brake cycle; see
    /// [`CommandReport::fallback`]).
    pub smoothing_errors: u64,
    /// Cycles in which ruckig's plan would have left the position box and
    /// a brake cycle was commanded instead.
    pub guard_brakes: u64,
    /// ruckig calls that computed a new trajectory (the others sampled the
    /// cached one, ~40× cheaper): a new target, a re-sync, a switch between
    /// tracking and braking, or a state that was not fed back unchanged.
    pub recalculations: u64,
}

/// The ruckig instance for either profile, held by value, with its
/// optional [`Stage`] (the second instance the next cycle's trajectory is
/// computed ahead on; see [`JointSmoother::stage_track`]).
// One per process: the few hundred bytes the 2-DoF variant wastes (its
// cached input is smaller) are worth not chasing a Box on every cycle.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
enum Engine {
    Seven(Ruckig<7>),
    Two(Ruckig<2>),
}

/// `$body` with `$e` bound to the [`Ruckig`] of either variant.
macro_rules! on_engine {
    ($engine:expr, $e:ident => $body:expr) => {
        match $engine {
            Engine::Seven($e) => $body,
            Engine::Two($e) => $body,
        }
    };
}

#[derive(Debug)]
struct Ruckig<const N: usize>
where
    Dofs<N>: SupportedDofs,
{
    live: Smoother<N>,
    stage: Option<Stage<N>>,
}

impl<const N: usize> Ruckig<N>
where
    Dofs<N>: SupportedDofs,
{
    fn new(dt: f64) -> Result<Self, SmoothingError> {
        Ok(Self {
            live: Smoother::new(dt)?,
            stage: None,
        })
    }

    /// The cycle's call: from the staged result if it is this call's.
    fn call(
        &mut self,
        call: SmoothingCall,
        input: &SmoothingInput<N>,
        output: &mut SmoothingOutput<N>,
    ) -> Result<SmoothingStatus, SmoothingError> {
        match &mut self.stage {
            Some(stage) => stage.call(&mut self.live, call, input, output),
            None => self.live.call(call, input, output),
        }
    }

    fn prepare(&mut self, call: SmoothingCall, input: &SmoothingInput<N>) -> bool {
        self.stage
            .as_mut()
            .is_some_and(|stage| stage.prepare(&self.live, call, input))
    }
}

/// Smoothing plus limits for the servo loop: one per process, built at
/// start-up (the only allocations: the C++ ruckig object, and a second one
/// for staging, [`Self::enable_staging`]).
///
/// It owns the *commanded* joint state (position, velocity, acceleration),
/// which is what ruckig continues from every cycle; the measured state only
/// enters through [`Self::sync_to`] (at start-up, after a reset, after the
/// arm was teleported or recovered from a reflex).
#[derive(Debug)]
pub struct JointSmoother {
    engine: Engine,
    limiter: CommandLimiter,
    q: [f64; MAX_DOF],
    dq: [f64; MAX_DOF],
    ddq: [f64; MAX_DOF],
    synced: bool,
    consecutive_failures: u32,
    counters: SmootherCounters,
}

impl JointSmoother {
    /// A smoother for `limits` (7 or 2 joints) with planning limits scaled
    /// by `limit_scale`, for a control period `dt`. Call
    /// [`Self::sync_to`] before the first command.
    pub fn new(limits: &JointLimits, limit_scale: f64, dt: f64) -> Result<Self, LimitsError> {
        Self::from_limiter(CommandLimiter::new(limits, limit_scale, dt)?)
    }

    /// A smoother around a configured limiter (e.g. another margin).
    pub fn from_limiter(limiter: CommandLimiter) -> Result<Self, LimitsError> {
        let engine = match limiter.n_joints() {
            7 => Engine::Seven(Ruckig::new(limiter.dt())?),
            2 => Engine::Two(Ruckig::new(limiter.dt())?),
            n => return Err(LimitsError::UnsupportedJoints(n)),
        };
        Ok(Self {
            engine,
            limiter,
            q: [0.0; MAX_DOF],
            dq: [0.0; MAX_DOF],
            ddq: [0.0; MAX_DOF],
            synced: false,
            consecutive_failures: 0,
            counters: SmootherCounters::default(),
        })
    }

    pub fn n_joints(&self) -> usize {
        self.limiter.n_joints()
    }

    pub fn limiter(&self) -> &CommandLimiter {
        &self.limiter
    }

    pub fn counters(&self) -> &SmootherCounters {
        &self.counters
    }

    /// Adds the second ruckig instance that [`Self::stage_track`] and
    /// [`Self::stage_brake`] compute on. Start-up only: it allocates the
    /// C++ object. Without it, staging does nothing.
    pub fn enable_staging(&mut self) -> Result<(), LimitsError> {
        let dt = self.limiter.dt();
        on_engine!(&mut self.engine, e => {
            if e.stage.is_none() {
                e.stage = Some(Stage::new(dt)?);
            }
        });
        Ok(())
    }

    /// [`Self::enable_staging`] has been called.
    pub fn staging_enabled(&self) -> bool {
        on_engine!(&self.engine, e => e.stage.is_some())
    }

    /// What the staging did (all zero without it). Not in the checkpoint.
    pub fn staging_counters(&self) -> StagingCounters {
        on_engine!(&self.engine, e => e.stage.as_ref().map(|s| *s.counters()).unwrap_or_default())
    }

    /// Ahead of the next cycle (after this one's command is out): if
    /// [`Self::track`] toward `q_target` would make ruckig compute a new
    /// trajectory, computes it now on the staging instance, from exactly
    /// the input that call will build (the commanded state, the clamped
    /// target, the planning limits). The call then uses it if its input
    /// is bit for bit the same, and computes its own otherwise, so the
    /// commands are the same either way. Changes nothing the commands or a
    /// checkpoint depend on. Returns whether a trajectory was staged.
    pub fn stage_track(&mut self, q_target: &[f64; MAX_DOF]) -> bool {
        let mut target = *q_target;
        if !self.synced || self.limiter.clamped_target(&mut target).is_err() {
            return false;
        }
        let lim = self.limiter.planning();
        let (q, dq, ddq) = (&self.q, &self.dq, &self.ddq);
        on_engine!(&mut self.engine, e => {
            e.prepare(SmoothingCall::Update, &ruckig_input(lim, q, dq, ddq, &target))
        })
    }

    /// [`Self::stage_track`] for a [`Self::brake`] next cycle.
    pub fn stage_brake(&mut self) -> bool {
        if !self.synced {
            return false;
        }
        let lim = self.limiter.planning();
        let (q, dq, ddq) = (&self.q, &self.dq, &self.ddq);
        on_engine!(&mut self.engine, e => {
            e.prepare(SmoothingCall::Brake, &ruckig_input(lim, q, dq, ddq, q))
        })
    }

    /// [`Self::sync_to`] has been called.
    pub fn is_synced(&self) -> bool {
        self.synced
    }

    /// Commanded position (the last published command).
    pub fn position(&self) -> &[f64; MAX_DOF] {
        &self.q
    }

    /// Commanded velocity.
    pub fn velocity(&self) -> &[f64; MAX_DOF] {
        &self.dq
    }

    /// Commanded acceleration (ruckig's, continuous).
    pub fn acceleration(&self) -> &[f64; MAX_DOF] {
        &self.ddq
    }

    /// The commanded motion is at rest (velocity and acceleration zero).
    pub fn at_rest(&self) -> bool {
        let n = self.n_joints();
        self.dq[..n]
            .iter()
            .chain(&self.ddq[..n])
            .all(|v| v.abs() < 1e-9)
    }

    /// Re-synchronises the commanded state to measured joints, at rest:
    /// position `q_measured` (clamped into the hardware limits; a state may
    /// read slightly past them), velocity and acceleration zero. Use at
    /// start-up, after a reset, after a teleport or a reflex recovery, and
    /// only when the arm is (about) at rest: the next command continues
    /// from here, so a moving arm would see a velocity step. Returns the
    /// mask of joints clamped into the hardware limits.
    pub fn sync_to(&mut self, q_measured: &[f64; MAX_DOF]) -> Result<u8, TrackError> {
        let n = self.n_joints();
        if let Some(j) = q_measured[..n].iter().position(|v| !v.is_finite()) {
            return Err(TrackError::NonFiniteState(j));
        }
        let hw = self.limiter.hardware();
        let mut mask = 0u8;
        let mut q = [0.0; MAX_DOF];
        for i in 0..n {
            q[i] = q_measured[i].clamp(hw.q_min[i], hw.q_max[i]);
            if q[i] != q_measured[i] {
                mask |= 1 << i;
            }
        }
        self.q = q;
        self.dq = [0.0; MAX_DOF];
        self.ddq = [0.0; MAX_DOF];
        self.limiter.reset(&q);
        on_engine!(&mut self.engine, e => e.live.reset());
        self.synced = true;
        self.counters.syncs += 1;
        Ok(mask)
    }

    /// One cycle toward the joint target `q_target`; writes the command to
    /// publish into `out_q` / `out_dq` (entries past `n_joints` zeroed).
    ///
    /// Two things can make a cycle brake instead of following the target
    /// while still returning `Ok`, both reported in the [`CommandReport`]:
    /// ruckig's plan would carry a joint out of the position box
    /// (`guarded`), or ruckig failed on this input, which it does now and
    /// then in its synchronisation step (`fallback`). Both are smooth
    /// continuations of the commanded motion.
    ///
    /// On `Err(NonFiniteTarget)` or `Err(Smoothing)` (ruckig failed
    /// [`SMOOTHING_FAILURE_LIMIT`] times in a row) the target is not
    /// followed: this cycle *brakes* instead, and `out_q` / `out_dq` hold
    /// that braking command, which is safe to publish. The caller reports
    /// the error to the supervisor (`CycleFacts::smoothing_error`), which
    /// then keeps braking. On `Err(NotSynced)` the outputs are untouched and
    /// nothing may be published.
    pub fn track(
        &mut self,
        q_target: &[f64; MAX_DOF],
        out_q: &mut [f64; MAX_DOF],
        out_dq: &mut [f64; MAX_DOF],
    ) -> Result<CommandReport, TrackError> {
        if !self.synced {
            return Err(TrackError::NotSynced);
        }
        self.counters.tracks += 1;
        let mut target = *q_target;
        let target_clamped = match self.limiter.clamp_target(&mut target) {
            Ok(mask) => mask,
            Err(NonFiniteJoint(j)) => {
                self.counters.rejected_targets += 1;
                // A failing brake is counted in `brake_cycle`; the target's
                // error is the one to report.
                let _ = self.brake_cycle(out_q, out_dq);
                return Err(TrackError::NonFiniteTarget(j));
            }
        };
        let planning = *self.limiter.planning();
        let (q0, dq0, ddq0) = (self.q, self.dq, self.ddq);
        let result = on_engine!(&mut self.engine, e => step(
            e,
            SmoothingCall::Update,
            &planning,
            &mut self.q,
            &mut self.dq,
            &mut self.ddq,
            &target,
        ));
        match result {
            Ok(status) => {
                self.count_recalculation();
                self.consecutive_failures = 0;
                let guarded = self
                    .limiter
                    .stopping_violations(&self.q, &self.dq, &self.ddq);
                if guarded != 0 {
                    // ruckig's plan would carry a joint out of the box:
                    // brake from the previous state instead (it can stop
                    // inside, by this same check one cycle earlier).
                    self.counters.guard_brakes += 1;
                    self.q = q0;
                    self.dq = dq0;
                    self.ddq = ddq0;
                    let (status, clamp) = self.brake_cycle(out_q, out_dq);
                    return match status {
                        Ok(_) => Ok(CommandReport {
                            status: SmoothingStatus::Working,
                            target_clamped,
                            guarded,
                            clamp,
                            fallback: 0,
                        }),
                        Err(e) => Err(TrackError::Smoothing(e)),
                    };
                }
                let clamp = self.publish(out_q, out_dq);
                Ok(CommandReport {
                    status,
                    target_clamped,
                    guarded: 0,
                    clamp,
                    fallback: 0,
                })
            }
            Err(e) => {
                self.counters.smoothing_errors += 1;
                self.consecutive_failures += 1;
                on_engine!(&mut self.engine, e => e.live.reset());
                // ruckig's synchronisation (step 2) fails now and then on
                // valid input. Braking this cycle is a smooth continuation,
                // and the next cycle starts from another state; only a
                // failure that persists is reported.
                let (brake, clamp) = self.brake_cycle(out_q, out_dq);
                if self.consecutive_failures >= SMOOTHING_FAILURE_LIMIT || brake.is_err() {
                    return Err(TrackError::Smoothing(e));
                }
                Ok(CommandReport {
                    status: SmoothingStatus::Working,
                    target_clamped,
                    guarded: 0,
                    clamp,
                    fallback: e.ruckig_code().unwrap_or(-1),
                })
            }
        }
    }

    /// One cycle of a stop within the planning acceleration and jerk limits
    /// (ruckig's brake: target velocity and acceleration 0). At rest it
    /// keeps commanding the rest position, so it doubles as "hold". Returns
    /// `Finished` once at rest (`CycleFacts::stopped`).
    ///
    /// A brake cannot fail on a synchronised smoother (its state is always
    /// finite); if ruckig nevertheless errs, the command holds the current
    /// position with zero velocity and the error is returned.
    pub fn brake(
        &mut self,
        out_q: &mut [f64; MAX_DOF],
        out_dq: &mut [f64; MAX_DOF],
    ) -> Result<CommandReport, TrackError> {
        if !self.synced {
            return Err(TrackError::NotSynced);
        }
        self.counters.brakes += 1;
        let (status, clamp) = self.brake_cycle(out_q, out_dq);
        match status {
            Ok(status) => Ok(CommandReport {
                status,
                target_clamped: 0,
                guarded: 0,
                clamp,
                fallback: 0,
            }),
            Err(e) => Err(TrackError::Smoothing(e)),
        }
    }

    fn brake_cycle(
        &mut self,
        out_q: &mut [f64; MAX_DOF],
        out_dq: &mut [f64; MAX_DOF],
    ) -> (Result<SmoothingStatus, SmoothingError>, ClampReport) {
        let planning = *self.limiter.planning();
        let here = self.q;
        let result = on_engine!(&mut self.engine, e => step(
            e,
            SmoothingCall::Brake,
            &planning,
            &mut self.q,
            &mut self.dq,
            &mut self.ddq,
            &here,
        ));
        if result.is_err() {
            self.counters.smoothing_errors += 1;
            self.dq = [0.0; MAX_DOF];
            self.ddq = [0.0; MAX_DOF];
        } else {
            self.count_recalculation();
        }
        let clamp = self.publish(out_q, out_dq);
        (result, clamp)
    }

    /// After a successful ruckig call: it computed a new trajectory.
    fn count_recalculation(&mut self) {
        let calls = on_engine!(&self.engine, e => e.live.cached().map(|c| c.calls));
        if calls == Some(1) {
            self.counters.recalculations += 1;
        }
    }

    /// The final clamp; a clamped command becomes the commanded state.
    fn publish(&mut self, out_q: &mut [f64; MAX_DOF], out_dq: &mut [f64; MAX_DOF]) -> ClampReport {
        *out_q = self.q;
        *out_dq = self.dq;
        let clamp = self.limiter.enforce(out_q, out_dq);
        if clamp.any() {
            let joints = clamp.joints();
            for i in 0..self.n_joints() {
                if joints & (1 << i) != 0 {
                    self.q[i] = out_q[i];
                    self.dq[i] = out_dq[i];
                    self.ddq[i] = 0.0;
                }
            }
        }
        self.limiter.observe(&self.q, &self.dq, &self.ddq);
        clamp
    }
}

impl JointSmoother {
    /// Its mutable state, for a controller checkpoint (no allocation):
    /// `n_joints` u32; the commanded `q`, `dq`, `ddq` (7 each); `synced`;
    /// `consecutive_failures` u32; the seven counters; the limiter's
    /// finite-difference anchor, allowed box and clamp counters; and
    /// ruckig's cache (a bool, then [`CachedTrajectory::encode`]). The
    /// limits themselves come from the config.
    pub fn save_state(&self, out: &mut impl Sink) {
        out.put_u32(self.n_joints() as u32);
        out.put_f64s(&self.q);
        out.put_f64s(&self.dq);
        out.put_f64s(&self.ddq);
        out.put_bool(self.synced);
        out.put_u32(self.consecutive_failures);
        let c = &self.counters;
        for v in [
            c.tracks,
            c.brakes,
            c.syncs,
            c.rejected_targets,
            c.smoothing_errors,
            c.guard_brakes,
            c.recalculations,
        ] {
            out.put_u64(v);
        }
        self.limiter.save_state(out);
        on_engine!(&self.engine, e => save_cache(out, e.live.cached()));
    }

    /// Puts back what [`Self::save_state`] wrote, on a smoother built from
    /// the same config, and rebuilds ruckig's cache. `max_calls` bounds the
    /// cache's call count (the cycles run so far: ruckig is called once
    /// per cycle on one trajectory), so a corrupt count is refused rather
    /// than replayed for ages.
    pub fn restore_state(
        &mut self,
        d: &mut Decoder<'_>,
        max_calls: u64,
    ) -> Result<(), RestoreError> {
        const PART: &str = "smoother";
        let n = d.u32() as usize;
        if n != self.n_joints() {
            return Err(RestoreError::new(
                PART,
                format!(
                    "saved for {n} joints, but the config's profile has {}",
                    self.n_joints()
                ),
            ));
        }
        d.f64s(&mut self.q);
        d.f64s(&mut self.dq);
        d.f64s(&mut self.ddq);
        self.synced = restore_bool(d, PART, "synced")?;
        self.consecutive_failures = d.u32();
        let c = &mut self.counters;
        for v in [
            &mut c.tracks,
            &mut c.brakes,
            &mut c.syncs,
            &mut c.rejected_targets,
            &mut c.smoothing_errors,
            &mut c.guard_brakes,
            &mut c.recalculations,
        ] {
            *v = d.u64();
        }
        self.limiter.restore_state(d, PART)?;
        let rebuilt = on_engine!(&mut self.engine, e => restore_cache(d, &mut e.live, max_calls)?);
        rebuilt.map_err(|e| RestoreError::new(PART, e.to_string()))
    }
}

fn save_cache<const N: usize>(out: &mut impl Sink, cached: Option<&CachedTrajectory<N>>) {
    out.put_bool(cached.is_some());
    if let Some(c) = cached {
        c.encode(out);
    }
}

/// Decodes a saved cache and rebuilds it on `s`: the outer error is a bad
/// encoding, the inner one ruckig failing to rebuild it.
fn restore_cache<const N: usize>(
    d: &mut Decoder<'_>,
    s: &mut Smoother<N>,
    max_calls: u64,
) -> Result<Result<(), SmoothingError>, RestoreError>
where
    Dofs<N>: SupportedDofs,
{
    const PART: &str = "smoother";
    let cached = if restore_bool(d, PART, "cache present")? {
        Some(
            CachedTrajectory::<N>::decode(d)
                .ok_or_else(|| RestoreError::new(PART, "ruckig's cache is not a valid encoding"))?,
        )
    } else {
        None
    };
    if d.overran() {
        return Err(RestoreError::new(PART, "the checkpoint ends early"));
    }
    if let Some(c) = &cached
        && !(1..=max_calls).contains(&c.calls)
    {
        return Err(RestoreError::new(
            PART,
            format!(
                "ruckig's cache was sampled {} times, but only 1 to {max_calls} (the cycles run) are possible",
                c.calls
            ),
        ));
    }
    Ok(s.restore_cache(cached.as_ref()))
}

/// The first `N` entries of a joint vector.
#[inline]
fn head<const N: usize>(v: &[f64; MAX_DOF]) -> [f64; N] {
    std::array::from_fn(|i| v[i])
}

/// Writes `src` into the first `N` entries of `dst`, zeroing the rest.
#[inline]
fn put<const N: usize>(dst: &mut [f64; MAX_DOF], src: &[f64; N]) {
    dst[..N].copy_from_slice(src);
    dst[N..].fill(0.0);
}

/// The input [`JointSmoother::track`] gives ruckig toward `target`, and
/// [`JointSmoother::brake`] with `target` the current position (a brake
/// reads only the current state and the acceleration and jerk limits).
fn ruckig_input<const N: usize>(
    lim: &PlanningLimits,
    q: &[f64; MAX_DOF],
    dq: &[f64; MAX_DOF],
    ddq: &[f64; MAX_DOF],
    target: &[f64; MAX_DOF],
) -> SmoothingInput<N> {
    SmoothingInput::<N> {
        current_position: head(q),
        current_velocity: head(dq),
        current_acceleration: head(ddq),
        target_position: head(target),
        target_velocity: [0.0; N],
        target_acceleration: [0.0; N],
        max_velocity: head(&lim.max_velocity),
        max_acceleration: head(&lim.max_acceleration),
        max_jerk: head(&lim.max_jerk),
        min_velocity: None,
        min_acceleration: None,
    }
}

/// One ruckig `call` from the commanded state toward `target` (see
/// [`ruckig_input`]); on success its output becomes the commanded state.
fn step<const N: usize>(
    e: &mut Ruckig<N>,
    call: SmoothingCall,
    lim: &PlanningLimits,
    q: &mut [f64; MAX_DOF],
    dq: &mut [f64; MAX_DOF],
    ddq: &mut [f64; MAX_DOF],
    target: &[f64; MAX_DOF],
) -> Result<SmoothingStatus, SmoothingError>
where
    Dofs<N>: SupportedDofs,
{
    let input = ruckig_input(lim, q, dq, ddq, target);
    let mut out = SmoothingOutput::<N>::default();
    let status = e.call(call, &input, &mut out)?;
    put(q, &out.new_position);
    put(dq, &out.new_velocity);
    put(ddq, &out.new_acceleration);
    Ok(status)
}

#[cfg(test)]
mod tests {
    use super::super::testing::{DT, q2};
    use super::*;

    #[test]
    fn stopping_range_matches_the_brake() {
        // The closed form agrees with ruckig's brake, run to rest.
        let l = JointLimits::PANDA7;
        let mut s = JointSmoother::new(&l, 1.0, DT).unwrap();
        let c = *s.limiter();
        let cases = [
            (1.0, 0.0),
            (-1.5, 10.0),
            (2.0, 14.0),
            (0.1, -14.0),
            (0.02, -12.0),
            (-0.3, 5.0),
            (0.0, 0.0),
        ];
        for (v, a) in cases {
            let mut q0 = [0.0; MAX_DOF];
            q0[3] = -1.5;
            q0[5] = 1.5;
            s.sync_to(&q0).unwrap();
            // Plant the state directly (a brake from an arbitrary state).
            s.dq[0] = v;
            s.ddq[0] = a;
            let (lo, hi) = c.stopping_range(0, q0[0], v, a);
            let (mut q, mut dq) = ([0.0; MAX_DOF], [0.0; MAX_DOF]);
            let (mut seen_lo, mut seen_hi) = (q0[0], q0[0]);
            for _ in 0..10_000 {
                let r = s.brake(&mut q, &mut dq).unwrap();
                seen_lo = seen_lo.min(q[0]);
                seen_hi = seen_hi.max(q[0]);
                if r.status == SmoothingStatus::Finished {
                    break;
                }
            }
            assert!(s.at_rest());
            // Sampled every dt, the brake can only miss the extreme by a
            // little; it never goes beyond it.
            assert!(seen_hi <= hi + 1e-9 && seen_lo >= lo - 1e-9, "{v} {a}");
            assert!(
                hi - seen_hi < 1e-5 && seen_lo - lo < 1e-5,
                "{v} {a}: {lo} {hi} vs {seen_lo} {seen_hi}"
            );
        }
    }

    #[test]
    fn track_reaches_a_clamped_target_and_brakes() {
        let mut s = JointSmoother::new(&JointLimits::GANTRY2, 0.5, DT).unwrap();
        let (mut q, mut dq) = ([0.0; MAX_DOF], [0.0; MAX_DOF]);
        assert_eq!(
            s.track(&q2(0.3, 0.3), &mut q, &mut dq),
            Err(TrackError::NotSynced)
        );
        assert_eq!(s.brake(&mut q, &mut dq), Err(TrackError::NotSynced));
        assert_eq!(s.sync_to(&q2(0.2, 0.6)), Ok(0b10), "clamped into hardware");
        let mut finished = false;
        for _ in 0..5000 {
            let r = s.track(&q2(0.3, 1.0), &mut q, &mut dq).unwrap();
            assert_eq!(r.target_clamped, 0b10);
            assert!(!r.clamp.any());
            if r.status == SmoothingStatus::Finished {
                finished = true;
                break;
            }
        }
        assert!(finished);
        assert!((q[0] - 0.3).abs() < 1e-9);
        assert!((q[1] - s.limiter().q_hi()[1]).abs() < 1e-9);
        assert!(s.at_rest());
        // Move, then brake mid-motion.
        for _ in 0..100 {
            s.track(&q2(0.1, 0.1), &mut q, &mut dq).unwrap();
        }
        assert!(!s.at_rest());
        let mut n = 0;
        while s.brake(&mut q, &mut dq).unwrap().status != SmoothingStatus::Finished {
            n += 1;
            assert!(n < 10_000);
        }
        assert!(s.at_rest());
        // At rest, brake holds.
        let held = q;
        s.brake(&mut q, &mut dq).unwrap();
        assert_eq!(q, held);
        assert_eq!(s.counters().smoothing_errors, 0);
    }

    #[test]
    fn guard_brakes_when_the_plan_would_leave_the_box() {
        let mut s = JointSmoother::new(&JointLimits::GANTRY2, 1.0, DT).unwrap();
        let hi = s.limiter().q_hi()[0];
        s.sync_to(&q2(hi - 0.01, 0.2)).unwrap();
        // Plant a state that cannot stop before the edge: 0.5 m/s, 1 mm
        // short of it (the braking distance is about 13 mm). Tracking the
        // edge would overshoot; the guard brakes instead.
        s.q[0] = hi - 0.001;
        s.dq[0] = 0.5;
        let planted = s.q;
        s.limiter.reset(&planted);
        let (mut q, mut dq) = ([0.0; MAX_DOF], [0.0; MAX_DOF]);
        let r = s.track(&q2(hi, 0.2), &mut q, &mut dq).unwrap();
        assert_eq!(r.guarded, 0b01);
        assert_eq!(r.status, SmoothingStatus::Working);
        assert!(s.acceleration()[0] < 0.0, "braking");
        assert_eq!(s.counters().guard_brakes, 1);
        // A reachable state is tracked normally.
        s.sync_to(&q2(hi - 0.01, 0.2)).unwrap();
        let r = s.track(&q2(hi, 0.2), &mut q, &mut dq).unwrap();
        assert_eq!(r.guarded, 0);
        assert!(s.acceleration()[0] > 0.0);
    }

    #[test]
    fn staging_changes_no_command_and_no_saved_state() {
        let new = || JointSmoother::new(&JointLimits::GANTRY2, 1.0, DT).unwrap();
        let (mut plain, mut staged) = (new(), new());
        staged.enable_staging().unwrap();
        assert!(staged.staging_enabled() && !plain.staging_enabled());
        let hi = plain.limiter().q_hi()[0];
        // The joint target of cycle `k` (None: a brake): clamped targets,
        // targets on the box edge, a non-finite one, brake stretches.
        let script = |k: u64| -> Option<[f64; MAX_DOF]> {
            let targets = [q2(0.3, 1.0), q2(hi, 0.2), q2(0.1, 0.1), q2(hi - 0.002, 0.4)];
            let mut t = targets[(k / 150) as usize % targets.len()];
            if k == 777 {
                t[1] = f64::NAN;
            }
            ((k / 400) % 3 != 2).then_some(t)
        };
        for s in [&mut plain, &mut staged] {
            s.sync_to(&q2(0.2, 0.2)).unwrap();
        }
        let mut saved = (Vec::new(), Vec::new());
        for k in 0..2400u64 {
            if k == 1300 {
                // A state that cannot stop before the edge: the guard brakes.
                for s in [&mut plain, &mut staged] {
                    s.q[0] = hi - 0.001;
                    s.dq[0] = 0.5;
                    let planted = s.q;
                    s.limiter.reset(&planted);
                }
            }
            let mut outs = [([0.0; MAX_DOF], [0.0; MAX_DOF]); 2];
            let mut results = Vec::new();
            for (s, (q, dq)) in [&mut plain, &mut staged].into_iter().zip(&mut outs) {
                results.push(match script(k) {
                    Some(t) => s.track(&t, q, dq),
                    None => s.brake(q, dq),
                });
            }
            assert_eq!(results[0], results[1], "cycle {k}");
            for j in 0..MAX_DOF {
                assert_eq!(outs[0].0[j].to_bits(), outs[1].0[j].to_bits(), "cycle {k}");
                assert_eq!(outs[0].1[j].to_bits(), outs[1].1[j].to_bits(), "cycle {k}");
            }
            saved.0.clear();
            saved.1.clear();
            plain.save_state(&mut saved.0);
            staged.save_state(&mut saved.1);
            assert!(saved.0 == saved.1, "saved state after cycle {k}");
            // After the cycle: stage the next one (wrong now and then).
            match script(k + 1) {
                Some(t) if k % 450 != 449 => staged.stage_track(&t),
                Some(_) => staged.stage_track(&q2(0.25, 0.25)),
                None => staged.stage_brake(),
            };
        }
        let c = staged.staging_counters();
        println!("{:?}; staging {c:?}", plain.counters());
        assert!(plain.counters().guard_brakes > 0 && plain.counters().rejected_targets > 0);
        assert!(plain.limiter().target_clamps() > 0);
        assert_eq!(
            plain.limiter().target_clamps(),
            staged.limiter().target_clamps()
        );
        assert!(c.hits >= 10 && c.misses >= 1, "{c:?}");
        assert_eq!(plain.staging_counters(), StagingCounters::default());
    }

    #[test]
    fn nan_target_is_rejected_and_brakes() {
        let mut s = JointSmoother::new(&JointLimits::PANDA7, 1.0, DT).unwrap();
        let mut start = [0.0; MAX_DOF];
        start[3] = -1.5;
        start[5] = 1.5;
        s.sync_to(&start).unwrap();
        let (mut q, mut dq) = ([0.0; MAX_DOF], [0.0; MAX_DOF]);
        let mut target = start;
        target[0] = 1.0;
        for _ in 0..50 {
            s.track(&target, &mut q, &mut dq).unwrap();
        }
        let (v, a) = (s.velocity()[0], s.acceleration()[0]);
        assert!(v > 0.0 && a > 0.0);
        target[2] = f64::NAN;
        assert_eq!(
            s.track(&target, &mut q, &mut dq),
            Err(TrackError::NonFiniteTarget(2))
        );
        assert!(q.iter().all(|x| x.is_finite()));
        assert!(s.acceleration()[0] < a, "braking");
        // The supervisor keeps braking from here: it comes to rest.
        let mut n = 0;
        while s.brake(&mut q, &mut dq).unwrap().status != SmoothingStatus::Finished {
            n += 1;
            assert!(n < 10_000);
        }
        assert!(q[0] > start[0] + v * 0.01, "did not jump back");
        assert_eq!(s.counters().rejected_targets, 1);
        assert_eq!(s.sync_to(&target), Err(TrackError::NonFiniteState(2)));
    }
}
