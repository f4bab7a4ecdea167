//! `ndapctl check-driver`: judges a robot driver's state stream the way
//! ndapd would take it, before ndapd ever commands the robot.
//!
//! [`DriverCheck`] is fed every state the checker receives (with its arrival
//! time) and turns them into a [`Report`]: the rate and jitter of the
//! stream, and one [`Finding`] per kind of defect, named after the rule of
//! `docs/wire.md` it breaks. A *problem* is something ndapd rejects, faults
//! on, or silently ignores (so RUN would not move); a *warning* is legal but
//! suspicious. Not on the real-time path: it allocates freely.

use ndap_config::Config;
use ndap_rt::kinematics::{Kinematics, PUSHER_RADIUS_M};
use ndap_rt::profile::{hardware_limits, joint_bounds, kinematics_for};
// The table's side, m (docs/frames.md: the workspace is [0, 0.512]²).
use ndap_rt::task::pusht::TABLE_SIZE as TABLE_M;
use ndap_rt::wire::{
    ABI_VERSION, JointBounds, MAX_JOINTS, RobotState, WireError, status, validate_state,
};
use serde_json::{Value, json};

/// `ee_xy` may differ from the forward kinematics of `q` by this much (a
/// driver may compute it from its own model of the arm).
const FK_TOLERANCE_M: f64 = 0.002;
/// A stamp further than this from the checker's CLOCK_MONOTONIC is not
/// CLOCK_MONOTONIC in ns (another clock, or another unit).
const CLOCK_TOLERANCE_NS: u64 = 1_000_000_000;
/// The pusher may move at most this many times its hardware speed times the
/// stamp interval between two states of one episode; more is a teleport.
const TELEPORT_FACTOR: f64 = 2.0;
/// Teleports shorter than this are noise, whatever the interval.
const TELEPORT_MIN_M: f64 = 0.005;
/// An object moving further than this between two states is a reset.
const OBJECT_JUMP_M: f64 = 0.02;

/// How bad a finding is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Severity {
    Warning,
    Problem,
}

impl Severity {
    pub fn name(self) -> &'static str {
        match self {
            Severity::Warning => "warning",
            Severity::Problem => "problem",
        }
    }
}

/// One kind of defect, how often it was seen, and its first instance.
#[derive(Debug, Clone, PartialEq)]
pub struct Finding {
    /// Stable name (tests and scripts match on it).
    pub check: &'static str,
    pub severity: Severity,
    /// States (or events) that showed it.
    pub count: u64,
    /// The first instance, in words: field, value, what would be valid.
    pub example: String,
    /// What ndapd does about it, and what the driver should do.
    pub consequence: &'static str,
}

/// What the checker needs to know about the robot ndapd would run.
#[derive(Debug, Clone)]
pub struct CheckSettings {
    pub profile_name: &'static str,
    pub bounds: JointBounds,
    pub rate_hz: u32,
    pub stale_cycles: u32,
    /// Hardware speed of the pusher, m/s (teleport threshold).
    pub pusher_speed_m_s: f64,
}

impl CheckSettings {
    pub fn from_config(config: &Config) -> Self {
        let limits = hardware_limits(config.robot.profile);
        let bounds = joint_bounds(limits, config.safety.state_velocity_tolerance);
        // A generous bound on the pusher's speed: every joint at its limit
        // times the arm's reach (1 m) for revolute arms, the axis speed for
        // the gantry.
        let pusher_speed_m_s = limits.dq_max[..limits.n_joints]
            .iter()
            .map(|v| v.abs())
            .sum::<f64>()
            .max(0.1);
        Self {
            profile_name: config.robot.profile.name(),
            bounds,
            rate_hz: config.servo_loop.rate_hz,
            stale_cycles: config.safety.stale_cycles,
            pusher_speed_m_s,
        }
    }

    /// Longest gap between fresh states ndapd tolerates before FAULT, ns.
    pub fn stale_window_ns(&self) -> u64 {
        u64::from(self.stale_cycles) * 1_000_000_000 / u64::from(self.rate_hz.max(1))
    }
}

