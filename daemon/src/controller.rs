//! The servo cycle's logic, free of I/O and clocks: one accepted (or absent)
//! RobotState in, at most one JointCommand out.
//!
//! Order per cycle (DESIGN.md "Data flow"): validate the newest state, step
//! the supervisor, pick the set-point for its state (IK for task-space
//! targets), smooth it with ruckig under the planning limits, enforce the
//! hardware limits, and emit the command. Because it holds no clock and does
//! no I/O, the same inputs always give the same commands, which is what the
//! allocation test and (later) the flight-recorder replay rely on.

use ndap_config::Config;
use ndap_rt::kinematics::{IkReport, Kinematics, MAX_DOF};
use ndap_rt::limits::JointSmoother;
use ndap_rt::profile::{hardware_limits, joint_bounds, kinematics_for};
use ndap_rt::supervisor::{CycleFacts, Request, Supervisor, SupervisorState};
use ndap_rt::wire::{
    self, Freshness, JointBounds, JointCommand, RobotState, WireError, check_sequence, mode, status,
    validate_state,
};

/// Distance at which a GOTO counts as arrived, m.
pub const GOTO_TOLERANCE_M: f64 = 0.0005;

/// Counters the status report shows. Plain integers: the servo thread
/// increments them, the status snapshot copies them.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Counters {
    pub cycles: u64,
    pub rejected_states: u64,
    pub stale_events: u64,
    pub commands_published: u64,
    pub ik_failures: u64,
    pub smoothing_errors: u64,
    pub source_changes: u64,
}

/// Something worth a log line, recorded as plain data for the event ring.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    Transition {
        from: SupervisorState,
        to: SupervisorState,
        cycle: u64,
    },
    StateRejected {
        error: WireError,
        cycle: u64,
    },
    IkFailed {
        report: IkReport,
        cycle: u64,
    },
    StateSourceChanged {
        cycle: u64,
    },
    RobotFault {
        code: u32,
        cycle: u64,
    },
}

pub struct Controller {
    kin: Kinematics,
    smoother: JointSmoother,
    supervisor: Supervisor,
    bounds: JointBounds,
    n_joints: usize,
    last_seq: Option<u64>,
    /// The newest *accepted* state: the only state a command is ever built
    /// from. A rejected message never overwrites it.
    state: RobotState,
    have_state: bool,
    episode: u32,
    ik_q: [f64; MAX_DOF],
    target_xy: [f64; 2],
    command: JointCommand,
    counters: Counters,
    last_robot_fault: u32,
}

impl Controller {
    pub fn new(config: &Config) -> Self {
        let limits = hardware_limits(config.robot.profile);
        let dt = 1.0 / f64::from(config.servo_loop.rate_hz);
        let kin = kinematics_for(&config.robot);
        let n_joints = kin.n_joints();
        Self {
            smoother: JointSmoother::new(limits, config.robot.limit_scale, dt),
            supervisor: Supervisor::new(&config.safety),
            bounds: joint_bounds(limits, config.safety.state_velocity_tolerance),
            n_joints,
            last_seq: None,
            state: RobotState::zeroed(),
            have_state: false,
            episode: 0,
            ik_q: kin.ready(),
            target_xy: [0.0; 2],
            command: JointCommand {
                n_joints: n_joints as u32,
                ..JointCommand::zeroed()
            },
            counters: Counters::default(),
            last_robot_fault: 0,
            kin,
        }
    }

    pub fn supervisor(&self) -> &Supervisor {
        &self.supervisor
    }
    pub fn counters(&self) -> &Counters {
        &self.counters
    }
    pub fn last_state(&self) -> Option<&RobotState> {
        self.have_state.then_some(&self.state)
    }
    pub fn target_xy(&self) -> [f64; 2] {
        self.target_xy
    }
    pub fn robot_fault(&self) -> u32 {
        self.last_robot_fault
    }

