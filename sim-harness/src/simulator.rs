//! The simulator core: arm, gripper, object physics and episode, advanced one
//! tick at a time. It does no I/O, so lockstep determinism is a property of
//! this type alone: the same config, seed and command sequence give
//! bit-identical states.

use crate::arm::{ArmEmulator, SetPoint, StopReason};
use crate::episode::{Episode, InitialState, sample_initial_state};
use crate::gripper::{GRIPPER_MAX_WIDTH, Gripper};
use crate::physics::{PhysicsParams, PushTWorld};
use ndap_config::{Config, TaskConfig, TaskName};
use ndap_rt::kinematics::{Kinematics, MAX_DOF};
use ndap_rt::profile::{hardware_limits, joint_bounds, kinematics_for, settle_ik};
use ndap_rt::task::Pose2;
use ndap_rt::wire::{
    self, FixedText, JointBounds, JointCommand, RobotState, SimResponse, check_sequence, status,
    validate_command,
};

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("the pusher start ({x:.3}, {y:.3}) m is not reachable by the {profile} arm")]
    Unreachable {
        x: f64,
        y: f64,
        profile: &'static str,
    },
    #[error(
        "task.region centred at ({x_mm}, {y_mm}) mm, {theta_deg}°: the T would be inside insert-t's slot fixture; move the region away from the goal (insert-t's shipped region is centred at 340, 172 mm, 45°)"
    )]
    RegionInFixture {
        x_mm: f64,
        y_mm: f64,
        theta_deg: f64,
    },
    #[error("perturbed physics: {0}")]
    InvalidPhysics(#[from] crate::physics::InvalidPhysicsParam),
    #[error(
        "perturbed physics: sim.servo_bandwidth_hz = {hz}: must be in 1..={max} (a tenth of sim.rate_hz)"
    )]
    InvalidServoBandwidth { hz: f64, max: f64 },
    #[error("{field} = {value}: {rule}")]
    InvalidRequest {
        field: &'static str,
        value: f64,
        rule: &'static str,
    },
}

pub struct Simulator {
    tick_dt: f64,
    task: TaskConfig,
    profile: &'static str,
    kin: Kinematics,
    arm: ArmEmulator,
    gripper: Option<Gripper>,
    world: PushTWorld,
    /// The world's parameters from the next reset on ([`Self::set_physics`]).
    physics: PhysicsParams,
    episode: Episode,
    bounds: JointBounds,
    state: RobotState,
    tick: u64,
    rejected_commands: u32,
    last_command_seq: u64,
    last_command: Option<u64>,
    /// Sequence number of the first state of the current episode.
    episode_first_seq: u64,
}

impl Simulator {
    pub fn new(config: &Config) -> Result<Self, SimError> {
        let r = &config.task.region;
        let centre = Pose2::new(r.x_mm * 1e-3, r.y_mm * 1e-3, r.theta_deg.to_radians());
        if config.task.name == TaskName::InsertT
            && ndap_rt::task::insertt::overlap_area(&centre) > 0.0
        {
            return Err(SimError::RegionInFixture {
                x_mm: r.x_mm,
                y_mm: r.y_mm,
                theta_deg: r.theta_deg,
            });
        }
        let tick_dt = 1.0 / f64::from(config.sim.rate_hz);
        let limits = *hardware_limits(config.robot.profile);
        let physics = PhysicsParams {
            tick_dt,
            slot_fixture: config.task.name == TaskName::InsertT,
            ..PhysicsParams::default()
        }
        .with_sim_config(&config.sim);
        let mut sim = Self {
            tick_dt,
            task: config.task.clone(),
            profile: config.robot.profile.name(),
            kin: kinematics_for(&config.robot),
            arm: ArmEmulator::new(
                limits,
                tick_dt,
                config.sim.servo_bandwidth_hz,
                config.sim.missed_command_limit,
            ),
            gripper: config
                .robot
                .profile
                .has_gripper()
                .then(|| Gripper::new(config.sim.gripper_speed_mm_s * 1e-3)),
            world: PushTWorld::new(&physics),
            physics,
            episode: Episode::new(0, &config.task, tick_dt),
            bounds: joint_bounds(&limits, 1.0),
            state: RobotState::zeroed(),
            tick: 0,
            rejected_commands: 0,
            last_command_seq: 0,
            last_command: None,
            episode_first_seq: 0,
        };
        sim.reset(sample_initial_state(&config.task, config.sim.seed), 0)?;
        Ok(sim)
    }

