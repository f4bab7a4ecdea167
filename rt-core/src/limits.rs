//! Command limits: what the servo loop does between IK and publication.
//!
//! Every cycle, after IK has turned the task-space set-point into a joint
//! target, [`JointSmoother::track`] (or [`JointSmoother::brake`]):
//!
//! 1. rejects a non-finite target (and brakes instead);
//! 2. clamps the target into the position box `[q_min + margin, q_max −
//!    margin]` ([`CommandLimiter::clamp_target`]): ruckig's community
//!    version has no position limits of its own;
//! 3. runs one ruckig cycle with the *planning* limits: the hardware
//!    velocity, acceleration and jerk limits times `robot.limit_scale`
//!    (times [`PLANNING_HEADROOM`], see below);
//! 4. checks that the new commanded state can still stop inside the box
//!    (the *stopping guard*, below) and otherwise brakes this cycle;
//! 5. passes the result through [`CommandLimiter::enforce`], the last line
//!    of defence, which can only tighten: position into the box, the
//!    finite-difference velocity and the velocity feed-forward within the
//!    *hardware* limit.
//!
//! # What the arm checks, and why ruckig's output passes it
//! The arm (and `ndap-sim`'s emulation of it, `sim-harness/src/arm.rs`)
//! does not see ruckig's continuous velocity and acceleration. It checks
//! finite differences of consecutive position set-points:
//! `v_k = (q_k − q_{k−1})/dt`, `a_k = (v_k − v_{k−1})/dt`,
//! `j_k = (a_k − a_{k−1})/dt`. For samples of one C² trajectory with
//! piecewise-constant jerk these are *averages* of the continuous
//! derivatives: `v_k` is the mean velocity over one cycle, `a_k` a
//! hat-weighted mean of the acceleration over two cycles, and `j_k` a
//! B-spline-weighted mean of the jerk over three. An average never exceeds
//! the maximum, so if ruckig's continuous trajectory respects a limit, so do
//! the arm's finite differences. That holds across replanning, and across
//! switches between tracking and braking, too: each new trajectory starts
//! from exactly the previous output (position, velocity and acceleration),
//! so the concatenation is still C² with bounded jerk.
//!
//! The difference shows up *on* the limit. Time-optimal profiles ride
//! exactly on the velocity, acceleration and jerk limits (bang-bang jerk,
//! acceleration plateaus, cruise at full speed), so the finite differences
//! equal the limit up to floating-point noise: a third difference of
//! positions of order 1 divided by `dt³ = 1e-9 s³` turns rounding of 1e-16
//! into about 1e-7 rad/s³. Planning with exactly the hardware limits
//! (`limit_scale = 1`), the property test (`tests/limits_property.rs`)
//! measured commands a hair *above* them within a few cycles: acceleration
//! 15.000000000000012 rad/s² against 15 on a Panda joint, jerk
//! 1000.0000000288 m/s³ against 1000 on the gantry. A strict arm would
//! reject those; the simulator forgives them only thanks to its 2 %
//! tolerance. So ruckig plans with [`PLANNING_HEADROOM`] (0.1 %) below the
//! scaled limits, far above that noise (≈ 1e-10 relative): the worst
//! measured finite differences are then 0.999 of the scaled limits (up to
//! 7e-9 relative), strictly inside the hardware limits at every scale.
//!
//! # Positions: the stopping guard
//! Clamping targets into the box is not quite enough to keep ruckig's
//! *trajectory* inside it. ruckig synchronises all joints to the slowest
//! one, and the stretched profile of a joint that is already moving toward
//! a target near the edge may overshoot the target and come back (the
//! property test found 7.5e-7 rad past the box edge). ruckig also lands on
//! a target only up to its position precision (1e-8; a few 1e-8 measured).
//! So after every ruckig cycle the closed-form stopping range of each joint
//! ([`CommandLimiter::stopping_range`]: the extremes of the time-optimal
//! jerk-limited stop, which is what [`JointSmoother::brake`] does) must lie
//! inside the box, up to [`GUARD_TOLERANCE`]. If it does not, the cycle
//! brakes from the previous state instead, which by the same check one
//! cycle earlier can stop inside the box. That is a smooth (C²)
//! continuation, so the guard never costs a derivative violation; it fires
//! a few times per million adversarial cycles.
//!
//! After a re-sync in the margin zone (a joint measured between the box
//! edge and the hardware limit), the *allowed* box includes the re-synced
//! position, and shrinks back to the box as the joint's stopping range
//! moves in ([`CommandLimiter::allow_lo`], [`CommandLimiter::observe`]): a
//! joint there is pulled in smoothly, never snapped in, and never moves
//! further out.
//!
//! # ruckig failures
//! ruckig occasionally fails on valid input in its synchronisation step
//! (`ErrorSynchronizationCalculation`, a handful per million adversarial
//! cycles on panda7). [`JointSmoother::track`] then brakes for that cycle
//! (again a smooth continuation) and reports it in
//! [`CommandReport::fallback`]; the next cycle starts from another state
//! and succeeds. Only [`SMOOTHING_FAILURE_LIMIT`] failures in a row become
//! an error for the supervisor.
//!
//! # What happens when [`CommandLimiter::enforce`] clamps
//! In normal operation it never does: the planning limits lie inside the
//! hardware ones, and the stopping guard keeps positions in the box (the
//! property test asserts zero clamp events over hundreds of thousands of
//! adversarial cycles per profile and scale). If it ever fires (a ruckig
//! bug, a corrupted state), the clamp trades one violation for another:
//! stopping a joint at the box edge within one cycle, or cutting a velocity
//! step, is itself a finite-difference acceleration/jerk step, and the arm
//! may answer with a reflex stop. That is the right trade: the position box
//! and the velocity limit are the ones that protect hardware and people,
//! and a reflex stop is a safe outcome. Concretely:
//! - position: a command outside the allowed box by more than
//!   [`POSITION_TOLERANCE`] is put on its edge, with its outward velocity
//!   zeroed;
//! - velocity: the step from the previous command is shortened to
//!   `dq_max · dt` (hardware limit), and the feed-forward clamped to
//!   `±dq_max`;
//! - a non-finite command repeats the previous one with zero velocity.
//!
//! [`JointSmoother`] then feeds the clamped command back as its current
//! state (with zero acceleration on the clamped joints), so ruckig replans
//! from what was really commanded; the event is counted and reported in
//! the cycle's [`ClampReport`], and the daemon should treat it like a
//! smoothing error (brake, fault).
//!
//! Nothing here allocates after construction.

