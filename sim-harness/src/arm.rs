//! Emulation of an arm's joint-position interface, as a Franka exposes it.
//!
//! Every tick the arm receives (or misses) a joint-position set-point. Like a
//! Franka it checks the *commanded* trajectory, not its own motion: the
//! finite-difference velocity, acceleration and jerk of consecutive
//! set-points must stay within the hardware limits, or the arm performs a
//! reflex stop and ignores commands until error recovery. Differences are
//! taken over command time (the command `seq` spacing times the tick), so a
//! command that arrives one tick late is not mistaken for a jump. Missing
//! commands are extrapolated at the last commanded velocity; after
//! `missed_command_limit` consecutive misses the arm stops
//! (`communication_constraints_violation`).
//!
//! The joints follow the set-point through a critically damped second-order
//! servo of bandwidth `servo_bandwidth_hz`, which stands in for the real
//! arm's joint controllers.

use ndap_rt::kinematics::{JointLimits, MAX_DOF};
use ndap_rt::wire::fault;

/// Commands may exceed a limit by this factor before a reflex fires, to
/// absorb floating-point noise in finite differences of a trajectory that
/// sits exactly on a limit (ruckig's time-optimal profiles do).
pub const REFLEX_TOLERANCE: f64 = 1.02;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// A limit was broken; the code is one of [`ndap_rt::wire::fault`].
    Reflex(u32),
    /// Too many consecutive commands were missed.
    Communication,
}

impl StopReason {
    pub fn fault_code(self) -> u32 {
        match self {
            StopReason::Reflex(code) => code,
            StopReason::Communication => fault::COMMUNICATION_CONSTRAINTS,
        }
    }
}

/// Finite-difference derivatives of one checked command.
struct Derivatives {
    v: [f64; MAX_DOF],
    a: [f64; MAX_DOF],
    uniform: bool,
}

/// One set-point handed to the arm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SetPoint {
    pub seq: u64,
    pub q: [f64; MAX_DOF],
    pub dq: [f64; MAX_DOF],
}

#[derive(Debug, Clone)]
pub struct ArmEmulator {
    limits: JointLimits,
    dt: f64,
    omega: f64,
    miss_limit: u32,
    /// Measured joint state.
    q: [f64; MAX_DOF],
    dq: [f64; MAX_DOF],
    ddq: [f64; MAX_DOF],
    /// The last received set-point and its finite-difference derivatives:
    /// what the next command is checked against.
    cmd_q: [f64; MAX_DOF],
    cmd_v: [f64; MAX_DOF],
    cmd_a: [f64; MAX_DOF],
    /// Command time over which `cmd_v` was differenced, s.
    cmd_span: f64,
    /// `cmd_a` came from two one-tick spans (a jerk check may use it).
    accel_uniform: bool,
    /// The position the servo tracks: `cmd_q`, or its extrapolation while
    /// commands are missing. Never used by the checks.
    target_q: [f64; MAX_DOF],
    last_seq: Option<u64>,
    /// How many consecutive real commands back the derivative history goes
    /// (0..=3): acceleration needs 2, jerk needs 3. Gaps in `seq` shorten
    /// it, and extrapolated ticks are not commands, so no check uses a
    /// made-up sample.
    history: u8,
    missed: u32,
    total_missed: u32,
    /// See [`Self::session_active`].
    session: bool,
    stopped: Option<StopReason>,
}

impl ArmEmulator {
    pub fn new(
        limits: JointLimits,
        tick_dt: f64,
        servo_bandwidth_hz: f64,
        miss_limit: u32,
    ) -> Self {
        Self {
            limits,
            dt: tick_dt,
            omega: 2.0 * core::f64::consts::PI * servo_bandwidth_hz,
            miss_limit,
            q: [0.0; MAX_DOF],
            dq: [0.0; MAX_DOF],
            ddq: [0.0; MAX_DOF],
            cmd_q: [0.0; MAX_DOF],
            cmd_v: [0.0; MAX_DOF],
            cmd_a: [0.0; MAX_DOF],
            cmd_span: tick_dt,
            accel_uniform: false,
            target_q: [0.0; MAX_DOF],
            last_seq: None,
            history: 0,
            missed: 0,
            session: false,
            total_missed: 0,
            stopped: None,
        }
    }

