//! Properties of the ruckig shim (`ndap_rt::smoothing`) and of the path the
//! servo loop drives it through (`ndap_rt::limits::JointSmoother`), on
//! random but physically valid states, targets and limits:
//!
//! - no output is ever NaN or Inf;
//! - velocity, acceleration and jerk stay within the limits, both ruckig's
//!   continuous values and the arm's view: finite differences of
//!   consecutive commanded positions over the cycle period;
//! - when ruckig reports an error, the output is left untouched, and the
//!   caller's brake path (the shim's `brake`, or `JointSmoother`'s
//!   fallback and the supervisor's brake after it) stops within the limits.
//!
//! Cases are built from a stream of bytes ([`Units`]) so that proptest
//! (`tests/ruckig_props.rs`) and cargo-fuzz (`fuzz/fuzz_targets/ruckig_shim.rs`)
//! drive exactly the same checks. Each check returns `Err(description)`
//! instead of panicking, so proptest can shrink and libFuzzer can report.

#![allow(dead_code, reason = "each user calls a different subset")]
#![allow(
    clippy::needless_range_loop,
    reason = "joint loops index several parallel per-joint arrays"
)]

use ndap_rt::kinematics::{JointLimits, MAX_DOF};
use ndap_rt::limits::{JointSmoother, PLANNING_HEADROOM, TrackError};
use ndap_rt::smoothing::{
    Dofs, Smoother, SmoothingError, SmoothingInput, SmoothingOutput, SmoothingStatus, SupportedDofs,
};

/// Numbers in [0, 1] from a byte stream, two bytes each; 0.5 once the
/// bytes run out, so every input (even an empty one) is a valid case.
pub struct Units<'a> {
    bytes: &'a [u8],
}

impl<'a> Units<'a> {
    pub fn new(bytes: &'a [u8]) -> Self {
        Self { bytes }
    }

    pub fn unit(&mut self) -> f64 {
        match self.bytes {
            [a, b, rest @ ..] => {
                self.bytes = rest;
                f64::from(u16::from_le_bytes([*a, *b])) / f64::from(u16::MAX)
            }
            _ => {
                self.bytes = &[];
                0.5
            }
        }
    }

    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + self.unit() * (hi - lo)
    }

    /// Log-uniform in lo..=hi (limits span orders of magnitude).
    pub fn log_range(&mut self, lo: f64, hi: f64) -> f64 {
        (lo.ln() + self.unit() * (hi.ln() - lo.ln())).exp()
    }

    pub fn pick(&mut self, n: usize) -> usize {
        ((self.unit() * n as f64) as usize).min(n - 1)
    }

    pub fn chance(&mut self, p: f64) -> bool {
        self.unit() < p
    }

    /// Raw f64 bits, for the "anything finite or not" cases.
    pub fn raw_f64(&mut self) -> f64 {
        let mut b = [0u8; 8];
        let n = self.bytes.len().min(8);
        b[..n].copy_from_slice(&self.bytes[..n]);
        self.bytes = &self.bytes[n..];
        f64::from_le_bytes(b)
    }
}

/// Relative tolerance on ruckig's continuous values (its own numerics).
const REL_TOL: f64 = 1e-9;
/// Relative tolerance on continuous jerk = Δacceleration / dt.
const JERK_REL_TOL: f64 = 1e-6;

/// Relative tolerance of the finite-difference check, per order (velocity,
/// acceleration, jerk). ruckig's profile sections meet only up to its
/// numerics, so sampled positions show a jerk a hair above the limit: up
/// to 3.5e-7 relative measured on the raw shim, with jerk limits of 5.5
/// and 9.7 /s³. (`JointSmoother` plans [`PLANNING_HEADROOM`] below the
/// limits, far above this.)
const FD_REL_TOL: [f64; 3] = [REL_TOL, 1e-8, JERK_REL_TOL];

/// The arm's check: finite differences of consecutive commanded positions.
/// The k-th difference of positions of size `q` divided by `dt^k` carries
/// rounding noise of about `2^k · ε · |q| / dt^k`; the tolerance allows 4×
/// that on top of [`FD_REL_TOL`] (at 1 kHz and |q| = 3: 2e-5 rad/s³ of jerk).
pub struct FiniteDifferences {
    n: usize,
    dt: f64,
    /// Newest last.
    q: [[f64; MAX_DOF]; 4],
    len: usize,
}