use crate::codec::{Decoder, RestoreError, Sink, restore_bool};
use crate::kinematics::{JointLimits, MAX_DOF};
use crate::smoothing::{
    CachedTrajectory, Dofs, Smoother, SmoothingError, SmoothingInput, SmoothingOutput,
    SmoothingStatus, SupportedDofs,
};

/// Smallest accepted `robot.limit_scale`.
pub const MIN_LIMIT_SCALE: f64 = 0.05;
/// Largest accepted `robot.limit_scale`.
pub const MAX_LIMIT_SCALE: f64 = 1.0;

/// Default distance kept from each position limit (rad or m). Smaller than
/// the panda7 IK's own clamp margin (10 mrad) and the gantry's 10 mm of
/// travel beyond the table, so IK solutions are never clamped here.
pub const DEFAULT_POSITION_MARGIN: f64 = 0.005;

/// Factor between the scaled limits and the limits ruckig plans with; see
/// the module docs ("What the arm checks").
pub const PLANNING_HEADROOM: f64 = 0.999;

/// How far (rad or m) a command may lie outside the position box before
/// [`CommandLimiter::enforce`] clamps it: 100 × ruckig's position precision
/// (`p_precision = 1e-8`), 10 × [`GUARD_TOLERANCE`], never past the
/// hardware limits.
pub const POSITION_TOLERANCE: f64 = 1e-6;

/// How far (rad or m) a joint's stopping range may reach outside the
/// position box before [`JointSmoother::track`] brakes instead of following
/// ruckig ([`CommandLimiter::stopping_violations`]). ruckig lands on a
/// target on the box edge only up to its position precision (a few 1e-8
/// measured); beyond this it is a real overshoot.
pub const GUARD_TOLERANCE: f64 = 1e-7;

/// Consecutive ruckig failures [`JointSmoother::track`] absorbs by braking
/// for a cycle before it reports [`TrackError::Smoothing`] (10 ms at 1 kHz).
pub const SMOOTHING_FAILURE_LIMIT: u32 = 10;

/// Velocity, acceleration and jerk limits for ruckig, per joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanningLimits {
    pub n_joints: usize,
    pub max_velocity: [f64; MAX_DOF],
    pub max_acceleration: [f64; MAX_DOF],
    pub max_jerk: [f64; MAX_DOF],
}

