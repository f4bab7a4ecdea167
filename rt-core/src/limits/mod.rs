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

//! The two types live in their own files: [`CommandLimiter`] in
//! `limits/limiter.rs`, [`JointSmoother`] (with its checkpoint encoding)
//! in `limits/smoother.rs`; the constants and the error type shared by
//! both are here.

use crate::kinematics::MAX_DOF;
use crate::smoothing::SmoothingError;

mod limiter;
mod smoother;

pub use limiter::{ClampReport, CommandLimiter, NonFiniteJoint};
pub use smoother::{CommandReport, JointSmoother, SmootherCounters, TrackError};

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

#[cfg(test)]
mod testing {
    //! What the limiter's and the smoother's tests share.
    use super::MAX_DOF;

    pub const DT: f64 = 1e-3;

    /// A joint vector with the first two joints set (gantry2).
    pub fn q2(x: f64, y: f64) -> [f64; MAX_DOF] {
        let mut q = [0.0; MAX_DOF];
        q[0] = x;
        q[1] = y;
        q
    }
}
