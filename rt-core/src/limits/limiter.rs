//! [`CommandLimiter`]: the planning limits ruckig gets and the final clamp
//! of every command (see the module docs of [`crate::limits`]).

use super::{
    DEFAULT_POSITION_MARGIN, GUARD_TOLERANCE, LimitsError, MAX_LIMIT_SCALE, MIN_LIMIT_SCALE,
    PLANNING_HEADROOM, POSITION_TOLERANCE, PlanningLimits,
};
use crate::codec::{Decoder, RestoreError, Sink, restore_bool};
use crate::kinematics::{JointLimits, MAX_DOF};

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
        let mask = self.clamped_target(target)?;
        if mask != 0 {
            self.target_clamps += 1;
        }
        Ok(mask)
    }

    /// [`Self::clamp_target`] without counting the clamp: what a target
    /// would become, for a cycle still to come.
    pub fn clamped_target(&self, target: &mut [f64; MAX_DOF]) -> Result<u8, NonFiniteJoint> {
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

    /// The limiter's part of the smoother's checkpoint: what evolves at
    /// run time (the anchored command, the widened box, the counters); the
    /// limits themselves come from the config.
    pub(super) fn save_state(&self, out: &mut impl Sink) {
        out.put_f64s(&self.last_q);
        out.put_bool(self.anchored);
        out.put_f64s(&self.allow_lo);
        out.put_f64s(&self.allow_hi);
        out.put_u64(self.clamp_events);
        out.put_u64(self.target_clamps);
    }

    /// Reads what [`Self::save_state`] wrote; `part` names the checkpoint
    /// part in errors.
    pub(super) fn restore_state(
        &mut self,
        d: &mut Decoder<'_>,
        part: &'static str,
    ) -> Result<(), RestoreError> {
        d.f64s(&mut self.last_q);
        self.anchored = restore_bool(d, part, "limiter.anchored")?;
        d.f64s(&mut self.allow_lo);
        d.f64s(&mut self.allow_hi);
        self.clamp_events = d.u64();
        self.target_clamps = d.u64();
        Ok(())
    }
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

#[cfg(test)]
mod tests {
    use super::super::testing::{DT, q2};
    use super::*;
    use crate::limits::JointSmoother;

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
}