    pub fn n_joints(&self) -> usize {
        self.limits.n_joints
    }

    /// Changes how fast the joints follow their commands (a perturbed
    /// episode's arm); the caller keeps it at most a tenth of the tick rate,
    /// as config validation does.
    pub fn set_servo_bandwidth(&mut self, servo_bandwidth_hz: f64) {
        self.omega = 2.0 * core::f64::consts::PI * servo_bandwidth_hz;
    }

    pub fn limits(&self) -> &JointLimits {
        &self.limits
    }

    /// Places the arm at rest at `q` (episode reset, error recovery).
    pub fn teleport(&mut self, q: [f64; MAX_DOF]) {
        self.q = q;
        self.dq = [0.0; MAX_DOF];
        self.ddq = [0.0; MAX_DOF];
        self.recover();
    }

    /// Error recovery (libfranka's `automaticErrorRecovery`): clears a stop
    /// and restarts command checking from the arm's current position.
    pub fn recover(&mut self) {
        self.cmd_q = self.q;
        self.cmd_v = [0.0; MAX_DOF];
        self.cmd_a = [0.0; MAX_DOF];
        self.cmd_span = self.dt;
        self.accel_uniform = false;
        self.target_q = self.q;
        self.history = 0;
        self.missed = 0;
        self.stopped = None;
        self.session = false;
    }

    /// A new command source (e.g. a restarted daemon) numbers its commands
    /// from scratch; forget the old sequence.
    ///
    /// A new source is a new control session (as a new `franka::Robot::control`
    /// call is): a communication stop left by the previous controller is
    /// cleared once the arm is at rest. Reflex stops still need [`Self::recover`].
    pub fn forget_sequence(&mut self) {
        self.last_seq = None;
        self.history = 0;
        if self.stopped == Some(StopReason::Communication) && self.dq.iter().all(|v| *v == 0.0) {
            self.recover();
        }
    }

    /// A control session is active: a command has been applied since the
    /// last reset or recovery. Only then do missing commands count, as a
    /// Franka counts lost packets only while a motion generator runs.
    pub fn session_active(&self) -> bool {
        self.session
    }

    pub fn q(&self) -> &[f64; MAX_DOF] {
        &self.q
    }
    pub fn dq(&self) -> &[f64; MAX_DOF] {
        &self.dq
    }
    /// Effort proxy: the servo's acceleration times a unit link inertia
    /// (N·m per rad/s²). The emulator has no dynamics model; this field only
    /// shows that the servo is working.
    pub fn tau(&self) -> [f64; MAX_DOF] {
        self.ddq
    }
    pub fn stopped(&self) -> Option<StopReason> {
        self.stopped
    }
    pub fn missed(&self) -> u32 {
        self.missed
    }
    pub fn total_missed(&self) -> u32 {
        self.total_missed
    }
    pub fn last_seq(&self) -> Option<u64> {
        self.last_seq
    }

    /// Checks a set-point against the commanded-trajectory limits; returns
    /// the reflex code of the first violation.
    fn check(&self, sp: &SetPoint, span: f64) -> Result<Derivatives, u32> {
        let l = &self.limits;
        let mut d = Derivatives {
            v: [0.0; MAX_DOF],
            a: [0.0; MAX_DOF],
            uniform: span == self.dt && self.cmd_span == self.dt,
        };
        // Finite differences on a possibly uneven grid: the velocity sample
        // sits mid-way through its span, so consecutive velocity samples are
        // (span + previous span) / 2 apart. Dividing by the current span
        // alone would overstate the acceleration after a gap (by 2.5× after
        // three skipped commands) and fire false reflexes.
        let a_span = 0.5 * (span + self.cmd_span);
        for i in 0..l.n_joints {
            if sp.q[i] < l.q_min[i] || sp.q[i] > l.q_max[i] {
                return Err(fault::JOINT_POSITION_LIMIT);
            }
            d.v[i] = (sp.q[i] - self.cmd_q[i]) / span;
            if d.v[i].abs() > l.dq_max[i] * REFLEX_TOLERANCE {
                return Err(fault::JOINT_VELOCITY_LIMIT);
            }
            if self.history >= 1 {
                d.a[i] = (d.v[i] - self.cmd_v[i]) / a_span;
                if d.a[i].abs() > l.ddq_max[i] * REFLEX_TOLERANCE {
                    return Err(fault::JOINT_ACCELERATION_LIMIT);
                }
                // Jerk only on a uniform grid of three spans: on an uneven
                // one the third difference is not a jerk estimate.
                if self.history >= 2 && d.uniform && self.accel_uniform {
                    let j = (d.a[i] - self.cmd_a[i]) / self.dt;
                    if j.abs() > l.dddq_max[i] * REFLEX_TOLERANCE {
                        return Err(fault::JOINT_JERK_LIMIT);
                    }
                }
            }
        }
        Ok(d)
    }