/// The previous fresh state, for the checks that compare two.
#[derive(Debug, Clone, Copy)]
struct Previous {
    seq: u64,
    stamp_ns: u64,
    episode: u32,
    ee_xy: [f64; 2],
    object: Option<[f64; 3]>,
}

/// Accumulates states; [`DriverCheck::report`] judges them.
pub struct DriverCheck {
    settings: CheckSettings,
    kin: Kinematics,
    findings: Vec<Finding>,
    states: u64,
    fresh: u64,
    object_valid_states: u64,
    episode_changes: u64,
    source_changes: u64,
    /// `seq` and `stamp_ns` of the first fresh state since the publisher
    /// last changed (for the driver's rate).
    first_fresh: Option<(u64, u64)>,
    previous: Option<Previous>,
    /// Stamp intervals between consecutive fresh states, ns.
    intervals_ns: Vec<u64>,
    /// Arrival minus stamp, ns (how late states reach a subscriber).
    delays_ns: Vec<u64>,
    seq_repeats: u64,
}

impl DriverCheck {
    pub fn new(settings: CheckSettings, config: &Config) -> Self {
        Self {
            kin: kinematics_for(&config.robot),
            settings,
            findings: Vec::new(),
            states: 0,
            fresh: 0,
            object_valid_states: 0,
            episode_changes: 0,
            source_changes: 0,
            first_fresh: None,
            previous: None,
            intervals_ns: Vec::new(),
            delays_ns: Vec::new(),
            seq_repeats: 0,
        }
    }

    fn note(
        &mut self,
        check: &'static str,
        severity: Severity,
        example: impl FnOnce() -> String,
        consequence: &'static str,
    ) {
        if let Some(f) = self.findings.iter_mut().find(|f| f.check == check) {
            f.count += 1;
            return;
        }
        self.findings.push(Finding {
            check,
            severity,
            count: 1,
            example: example(),
            consequence,
        });
    }

    /// One received state. `arrival_ns`: the checker's CLOCK_MONOTONIC when
    /// it took the sample; `new_source`: another publisher than the last.
    pub fn observe(&mut self, arrival_ns: u64, s: &RobotState, new_source: bool) {
        self.states += 1;
        if new_source {
            self.source_changes += 1;
            self.previous = None;
            self.first_fresh = None;
            self.note(
                "publisher_changed",
                Severity::Warning,
                || format!("a new publisher appeared at seq {}", s.seq),
                "ndapd restarts its sequence check; a driver restart mid-run brakes RUN",
            );
        }
        if let Err(e) = validate_state(s, &self.settings.bounds) {
            let (check, consequence) = match e {
                WireError::AbiVersion { .. } => (
                    "abi_version",
                    "ndapd rejects the state; every message must carry abi_version 1",
                ),
                WireError::JointCount { .. } => (
                    "n_joints",
                    "ndapd rejects the state; n_joints must be the configured robot's",
                ),
                WireError::NonFinite { .. } => (
                    "not_finite",
                    "ndapd rejects the state; every used float must be finite",
                ),
                WireError::OutOfRange { .. } => (
                    "out_of_range",
                    "ndapd rejects the state; joints must be inside the limits (docs/frames.md)",
                ),
                WireError::SequenceRegressed { .. } => ("seq_regressed", ""),
            };
            let example = match e {
                WireError::NonFinite { field, index } => {
                    let value = field_value(s, field, index);
                    format!(
                        "seq {}: {field}[{index}] = {value}; it must be finite",
                        s.seq
                    )
                }
                other => format!("seq {}: {other}", s.seq),
            };
            self.note(check, Severity::Problem, || example, consequence);
            // ndapd never looks further into a rejected state.
            return;
        }
        if s.reserved != 0 {
            self.note(
                "reserved_not_zero",
                Severity::Warning,
                || format!("seq {}: reserved = {}; it must be 0", s.seq, s.reserved),
                "ignored today; a later ABI may give the bytes a meaning",
            );
        }
        self.check_clock(arrival_ns, s);
        self.check_frames(s);
        self.check_robot_flags(s);
        if s.object_valid != 0 {
            self.object_valid_states += 1;
        }
        let Some(prev) = self.previous else {
            self.fresh += 1;
            self.first_fresh = Some((s.seq, s.stamp_ns));
            self.previous = Some(previous_of(s));
            return;
        };
        if s.seq < prev.seq {
            let example = format!("seq {} after seq {}", s.seq, prev.seq);
            self.note(
                "seq_regressed",
                Severity::Problem,
                || example,
                "ndapd rejects every state until seq passes the highest one seen",
            );
            return;
        }
        if s.seq == prev.seq {
            self.seq_repeats += 1;
            return;
        }
        self.fresh += 1;
        if s.seq > prev.seq + 1 {
            let example = format!("seq {} after seq {}", s.seq, prev.seq);
            self.note(
                "seq_gap",
                Severity::Warning,
                || example,
                "accepted, but seq should rise by one per state (states were lost, or this checker was descheduled)",
            );
        }
        if s.stamp_ns < prev.stamp_ns {
            let example = format!(
                "seq {}: stamp_ns {} is before the previous state's {}",
                s.seq, s.stamp_ns, prev.stamp_ns
            );
            self.note(
                "stamp_regressed",
                Severity::Problem,
                || example,
                "stamp_ns must be CLOCK_MONOTONIC at publication and never go back; ndapd's latency figures use it",
            );
        } else {
            self.intervals_ns.push(s.stamp_ns - prev.stamp_ns);
        }
        self.check_continuity(s, &prev);
        self.previous = Some(previous_of(s));
    }