    /// An operator request (from ndapctl, via the non-real-time thread).
    pub fn request(&mut self, request: Request) -> Result<(), &'static str> {
        if let Request::Goto(xy) = request {
            if !(xy[0].is_finite() && xy[1].is_finite()) {
                return Err("goto target must be finite");
            }
        }
        self.supervisor.handle_request(request).map_err(|r| r.reason())?;
        if let Request::Goto(xy) = request {
            self.target_xy = xy;
        }
        Ok(())
    }

    /// Asks for a controlled stop followed by exit (SIGTERM).
    pub fn request_exit(&mut self) {
        self.supervisor.request_exit();
    }

    pub fn wants_exit(&self) -> bool {
        self.supervisor.wants_exit()
    }

    /// A new publisher appeared on the state service (robot driver or
    /// simulator restarted): its sequence numbers start again.
    pub fn state_source_changed(&mut self, events: &mut impl FnMut(Event)) {
        self.last_seq = None;
        self.counters.source_changes += 1;
        events(Event::StateSourceChanged {
            cycle: self.counters.cycles,
        });
    }

    /// One servo cycle. `received` is the newest state that arrived since the
    /// last cycle, if any. Returns the command to publish, if any.
    pub fn cycle(
        &mut self,
        received: Option<&RobotState>,
        events: &mut impl FnMut(Event),
    ) -> Option<&JointCommand> {
        let cycle = self.counters.cycles;
        self.counters.cycles += 1;

        // 1. Validate.
        let mut fresh = false;
        let mut rejected = false;
        if let Some(s) = received {
            let verdict = validate_state(s, &self.bounds)
                .and_then(|()| check_sequence(s.seq, self.last_seq));
            match verdict {
                Ok(Freshness::New) => {
                    fresh = true;
                    self.last_seq = Some(s.seq);
                    self.accept(s);
                }
                Ok(Freshness::Repeat) => {}
                Err(error) => {
                    rejected = true;
                    self.counters.rejected_states += 1;
                    events(Event::StateRejected { error, cycle });
                }
            }
        }
        let robot_fault = if self.have_state && self.state.has(status::REFLEX_STOP) {
            self.state.fault_code
        } else {
            0
        };
        if robot_fault != 0 && robot_fault != self.last_robot_fault {
            events(Event::RobotFault {
                code: robot_fault,
                cycle,
            });
        }
        self.last_robot_fault = robot_fault;

        // 2. Supervisor.
        let before = self.supervisor.state();
        let facts = CycleFacts {
            state_fresh: fresh,
            state_rejected: rejected,
            robot_fault,
            smoothing_error: false,
            goal_reached: self.goal_reached(),
            stopped: self.smoother.at_rest(),
            terminate: false,
        };
        let stale_before = self.supervisor.stale_events();
        self.supervisor.step(&facts);
        self.counters.stale_events += self.supervisor.stale_events() - stale_before;
        let after = self.supervisor.state();
        if after != before {
            events(Event::Transition {
                from: before,
                to: after,
                cycle,
            });
            if before == SupervisorState::Init || before == SupervisorState::Fault {
                // Leaving INIT or FAULT: start from where the arm really is.
                self.resync();
            }
        }

        // 3. Set-point, smoothing, limits.
        let mut q = [0.0; MAX_DOF];
        let mut dq = [0.0; MAX_DOF];
        let result = match after {
            SupervisorState::Init | SupervisorState::Fault => return None,
            SupervisorState::Goto => {
                let mut ik_out = self.ik_q;
                let report = self.kin.solve(&self.ik_q, self.target_xy, &mut ik_out);
                if report.input_valid {
                    self.ik_q = ik_out;
                }
                if !report.is_ok() && report.pos_err_m > 0.01 {
                    self.counters.ik_failures += 1;
                    events(Event::IkFailed { report, cycle });
                }
                self.smoother.track(&self.ik_q, &mut q, &mut dq)
            }
            SupervisorState::Idle | SupervisorState::Hold | SupervisorState::Run => {
                // Hold: keep the current commanded position (at rest, or
                // coming to rest within the limits).
                self.smoother.hold(&mut q, &mut dq)
            }
            SupervisorState::Braking => self.smoother.brake(&mut q, &mut dq),
        };
        let mut flags = mode::POSITION;
        if result.is_err() {
            self.counters.smoothing_errors += 1;
            // The smoother has already braked into `q`/`dq` on error.
            self.supervisor.step(&CycleFacts {
                smoothing_error: true,
                ..facts
            });
            flags |= mode::BRAKING;
        }
        if after == SupervisorState::Braking {
            flags |= mode::BRAKING;
        }

        // 4. The command.
        let c = &mut self.command;
        c.seq += 1;
        c.stamp_ns = 0; // stamped at publication
        c.state_seq = self.state.seq;
        c.n_joints = self.n_joints as u32;
        c.q = q;
        c.dq = dq;
        c.mode_flags = flags;
        self.counters.commands_published += 1;
        Some(&self.command)
    }

    fn accept(&mut self, s: &RobotState) {
        let first = !self.have_state;
        let new_episode = s.episode != self.episode;
        self.state = *s;
        self.have_state = true;
        self.episode = s.episode;
        if first || new_episode {
            // The arm was (re)placed, e.g. by a simulator reset: the smoother
            // and the IK seed must start from the measured joints, or the
            // next command would jump.
            self.resync();
        }
    }

    fn resync(&mut self) {
        if self.have_state {
            self.smoother.sync_to(&self.state.q);
            self.ik_q = self.state.q;
        }
    }

    fn goal_reached(&self) -> bool {
        if !self.have_state || self.supervisor.state() != SupervisorState::Goto {
            return false;
        }
        let [x, y] = self.state.ee_xy;
        let d = ((x - self.target_xy[0]).powi(2) + (y - self.target_xy[1]).powi(2)).sqrt();
        d < GOTO_TOLERANCE_M && self.smoother.at_rest()
    }

    /// Pusher position from the newest accepted state.
    pub fn ee_xy(&self) -> [f64; 2] {
        self.state.ee_xy
    }

    pub fn has(&self, flag: u32) -> bool {
        self.have_state && self.state.has(flag)
    }

    pub fn wire_abi(&self) -> u32 {
        wire::ABI_VERSION
    }
}
