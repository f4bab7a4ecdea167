//! The supervisor and the joint smoother together, as the servo loop uses
//! them: a gantry2 "daemon" loop against a scripted state stream, checking
//! every published command with the arm's finite-difference limits.
//!
//! - GOTO, reach, HOLD, START/STOP;
//! - a frozen state stream: stale at exactly `stale_cycles`, brake within
//!   limits, FAULT; RESET refused while stale, accepted once fresh;
//! - NaN states are rejected, counted, and never reach a command;
//! - a NaN target from the "policy": brake, then FAULT;
//! - SIGTERM mid-motion: brake within limits, then exit.
//!
//! The unit tests next to the code (`src/supervisor.rs`) cover every
//! transition and refusal one by one.

use ndap_rt::kinematics::{JointLimits, MAX_DOF};
use ndap_rt::limits::JointSmoother;
use ndap_rt::smoothing::SmoothingStatus;
use ndap_rt::supervisor::{
    Cause, CommandMode, CycleFacts, FaultReason, Refusal, Request, Supervisor, SupervisorConfig,
    SupervisorState as S, Transition,
};

const DT: f64 = 1e-3;
const STALE: u32 = 20;

/// What the robot side does this cycle.
#[derive(Clone, Copy, PartialEq)]
enum Stream {
    /// A fresh, valid state.
    Fresh,
    /// No new state (frozen or dropped).
    Frozen,
    /// A state with NaN joints (rejected by validation).
    Corrupt,
}

struct Loop {
    sup: Supervisor,
    js: JointSmoother,
    /// The last *accepted* measured joints.
    measured: [f64; MAX_DOF],
    /// The policy's set-point (RUN), joint space = table frame for gantry2.
    policy_target: [f64; MAX_DOF],
    published: Vec<[f64; MAX_DOF]>,
    events: Vec<Transition>,
    terminate: bool,
    /// The smoothing stage failed last cycle (reported in this cycle's facts).
    smoothing_error: bool,
}

fn xy(x: f64, y: f64) -> [f64; MAX_DOF] {
    let mut q = [0.0; MAX_DOF];
    q[0] = x;
    q[1] = y;
    q
}

impl Loop {
    fn new(auto_recover: bool) -> Self {
        Self {
            sup: Supervisor::new(SupervisorConfig {
                stale_cycles: STALE,
                auto_recover,
            }),
            js: JointSmoother::new(&JointLimits::GANTRY2, 0.5, DT).unwrap(),
            measured: xy(0.25, 0.25),
            policy_target: xy(0.25, 0.25),
            published: Vec::new(),
            events: Vec::new(),
            terminate: false,
            smoothing_error: false,
        }
    }

    /// One servo cycle: state in, supervisor, command out.
    fn cycle(&mut self, stream: Stream) {
        let mut facts = CycleFacts {
            terminate: self.terminate,
            smoothing_error: std::mem::take(&mut self.smoothing_error),
            ..Default::default()
        };
        match stream {
            Stream::Fresh => {
                facts.state_fresh = true;
                // The arm follows the command exactly (enough here).
                if self.js.is_synced() {
                    self.measured = *self.js.position();
                }
            }
            Stream::Frozen => {}
            // Rejected by validation: `measured` keeps the last accepted state.
            Stream::Corrupt => facts.state_rejected = true,
        }
        // Facts about the commanded motion, from the previous cycle's result.
        facts.stopped = self.js.is_synced() && self.js.at_rest();
        if let Some(goal) = self.sup.goto_target() {
            let p = self.js.position();
            facts.goal_reached =
                self.js.at_rest() && (p[0] - goal[0]).abs() < 1e-9 && (p[1] - goal[1]).abs() < 1e-9;
        }
        let t = self.sup.step(&facts);
        self.apply(t);
        self.command();
    }

    /// Publishes this cycle's command. A smoothing error is only known
    /// afterwards; it goes into the next cycle's facts (the command
    /// published meanwhile is already a braking one).
    fn command(&mut self) {
        let (mut q, mut dq) = ([0.0; MAX_DOF], [0.0; MAX_DOF]);
        let mut smoothing_error = false;
        match self.sup.command_mode() {
            CommandMode::Silent => return,
            CommandMode::Track => {
                let target = match self.sup.goto_target() {
                    Some(g) => xy(g[0], g[1]),
                    None => self.policy_target,
                };
                smoothing_error = self.js.track(&target, &mut q, &mut dq).is_err();
            }
            CommandMode::Brake => {
                smoothing_error = self.js.brake(&mut q, &mut dq).is_err();
            }
            CommandMode::FollowMeasured => {
                self.js.sync_to(&self.measured).unwrap();
                q = *self.js.position();
            }
        }
        self.published.push(q);
        self.smoothing_error = smoothing_error;
    }