    fn check_clock(&mut self, arrival_ns: u64, s: &RobotState) {
        let delay = arrival_ns as i128 - s.stamp_ns as i128;
        if delay.unsigned_abs() > u128::from(CLOCK_TOLERANCE_NS) {
            let example = format!(
                "seq {}: stamp_ns {} is {:.3} s from this machine's CLOCK_MONOTONIC ({arrival_ns})",
                s.seq,
                s.stamp_ns,
                delay as f64 / 1e9
            );
            self.note(
                "stamp_not_monotonic_clock",
                Severity::Problem,
                || example,
                "stamp_ns must be CLOCK_MONOTONIC in ns at publication (not CLOCK_REALTIME, not µs)",
            );
        } else if delay >= 0 {
            self.delays_ns.push(delay as u64);
        }
    }

    fn check_frames(&mut self, s: &RobotState) {
        let n = self.settings.bounds.n_joints.min(MAX_JOINTS);
        let mut q = [0.0; MAX_JOINTS];
        q[..n].copy_from_slice(&s.q[..n]);
        let fk = self.kin.ee_xy_table(&q);
        let off = (fk[0] - s.ee_xy[0]).hypot(fk[1] - s.ee_xy[1]);
        if off > FK_TOLERANCE_M {
            let example = format!(
                "seq {}: ee_xy = ({:.4}, {:.4}) m, the forward kinematics of q give ({:.4}, {:.4}) m",
                s.seq, s.ee_xy[0], s.ee_xy[1], fk[0], fk[1]
            );
            self.note(
                "ee_xy_not_fk",
                Severity::Problem,
                || example,
                "ee_xy must be the pusher centre in the table frame, in m (docs/frames.md); the planner observes it",
            );
        }
        let slack = PUSHER_RADIUS_M;
        if !s
            .ee_xy
            .iter()
            .all(|v| (-slack..=TABLE_M + slack).contains(v))
        {
            let example = format!(
                "seq {}: ee_xy = ({:.4}, {:.4}) m; the table is 0..{TABLE_M} m",
                s.seq, s.ee_xy[0], s.ee_xy[1]
            );
            self.note(
                "ee_outside_table",
                Severity::Problem,
                || example,
                "the pusher must be over the table (table frame, m; docs/frames.md)",
            );
        }
        if s.object_valid != 0 {
            let [x, y, _] = s.object_pose;
            if !((0.0..=TABLE_M).contains(&x) && (0.0..=TABLE_M).contains(&y)) {
                let example = format!(
                    "seq {}: object_pose = ({x:.4}, {y:.4}, {:.3}); x and y must be in 0..{TABLE_M} m",
                    s.seq, s.object_pose[2]
                );
                self.note(
                    "object_outside_table",
                    Severity::Problem,
                    || example,
                    "object_pose is the T's body origin in the table frame, in m and rad (docs/frames.md)",
                );
            }
        }
        if s.has(status::HAS_GRIPPER) && !(0.0..=0.08).contains(&s.gripper_width) {
            let example = format!(
                "seq {}: gripper_width = {} m; valid is 0..0.08",
                s.seq, s.gripper_width
            );
            self.note(
                "gripper_width_range",
                Severity::Warning,
                || example,
                "a gripper opening is 0..0.08 m",
            );
        }
    }