impl FiniteDifferences {
    pub fn new(n: usize, dt: f64) -> Self {
        Self {
            n,
            dt,
            q: [[0.0; MAX_DOF]; 4],
            len: 0,
        }
    }

    /// Forget the history (the arm was re-placed: a re-sync).
    pub fn restart(&mut self) {
        self.len = 0;
    }

    /// Adds the next commanded position and checks the differences it
    /// completes against `[lo, hi]` bounds for velocity, acceleration and
    /// |jerk| ≤ `jerk`.
    pub fn push(
        &mut self,
        q: &[f64],
        v: (&[f64], &[f64]),
        a: (&[f64], &[f64]),
        jerk: &[f64],
    ) -> Result<(), String> {
        self.q.rotate_left(1);
        self.q[3][..self.n].copy_from_slice(&q[..self.n]);
        self.len = (self.len + 1).min(4);
        let [q0, q1, q2, q3] = self.q;
        for i in 0..self.n {
            let scale = [q0[i], q1[i], q2[i], q3[i]]
                .iter()
                .fold(1.0f64, |m, x| m.max(x.abs()));
            let noise = |k: i32| 4.0 * 2f64.powi(k) * f64::EPSILON * scale / self.dt.powi(k);
            let d1 = |x: f64, y: f64| (y - x) / self.dt;
            let tol = |limit: f64, k: i32| FD_REL_TOL[k as usize - 1] * limit.abs() + noise(k);
            if self.len >= 2 {
                let vel = d1(q2[i], q3[i]);
                if vel > v.1[i] + tol(v.1[i], 1) || vel < v.0[i] - tol(v.0[i], 1) {
                    return Err(format!(
                        "joint {i}: finite-difference velocity {vel} outside [{}, {}]",
                        v.0[i], v.1[i]
                    ));
                }
            }
            if self.len >= 3 {
                let acc = (d1(q2[i], q3[i]) - d1(q1[i], q2[i])) / self.dt;
                if acc > a.1[i] + tol(a.1[i], 2) || acc < a.0[i] - tol(a.0[i], 2) {
                    return Err(format!(
                        "joint {i}: finite-difference acceleration {acc} outside [{}, {}]",
                        a.0[i], a.1[i]
                    ));
                }
            }
            if self.len >= 4 {
                let acc_new = (d1(q2[i], q3[i]) - d1(q1[i], q2[i])) / self.dt;
                let acc_old = (d1(q1[i], q2[i]) - d1(q0[i], q1[i])) / self.dt;
                let j = (acc_new - acc_old) / self.dt;
                if j.abs() > jerk[i] + tol(jerk[i], 3) {
                    return Err(format!(
                        "joint {i}: finite-difference jerk {j} beyond ±{}",
                        jerk[i]
                    ));
                }
            }
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------
// The shim itself.

/// What a shim run exercised (so callers can check the generator reaches
/// the interesting paths).
#[derive(Debug, Default, Clone, Copy)]
pub struct ShimStats {
    pub cycles: u64,
    pub finished: u64,
    /// Errors ruckig reported on physically valid input (each followed by
    /// a brake to rest).
    pub errors: u64,
    pub brake_cycles: u64,
}

/// Limits of one case.
struct ShimLimits<const N: usize> {
    v: ([f64; N], [f64; N]),
    a: ([f64; N], [f64; N]),
    j: [f64; N],
}

/// A target velocity/acceleration reachable within the limits (mostly
/// rest), mirroring ruckig's own target check.
fn target_motion<const N: usize>(
    u: &mut Units,
    input: &mut SmoothingInput<N>,
    l: &ShimLimits<N>,
    dt: f64,
    unreachable: bool,
) {
    for d in 0..N {
        input.target_position[d] = if u.chance(0.1) {
            input.current_position[d]
        } else {
            input.current_position[d] + u.range(-2.0, 2.0)
        };
        let vf = if u.chance(0.5) {
            0.0
        } else {
            u.range(0.8 * l.v.0[d], 0.8 * l.v.1[d])
        };
        let mut af = if u.chance(0.3) {
            u.range(0.5 * l.a.0[d], 0.5 * l.a.1[d])
        } else {
            0.0
        };
        // ruckig's own rule: arriving with af, the velocity just before was
        // beyond vf by af·|af|/2j, which must lie within the limits.
        let v_before = vf - af * af.abs() / (2.0 * l.j[d]);
        // And two of ours, since a target acceleration is a state to pass
        // through, never to stop in (ndap's JointSmoother always targets
        // rest). Going on from the target, the velocity moves a further
        // af·|af|/2j before the acceleration can be back at zero; a
        // retarget near the end starts from such a state. And on the cycle
        // that finishes, ruckig outputs the target state extrapolated at
        // constant af for the rest of the cycle (up to dt). Both showed up
        // as velocity-limit "violations" before these checks were added.
        let v_after_ramp = vf + af * af.abs() / (2.0 * l.j[d]);
        let v_after_cycle = vf + af * dt;
        let within = |v: f64| v <= l.v.1[d] && v >= l.v.0[d];
        if !(within(v_before) && within(v_after_ramp) && within(v_after_cycle)) {
            af = 0.0;
        }
        input.target_velocity[d] = vf;
        input.target_acceleration[d] = af;
    }
    if unreachable {
        // ruckig must refuse this (ErrorInvalidInput), and say so.
        let d = u.pick(N);
        input.target_velocity[d] = 1.5 * l.v.1[d] + 0.1;
    }
}

/// A physically valid state (within limits, and able to stay within the
/// velocity limit while the acceleration returns to zero), a target, and
/// limits from 0.05 m/s to 5 rad/s, 0.5 to 50 /s², 5 to 20000 /s³.
fn shim_case<const N: usize>(u: &mut Units) -> (f64, SmoothingInput<N>, ShimLimits<N>) {
    let dt = [0.0005, 0.001, 0.002, 0.004][u.pick(4)];
    let mut input = SmoothingInput::at_rest([0.0; N], [1.0; N], [1.0; N], [1.0; N]);
    let asymmetric = u.chance(0.25);
    let mut l = ShimLimits {
        v: ([0.0; N], [0.0; N]),
        a: ([0.0; N], [0.0; N]),
        j: [0.0; N],
    };
    for d in 0..N {
        let (v_max, a_max, j_max) = (
            u.log_range(0.05, 5.0),
            u.log_range(0.5, 50.0),
            u.log_range(5.0, 20_000.0),
        );
        let (v_min, a_min) = if asymmetric {
            (-v_max * u.range(0.3, 1.5), -a_max * u.range(0.3, 1.5))
        } else {
            (-v_max, -a_max)
        };
        input.max_velocity[d] = v_max;
        input.max_acceleration[d] = a_max;
        input.max_jerk[d] = j_max;
        l.v.0[d] = v_min;
        l.v.1[d] = v_max;
        l.a.0[d] = a_min;
        l.a.1[d] = a_max;
        l.j[d] = j_max;

        input.current_position[d] = u.range(-3.0, 3.0);
        // On the limits now and then: the boundary is a valid state too.
        let v0 = match u.pick(8) {
            0 => 0.0,
            1 => v_max,
            2 => v_min,
            _ => u.range(v_min, v_max),
        };
        let mut a0 = match u.pick(8) {
            0 => 0.0,
            1 => a_max,
            2 => a_min,
            _ => u.range(a_min, a_max),
        };
        let v_at_rest_acc = v0 + a0 * a0.abs() / (2.0 * j_max);
        if v_at_rest_acc > v_max || v_at_rest_acc < v_min {
            a0 = 0.0;
        }
        input.current_velocity[d] = v0;
        input.current_acceleration[d] = a0;
    }
    if asymmetric {
        input.min_velocity = Some(l.v.0);
        input.min_acceleration = Some(l.a.0);
    }
    let unreachable = u.chance(0.05);
    target_motion(u, &mut input, &l, dt, unreachable);
    (dt, input, l)
}

/// Checks one output's continuous values.
fn check_output<const N: usize>(
    out: &SmoothingOutput<N>,
    prev_acc: &[f64; N],
    dt: f64,
    l: &ShimLimits<N>,
    check_velocity: bool,
) -> Result<(), String> {
    for d in 0..N {
        let (p, v, a) = (
            out.new_position[d],
            out.new_velocity[d],
            out.new_acceleration[d],
        );
        if !(p.is_finite() && v.is_finite() && a.is_finite()) {
            return Err(format!("dof {d}: non-finite output {out:?}"));
        }
        let tol = |x: f64| REL_TOL * x.abs();
        if check_velocity && (v > l.v.1[d] + tol(l.v.1[d]) || v < l.v.0[d] - tol(l.v.0[d])) {
            return Err(format!(
                "dof {d}: velocity {v} outside [{}, {}]",
                l.v.0[d], l.v.1[d]
            ));
        }
        if a > l.a.1[d] + tol(l.a.1[d]) || a < l.a.0[d] - tol(l.a.0[d]) {
            return Err(format!(
                "dof {d}: acceleration {a} outside [{}, {}]",
                l.a.0[d], l.a.1[d]
            ));
        }
        let jerk = (a - prev_acc[d]) / dt;
        if jerk.abs() > l.j[d] * (1.0 + JERK_REL_TOL) + 1e-6 {
            return Err(format!("dof {d}: jerk {jerk} beyond ±{}", l.j[d]));
        }
    }
    Ok(())
}

/// Largest number of cycles a case may take to brake to rest.
const MAX_BRAKE_CYCLES: u64 = 1_000_000;

/// One random case through the shim: up to `max_cycles` updates (with a
/// retarget mid-flight half the time), and on any ruckig error a brake to
/// rest from the state it failed on.
pub fn check_shim<const N: usize>(u: &mut Units, max_cycles: u64) -> Result<ShimStats, String>
where
    Dofs<N>: SupportedDofs,
{
    let (dt, mut input, l) = shim_case::<N>(u);
    let retarget_at = if u.chance(0.5) {
        Some(1 + u.pick(max_cycles.max(2) as usize - 1) as u64)
    } else {
        None
    };
    let initial = input;
    let context = |cycle: u64, e: String| {
        format!(
            "cycle {cycle}: {e}\n(dt {dt}, retarget at {retarget_at:?}, started from {initial:?})"
        )
    };
    let mut s = Smoother::<N>::new(dt).map_err(|e| e.to_string())?;
    let mut fd = FiniteDifferences::new(N, dt);
    let push = |fd: &mut FiniteDifferences, p: &[f64; N]| {
        fd.push(p, (&l.v.0, &l.v.1), (&l.a.0, &l.a.1), &l.j)
    };
    push(&mut fd, &input.current_position)?;
    let mut stats = ShimStats::default();
    let mut prev_acc = input.current_acceleration;
    let sentinel = SmoothingOutput::<N> {
        new_position: [1234.5; N],
        ..SmoothingOutput::default()
    };
    for cycle in 0..max_cycles {
        if Some(cycle) == retarget_at {
            target_motion(u, &mut input, &l, dt, false);
        }
        let mut out = sentinel;
        match s.update(&input, &mut out) {
            Ok(status) => {
                stats.cycles += 1;
                check_output(&out, &prev_acc, dt, &l, true)
                    .map_err(|e| context(cycle, format!("{e}\ninput {input:?}")))?;
                push(&mut fd, &out.new_position)
                    .map_err(|e| context(cycle, format!("{e}\ninput {input:?}")))?;
                prev_acc = out.new_acceleration;
                out.pass_to_input(&mut input);
                if status == SmoothingStatus::Finished {
                    stats.finished += 1;
                    break;
                }
            }
            Err(e) => {
                if out != sentinel {
                    return Err(format!("{e}: output was written: {out:?}"));
                }
                if e.ruckig_code().is_none() {
                    return Err(format!("shim-side error {e} on valid input {input:?}"));
                }
                if e.to_string().is_empty() {
                    return Err("an error without a message".into());
                }
                stats.errors += 1;
                // The caller's answer to an error: brake from where it is.
                brake_to_rest(&mut s, &mut input, &mut fd, &l, dt, &mut stats)
                    .map_err(|e| context(cycle, e))?;
                break;
            }
        }
    }
    Ok(stats)
}

fn brake_to_rest<const N: usize>(
    s: &mut Smoother<N>,
    input: &mut SmoothingInput<N>,
    fd: &mut FiniteDifferences,
    l: &ShimLimits<N>,
    dt: f64,
    stats: &mut ShimStats,
) -> Result<(), String>
where
    Dofs<N>: SupportedDofs,
{
    let mut prev_acc = input.current_acceleration;
    let mut out = SmoothingOutput::<N>::default();
    let inf = [f64::INFINITY; N];
    let no_v = inf.map(|x| -x);
    for k in 0..MAX_BRAKE_CYCLES {
        let status = s
            .brake(input, &mut out)
            .map_err(|e| format!("brake cycle {k} failed: {e} from {input:?}"))?;
        stats.brake_cycles += 1;
        check_output(&out, &prev_acc, dt, l, false).map_err(|e| format!("brake cycle {k}: {e}"))?;
        fd.push(&out.new_position, (&no_v, &inf), (&l.a.0, &l.a.1), &l.j)
            .map_err(|e| format!("brake cycle {k}: {e}"))?;
        prev_acc = out.new_acceleration;
        out.pass_to_input(input);
        if status == SmoothingStatus::Finished {
            if out
                .new_velocity
                .iter()
                .chain(&out.new_acceleration)
                .any(|x| x.abs() > 1e-9)
            {
                return Err(format!("brake finished while moving: {out:?}"));
            }
            return Ok(());
        }
    }
    Err(format!("no stop within {MAX_BRAKE_CYCLES} cycles"))
}

/// Anything at all, finite or not, through update and brake: never a
/// crash, an error leaves the output untouched, and a success is finite.
pub fn check_shim_raw<const N: usize>(u: &mut Units) -> Result<(), String>
where
    Dofs<N>: SupportedDofs,
{
    let dt = [0.0005, 0.001, 0.004][u.pick(3)];
    let mut s = Smoother::<N>::new(dt).map_err(|e| e.to_string())?;
    let arr = |u: &mut Units| -> [f64; N] { std::array::from_fn(|_| u.raw_f64()) };
    let mut input = SmoothingInput::<N> {
        current_position: arr(u),
        current_velocity: arr(u),
        current_acceleration: arr(u),
        target_position: arr(u),
        target_velocity: arr(u),
        target_acceleration: arr(u),
        max_velocity: arr(u),
        max_acceleration: arr(u),
        max_jerk: arr(u),
        min_velocity: None,
        min_acceleration: None,
    };
    if u.chance(0.3) {
        input.min_velocity = Some(arr(u));
        input.min_acceleration = Some(arr(u));
    }
    let sentinel = SmoothingOutput::<N> {
        new_position: [1234.5; N],
        ..SmoothingOutput::default()
    };
    for (what, brake) in [("update", false), ("brake", true)] {
        // A few cycles, fed back, as the servo loop would.
        let mut cur = input;
        for cycle in 0..4 {
            let mut out = sentinel;
            let r = if brake {
                s.brake(&cur, &mut out)
            } else {
                s.update(&cur, &mut out)
            };
            match r {
                Ok(_) => {
                    let mut all = out
                        .new_position
                        .iter()
                        .chain(&out.new_velocity)
                        .chain(&out.new_acceleration);
                    if !all.all(|x| x.is_finite()) {
                        return Err(format!(
                            "{what} cycle {cycle}: Ok with non-finite output {out:?} from {cur:?}"
                        ));
                    }
                    out.pass_to_input(&mut cur);
                }
                Err(e) => {
                    if out != sentinel {
                        return Err(format!("{what}: {e}, but the output was written"));
                    }
                    if matches!(
                        e,
                        SmoothingError::UnknownCode(_) | SmoothingError::Exception
                    ) {
                        return Err(format!("{what}: unexpected {e} from {cur:?}"));
                    }
                    break;
                }
            }
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------
// The servo loop's path: JointSmoother (clamp, ruckig, stopping guard,
// fallback brake, final clamp).

#[derive(Debug, Default, Clone, Copy)]
pub struct SmootherStats {
    pub cycles: u64,
    pub rejected_targets: u64,
    /// ruckig failures absorbed by a brake cycle (`CommandReport::fallback`).
    pub fallbacks: u64,
    /// Failures that persisted and were reported as `Err(Smoothing)`.
    pub reported_errors: u64,
    pub guard_brakes: u64,
    pub resyncs: u64,
}

/// Random hardware limits: ranges of 0.05..4 rad, velocities 0.05..5,
/// accelerations 0.5..50, jerks 5..20000; a scale of 0.05..1 and a cycle
/// of 0.5..5 ms.
fn random_limits(u: &mut Units, n: usize) -> (JointLimits, f64, f64) {
    let mut l = JointLimits {
        n_joints: n,
        q_min: [0.0; MAX_DOF],
        q_max: [0.0; MAX_DOF],
        dq_max: [0.0; MAX_DOF],
        ddq_max: [0.0; MAX_DOF],
        dddq_max: [0.0; MAX_DOF],
    };
    for i in 0..n {
        l.q_min[i] = u.range(-3.0, 0.5);
        l.q_max[i] = l.q_min[i] + u.log_range(0.05, 4.0);
        l.dq_max[i] = u.log_range(0.05, 5.0);
        l.ddq_max[i] = u.log_range(0.5, 50.0);
        l.dddq_max[i] = u.log_range(5.0, 20_000.0);
    }
    let scale = u.range(0.05, 1.0);
    let dt = u.log_range(0.0005, 0.005);
    (l, scale, dt)
}

/// Positions as fractions of each joint's range (outside 0..1 is beyond
/// the limits).
fn positions(u: &mut Units, l: &JointLimits, lo: f64, hi: f64) -> [f64; MAX_DOF] {
    let mut q = [0.0; MAX_DOF];
    for i in 0..l.n_joints {
        let f = match u.pick(10) {
            0 => 0.0,
            1 => 1.0,
            _ => u.range(lo, hi),
        };
        q[i] = l.q_min[i] + f * (l.q_max[i] - l.q_min[i]);
    }
    q
}

struct Rig {
    s: JointSmoother,
    hw: JointLimits,
    fd: FiniteDifferences,
    v: ([f64; MAX_DOF], [f64; MAX_DOF]),
    a: ([f64; MAX_DOF], [f64; MAX_DOF]),
    j: [f64; MAX_DOF],
    stats: SmootherStats,
}

impl Rig {
    /// Checks one published command the way the arm would, plus the
    /// commanded state's own bounds.
    fn check(&mut self, q: &[f64; MAX_DOF], dq: &[f64; MAX_DOF], what: &str) -> Result<(), String> {
        let n = self.hw.n_joints;
        self.stats.cycles += 1;
        let c = self.stats.cycles;
        for i in 0..MAX_DOF {
            if i >= n {
                if q[i] != 0.0 || dq[i] != 0.0 {
                    return Err(format!("{what} cycle {c}: entry {i} past n_joints is set"));
                }
                continue;
            }
            if !(q[i].is_finite() && dq[i].is_finite()) {
                return Err(format!(
                    "{what} cycle {c}: joint {i} non-finite: {q:?} {dq:?}"
                ));
            }
            if q[i] < self.hw.q_min[i] || q[i] > self.hw.q_max[i] {
                return Err(format!(
                    "{what} cycle {c}: joint {i} at {} outside {}..={}",
                    q[i], self.hw.q_min[i], self.hw.q_max[i]
                ));
            }
            if dq[i].abs() > self.hw.dq_max[i] {
                return Err(format!(
                    "{what} cycle {c}: joint {i} velocity feed-forward {} beyond {}",
                    dq[i], self.hw.dq_max[i]
                ));
            }
        }
        self.fd
            .push(q, (&self.v.0, &self.v.1), (&self.a.0, &self.a.1), &self.j)
            .map_err(|e| format!("{what} cycle {c}: {e}"))
    }

    fn track(&mut self, target: &[f64; MAX_DOF]) -> Result<(), String> {
        let (mut q, mut dq) = ([0.0; MAX_DOF], [0.0; MAX_DOF]);
        match self.s.track(target, &mut q, &mut dq) {
            Ok(r) => {
                if r.clamp.any() {
                    return Err(format!("the final clamp fired: {r:?}"));
                }
                self.stats.fallbacks += u64::from(r.fallback != 0);
                self.check(&q, &dq, "track")
            }
            Err(TrackError::NonFiniteTarget(j)) => {
                if target[j].is_finite() {
                    return Err(format!("NonFiniteTarget({j}) for finite {target:?}"));
                }
                self.stats.rejected_targets += 1;
                // The outputs hold a braking command, published as is.
                self.check(&q, &dq, "rejected target")
            }
            Err(TrackError::Smoothing(e)) => {
                // Reported to the supervisor, which brakes from here on.
                self.stats.reported_errors += 1;
                if e.to_string().is_empty() {
                    return Err("an error without a message".into());
                }
                self.check(&q, &dq, "smoothing error")?;
                self.brake_to_rest()
            }
            Err(e) => Err(format!("track: {e}")),
        }
    }

    fn brake(&mut self) -> Result<SmoothingStatus, String> {
        let (mut q, mut dq) = ([0.0; MAX_DOF], [0.0; MAX_DOF]);
        let r = self
            .s
            .brake(&mut q, &mut dq)
            .map_err(|e| format!("brake failed: {e}"))?;
        if r.clamp.any() {
            return Err(format!("the final clamp fired while braking: {r:?}"));
        }
        self.check(&q, &dq, "brake")?;
        Ok(r.status)
    }

    fn brake_to_rest(&mut self) -> Result<(), String> {
        for _ in 0..MAX_BRAKE_CYCLES {
            if self.brake()? == SmoothingStatus::Finished {
                return if self.s.at_rest() {
                    Ok(())
                } else {
                    Err("brake finished but not at rest".into())
                };
            }
        }
        Err(format!("no stop within {MAX_BRAKE_CYCLES} cycles"))
    }
}

/// A random robot (`n` = 7 or 2 joints, random hardware limits, scale and
/// cycle), synchronised somewhere in its range, then up to 8 random
/// segments of at most `max_cycles` cycles in all: held targets (also far
/// outside the range), a new target every cycle, NaN/Inf targets, brakes
/// (cut short or to rest), and re-syncs at rest. Every published command
/// must pass the arm's check against the *scaled* limits (so strictly
/// inside the hardware ones), and the final clamp must never fire.
pub fn check_joint_smoother(
    u: &mut Units,
    n: usize,
    max_cycles: u64,
) -> Result<SmootherStats, String> {
    let (hw, scale, dt) = random_limits(u, n);
    let s = JointSmoother::new(&hw, scale, dt).map_err(|e| format!("new: {e}"))?;
    let k = scale * (PLANNING_HEADROOM + 1e-6);
    let mut rig = Rig {
        s,
        hw,
        fd: FiniteDifferences::new(n, dt),
        v: (hw.dq_max.map(|x| -k * x), hw.dq_max.map(|x| k * x)),
        a: (hw.ddq_max.map(|x| -k * x), hw.ddq_max.map(|x| k * x)),
        j: hw.dddq_max.map(|x| k * x),
        stats: SmootherStats::default(),
    };
    let start = positions(u, &hw, 0.0, 1.0);
    rig.s.sync_to(&start).map_err(|e| format!("sync_to: {e}"))?;
    let first = *rig.s.position();
    rig.fd
        .push(&first, (&rig.v.0, &rig.v.1), (&rig.a.0, &rig.a.1), &rig.j)?;
    let budget = max_cycles;
    for _ in 0..8 {
        if rig.stats.cycles >= budget {
            break;
        }
        let left = budget - rig.stats.cycles;
        let cycles = 1 + u.pick(left.min(800) as usize) as u64;
        match u.pick(6) {
            0 | 1 => {
                let target = positions(u, &hw, -0.5, 1.5);
                for _ in 0..cycles {
                    rig.track(&target)?;
                }
            }
            2 => {
                // A fresh target every cycle: ruckig replans each time.
                let (a, b) = (positions(u, &hw, -0.2, 1.2), positions(u, &hw, -0.2, 1.2));
                for c in 0..cycles {
                    let f = c as f64 / cycles as f64;
                    let mut t = [0.0; MAX_DOF];
                    for i in 0..n {
                        t[i] = a[i] + f * (b[i] - a[i]) + u.range(-0.01, 0.01);
                    }
                    rig.track(&t)?;
                }
            }
            3 => {
                let mut t = positions(u, &hw, 0.0, 1.0);
                t[u.pick(n)] = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][u.pick(3)];
                rig.track(&t)?;
            }
            4 => {
                if u.chance(0.5) {
                    rig.brake_to_rest()?;
                } else {
                    for _ in 0..cycles {
                        rig.brake()?;
                    }
                }
            }
            _ => {
                // The arm re-placed (a simulator reset): only at rest.
                rig.brake_to_rest()?;
                let at = positions(u, &hw, 0.0, 1.0);
                rig.s.sync_to(&at).map_err(|e| format!("sync_to: {e}"))?;
                rig.stats.resyncs += 1;
                rig.fd.restart();
                let p = *rig.s.position();
                rig.fd
                    .push(&p, (&rig.v.0, &rig.v.1), (&rig.a.0, &rig.a.1), &rig.j)?;
            }
        }
    }
    rig.brake_to_rest()?;
    let c = rig.s.counters();
    rig.stats.guard_brakes = c.guard_brakes;
    if rig.s.limiter().clamp_events() != 0 {
        return Err(format!("{} clamp events", rig.s.limiter().clamp_events()));
    }
    Ok(rig.stats)
}