    /// Starts episode `index` from `init`. The arm is placed (privileged, as
    /// a simulator may) at rest with its pusher at `init.pusher_xy`.
    pub fn reset(&mut self, init: InitialState, index: u32) -> Result<(), SimError> {
        let [x, y] = init.pusher_xy;
        if !(init.block.is_finite() && x.is_finite() && y.is_finite()) {
            return Err(SimError::InvalidRequest {
                field: "pose",
                value: f64::NAN,
                rule: "must be finite",
            });
        }
        let q = settle_ik(&mut self.kin, init.pusher_xy).ok_or(SimError::Unreachable {
            x,
            y,
            profile: self.profile,
        })?;
        self.arm.teleport(q);
        let ee = self.kin.ee_xy_table(&q);
        // Validated by `new` or `set_physics`.
        self.world.reset_with(&self.physics, init.block, ee)?;
        self.episode = Episode::new(index, &self.task, self.tick_dt);
        self.episode.observe(&self.world.block_pose());
        // A reset is a new state: it gets its own sequence number, so a
        // lockstep daemon sees it as fresh and answers it.
        self.tick += 1;
        self.episode_first_seq = self.tick;
        self.publishable_state(false);
        Ok(())
    }

    /// Takes the arm's servo bandwidth and the object physics (`[sim.physics]`,
    /// `reference_quirks`) from `sim`, e.g. a perturbed episode's: the arm
    /// from now on, the world from the next reset. The rate, mode and the
    /// other `[sim]` fields stay the ones the simulator was built with.
    pub fn set_physics(&mut self, sim: &ndap_config::SimConfig) -> Result<(), SimError> {
        let max = 0.1 / self.tick_dt;
        if !(1.0..=max).contains(&sim.servo_bandwidth_hz) {
            return Err(SimError::InvalidServoBandwidth {
                hz: sim.servo_bandwidth_hz,
                max,
            });
        }
        let physics = self.physics.with_sim_config(sim);
        physics.validate()?;
        self.physics = physics;
        self.arm.set_servo_bandwidth(sim.servo_bandwidth_hz);
        Ok(())
    }

    pub fn reset_seeded(&mut self, seed: u64) -> Result<(), SimError> {
        let index = self.episode.index + 1;
        self.reset(sample_initial_state(&self.task, seed), index)
    }

    pub fn reset_to(&mut self, block: Pose2, pusher_xy: [f64; 2]) -> Result<(), SimError> {
        let index = self.episode.index + 1;
        self.reset(InitialState { block, pusher_xy }, index)
    }

    /// Error recovery on the emulated arm (clears a reflex or communication stop).
    pub fn recover(&mut self) {
        self.arm.recover();
    }

    /// A different process now publishes commands; its sequence starts anew.
    pub fn command_source_changed(&mut self) {
        self.last_command = None;
        self.arm.forget_sequence();
    }

    /// Advances one tick. `command` is the newest command received since the
    /// last tick (None if nothing new arrived). Invalid commands are rejected,
    /// counted, and treated as missing: the arm keeps its last valid
    /// set-point (extrapolated) and stops after the missed-command limit.
    pub fn tick(&mut self, command: Option<&JointCommand>) -> &RobotState {
        let mut setpoint = None;
        // In realtime mode a command computed from a state before a reset
        // can arrive after it: it steers the arm from where it no longer
        // is, and a real arm would reflex-stop on the jump. It answers a
        // state that no longer exists, so it counts as missing. (A client
        // that leaves `state_seq` at 0 does not answer states; its commands
        // are taken as they come.)
        let command = command.filter(|c| c.state_seq == 0 || c.state_seq >= self.episode_first_seq);
        if let Some(c) = command {
            let gripper_range = (0.0, GRIPPER_MAX_WIDTH);
            let fresh = check_sequence(c.seq, self.last_command);
            match (validate_command(c, &self.bounds, gripper_range), fresh) {
                (Ok(()), Ok(wire::Freshness::New)) => {
                    self.last_command = Some(c.seq);
                    self.last_command_seq = c.seq;
                    if c.mode_flags & wire::mode::GRIPPER != 0
                        && let Some(g) = self.gripper.as_mut()
                    {
                        g.command(c.gripper_width, c.gripper_speed);
                    }
                    if c.mode_flags & wire::mode::POSITION != 0 {
                        setpoint = Some(SetPoint {
                            seq: c.seq,
                            q: c.q,
                            dq: c.dq,
                        });
                    }
                }
                (Ok(()), Ok(wire::Freshness::Repeat)) => {}
                _ => self.rejected_commands = self.rejected_commands.saturating_add(1),
            }
        }
        let applied = self.arm.step(setpoint.as_ref());
        self.advance(applied)
    }