/// Why a limiter or smoother could not be built.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum LimitsError {
    #[error("robot.limit_scale = {0} is outside 0.05..=1.0")]
    Scale(f64),
    #[error("the control period {0} s must be finite and > 0")]
    DeltaTime(f64),
    #[error("n_joints = {0}: only 7 (panda7) and 2 (gantry2) joints are supported")]
    UnsupportedJoints(usize),
    #[error("joint {joint}: {field} = {value} must be finite and > 0")]
    InvalidLimit {
        joint: usize,
        field: &'static str,
        value: f64,
    },
    #[error(
        "joint {joint}: position range {q_min}..={q_max} leaves nothing inside a margin of {margin}"
    )]
    EmptyRange {
        joint: usize,
        q_min: f64,
        q_max: f64,
        margin: f64,
    },
    #[error("position margin {0} must be finite and >= 0")]
    Margin(f64),
    #[error("creating the ruckig instance: {0}")]
    Smoothing(#[from] SmoothingError),
}

/// What [`CommandLimiter::enforce`] changed, as bit masks over joints
/// (bit `i` = joint `i`). All zero in normal operation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ClampReport {
    /// Position pulled into the box.
    pub position: u8,
    /// Finite-difference step or velocity feed-forward cut to the limit.
    pub velocity: u8,
    /// NaN/Inf replaced (position: previous command; velocity: 0).
    pub non_finite: u8,
}

impl ClampReport {
    /// Anything was clamped.
    pub fn any(&self) -> bool {
        (self.position | self.velocity | self.non_finite) != 0
    }

    /// Joints touched by any clamp.
    pub fn joints(&self) -> u8 {
        self.position | self.velocity | self.non_finite
    }
}

/// A target held NaN or Inf at this joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NonFiniteJoint(pub usize);

/// Planning limits for ruckig and the final clamp of every command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandLimiter {
    hw: JointLimits,
    limit_scale: f64,
    dt: f64,
    margin: f64,
    q_lo: [f64; MAX_DOF],
    q_hi: [f64; MAX_DOF],
    planning: PlanningLimits,
    /// The last enforced command, once [`Self::reset`] anchored it.
    last_q: [f64; MAX_DOF],
    anchored: bool,
    /// The position box widened to where a re-sync left a joint outside
    /// it (in the margin zone); it shrinks back to the box as the joint's
    /// stopping range moves in ([`Self::observe`]).
    allow_lo: [f64; MAX_DOF],
    allow_hi: [f64; MAX_DOF],
    clamp_events: u64,
    target_clamps: u64,
}

impl CommandLimiter {
    /// Limits from the hardware `limits`, planning with `limit_scale`
    /// (0.05..=1) of them, for a control period of `dt` seconds, keeping
    /// [`DEFAULT_POSITION_MARGIN`] from the position limits.
    pub fn new(limits: &JointLimits, limit_scale: f64, dt: f64) -> Result<Self, LimitsError> {
        Self::with_margin(limits, limit_scale, dt, DEFAULT_POSITION_MARGIN)
    }

    /// As [`Self::new`] with an explicit position `margin` (rad or m).
    pub fn with_margin(
        limits: &JointLimits,
        limit_scale: f64,
        dt: f64,
        margin: f64,
    ) -> Result<Self, LimitsError> {
        if !(MIN_LIMIT_SCALE..=MAX_LIMIT_SCALE).contains(&limit_scale) {
            return Err(LimitsError::Scale(limit_scale));
        }
        if !(dt.is_finite() && dt > 0.0) {
            return Err(LimitsError::DeltaTime(dt));
        }
        if !(margin.is_finite() && margin >= 0.0) {
            return Err(LimitsError::Margin(margin));
        }
        let n = limits.n_joints;
        if n == 0 || n > MAX_DOF {
            return Err(LimitsError::UnsupportedJoints(n));
        }
        let k = limit_scale * PLANNING_HEADROOM;
        let mut planning = PlanningLimits {
            n_joints: n,
            max_velocity: [0.0; MAX_DOF],
            max_acceleration: [0.0; MAX_DOF],
            max_jerk: [0.0; MAX_DOF],
        };
        let mut q_lo = [0.0; MAX_DOF];
        let mut q_hi = [0.0; MAX_DOF];
        for i in 0..n {
            for (field, value) in [
                ("dq_max", limits.dq_max[i]),
                ("ddq_max", limits.ddq_max[i]),
                ("dddq_max", limits.dddq_max[i]),
            ] {
                if !(value.is_finite() && value > 0.0) {
                    return Err(LimitsError::InvalidLimit {
                        joint: i,
                        field,
                        value,
                    });
                }
            }
            let (lo, hi) = (limits.q_min[i] + margin, limits.q_max[i] - margin);
            if !(limits.q_min[i].is_finite() && limits.q_max[i].is_finite() && lo < hi) {
                return Err(LimitsError::EmptyRange {
                    joint: i,
                    q_min: limits.q_min[i],
                    q_max: limits.q_max[i],
                    margin,
                });
            }
            q_lo[i] = lo;
            q_hi[i] = hi;
            planning.max_velocity[i] = k * limits.dq_max[i];
            planning.max_acceleration[i] = k * limits.ddq_max[i];
            planning.max_jerk[i] = k * limits.dddq_max[i];
        }
        Ok(Self {
            hw: *limits,
            limit_scale,
            dt,
            margin,
            q_lo,
            q_hi,
            planning,
            last_q: [0.0; MAX_DOF],
            anchored: false,
            allow_lo: q_lo,
            allow_hi: q_hi,
            clamp_events: 0,
            target_clamps: 0,
        })
    }