    fn apply(&mut self, t: Transition) {
        if t.requires_resync() {
            self.js.sync_to(&self.measured).unwrap();
        }
        if t.is_event() {
            self.events.push(t);
        }
    }

    fn request(&mut self, r: Request) -> Result<Transition, Refusal> {
        let t = self.sup.handle_request(r)?;
        self.apply(t);
        Ok(t)
    }

    fn run(&mut self, stream: Stream, cycles: usize) {
        for _ in 0..cycles {
            self.cycle(stream);
        }
    }

    fn run_until(&mut self, stream: Stream, state: S, max: usize) {
        for _ in 0..max {
            if self.sup.state() == state {
                return;
            }
            self.cycle(stream);
        }
        assert_eq!(self.sup.state(), state, "not reached in {max} cycles");
    }

    /// The arm's finite-difference check over everything published.
    fn check_commands(&self) {
        let l = JointLimits::GANTRY2;
        for (k, w) in self.published.windows(4).enumerate() {
            for i in 0..2 {
                for q in w {
                    assert!(q[i].is_finite() && q[i] >= l.q_min[i] && q[i] <= l.q_max[i]);
                }
                let v: Vec<f64> = w.windows(2).map(|p| (p[1][i] - p[0][i]) / DT).collect();
                let a: Vec<f64> = v.windows(2).map(|p| (p[1] - p[0]) / DT).collect();
                let j = (a[1] - a[0]) / DT;
                assert!(
                    v.iter().all(|v| v.abs() <= l.dq_max[i]),
                    "cycle {k}: v {v:?}"
                );
                assert!(
                    a.iter().all(|a| a.abs() <= l.ddq_max[i]),
                    "cycle {k}: a {a:?}"
                );
                assert!(j.abs() <= l.dddq_max[i], "cycle {k}: j {j}");
            }
        }
    }
}

#[test]
fn goto_hold_run_stop() {
    let mut l = Loop::new(false);
    l.run(Stream::Frozen, 10);
    assert_eq!(l.sup.state(), S::Init);
    assert!(l.published.is_empty(), "INIT publishes nothing");
    assert_eq!(l.request(Request::Hold), Err(Refusal::NoState));
    l.cycle(Stream::Fresh);
    assert_eq!(l.sup.state(), S::Idle);
    assert!(l.js.is_synced());

    l.request(Request::Goto([0.4, 0.1])).unwrap();
    l.run_until(Stream::Fresh, S::Hold, 5000);
    let p = *l.js.position();
    assert!((p[0] - 0.4).abs() < 1e-9 && (p[1] - 0.1).abs() < 1e-9);
    assert_eq!(l.events.last().unwrap().cause, Cause::GoalReached);

    l.request(Request::Start).unwrap();
    l.policy_target = xy(0.1, 0.45);
    l.run(Stream::Fresh, 300);
    assert_eq!(l.sup.state(), S::Run);
    assert!(!l.js.at_rest());
    l.request(Request::Stop).unwrap();
    l.run_until(Stream::Fresh, S::Idle, 5000);
    assert!(l.js.at_rest());
    l.check_commands();
}