    /// A tick the realtime loop missed (the process was held off the CPU
    /// past its deadline), run late so that simulated time keeps up with
    /// the wall clock: no command is read, and the arm continues as for a
    /// missing command without counting one ([`ArmEmulator::step_late`]).
    pub fn tick_late(&mut self) -> &RobotState {
        self.arm.step_late();
        self.advance(false)
    }

    /// Everything of a tick after the arm's step.
    fn advance(&mut self, applied: bool) -> &RobotState {
        if let Some(g) = self.gripper.as_mut() {
            g.step(self.tick_dt);
        }
        let ee = self.kin.ee_xy_table(self.arm.q());
        self.world.step(ee);
        if !self.episode.done() {
            self.episode.advance();
            self.episode.observe(&self.world.block_pose());
        }
        self.tick += 1;
        self.publishable_state(applied);
        &self.state
    }

    fn publishable_state(&mut self, applied: bool) {
        let s = &mut self.state;
        let n = self.arm.n_joints();
        s.abi_version = wire::ABI_VERSION;
        s.n_joints = n as u32;
        s.seq = self.tick;
        s.stamp_ns = wire::monotonic_ns();
        s.sim_time_ns = (self.episode.ticks as f64 * self.tick_dt * 1e9) as u64;
        s.q = [0.0; MAX_DOF];
        s.dq = [0.0; MAX_DOF];
        s.tau = [0.0; MAX_DOF];
        let tau = self.arm.tau();
        s.q[..n].copy_from_slice(&self.arm.q()[..n]);
        s.dq[..n].copy_from_slice(&self.arm.dq()[..n]);
        s.tau[..n].copy_from_slice(&tau[..n]);
        s.gripper_width = self.gripper.as_ref().map_or(0.0, |g| g.width());
        s.gripper_force = 0.0;
        s.ee_xy = self.kin.ee_xy_table(self.arm.q());
        let b = self.world.block_pose();
        s.object_pose = [b.x, b.y, b.theta];
        s.object_valid = 1;
        s.coverage = self.episode.coverage;
        s.last_command_seq = self.last_command_seq;
        s.rejected_commands = self.rejected_commands;
        s.missed_commands = self.arm.missed();
        s.total_missed_commands = self.arm.total_missed();
        let mut flags = status::SIMULATED;
        if self.gripper.is_some() {
            flags |= status::HAS_GRIPPER;
        }
        if applied {
            flags |= status::COMMAND_APPLIED;
        }
        if self.episode.success {
            flags |= status::SUCCESS;
        }
        if self.episode.done() {
            flags |= status::EPISODE_DONE;
        }
        s.fault_code = 0;
        match self.arm.stopped() {
            Some(StopReason::Reflex(code)) => {
                flags |= status::REFLEX_STOP;
                s.fault_code = code;
            }
            Some(StopReason::Communication) => {
                flags |= status::COMMUNICATION_STOP;
                s.fault_code = StopReason::Communication.fault_code();
            }
            None => {}
        }
        s.status_flags = flags;
        s.episode = self.episode.index;
    }

    pub fn state(&self) -> &RobotState {
        &self.state
    }

    pub fn tick_count(&self) -> u64 {
        self.tick
    }

    pub fn episode(&self) -> &Episode {
        &self.episode
    }

    pub fn world(&self) -> &PushTWorld {
        &self.world
    }

    pub fn tick_dt(&self) -> f64 {
        self.tick_dt
    }

    /// The answer to a sim-service request.
    pub fn response(&self, seq: u64, result: u32, message: &str) -> SimResponse {
        let b = self.world.block_pose();
        SimResponse {
            result,
            seq,
            tick: self.tick,
            sim_time_ns: self.state.sim_time_ns,
            object_pose: [b.x, b.y, b.theta],
            coverage: self.episode.coverage,
            max_coverage: self.episode.max_coverage,
            episode: self.episode.index,
            success: u32::from(self.episode.success),
            message: FixedText::new(message),
            ..SimResponse::empty(seq)
        }
    }
}