    pub fn n_joints(&self) -> usize {
        self.hw.n_joints
    }

    /// The hardware limits this limiter enforces.
    pub fn hardware(&self) -> &JointLimits {
        &self.hw
    }

    pub fn limit_scale(&self) -> f64 {
        self.limit_scale
    }

    pub fn dt(&self) -> f64 {
        self.dt
    }

    pub fn margin(&self) -> f64 {
        self.margin
    }

    /// The limits ruckig plans with (scaled, with headroom).
    pub fn planning(&self) -> &PlanningLimits {
        &self.planning
    }

    /// Lower corner of the position box (`q_min + margin`).
    pub fn q_lo(&self) -> &[f64; MAX_DOF] {
        &self.q_lo
    }

    /// Upper corner of the position box (`q_max − margin`).
    pub fn q_hi(&self) -> &[f64; MAX_DOF] {
        &self.q_hi
    }

    /// Commands that [`Self::enforce`] had to change (should stay 0).
    pub fn clamp_events(&self) -> u64 {
        self.clamp_events
    }

    /// Targets that [`Self::clamp_target`] moved into the box (normal when
    /// a policy or an operator aims at a limit).
    pub fn target_clamps(&self) -> u64 {
        self.target_clamps
    }

    /// The lowest and highest positions joint `i` passes through if it
    /// brakes now from position `p`, velocity `v`, acceleration `a`, with
    /// the planning limits: the time-optimal jerk-limited stop to zero
    /// velocity and acceleration, which is what [`JointSmoother::brake`]
    /// (ruckig's brake) does. Closed form, no allocation.
    pub fn stopping_range(&self, i: usize, p: f64, v: f64, a: f64) -> (f64, f64) {
        let (amax, jmax) = (self.planning.max_acceleration[i], self.planning.max_jerk[i]);
        (
            -max_reach(-p, -v, -a, amax, jmax),
            max_reach(p, v, a, amax, jmax),
        )
    }

    /// The joints whose stopping range from the candidate state (`q`, `dq`,
    /// `ddq`) leaves the allowed box ([`Self::allow_lo`]..[`Self::allow_hi`])
    /// by more than [`GUARD_TOLERANCE`]. A state that passes can always be
    /// braked to rest inside it.
    pub fn stopping_violations(
        &self,
        q: &[f64; MAX_DOF],
        dq: &[f64; MAX_DOF],
        ddq: &[f64; MAX_DOF],
    ) -> u8 {
        let mut mask = 0u8;
        for i in 0..self.hw.n_joints {
            let (lo, hi) = self.stopping_range(i, q[i], dq[i], ddq[i]);
            // `!(..)` so that NaN counts as a violation.
            if !(lo >= self.allow_lo[i] - GUARD_TOLERANCE
                && hi <= self.allow_hi[i] + GUARD_TOLERANCE)
            {
                mask |= 1 << i;
            }
        }
        mask
    }

    /// Lower edge of the allowed box: `q_min + margin`, or lower where a
    /// re-sync left a joint below it and it has not moved in yet.
    pub fn allow_lo(&self) -> &[f64; MAX_DOF] {
        &self.allow_lo
    }

    /// Upper edge of the allowed box (see [`Self::allow_lo`]).
    pub fn allow_hi(&self) -> &[f64; MAX_DOF] {
        &self.allow_hi
    }