    /// Advances one tick with the new command, if one arrived.
    /// Returns whether the command was applied.
    pub fn step(&mut self, command: Option<&SetPoint>) -> bool {
        let mut applied = false;
        match (self.stopped, command) {
            (Some(_), _) => {}
            (None, Some(sp)) => {
                let gap = match self.last_seq {
                    Some(last) if sp.seq > last => sp.seq - last,
                    _ => 1,
                };
                let span = self.dt * gap as f64;
                match self.check(sp, span) {
                    Ok(d) => {
                        self.history = (self.history + 1).min(2);
                        self.cmd_q = sp.q;
                        self.target_q = sp.q;
                        self.cmd_v = d.v;
                        self.cmd_a = d.a;
                        self.cmd_span = span;
                        self.accel_uniform = d.uniform;
                        self.missed = 0;
                        applied = true;
                        self.session = true;
                    }
                    Err(code) => self.stopped = Some(StopReason::Reflex(code)),
                }
                self.last_seq = Some(sp.seq);
            }
            (None, None) if !self.session => {}
            (None, None) => {
                self.missed += 1;
                self.total_missed = self.total_missed.saturating_add(1);
                if self.missed >= self.miss_limit {
                    self.stopped = Some(StopReason::Communication);
                } else {
                    self.extrapolate_target();
                }
            }
        }
        self.move_joints();
        applied
    }

    /// Advances one tick that the emulator itself could not run on time
    /// (its process was held off the CPU): the servo target is
    /// extrapolated as for a missing command, but the tick is not counted
    /// as a missed command, because the command stream was not at fault. A
    /// real arm keeps its own 1 kHz clock; skipping these ticks instead
    /// would squeeze the motion of several commands into one tick, and the
    /// measured velocity would spike past the limits.
    pub fn step_late(&mut self) {
        if self.stopped.is_none() && self.session {
            self.extrapolate_target();
        }
        self.move_joints();
    }

    /// Extrapolates the servo target at constant velocity. The next command
    /// is still checked against the last real one, over their seq spacing:
    /// a late command (the next seq, one tick later) is then the smooth
    /// continuation it is, and a skipped seq widens the span.
    fn extrapolate_target(&mut self) {
        for i in 0..self.n_joints() {
            self.target_q[i] = (self.target_q[i] + self.cmd_v[i] * self.dt)
                .clamp(self.limits.q_min[i], self.limits.q_max[i]);
        }
    }

    fn move_joints(&mut self) {
        if self.stopped.is_some() {
            self.brake();
        } else {
            self.servo();
        }
    }

    /// Joint servo: critically damped tracking of the set-point
    /// (semi-implicit Euler; stable for ω·dt ≤ 0.63, which the config's
    /// bandwidth ≤ rate/10 rule guarantees).
    fn servo(&mut self) {
        let (w, dt) = (self.omega, self.dt);
        for i in 0..self.n_joints() {
            let e = self.target_q[i] - self.q[i];
            let de = self.cmd_v[i] - self.dq[i];
            self.ddq[i] = w * w * e + 2.0 * w * de;
            self.dq[i] += self.ddq[i] * dt;
            self.q[i] += self.dq[i] * dt;
        }
    }