    fn check_robot_flags(&mut self, s: &RobotState) {
        // A communication stop is not checked: it is what an arm shows
        // before any controller commands it (ndapd treats it so too).
        if s.has(status::REFLEX_STOP) {
            let example = format!(
                "seq {}: status_flags {:#x} (reflex stop), fault_code {} ({})",
                s.seq,
                s.status_flags,
                s.fault_code,
                ndap_rt::wire::fault::name(s.fault_code)
            );
            self.note(
                "reflex_stop",
                Severity::Warning,
                || example,
                "ndapd goes to FAULT on a reflex stop; clear the robot's error, then `ndapctl reset`",
            );
        }
    }

    fn check_continuity(&mut self, s: &RobotState, prev: &Previous) {
        if s.episode != prev.episode {
            self.episode_changes += 1;
            return;
        }
        let dt = (s.stamp_ns.saturating_sub(prev.stamp_ns)) as f64 * 1e-9;
        let moved = (s.ee_xy[0] - prev.ee_xy[0]).hypot(s.ee_xy[1] - prev.ee_xy[1]);
        let reachable = (TELEPORT_FACTOR * self.settings.pusher_speed_m_s * dt).max(TELEPORT_MIN_M);
        if moved > reachable {
            let example = format!(
                "seq {}: ee_xy moved {:.1} mm in {:.2} ms within episode {}",
                s.seq,
                moved * 1e3,
                dt * 1e3,
                s.episode
            );
            self.note(
                "teleport_without_episode",
                Severity::Problem,
                || example,
                "a robot placed anew (a reset) must bump `episode`, or ndapd keeps its trajectory and the next command jumps",
            );
        }
        if let (Some(a), Some(b)) = (prev.object, (s.object_valid != 0).then_some(s.object_pose)) {
            let jump = (a[0] - b[0]).hypot(a[1] - b[1]);
            if jump > OBJECT_JUMP_M {
                let example = format!(
                    "seq {}: object_pose moved {:.1} mm in one state within episode {}",
                    s.seq,
                    jump * 1e3,
                    s.episode
                );
                self.note(
                    "object_jump_without_episode",
                    Severity::Warning,
                    || example,
                    "an object placed anew should come with a new `episode`",
                );
            }
        }
    }