    /// Shrinks the allowed box toward the position box as the commanded
    /// state's stopping range moves in; call after every published command
    /// with the commanded position, velocity and acceleration
    /// ([`JointSmoother`] does). Without it the allowance stays where the
    /// last re-sync put it (still within the hardware limits).
    pub fn observe(&mut self, q: &[f64; MAX_DOF], dq: &[f64; MAX_DOF], ddq: &[f64; MAX_DOF]) {
        for i in 0..self.hw.n_joints {
            let (lo, hi) = self.stopping_range(i, q[i], dq[i], ddq[i]);
            if lo.is_finite() && hi.is_finite() {
                self.allow_lo[i] = self.q_lo[i].min(self.allow_lo[i].max(lo));
                self.allow_hi[i] = self.q_hi[i].max(self.allow_hi[i].min(hi));
            }
        }
    }

    /// Clamps a planning target into the position box, in place. Returns
    /// the mask of clamped joints, or the first non-finite joint (the target
    /// is then unchanged and must not be used). Entries past `n_joints` are
    /// zeroed.
    pub fn clamp_target(&mut self, target: &mut [f64; MAX_DOF]) -> Result<u8, NonFiniteJoint> {
        let n = self.hw.n_joints;
        if let Some(j) = target[..n].iter().position(|v| !v.is_finite()) {
            return Err(NonFiniteJoint(j));
        }
        let mut mask = 0u8;
        for (i, t) in target.iter_mut().enumerate().take(n) {
            let c = t.clamp(self.q_lo[i], self.q_hi[i]);
            if c != *t {
                mask |= 1 << i;
                *t = c;
            }
        }
        target[n..].fill(0.0);
        if mask != 0 {
            self.target_clamps += 1;
        }
        Ok(mask)
    }

    /// Anchors the finite-difference reference at `q` (the commanded
    /// position after a re-sync, at rest), and widens the allowed box to
    /// include it. Call whenever the command stream restarts from a new
    /// position.
    pub fn reset(&mut self, q: &[f64; MAX_DOF]) {
        self.last_q = *q;
        self.anchored = true;
        for (i, &qi) in q.iter().enumerate().take(self.hw.n_joints) {
            let (hw_lo, hw_hi) = (self.hw.q_min[i], self.hw.q_max[i]);
            self.allow_lo[i] = self.q_lo[i].min(qi).max(hw_lo);
            self.allow_hi[i] = self.q_hi[i].max(qi).min(hw_hi);
        }
    }

    /// The last line of defence; call exactly once per published command.
    /// It can only tighten (see the module docs for what a clamp costs):
    ///
    /// - NaN/Inf position: the previous command, velocity 0;
    /// - position into `[q_min + margin, q_max − margin]`, widened to the
    ///   allowed box after a re-sync in the margin zone ([`Self::allow_lo`]),
    ///   never outside `[q_min, q_max]`;
    /// - `|q − q_prev| ≤ dq_max · dt` and `|dq| ≤ dq_max` (hardware limit).
    ///
    /// Entries past `n_joints` are zeroed. Any change is counted.
    pub fn enforce(
        &mut self,
        q_cmd: &mut [f64; MAX_DOF],
        dq_cmd: &mut [f64; MAX_DOF],
    ) -> ClampReport {
        let n = self.hw.n_joints;
        let mut r = ClampReport::default();
        for i in 0..n {
            let bit = 1u8 << i;
            let (hw_lo, hw_hi) = (self.hw.q_min[i], self.hw.q_max[i]);
            let last = if self.anchored {
                self.last_q[i]
            } else {
                0.5 * (self.q_lo[i] + self.q_hi[i])
            };
            let mut q = q_cmd[i];
            let mut dq = dq_cmd[i];
            if !q.is_finite() {
                q_cmd[i] = last;
                dq_cmd[i] = 0.0;
                r.non_finite |= bit;
                continue;
            }
            if !dq.is_finite() {
                dq = 0.0;
                r.non_finite |= bit;
            }
            // Position: the allowed box (the position box, widened where a
            // re-sync left the joint outside it, so that a clamp never pulls
            // a joint inward in a jump).
            let (lo, hi) = (self.allow_lo[i], self.allow_hi[i]);
            // ruckig lands on a target on the box edge only up to its
            // position precision (1e-8); that is not worth a clamp event,
            // as long as it stays inside the hardware limits.
            if q < (lo - POSITION_TOLERANCE).max(hw_lo) {
                q = lo;
                dq = dq.max(0.0);
                r.position |= bit;
            } else if q > (hi + POSITION_TOLERANCE).min(hw_hi) {
                q = hi;
                dq = dq.min(0.0);
                r.position |= bit;
            }
            // Velocity, as the arm measures it and as fed forward.
            let v_max = self.hw.dq_max[i];
            if self.anchored {
                let step = q - last;
                let max_step = v_max * self.dt;
                if step.abs() > max_step {
                    q = last + max_step.copysign(step);
                    r.velocity |= bit;
                }
            }
            if dq.abs() > v_max {
                dq = v_max.copysign(dq);
                r.velocity |= bit;
            }
            q_cmd[i] = q;
            dq_cmd[i] = dq;
        }
        q_cmd[n..].fill(0.0);
        dq_cmd[n..].fill(0.0);
        self.last_q = *q_cmd;
        self.anchored = true;
        if r.any() {
            self.clamp_events += 1;
        }
        r
    }
}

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