    /// A stopped arm decelerates each joint at its acceleration limit and
    /// then holds position.
    fn brake(&mut self) {
        for i in 0..self.n_joints() {
            let dv = self.limits.ddq_max[i] * self.dt;
            let v = self.dq[i];
            let new_v = if v.abs() <= dv {
                0.0
            } else {
                v - dv * v.signum()
            };
            self.ddq[i] = (new_v - v) / self.dt;
            self.dq[i] = new_v;
            self.q[i] =
                (self.q[i] + new_v * self.dt).clamp(self.limits.q_min[i], self.limits.q_max[i]);
        }
        self.cmd_q = self.q;
        self.cmd_v = [0.0; MAX_DOF];
        self.cmd_a = [0.0; MAX_DOF];
        self.target_q = self.q;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arm() -> ArmEmulator {
        let mut a = ArmEmulator::new(JointLimits::GANTRY2, 1e-3, 60.0, 20);
        let mut q = [0.0; MAX_DOF];
        q[0] = 0.2;
        q[1] = 0.2;
        a.teleport(q);
        a
    }

    fn sp(seq: u64, x: f64, y: f64) -> SetPoint {
        let mut q = [0.0; MAX_DOF];
        q[0] = x;
        q[1] = y;
        SetPoint {
            seq,
            q,
            dq: [0.0; MAX_DOF],
        }
    }

    #[test]
    fn a_position_step_triggers_a_velocity_reflex() {
        let mut a = arm();
        assert!(a.step(Some(&sp(0, 0.2, 0.2))));
        // 5 cm in one millisecond is 50 m/s.
        assert!(!a.step(Some(&sp(1, 0.25, 0.2))));
        assert_eq!(
            a.stopped(),
            Some(StopReason::Reflex(fault::JOINT_VELOCITY_LIMIT))
        );
        // Stopped arms ignore further commands and hold still.
        let q = *a.q();
        for s in 2..100 {
            assert!(!a.step(Some(&sp(s, 0.2, 0.2))));
        }
        assert!((a.q()[0] - q[0]).abs() < 1e-3);
        assert_eq!(a.dq()[0], 0.0);
    }

    #[test]
    fn a_velocity_step_within_speed_triggers_an_acceleration_reflex() {
        let mut a = arm();
        a.step(Some(&sp(0, 0.2, 0.2)));
        a.step(Some(&sp(1, 0.2, 0.2)));
        // 0.5 m/s from rest in one tick: 500 m/s², limit 10.
        a.step(Some(&sp(2, 0.2005, 0.2)));
        assert_eq!(
            a.stopped(),
            Some(StopReason::Reflex(fault::JOINT_ACCELERATION_LIMIT))
        );
    }

    #[test]
    fn a_smooth_trajectory_is_followed() {
        let mut a = arm();
        // A cosine ramp of 5 cm over 1 s: peak velocity 0.0785 m/s,
        // acceleration 0.25 m/s², jerk 0.78 m/s³ — all well inside limits.
        for k in 0..=1000u64 {
            let s = k as f64 / 1000.0;
            let x = 0.2 + 0.025 * (1.0 - (core::f64::consts::PI * s).cos());
            assert!(a.step(Some(&sp(k, x, 0.2))), "tick {k}: {:?}", a.stopped());
        }
        for k in 1001..1200 {
            a.step(Some(&sp(k, 0.25, 0.2)));
        }
        assert!((a.q()[0] - 0.25).abs() < 1e-4);
    }

    #[test]
    fn a_late_command_is_not_a_jump() {
        let mut a = arm();
        let v = 0.1; // m/s
        let mut x = 0.2;
        for k in 0..200u64 {
            x += v * 1e-3;
            let cmd = sp(k, x, 0.2);
            // Every 10th tick the command is missed and the next arrives
            // with seq + 2 (two command periods of motion in one tick).
            if k % 10 == 5 {
                a.step(None);
                continue;
            }
            assert!(a.step(Some(&cmd)) || k == 0, "tick {k}: {:?}", a.stopped());
        }
        assert_eq!(a.stopped(), None);
    }

    #[test]
    fn skipped_commands_under_acceleration_are_not_a_reflex() {
        // Constant acceleration at 60 % of the limit (10 m/s²). Commands
        // arrive with seq gaps of 4 now and then (the simulator was
        // descheduled while the daemon published), followed by consecutive
        // ones. A span-naive acceleration estimate reads 2.5 × 6 = 15 m/s²
        // here and would reflex.
        let mut a = arm();
        let (acc, jerk) = (6.0, 500.0); // jerk limit 1000 m/s³
        let ramp = acc / jerk;
        let x = |k: u64| {
            let t = k as f64 * 1e-3;
            if t <= ramp {
                0.2 + jerk * t.powi(3) / 6.0
            } else {
                let dt = t - ramp;
                0.2 + jerk * ramp.powi(3) / 6.0
                    + 0.5 * jerk * ramp * ramp * dt
                    + 0.5 * acc * dt * dt
            }
        };
        let mut k = 0;
        while k < 150 {
            assert!(
                a.step(Some(&sp(k, x(k), 0.2))),
                "seq {k}: {:?}",
                a.stopped()
            );
            k += if k % 20 == 10 { 4 } else { 1 };
            for _ in 1..(if k % 20 == 14 { 4 } else { 1 }) {
                a.step(None);
            }
        }
        assert_eq!(a.stopped(), None);
    }

    /// The peak measured speed while following a 0.3 m/s ramp whose
    /// emulator stalls for 8 ticks every 100, either ticking the stall late
    /// (`catch_up`) or skipping it (one tick then carries 8 ticks of motion).
    fn peak_speed_through_stalls(catch_up: bool) -> (f64, u32) {
        let mut a = arm();
        let v = 0.3;
        // Up to speed along a cosine in 0.2 s (2.4 m/s², 37 m/s³).
        let ramp = 0.2;
        let x = |t: f64| {
            let pi = core::f64::consts::PI;
            if t < ramp {
                0.2 + 0.5 * v * (t - ramp / pi * (pi * t / ramp).sin())
            } else {
                0.2 + 0.5 * v * ramp + v * (t - ramp)
            }
        };
        let mut peak: f64 = 0.0;
        let mut k = 0u64;
        while k < 600 {
            let x = x(k as f64 * 1e-3);
            assert!(a.step(Some(&sp(k, x, 0.2))), "seq {k}: {:?}", a.stopped());
            peak = peak.max(a.dq()[0].abs());
            if k % 100 == 50 && k > 200 {
                // Stalled: the daemon published 7 commands nobody read.
                if catch_up {
                    for _ in 0..7 {
                        a.step_late();
                        peak = peak.max(a.dq()[0].abs());
                    }
                }
                k += 8;
            } else {
                k += 1;
            }
        }
        (peak, a.total_missed())
    }

    #[test]
    fn late_ticks_keep_the_measured_velocity_smooth_and_count_no_missed_command() {
        let (smooth, missed) = peak_speed_through_stalls(true);
        let (jumpy, _) = peak_speed_through_stalls(false);
        // Skipping the stall's ticks puts 8 ticks of motion into one: even
        // through the servo's 60 Hz filter the measured speed doubles (the
        // daemon rejects a state above 1.5× the hardware limit, which a
        // fast motion and a longer stall reach).
        assert!(smooth < 0.3 * 1.05, "{smooth}");
        assert!(jumpy > 0.3 * 1.8, "{jumpy}");
        assert_eq!(
            missed, 0,
            "the emulator's own lateness is no missed command"
        );
    }

    #[test]
    fn stops_after_the_missed_command_limit() {
        let mut a = arm();
        a.step(Some(&sp(0, 0.2, 0.2)));
        for _ in 0..19 {
            a.step(None);
            assert_eq!(a.stopped(), None);
        }
        a.step(None);
        assert_eq!(a.stopped(), Some(StopReason::Communication));
        assert_eq!(a.total_missed(), 20);
        a.recover();
        assert_eq!(a.stopped(), None);
    }

    #[test]
    fn out_of_range_position_is_a_position_reflex() {
        let mut a = arm();
        a.step(Some(&sp(0, 0.2, 0.2)));
        a.step(Some(&sp(1, 0.2, 0.6)));
        assert_eq!(
            a.stopped(),
            Some(StopReason::Reflex(fault::JOINT_POSITION_LIMIT))
        );
    }
}