    /// Judges what was seen. `seconds`: how long the checker listened.
    pub fn report(&self, seconds: f64) -> Report {
        let mut findings = self.findings.clone();
        let mut add = |check, severity, example: String, consequence| {
            findings.push(Finding {
                check,
                severity,
                count: 1,
                example,
                consequence,
            })
        };
        if self.states == 0 {
            add(
                "no_states",
                Severity::Problem,
                format!("no RobotState in {seconds:.1} s"),
                "ndapd stays in INIT; is the driver publishing on this instance?",
            );
        } else if self.fresh > 0 && self.object_valid_states == 0 {
            add(
                "object_never_valid",
                Severity::Problem,
                format!("object_valid = 0 in all {} accepted states", self.fresh),
                "the planner never runs and `ndapctl start` is refused: send the object's pose with object_valid = 1",
            );
        } else if self.object_valid_states < self.fresh {
            add(
                "object_sometimes_invalid",
                Severity::Warning,
                format!(
                    "object_valid = 1 in {} of {} fresh states",
                    self.object_valid_states, self.fresh
                ),
                "while object_valid = 0 the planner pauses and RUN holds still",
            );
        }
        let intervals = Percentiles::of(&self.intervals_ns);
        let window = self.settings.stale_window_ns();
        if intervals.max_ns >= window {
            add(
                "stale_gap",
                Severity::Problem,
                format!(
                    "{:.1} ms between two fresh states; ndapd's stale window is {:.1} ms (safety.stale_cycles {} at {} Hz)",
                    intervals.max_ns as f64 / 1e6,
                    window as f64 / 1e6,
                    self.settings.stale_cycles,
                    self.settings.rate_hz
                ),
                "ndapd brakes and goes to FAULT: run the driver at a real-time priority (docs/operations.md)",
            );
        }
        // The driver's own rate, from its sequence numbers and stamps: a
        // reader that keeps only the newest sample may miss some states
        // when it is descheduled, but the numbers tell how many there were.
        let rate_hz = match (self.first_fresh, self.previous) {
            (Some((seq0, stamp0)), Some(last)) if last.stamp_ns > stamp0 && last.seq > seq0 => {
                (last.seq - seq0) as f64 * 1e9 / (last.stamp_ns - stamp0) as f64
            }
            _ => 0.0,
        };
        if rate_hz > 0.0 && rate_hz < 0.9 * f64::from(self.settings.rate_hz) {
            add(
                "rate_low",
                Severity::Warning,
                format!(
                    "{rate_hz:.1} states per second (from seq and stamp_ns); loop.rate_hz is {}",
                    self.settings.rate_hz
                ),
                "ndapd runs on its own clock and reuses the newest state; slower states mean staler feedback",
            );
        }
        findings.sort_by(|a, b| b.severity.cmp(&a.severity).then(a.check.cmp(b.check)));
        Report {
            profile: self.settings.profile_name,
            seconds,
            states: self.states,
            fresh_states: self.fresh,
            repeated_states: self.seq_repeats,
            object_valid_states: self.object_valid_states,
            episode_changes: self.episode_changes,
            source_changes: self.source_changes,
            rate_hz,
            configured_rate_hz: self.settings.rate_hz,
            intervals,
            delays: Percentiles::of(&self.delays_ns),
            findings,
        }
    }
}

fn previous_of(s: &RobotState) -> Previous {
    Previous {
        seq: s.seq,
        stamp_ns: s.stamp_ns,
        episode: s.episode,
        ee_xy: s.ee_xy,
        object: (s.object_valid != 0).then_some(s.object_pose),
    }
}

/// The value behind a [`WireError::NonFinite`], for the message.
fn field_value(s: &RobotState, field: &str, index: u32) -> f64 {
    let i = index as usize;
    match field {
        "q" => s.q[i],
        "dq" => s.dq[i],
        "tau" => s.tau[i],
        "gripper_width" => s.gripper_width,
        "gripper_force" => s.gripper_force,
        "ee_xy" => s.ee_xy[i],
        "object_pose" => s.object_pose[i],
        _ => f64::NAN,
    }
}

/// Percentiles of a set of durations, ns (nearest rank).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Percentiles {
    pub count: usize,
    pub p50_ns: u64,
    pub p99_ns: u64,
    pub max_ns: u64,
}