/// One ruckig instance for either profile, held by value.
// One per process: the few hundred bytes the 2-DoF variant wastes (its
// cached input is smaller) are worth not chasing a Box on every cycle.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
enum Engine {
    Seven(Smoother<7>),
    Two(Smoother<2>),
}

/// Smoothing plus limits for the servo loop: one per process, built at
/// start-up (the only allocation: the C++ ruckig object).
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
            7 => Engine::Seven(Smoother::new(limiter.dt())?),
            2 => Engine::Two(Smoother::new(limiter.dt())?),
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
        match &mut self.engine {
            Engine::Seven(s) => s.reset(),
            Engine::Two(s) => s.reset(),
        }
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
        let result = match &mut self.engine {
            Engine::Seven(s) => step_update(
                s,
                &planning,
                &mut self.q,
                &mut self.dq,
                &mut self.ddq,
                &target,
            ),
            Engine::Two(s) => step_update(
                s,
                &planning,
                &mut self.q,
                &mut self.dq,
                &mut self.ddq,
                &target,
            ),
        };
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
                match &mut self.engine {
                    Engine::Seven(s) => s.reset(),
                    Engine::Two(s) => s.reset(),
                }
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
        let result = match &mut self.engine {
            Engine::Seven(s) => step_brake(s, &planning, &mut self.q, &mut self.dq, &mut self.ddq),
            Engine::Two(s) => step_brake(s, &planning, &mut self.q, &mut self.dq, &mut self.ddq),
        };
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
        let calls = match &self.engine {
            Engine::Seven(s) => s.cached().map(|c| c.calls),
            Engine::Two(s) => s.cached().map(|c| c.calls),
        };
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
        let l = &self.limiter;
        out.put_f64s(&l.last_q);
        out.put_bool(l.anchored);
        out.put_f64s(&l.allow_lo);
        out.put_f64s(&l.allow_hi);
        out.put_u64(l.clamp_events);
        out.put_u64(l.target_clamps);
        match &self.engine {
            Engine::Seven(s) => save_cache(out, s.cached()),
            Engine::Two(s) => save_cache(out, s.cached()),
        }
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
        let l = &mut self.limiter;
        d.f64s(&mut l.last_q);
        l.anchored = restore_bool(d, PART, "limiter.anchored")?;
        d.f64s(&mut l.allow_lo);
        d.f64s(&mut l.allow_hi);
        l.clamp_events = d.u64();
        l.target_clamps = d.u64();
        let rebuilt = match &mut self.engine {
            Engine::Seven(s) => restore_cache(d, s, max_calls)?,
            Engine::Two(s) => restore_cache(d, s, max_calls)?,
        };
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

