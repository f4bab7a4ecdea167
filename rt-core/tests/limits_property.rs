//! Property tests of the command limits (`ndap_rt::limits`).
//!
//! The main test drives [`JointSmoother`] with random and adversarial
//! targets for well over 100 000 cycles per profile and limit scale, and
//! checks every outgoing command the way the arm does: finite differences
//! of consecutive commanded positions over `dt` (a copy of
//! `ArmEmulator::check` in `sim-harness/src/arm.rs`, which rt-core cannot
//! depend on). The commands must stay *strictly* within the hardware limits
//! (the simulator would forgive 2 %; a strict arm would not), within the
//! scaled limits up to floating-point noise, and the final clamp must never
//! fire. Run with `--nocapture` to see the worst ratios.
//!
//! Scenarios, chosen at random in segments: targets held anywhere in and far
//! outside the range, a new random target every cycle, NaN/Inf targets
//! (rejected, then a brake), bang-bang sign flips at full speed, brake
//! requests mid-motion (sometimes cut short), sinusoids up to 25 Hz, chatter
//! around the current position, and re-syncs at rest (a teleport, also into
//! the margin zone and onto the hardware limit itself).

#![allow(
    clippy::needless_range_loop,
    reason = "joint loops index several parallel per-joint arrays"
)]

use ndap_rt::alloc_count::{CountingAllocator, thread_allocations};
use ndap_rt::kinematics::{JointLimits, MAX_DOF};
use ndap_rt::limits::{
    ClampReport, CommandLimiter, JointSmoother, PLANNING_HEADROOM, POSITION_TOLERANCE, TrackError,
};
use ndap_rt::smoothing::SmoothingStatus;
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

const DT: f64 = 1e-3;
const SEED: u64 = 0x11_3175_CAFE;

/// `NDAP_LIMITS_CYCLES` / `NDAP_LIMITS_SEED` override the run length and
/// seed, for longer soak runs (`cargo test --release ... -- --nocapture`).
fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}
/// Cycles per (profile, scale) run.
const CYCLES: u64 = 120_000;

/// The arm's finite-difference check (`ArmEmulator::check`), with
/// consecutive commands (gap 1). Tracks the worst |derivative| / limit.
struct ArmCheck {
    hw: JointLimits,
    scale: f64,
    cmd_q: [f64; MAX_DOF],
    cmd_v: [f64; MAX_DOF],
    cmd_a: [f64; MAX_DOF],
    history: u8,
    /// Worst ratios to the hardware limit: velocity, acceleration, jerk.
    worst_hw: [f64; 3],
    /// Worst ratios to the scaled limit.
    worst_scaled: [f64; 3],
    /// Worst ratio of the velocity feed-forward to the hardware limit.
    worst_ff: f64,
}

impl ArmCheck {
    fn new(hw: JointLimits, scale: f64) -> Self {
        Self {
            hw,
            scale,
            cmd_q: [0.0; MAX_DOF],
            cmd_v: [0.0; MAX_DOF],
            cmd_a: [0.0; MAX_DOF],
            history: 0,
            worst_hw: [0.0; 3],
            worst_scaled: [0.0; 3],
            worst_ff: 0.0,
        }
    }

    /// `ArmEmulator::teleport` + `recover`: checking restarts from `q`.
    fn teleport(&mut self, q: &[f64; MAX_DOF]) {
        self.cmd_q = *q;
        self.cmd_v = [0.0; MAX_DOF];
        self.cmd_a = [0.0; MAX_DOF];
        self.history = 0;
    }

    fn record(&mut self, kind: usize, i: usize, value: f64, limit: f64) -> f64 {
        let r = value.abs() / limit;
        self.worst_hw[kind] = self.worst_hw[kind].max(r);
        self.worst_scaled[kind] = self.worst_scaled[kind].max(r / self.scale);
        let _ = i;
        r
    }