#[test]
fn frozen_stream_brakes_faults_and_resets() {
    let mut l = Loop::new(false);
    l.cycle(Stream::Fresh);
    l.request(Request::Start).unwrap();
    l.policy_target = xy(0.45, 0.45);
    l.run(Stream::Fresh, 200);
    // The stream freezes: STALE - 1 cycles are tolerated.
    l.run(Stream::Frozen, STALE as usize - 1);
    assert_eq!(l.sup.state(), S::Run);
    l.cycle(Stream::Frozen);
    assert_eq!(l.sup.state(), S::Braking);
    assert_eq!(l.sup.counters().stale_events, 1);
    l.run_until(Stream::Frozen, S::Fault, 5000);
    assert_eq!(l.sup.last_fault(), Some(FaultReason::StaleState));
    assert!(l.js.at_rest(), "braked to rest within limits");
    // In FAULT the daemon keeps commanding the rest position.
    let rest = *l.js.position();
    l.run(Stream::Frozen, 50);
    assert_eq!(*l.published.last().unwrap(), rest);
    assert_eq!(l.request(Request::Reset), Err(Refusal::StateStale));
    assert_eq!(l.request(Request::Goto([0.1, 0.1])), Err(Refusal::InFault));
    l.cycle(Stream::Fresh);
    assert_eq!(l.sup.state(), S::Fault, "no auto-recovery configured");
    let t = l.request(Request::Reset).unwrap();
    assert!(t.requires_resync());
    assert_eq!(l.sup.state(), S::Idle);
    l.run(Stream::Fresh, 10);
    l.check_commands();
}

#[test]
fn auto_recover_after_a_stale_fault() {
    let mut l = Loop::new(true);
    l.cycle(Stream::Fresh);
    l.request(Request::Goto([0.3, 0.35])).unwrap();
    l.run(Stream::Fresh, 100);
    l.run_until(Stream::Frozen, S::Fault, 5000);
    l.cycle(Stream::Fresh);
    assert_eq!(l.sup.state(), S::Idle);
    assert_eq!(l.events.last().unwrap().cause, Cause::AutoRecover);
    l.run(Stream::Fresh, 10);
    l.check_commands();
}

#[test]
fn corrupt_states_are_counted_and_never_commanded() {
    let mut l = Loop::new(false);
    // Corrupt states never leave INIT and produce no command.
    l.run(Stream::Corrupt, 5);
    assert_eq!(l.sup.state(), S::Init);
    assert!(l.published.is_empty());
    l.cycle(Stream::Fresh);
    l.request(Request::Goto([0.3, 0.3])).unwrap();
    // A stream of garbage goes stale like a silent one.
    l.run(Stream::Corrupt, STALE as usize - 1);
    assert_eq!(l.sup.state(), S::Goto);
    l.cycle(Stream::Corrupt);
    assert_eq!(l.sup.state(), S::Braking);
    assert_eq!(l.sup.counters().rejected_states, 5 + STALE as u64);
    l.run_until(Stream::Corrupt, S::Fault, 5000);
    assert!(l.published.iter().flatten().all(|v| v.is_finite()));
    l.check_commands();
}

#[test]
fn nan_policy_target_brakes_then_faults() {
    let mut l = Loop::new(false);
    l.cycle(Stream::Fresh);
    l.request(Request::Start).unwrap();
    l.policy_target = xy(0.45, 0.1);
    l.run(Stream::Fresh, 150);
    l.policy_target = xy(f64::NAN, 0.1);
    l.cycle(Stream::Fresh); // rejected: this cycle brakes
    assert_eq!(l.sup.state(), S::Run);
    l.cycle(Stream::Fresh); // the supervisor hears of it
    assert_eq!(l.sup.state(), S::Braking);
    assert_eq!(l.sup.active_fault(), Some(FaultReason::SmoothingError));
    l.run_until(Stream::Fresh, S::Fault, 5000);
    assert!(l.js.at_rest());
    l.request(Request::Reset).unwrap();
    l.check_commands();
}

#[test]
fn sigterm_brakes_then_exits() {
    let mut l = Loop::new(false);
    l.cycle(Stream::Fresh);
    l.request(Request::Start).unwrap();
    l.policy_target = xy(0.05, 0.45);
    l.run(Stream::Fresh, 250);
    l.terminate = true;
    l.cycle(Stream::Fresh);
    assert_eq!(l.sup.state(), S::Braking);
    assert!(!l.sup.wants_exit());
    let mut n = 0;
    while !l.sup.wants_exit() {
        l.cycle(Stream::Fresh);
        n += 1;
        assert!(n < 5000);
    }
    assert_eq!(l.sup.state(), S::Idle);
    assert!(l.js.at_rest());
    // The final brake was a real one, not a jump.
    assert!(n > 10);
    assert_eq!(
        l.js.brake(&mut [0.0; MAX_DOF], &mut [0.0; MAX_DOF])
            .unwrap()
            .status,
        SmoothingStatus::Finished
    );
    l.check_commands();
}