/// The highest position reached by the time-optimal stop (to zero velocity
/// and acceleration, |a| <= `amax`, |jerk| <= `j`) from (`p`, `v`, `a`);
/// the lowest is `-max_reach(-p, -v, -a, ..)`.
fn max_reach(p: f64, v: f64, a: f64, amax: f64, j: f64) -> f64 {
    // Velocity once the acceleration is ramped to zero at full jerk.
    let v0 = v + a * a.abs() / (2.0 * j);
    if v0 > 0.0 {
        // Decelerate: jerk -j down to a1 (a plateau at -amax if needed),
        // then jerk +j back to 0; the velocity reaches 0 at the end, from
        // above, so the end is the highest point (or the start, if the
        // joint first moved down).
        let a1_free = -(j * v + 0.5 * a * a).sqrt();
        let (a1, t2) = if a1_free >= -amax {
            (a1_free, 0.0)
        } else {
            (
                -amax,
                ((v + a * a / (2.0 * j) - amax * amax / j) / amax).max(0.0),
            )
        };
        let t1 = ((a - a1) / j).max(0.0);
        let p1 = p + v * t1 + 0.5 * a * t1 * t1 - j * t1 * t1 * t1 / 6.0;
        let v1 = v + a * t1 - 0.5 * j * t1 * t1;
        let p2 = p1 + v1 * t2 + 0.5 * a1 * t2 * t2;
        let v2 = v1 + a1 * t2;
        let t3 = -a1 / j;
        let p3 = p2 + v2 * t3 + 0.5 * a1 * t3 * t3 + j * t3 * t3 * t3 / 6.0;
        p.max(p3)
    } else if v > 0.0 {
        // Moving up but decelerating so hard that the velocity turns
        // negative while the acceleration is ramped up at +j: the highest
        // point is where v(t) = v + a t + j t²/2 first reaches 0.
        let disc = (a * a - 2.0 * j * v).max(0.0);
        let t = ((-a - disc.sqrt()) / j).max(0.0);
        p + v * t + 0.5 * a * t * t + j * t * t * t / 6.0
    } else {
        p
    }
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

fn step_update<const N: usize>(
    s: &mut Smoother<N>,
    lim: &PlanningLimits,
    q: &mut [f64; MAX_DOF],
    dq: &mut [f64; MAX_DOF],
    ddq: &mut [f64; MAX_DOF],
    target: &[f64; MAX_DOF],
) -> Result<SmoothingStatus, SmoothingError>
where
    Dofs<N>: SupportedDofs,
{
    let input = SmoothingInput::<N> {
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
    };
    let mut out = SmoothingOutput::<N>::default();
    let status = s.update(&input, &mut out)?;
    put(q, &out.new_position);
    put(dq, &out.new_velocity);
    put(ddq, &out.new_acceleration);
    Ok(status)
}

fn step_brake<const N: usize>(
    s: &mut Smoother<N>,
    lim: &PlanningLimits,
    q: &mut [f64; MAX_DOF],
    dq: &mut [f64; MAX_DOF],
    ddq: &mut [f64; MAX_DOF],
) -> Result<SmoothingStatus, SmoothingError>
where
    Dofs<N>: SupportedDofs,
{
    let pos = head(q);
    let input = SmoothingInput::<N> {
        current_velocity: head(dq),
        current_acceleration: head(ddq),
        ..SmoothingInput::at_rest(
            pos,
            head(&lim.max_velocity),
            head(&lim.max_acceleration),
            head(&lim.max_jerk),
        )
    };
    let mut out = SmoothingOutput::<N>::default();
    let status = s.brake(&input, &mut out)?;
    put(q, &out.new_position);
    put(dq, &out.new_velocity);
    put(ddq, &out.new_acceleration);
    Ok(status)
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 1e-3;

    fn q2(x: f64, y: f64) -> [f64; MAX_DOF] {
        let mut q = [0.0; MAX_DOF];
        q[0] = x;
        q[1] = y;
        q
    }

    #[test]
    fn rejects_bad_parameters() {
        let l = JointLimits::GANTRY2;
        for s in [0.0, 0.049, 1.01, f64::NAN] {
            assert!(matches!(
                CommandLimiter::new(&l, s, DT),
                Err(LimitsError::Scale(_))
            ));
        }
        for dt in [0.0, -1.0, f64::INFINITY] {
            assert!(matches!(
                CommandLimiter::new(&l, 0.5, dt),
                Err(LimitsError::DeltaTime(_))
            ));
        }
        assert!(matches!(
            CommandLimiter::with_margin(&l, 0.5, DT, 0.3),
            Err(LimitsError::EmptyRange { joint: 0, .. })
        ));
        let mut bad = l;
        bad.dddq_max[1] = 0.0;
        assert!(matches!(
            CommandLimiter::new(&bad, 0.5, DT),
            Err(LimitsError::InvalidLimit {
                joint: 1,
                field: "dddq_max",
                ..
            })
        ));
        let mut three = JointLimits::PANDA7;
        three.n_joints = 3;
        assert!(matches!(
            JointSmoother::new(&three, 0.5, DT),
            Err(LimitsError::UnsupportedJoints(3))
        ));
    }

    #[test]
    fn planning_limits_are_scaled() {
        let l = JointLimits::PANDA7;
        let c = CommandLimiter::new(&l, 0.5, DT).unwrap();
        let p = c.planning();
        for i in 0..7 {
            assert!((p.max_velocity[i] - 0.5 * PLANNING_HEADROOM * l.dq_max[i]).abs() < 1e-12);
            assert!(p.max_acceleration[i] < 0.5 * l.ddq_max[i]);
            assert!(p.max_jerk[i] < 0.5 * l.dddq_max[i]);
            assert_eq!(c.q_lo()[i], l.q_min[i] + DEFAULT_POSITION_MARGIN);
        }
    }

    #[test]
    fn clamp_target_into_the_box() {
        let mut c = CommandLimiter::new(&JointLimits::GANTRY2, 1.0, DT).unwrap();
        let mut t = q2(1.0, 0.2);
        t[5] = 3.0;
        assert_eq!(c.clamp_target(&mut t), Ok(0b01));
        assert_eq!(t[0], 0.522 - DEFAULT_POSITION_MARGIN);
        assert_eq!(t[1], 0.2);
        assert_eq!(t[5], 0.0);
        let mut t = q2(0.1, f64::NAN);
        assert_eq!(c.clamp_target(&mut t), Err(NonFiniteJoint(1)));
        assert_eq!(c.target_clamps(), 1);
    }

    #[test]
    fn enforce_only_tightens() {
        let mut c = CommandLimiter::new(&JointLimits::GANTRY2, 1.0, DT).unwrap();
        c.reset(&q2(0.2, 0.2));
        // Within everything: untouched.
        let (mut q, mut dq) = (q2(0.2005, 0.2), q2(0.5, 0.0));
        assert!(!c.enforce(&mut q, &mut dq).any());
        assert_eq!((q[0], dq[0]), (0.2005, 0.5));
        // A step of 5 mm in 1 ms (5 m/s): cut to dq_max·dt.
        let (mut q, mut dq) = (q2(0.2055, 0.2), q2(5.0, 0.0));
        let r = c.enforce(&mut q, &mut dq);
        assert_eq!(r.velocity, 0b01);
        assert!((q[0] - (0.2005 + 1.0 * DT)).abs() < 1e-12);
        assert_eq!(dq[0], 1.0);
        // NaN: repeat the previous command.
        let prev = q[0];
        let (mut q, mut dq) = (q2(f64::NAN, 0.2), q2(0.0, f64::INFINITY));
        let r = c.enforce(&mut q, &mut dq);
        assert_eq!(r.non_finite, 0b11);
        assert_eq!((q[0], dq[0], dq[1]), (prev, 0.0, 0.0));
        assert_eq!(c.clamp_events(), 2);
    }

    #[test]
    fn enforce_box_never_pulls_inward_in_a_jump() {
        let mut c = CommandLimiter::new(&JointLimits::GANTRY2, 1.0, DT).unwrap();
        let hi = c.q_hi()[0];
        // Re-synced in the margin zone, 2 mm above the box.
        c.reset(&q2(hi + 0.002, 0.2));
        assert_eq!(c.allow_hi()[0], hi + 0.002);
        // Staying or moving inward is fine.
        let (mut q, mut dq) = (q2(hi + 0.002, 0.2), [0.0; MAX_DOF]);
        assert!(!c.enforce(&mut q, &mut dq).any());
        let (mut q, mut dq) = (q2(hi + 0.0019, 0.2), q2(-0.1, 0.0));
        assert!(!c.enforce(&mut q, &mut dq).any());
        // Beyond the re-synced position is clamped, outward velocity zeroed.
        let (mut q, mut dq) = (q2(hi + 0.0021, 0.2), q2(0.1, 0.0));
        let r = c.enforce(&mut q, &mut dq);
        assert_eq!(r.position, 0b01);
        assert_eq!((q[0], dq[0]), (hi + 0.002, 0.0));
        // Once the joint (its stopping range) has moved in, the allowance
        // shrinks with it.
        c.observe(&q2(hi + 0.0019, 0.2), &[0.0; MAX_DOF], &[0.0; MAX_DOF]);
        assert_eq!(c.allow_hi()[0], hi + 0.0019);
        c.observe(&q2(hi - 0.01, 0.2), &[0.0; MAX_DOF], &[0.0; MAX_DOF]);
        assert_eq!(c.allow_hi()[0], hi);
        // From inside the box, the edge is the edge.
        c.reset(&q2(hi - 1e-4, 0.2));
        let (mut q, mut dq) = (q2(hi + 1e-4, 0.2), q2(0.2, 0.0));
        assert_eq!(c.enforce(&mut q, &mut dq).position, 0b01);
        assert_eq!((q[0], dq[0]), (hi, 0.0));
        // Within POSITION_TOLERANCE of the edge is not a clamp.
        c.reset(&q2(hi, 0.2));
        let (mut q, mut dq) = (q2(hi + 0.5 * POSITION_TOLERANCE, 0.2), [0.0; MAX_DOF]);
        assert!(!c.enforce(&mut q, &mut dq).any());
    }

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