impl Percentiles {
    fn of(values: &[u64]) -> Self {
        if values.is_empty() {
            return Self::default();
        }
        let mut v = values.to_vec();
        v.sort_unstable();
        let rank = |p: f64| v[((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
        Self {
            count: v.len(),
            p50_ns: rank(0.50),
            p99_ns: rank(0.99),
            max_ns: v[v.len() - 1],
        }
    }

    fn json(&self) -> Value {
        json!({
            "count": self.count,
            "p50_ms": self.p50_ns as f64 / 1e6,
            "p99_ms": self.p99_ns as f64 / 1e6,
            "max_ms": self.max_ns as f64 / 1e6,
        })
    }
}

/// What `ndapctl check-driver` prints.
#[derive(Debug, Clone)]
pub struct Report {
    pub profile: &'static str,
    pub seconds: f64,
    pub states: u64,
    pub fresh_states: u64,
    pub repeated_states: u64,
    pub object_valid_states: u64,
    pub episode_changes: u64,
    pub source_changes: u64,
    pub rate_hz: f64,
    pub configured_rate_hz: u32,
    /// Stamp intervals between consecutive fresh states.
    pub intervals: Percentiles,
    /// Arrival at this checker minus `stamp_ns`.
    pub delays: Percentiles,
    pub findings: Vec<Finding>,
}

impl Report {
    /// Any finding that ndapd would act on.
    pub fn has_problems(&self) -> bool {
        self.findings
            .iter()
            .any(|f| f.severity == Severity::Problem)
    }

    pub fn checks(&self) -> impl Iterator<Item = &'static str> + '_ {
        self.findings.iter().map(|f| f.check)
    }

    pub fn to_json(&self) -> Value {
        json!({
            "pass": !self.has_problems(),
            "profile": self.profile,
            "abi_version": ABI_VERSION,
            "seconds": self.seconds,
            "states": self.states,
            "fresh_states": self.fresh_states,
            "repeated_states": self.repeated_states,
            "object_valid_states": self.object_valid_states,
            "episode_changes": self.episode_changes,
            "source_changes": self.source_changes,
            "rate_hz": self.rate_hz,
            "configured_rate_hz": self.configured_rate_hz,
            "interval": self.intervals.json(),
            "delay": self.delays.json(),
            "findings": self.findings.iter().map(|f| json!({
                "check": f.check,
                "severity": f.severity.name(),
                "count": f.count,
                "example": f.example,
                "consequence": f.consequence,
            })).collect::<Vec<_>>(),
        })
    }

    pub fn to_text(&self, instance: &str) -> String {
        let ms = |ns: u64| ns as f64 / 1e6;
        let mut lines = vec![
            format!(
                "driver on '{instance}' ({} profile), {:.1} s: {} states, {} fresh, {} repeated",
                self.profile, self.seconds, self.states, self.fresh_states, self.repeated_states
            ),
            format!(
                "rate             {:.1} Hz of {} Hz configured",
                self.rate_hz, self.configured_rate_hz
            ),
            format!(
                "interval         p50 {:.3} ms   p99 {:.3} ms   max {:.3} ms",
                ms(self.intervals.p50_ns),
                ms(self.intervals.p99_ns),
                ms(self.intervals.max_ns)
            ),
            format!(
                "delivery delay   p50 {:.3} ms   p99 {:.3} ms   max {:.3} ms",
                ms(self.delays.p50_ns),
                ms(self.delays.p99_ns),
                ms(self.delays.max_ns)
            ),
            format!(
                "object pose      valid in {} states; {} episode changes",
                self.object_valid_states, self.episode_changes
            ),
        ];
        for f in &self.findings {
            lines.push(format!(
                "{:<8} {} ({}x): {}\n         {}",
                f.severity.name(),
                f.check,
                f.count,
                f.example,
                f.consequence
            ));
        }
        lines.push(if self.has_problems() {
            "FAIL: ndapd would reject or ignore part of this stream".to_string()
        } else {
            "PASS".to_string()
        });
        lines.join("\n")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndap_config::RobotProfile;

    const PERIOD_NS: u64 = 1_000_000;
    const T0: u64 = 5_000_000_000;

    fn config() -> Config {
        let mut c = Config::shipped_default();
        c.robot.profile = RobotProfile::Gantry2;
        c
    }

    fn good(seq: u64) -> RobotState {
        let mut s = RobotState::zeroed();
        s.n_joints = 2;
        s.seq = seq;
        s.stamp_ns = T0 + seq * PERIOD_NS;
        s.q[..2].copy_from_slice(&[0.2, 0.3]);
        s.ee_xy = [0.2, 0.3];
        s.object_valid = 1;
        s.object_pose = [0.25, 0.25, 0.7];
        s
    }

    /// `n` states at 1 kHz through `edit`, arriving 50 µs after their
    /// unedited stamp.
    fn run(n: u64, edit: impl Fn(&mut RobotState)) -> Report {
        let config = config();
        let mut check = DriverCheck::new(CheckSettings::from_config(&config), &config);
        for seq in 1..=n {
            let mut s = good(seq);
            let arrival = s.stamp_ns + 50_000;
            edit(&mut s);
            check.observe(arrival, &s, false);
        }
        check.report(n as f64 * 1e-3)
    }

    fn names(r: &Report) -> Vec<&'static str> {
        r.checks().collect()
    }

    #[test]
    fn a_clean_stream_passes_with_its_rate_and_jitter() {
        let r = run(2000, |_| {});
        assert_eq!(names(&r), Vec::<&str>::new(), "{}", r.to_text("t"));
        assert!(!r.has_problems());
        assert_eq!((r.states, r.fresh_states), (2000, 2000));
        assert!((r.rate_hz - 1000.0).abs() < 1.0, "{}", r.rate_hz);
        assert_eq!(r.intervals.max_ns, PERIOD_NS);
        assert_eq!(r.delays.p50_ns, 50_000);
        assert_eq!(r.to_json()["pass"], true);
    }

    #[test]
    fn each_fault_is_named() {
        type Edit = fn(&mut RobotState);
        let cases: &[(&str, Edit)] = &[
            ("object_never_valid", |s| s.object_valid = 0),
            ("abi_version", |s| s.abi_version = 2),
            ("n_joints", |s| s.n_joints = 7),
            ("not_finite", |s| s.tau[1] = f64::NAN),
            ("out_of_range", |s| s.q[0] = 2.0),
            ("seq_regressed", |s| {
                if s.seq == 50 {
                    s.seq = 10
                }
            }),
            ("stamp_regressed", |s| {
                if s.seq == 50 {
                    s.stamp_ns -= 10 * PERIOD_NS
                }
            }),
            ("stamp_not_monotonic_clock", |s| s.stamp_ns /= 1000),
            ("ee_xy_not_fk", |s| s.ee_xy[1] = TABLE_M - s.ee_xy[1]),
            ("object_outside_table", |s| s.object_pose[0] = 250.0),
            ("teleport_without_episode", |s| {
                if s.seq >= 60 {
                    s.q[0] = 0.4;
                    s.ee_xy[0] = 0.4;
                }
            }),
            ("seq_gap", |s| s.seq *= 2),
            ("stale_gap", |s| {
                if s.seq >= 60 {
                    s.stamp_ns += 80 * PERIOD_NS
                }
            }),
            ("reserved_not_zero", |s| s.reserved = 1),
        ];
        for (name, edit) in cases {
            let r = run(200, edit);
            assert!(
                names(&r).contains(name),
                "{name}: got {:?}\n{}",
                names(&r),
                r.to_text("t")
            );
        }
    }

    #[test]
    fn a_non_finite_field_is_named_with_its_value() {
        let r = run(10, |s| s.ee_xy[1] = f64::INFINITY);
        let f = &r.findings[0];
        assert_eq!((f.check, f.count), ("not_finite", 10));
        assert!(f.example.contains("ee_xy[1] = inf"), "{}", f.example);
        // Rejected states are not looked into further.
        assert_eq!(r.fresh_states, 0);
    }

    #[test]
    fn an_episode_change_allows_a_teleport_and_is_counted() {
        let r = run(200, |s| {
            if s.seq >= 100 {
                s.episode = 1;
                s.q[0] = 0.4;
                s.ee_xy[0] = 0.4;
                s.object_pose = [0.3, 0.2, 0.0];
            }
        });
        assert_eq!(names(&r), Vec::<&str>::new(), "{}", r.to_text("t"));
        assert_eq!(r.episode_changes, 1);
    }

    #[test]
    fn warnings_alone_pass_and_problems_fail() {
        let r = run(200, |s| s.reserved = 3);
        assert!(!r.has_problems());
        assert_eq!(r.findings[0].severity, Severity::Warning);
        let r = run(200, |s| s.object_valid = 0);
        assert!(r.has_problems());
        assert_eq!(r.to_json()["pass"], false);
        assert!(
            r.to_text("t")
                .ends_with("FAIL: ndapd would reject or ignore part of this stream")
        );
    }

    #[test]
    fn silence_is_a_problem() {
        let config = config();
        let check = DriverCheck::new(CheckSettings::from_config(&config), &config);
        assert_eq!(names(&check.report(2.0)), ["no_states"]);
    }
}