    /// Checks one command; returns a description of the first violation of
    /// the *hardware* limits (no tolerance).
    fn check(&mut self, q: &[f64; MAX_DOF], dq: &[f64; MAX_DOF]) -> Result<(), String> {
        let l = self.hw;
        let mut v = [0.0; MAX_DOF];
        let mut a = [0.0; MAX_DOF];
        for i in 0..l.n_joints {
            if !(q[i].is_finite() && dq[i].is_finite()) {
                return Err(format!("joint {i}: non-finite command {} {}", q[i], dq[i]));
            }
            if q[i] < l.q_min[i] || q[i] > l.q_max[i] {
                return Err(format!("joint {i}: position {} outside limits", q[i]));
            }
            self.worst_ff = self.worst_ff.max(dq[i].abs() / l.dq_max[i]);
            if dq[i].abs() > l.dq_max[i] {
                return Err(format!("joint {i}: velocity feed-forward {}", dq[i]));
            }
            v[i] = (q[i] - self.cmd_q[i]) / DT;
            if self.record(0, i, v[i], l.dq_max[i]) > 1.0 {
                return Err(format!("joint {i}: velocity {} > {}", v[i], l.dq_max[i]));
            }
            if self.history >= 1 {
                a[i] = (v[i] - self.cmd_v[i]) / DT;
                if self.record(1, i, a[i], l.ddq_max[i]) > 1.0 {
                    return Err(format!(
                        "joint {i}: acceleration {} > {}",
                        a[i], l.ddq_max[i]
                    ));
                }
                if self.history >= 2 {
                    let j = (a[i] - self.cmd_a[i]) / DT;
                    if self.record(2, i, j, l.dddq_max[i]) > 1.0 {
                        return Err(format!("joint {i}: jerk {j} > {}", l.dddq_max[i]));
                    }
                }
            }
        }
        self.history = (self.history + 1).min(2);
        self.cmd_q = *q;
        self.cmd_v = v;
        self.cmd_a = a;
        Ok(())
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Segment {
    /// One target anywhere in (and 30 % beyond) the range, held.
    Hold,
    /// Targets far outside the limits.
    FarOutside,
    /// A new random target every cycle.
    EveryCycle,
    /// NaN/Inf targets, then braking.
    NonFinite,
    /// Full-range target flips, each as soon as the speed peaks.
    SignFlips,
    /// A brake request mid-motion, possibly cut short.
    Brake,
    /// A sinusoidal target.
    Sine,
    /// Tiny random steps around the commanded position.
    Chatter,
    /// Brake to rest, then re-sync (teleport) somewhere in the hardware box.
    Resync,
}

const SEGMENTS: [Segment; 9] = [
    Segment::Hold,
    Segment::FarOutside,
    Segment::EveryCycle,
    Segment::NonFinite,
    Segment::SignFlips,
    Segment::Brake,
    Segment::Sine,
    Segment::Chatter,
    Segment::Resync,
];

struct Run {
    hw: JointLimits,
    smoother: JointSmoother,
    arm: ArmCheck,
    rng: ChaCha8Rng,
    cycles: u64,
    rejected_nan: u64,
    brakes_finished: u64,
    target_clamped_cycles: u64,
    /// Cycles with a joint outside the margin box by more than
    /// `POSITION_TOLERANCE` (only allowed after a re-sync there).
    outside_box: u64,
    /// Per joint: how far outside the box it may be (its re-synced excess,
    /// shrinking as it moves in; it may never move further out).
    allowed_out: [f64; MAX_DOF],
    /// Worst excess over the allowance, rad or m.
    worst_excess: f64,
    resyncs: u64,
    /// Cycles in which ruckig failed and the smoother braked instead.
    fallbacks: u64,
    /// Per segment kind: cycles run.
    per_segment: [u64; 9],
    /// The segment being run (for failure messages).
    current: Segment,
}

impl Run {
    fn new(hw: JointLimits, scale: f64, seed: u64) -> Self {
        let mut smoother = JointSmoother::new(&hw, scale, DT).unwrap();
        let mut q0 = [0.0; MAX_DOF];
        for i in 0..hw.n_joints {
            q0[i] = 0.5 * (hw.q_min[i] + hw.q_max[i]);
        }
        smoother.sync_to(&q0).unwrap();
        let mut arm = ArmCheck::new(hw, scale);
        arm.teleport(&q0);
        Self {
            hw,
            smoother,
            arm,
            rng: ChaCha8Rng::seed_from_u64(seed),
            cycles: 0,
            rejected_nan: 0,
            brakes_finished: 0,
            target_clamped_cycles: 0,
            outside_box: 0,
            allowed_out: [0.0; MAX_DOF],
            worst_excess: 0.0,
            resyncs: 0,
            fallbacks: 0,
            per_segment: [0; 9],
            current: Segment::Hold,
        }
    }

    fn n(&self) -> usize {
        self.hw.n_joints
    }

    fn range(&self, i: usize) -> f64 {
        self.hw.q_max[i] - self.hw.q_min[i]
    }

    fn uniform_target(&mut self, beyond: f64) -> [f64; MAX_DOF] {
        let mut t = [0.0; MAX_DOF];
        for i in 0..self.n() {
            let r = self.range(i);
            t[i] = self
                .rng
                .random_range(self.hw.q_min[i] - beyond * r..=self.hw.q_max[i] + beyond * r);
        }
        t
    }

    fn publish_check(&mut self, q: &[f64; MAX_DOF], dq: &[f64; MAX_DOF], clamp: ClampReport) {
        self.cycles += 1;
        assert!(
            !clamp.any(),
            "cycle {} ({:?}): the final clamp fired: {clamp:?}\n  command {:?}\n  state v {:?} a {:?}",
            self.cycles,
            self.current,
            &q[..self.n()],
            &self.smoother.velocity()[..self.n()],
            &self.smoother.acceleration()[..self.n()]
        );
        if let Err(e) = self.arm.check(q, dq) {
            panic!(
                "cycle {} ({:?}): {e}\n  command {:?}\n  state v {:?} a {:?}",
                self.cycles,
                self.current,
                &q[..self.n()],
                &self.smoother.velocity()[..self.n()],
                &self.smoother.acceleration()[..self.n()]
            );
        }
        let lim = self.smoother.limiter();
        let mut outside = false;
        for i in 0..self.n() {
            let excess = |x: f64| (lim.q_lo()[i] - x).max(x - lim.q_hi()[i]).max(0.0);
            // The limiter's allowance beyond the box never grows between
            // re-syncs, and starts at the re-synced excess.
            let allow = (lim.q_lo()[i] - lim.allow_lo()[i])
                .max(lim.allow_hi()[i] - lim.q_hi()[i])
                .max(0.0);
            assert!(
                allow <= self.allowed_out[i],
                "cycle {}: joint {i}: allowance grew from {} to {allow}",
                self.cycles,
                self.allowed_out[i]
            );
            self.allowed_out[i] = allow;
            let e = excess(q[i]);
            let over = e - allow;
            self.worst_excess = self.worst_excess.max(over);
            assert!(
                over <= POSITION_TOLERANCE,
                "cycle {} ({:?}): joint {i} at {} is {e} outside the position box",
                self.cycles,
                self.current,
                q[i]
            );
            outside |= e > POSITION_TOLERANCE;
        }
        if outside {
            self.outside_box += 1;
        }
        for i in self.n()..MAX_DOF {
            assert_eq!((q[i], dq[i]), (0.0, 0.0));
        }
    }

    fn track(&mut self, target: &[f64; MAX_DOF]) -> Result<SmoothingStatus, TrackError> {
        let (mut q, mut dq) = ([0.0; MAX_DOF], [0.0; MAX_DOF]);
        match self.smoother.track(target, &mut q, &mut dq) {
            Ok(r) => {
                if r.fallback != 0 {
                    self.fallbacks += 1;
                }
                if r.target_clamped != 0 {
                    self.target_clamped_cycles += 1;
                }
                self.publish_check(&q, &dq, r.clamp);
                Ok(r.status)
            }
            Err(e @ TrackError::NonFiniteTarget(_)) => {
                // Rejected; the outputs hold a braking command.
                self.rejected_nan += 1;
                self.publish_check(&q, &dq, ClampReport::default());
                Err(e)
            }
            Err(e) => panic!("cycle {}: unexpected {e}", self.cycles),
        }
    }

    fn brake(&mut self) -> SmoothingStatus {
        let (mut q, mut dq) = ([0.0; MAX_DOF], [0.0; MAX_DOF]);
        let r = self
            .smoother
            .brake(&mut q, &mut dq)
            .unwrap_or_else(|e| panic!("cycle {}: brake failed: {e}", self.cycles));
        self.publish_check(&q, &dq, r.clamp);
        if r.status == SmoothingStatus::Finished {
            self.brakes_finished += 1;
        }
        r.status
    }

    fn brake_to_rest(&mut self) {
        let mut n = 0;
        while self.brake() != SmoothingStatus::Finished {
            n += 1;
            assert!(n < 20_000, "brake does not finish");
        }
        assert!(self.smoother.at_rest());
    }

    fn segment(&mut self, kind: Segment) {
        let start = self.cycles;
        let n = self.n();
        self.current = kind;
        match kind {
            Segment::Hold => {
                let t = self.uniform_target(0.3);
                let len = self.rng.random_range(1..3000);
                for _ in 0..len {
                    if self.track(&t).unwrap() == SmoothingStatus::Finished
                        && self.rng.random_bool(0.01)
                    {
                        break;
                    }
                }
            }
            Segment::FarOutside => {
                let mut t = [0.0; MAX_DOF];
                for v in t.iter_mut().take(n) {
                    let big: f64 = self.rng.random_range(1.0..1e6);
                    *v = if self.rng.random_bool(0.5) { big } else { -big };
                }
                let len = self.rng.random_range(100..2500);
                for _ in 0..len {
                    self.track(&t).unwrap();
                }
            }
            Segment::EveryCycle => {
                let len = self.rng.random_range(10..800);
                for _ in 0..len {
                    let t = self.uniform_target(0.1);
                    self.track(&t).unwrap();
                }
            }
            Segment::NonFinite => {
                let len = self.rng.random_range(1..20);
                for _ in 0..len {
                    let mut t = self.uniform_target(0.0);
                    let j = self.rng.random_range(0..n);
                    t[j] =
                        [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][self.rng.random_range(0..3)];
                    assert_eq!(self.track(&t), Err(TrackError::NonFiniteTarget(j)));
                }
                // What the supervisor does next: brake (sometimes until a
                // reset brings the target back sooner).
                let len = self.rng.random_range(1..2000);
                for _ in 0..len {
                    if self.brake() == SmoothingStatus::Finished {
                        break;
                    }
                }
            }
            Segment::SignFlips => {
                let flips = self.rng.random_range(2..12);
                let mut up = self.rng.random_bool(0.5);
                for _ in 0..flips {
                    let mut t = [0.0; MAX_DOF];
                    for (i, v) in t.iter_mut().enumerate().take(n) {
                        // Per joint, sometimes the other way round.
                        let dir = up ^ (i % 3 == 1);
                        *v = if dir {
                            self.hw.q_max[i]
                        } else {
                            self.hw.q_min[i]
                        };
                    }
                    // Flip when the fastest joint is at (or past) its
                    // velocity peak, or at a random moment.
                    let random_flip = self.rng.random_range(1..1500);
                    let mut prev_speed = 0.0;
                    for k in 0..5000 {
                        if self.track(&t).unwrap() == SmoothingStatus::Finished {
                            break;
                        }
                        let speed = (0..n)
                            .map(|i| self.smoother.velocity()[i].abs() / self.hw.dq_max[i])
                            .fold(0.0, f64::max);
                        if (k > 5 && speed < prev_speed) || k == random_flip {
                            break;
                        }
                        prev_speed = speed;
                    }
                    up = !up;
                }
            }
            Segment::Brake => {
                let len = self.rng.random_range(1..400);
                for _ in 0..len {
                    if self.brake() == SmoothingStatus::Finished {
                        break;
                    }
                }
            }
            Segment::Sine => {
                let f = self.rng.random_range(0.1..25.0);
                let mut centre = [0.0; MAX_DOF];
                let mut amp = [0.0; MAX_DOF];
                for i in 0..n {
                    let r = self.range(i);
                    centre[i] = self.rng.random_range(self.hw.q_min[i]..self.hw.q_max[i]);
                    amp[i] = self.rng.random_range(0.0..0.6) * r;
                }
                let len = self.rng.random_range(200..3000);
                for k in 0..len {
                    let ph = 2.0 * std::f64::consts::PI * f * k as f64 * DT;
                    let mut t = [0.0; MAX_DOF];
                    for i in 0..n {
                        t[i] = centre[i] + amp[i] * (ph + i as f64).sin();
                    }
                    self.track(&t).unwrap();
                }
            }
            Segment::Chatter => {
                let len = self.rng.random_range(50..1500);
                let size = 10f64.powf(self.rng.random_range(-9.0..-2.0));
                for _ in 0..len {
                    let mut t = *self.smoother.position();
                    for v in t.iter_mut().take(n) {
                        *v += self.rng.random_range(-size..size);
                    }
                    self.track(&t).unwrap();
                }
            }
            Segment::Resync => {
                self.brake_to_rest();
                let mut q = [0.0; MAX_DOF];
                let margin = self.smoother.limiter().margin();
                for (i, v) in q.iter_mut().enumerate().take(n) {
                    *v = match self.rng.random_range(0..4) {
                        // In the margin zone (or exactly on the limit).
                        0 => self.hw.q_max[i] - self.rng.random_range(0.0..=margin),
                        1 => self.hw.q_min[i] + self.rng.random_range(0.0..=margin),
                        _ => self.rng.random_range(self.hw.q_min[i]..=self.hw.q_max[i]),
                    };
                }
                self.smoother.sync_to(&q).unwrap();
                self.arm.teleport(&q);
                let lim = self.smoother.limiter();
                for i in 0..n {
                    self.allowed_out[i] = (lim.q_lo()[i] - q[i]).max(q[i] - lim.q_hi()[i]).max(0.0);
                }
                self.resyncs += 1;
                // A target near the synced position first, sometimes
                // further out (it is clamped into the box).
                let mut t = q;
                for v in t.iter_mut().take(n) {
                    *v += self.rng.random_range(-0.05..0.05);
                }
                let len = self.rng.random_range(1..500);
                for _ in 0..len {
                    self.track(&t).unwrap();
                }
            }
        }
        let idx = SEGMENTS.iter().position(|s| *s == kind).unwrap();
        self.per_segment[idx] += self.cycles - start;
    }

    fn run(&mut self, cycles: u64) {
        while self.cycles < cycles {
            let kind = SEGMENTS[self.rng.random_range(0..SEGMENTS.len())];
            self.segment(kind);
        }
    }
}

fn seed() -> u64 {
    env_u64("NDAP_LIMITS_SEED", SEED)
}

fn run_profile(name: &str, hw: JointLimits, scale: f64, seed: u64) -> Run {
    let mut run = Run::new(hw, scale, seed);
    run.run(env_u64("NDAP_LIMITS_CYCLES", CYCLES));
    let [v, a, j] = run.arm.worst_hw;
    let [vs, as_, js] = run.arm.worst_scaled;
    println!(
        "{name} limit_scale {scale}: {} cycles ({} resyncs, {} NaN/Inf targets rejected, \
         {} brakes finished, {} cycles with a clamped target, {} in the margin zone after a re-sync, worst excess over the box {:.1e}, \
         {} stopping-guard brakes, {} ruckig failures absorbed)\n  \
         worst |finite difference| / hardware limit: velocity {v:.9}, acceleration {a:.9}, jerk {j:.9}\n  \
         worst |finite difference| / scaled limit:   velocity {vs:.9}, acceleration {as_:.9}, jerk {js:.9}\n  \
         worst |velocity feed-forward| / hardware limit: {:.9}\n  cycles per segment {:?}",
        run.cycles,
        run.resyncs,
        run.rejected_nan,
        run.brakes_finished,
        run.target_clamped_cycles,
        run.outside_box,
        run.worst_excess,
        run.smoother.counters().guard_brakes,
        run.fallbacks,
        run.arm.worst_ff,
        SEGMENTS.iter().zip(run.per_segment).collect::<Vec<_>>(),
    );
    // Within the scaled limits, up to floating-point noise (the planning
    // limits sit PLANNING_HEADROOM below them).
    for (k, r) in run.arm.worst_scaled.iter().enumerate() {
        assert!(
            *r <= PLANNING_HEADROOM + 1e-6,
            "{name} {scale}: derivative {k} reaches {r} of the scaled limit"
        );
    }
    // The scenarios really push to the limits (otherwise this proves little).
    assert!(
        run.arm.worst_scaled[0] > 0.99 * PLANNING_HEADROOM,
        "{name}: never at full speed"
    );
    assert!(
        run.arm.worst_scaled[1] > 0.99 * PLANNING_HEADROOM,
        "{name}: never at full acceleration"
    );
    assert!(
        run.arm.worst_scaled[2] > 0.9 * PLANNING_HEADROOM,
        "{name}: never at full jerk"
    );
    assert!(run.rejected_nan > 0 && run.resyncs > 0 && run.brakes_finished > 0);
    assert_eq!(run.smoother.limiter().clamp_events(), 0);
    // ruckig's rare synchronisation failures are absorbed (never an Err,
    // which `Run::track` would have caught), and rare.
    assert!(
        run.fallbacks * 10_000 < run.cycles,
        "{} ruckig failures",
        run.fallbacks
    );
    run
}

#[test]
fn panda7_commands_pass_the_arm_check() {
    for (k, scale) in [1.0, 0.5, 0.05].into_iter().enumerate() {
        run_profile("panda7", JointLimits::PANDA7, scale, seed() + k as u64);
    }
}

#[test]
fn gantry2_commands_pass_the_arm_check() {
    for (k, scale) in [1.0, 0.5, 0.05].into_iter().enumerate() {
        run_profile(
            "gantry2",
            JointLimits::GANTRY2,
            scale,
            seed() + 10 + k as u64,
        );
    }
}

/// Zero allocations per `track`/`brake`/`sync_to` call, over ≥ 10 000
/// cycles of every scenario. (ruckig's C++ side bypasses Rust's allocator;
/// `tests/smoothing.rs` proves it allocation-free with a malloc probe.)
#[test]
fn track_and_brake_make_zero_allocations() {
    for (name, hw) in [
        ("panda7", JointLimits::PANDA7),
        ("gantry2", JointLimits::GANTRY2),
    ] {
        let mut run = Run::new(hw, 1.0, SEED + 99);
        // Warm up: the first segments may allocate in the test itself
        // (panic formatting is never reached; nothing else allocates).
        run.run(1000);
        let before = thread_allocations();
        let start = run.cycles;
        // Every scenario, round-robin, without the reporting code.
        let mut k = 0;
        while run.cycles - start < 20_000 {
            run.segment(SEGMENTS[k % SEGMENTS.len()]);
            k += 1;
        }
        let allocs = thread_allocations() - before;
        assert_eq!(
            allocs,
            0,
            "{name}: {allocs} allocations in {} cycles",
            run.cycles - start
        );
    }
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 2000,
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    /// `enforce` can only tighten: a command that is inside the box and
    /// within the velocity limit passes untouched; anything else comes out
    /// inside the hardware box, within the hardware velocity limit, never
    /// further out than before, and is reported.
    #[test]
    fn enforce_only_tightens(
        last in prop::array::uniform7(-1.0f64..1.0),
        q in prop::array::uniform7(prop_oneof![-1.2f64..1.2, Just(f64::NAN)]),
        dq in prop::array::uniform7(-5.0f64..5.0),
        gantry in any::<bool>(),
    ) {
        let hw = if gantry { JointLimits::GANTRY2 } else { JointLimits::PANDA7 };
        let n = hw.n_joints;
        let mut lim = CommandLimiter::new(&hw, 0.5, DT).unwrap();
        // Map [-1, 1] onto the hardware range, so `last` may lie in the margin zone.
        let map = |i: usize, x: f64| {
            0.5 * (hw.q_min[i] + hw.q_max[i]) + 0.5 * x * (hw.q_max[i] - hw.q_min[i])
        };
        let mut last_q = [0.0; MAX_DOF];
        let mut q_cmd = [0.0; MAX_DOF];
        let mut dq_cmd = [0.0; MAX_DOF];
        for i in 0..n {
            last_q[i] = map(i, last[i]);
            // Small steps most of the time, so that untouched commands occur.
            q_cmd[i] = last_q[i] + (q[i] - last[i]) * 1e-3;
            dq_cmd[i] = dq[i];
        }
        let (q_in, dq_in) = (q_cmd, dq_cmd);
        lim.reset(&last_q);
        let r = lim.enforce(&mut q_cmd, &mut dq_cmd);
        for i in 0..n {
            let bit = 1u8 << i;
            // The allowed box as `enforce` documents it: widened to a
            // re-synced `last` in the margin zone, plus POSITION_TOLERANCE,
            // never past the hardware limits.
            let inside = q_in[i]
                >= (lim.q_lo()[i].min(last_q[i]) - POSITION_TOLERANCE).max(hw.q_min[i])
                && q_in[i]
                    <= (lim.q_hi()[i].max(last_q[i]) + POSITION_TOLERANCE).min(hw.q_max[i]);
            let slow = (q_in[i] - last_q[i]).abs() <= hw.dq_max[i] * DT
                && dq_in[i].abs() <= hw.dq_max[i];
            if q_in[i].is_finite() && inside && slow {
                prop_assert_eq!(r.joints() & bit, 0);
                prop_assert_eq!((q_cmd[i], dq_cmd[i]), (q_in[i], dq_in[i]));
            } else {
                prop_assert!(r.joints() & bit != 0);
            }
            prop_assert!(q_cmd[i].is_finite() && dq_cmd[i].is_finite());
            prop_assert!(q_cmd[i] >= hw.q_min[i] && q_cmd[i] <= hw.q_max[i]);
            prop_assert!((q_cmd[i] - last_q[i]).abs() <= hw.dq_max[i] * DT * (1.0 + 1e-12));
            prop_assert!(dq_cmd[i].abs() <= hw.dq_max[i]);
            // Never further out of the box than the previous command, up
            // to the tolerance an untouched command may use.
            let out = |x: f64| (lim.q_lo()[i] - x).max(x - lim.q_hi()[i]).max(0.0);
            prop_assert!(out(q_cmd[i]) <= out(last_q[i]).max(out(q_in[i])) + 1e-15);
            if q_in[i].is_finite() {
                prop_assert!(
                    out(q_cmd[i]) <= out(last_q[i]) + POSITION_TOLERANCE + 1e-15
                        || out(q_cmd[i]) == 0.0
                );
            }
        }
        for i in n..MAX_DOF {
            prop_assert_eq!((q_cmd[i], dq_cmd[i]), (0.0, 0.0));
        }
    }
}
