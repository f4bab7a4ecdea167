//! Runs the expert in closed loop on the real [`Simulator`] with the gantry2
//! profile, standing in for the daemon's servo loop.
//!
//! Every 100 ms the expert picks a pusher target from the simulator's state;
//! every 1 ms tick the target goes through the same [`JointSmoother`] the
//! daemon uses (ruckig, planning at `robot.limit_scale` of the hardware
//! limits, arriving at rest; gantry2's IK is the identity clamped onto the
//! table) and the smoothed set-point is sent to the emulated arm. The arm
//! checks the command stream against its reflex limits exactly as it checks
//! the daemon's, so a run that ends without a reflex is one the real stack
//! can follow.

use super::{Expert, Phase};
use crate::Simulator;
use ndap_config::{Config, RobotProfile};
use ndap_rt::kinematics::{JointLimits, MAX_DOF, TableFrame};
use ndap_rt::limits::{JointSmoother, LimitsError, TrackError};
use ndap_rt::task::Pose2;
use ndap_rt::wire::{JointCommand, mode, status};
use std::time::Instant;

/// Why the closed loop could not run.
#[derive(Debug, thiserror::Error)]
pub enum ClosedLoopError {
    #[error("robot.profile must be gantry2 for this driver, got {0:?}")]
    Profile(RobotProfile),
    #[error("smoother: {0}")]
    Limits(#[from] LimitsError),
    #[error("smoother: {0}")]
    Track(#[from] TrackError),
    #[error("simulator: {0}")]
    Sim(#[from] crate::simulator::SimError),
    #[error("the emulated arm stopped (fault code {fault}) at t = {time:.3} s")]
    ArmStopped { fault: u32, time: f64 },
}

/// One 10 Hz step of an episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceStep {
    /// Block pose at the decision (m, rad).
    pub block: Pose2,
    /// Measured pusher position at the decision, m.
    pub pusher: [f64; 2],
    /// The expert's target, m.
    pub target: [f64; 2],
    /// Goal coverage at the decision.
    pub coverage: f64,
    /// The expert's phase after the decision.
    pub phase: Phase,
    /// Wall-clock time of the decision, s.
    pub decide_seconds: f64,
}

/// What one episode did.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeOutcome {
    pub seed: u64,
    pub success: bool,
    /// Simulated time at success (or the episode's end), s.
    pub time: f64,
    pub final_coverage: f64,
    pub max_coverage: f64,
    /// Expert decisions made.
    pub decisions: u64,
    /// Wall-clock time spent in [`Expert::act`], s: total and worst.
    pub decide_seconds: f64,
    pub worst_decide_seconds: f64,
    /// The 10 Hz trace, one entry per decision, plus the final state (with
    /// `target` equal to its pusher) when `record` was set.
    pub trace: Vec<TraceStep>,
}

/// The simulator, the smoother and the command bookkeeping of a daemon.
pub struct GantryLoop {
    sim: Simulator,
    smoother: JointSmoother,
    table: TableFrame,
    seq: u64,
    goal: Pose2,
}

impl GantryLoop {
    /// A loop for a gantry2 `config` (its `[task]` decides the reset
    /// distribution, `[robot] limit_scale` the smoothing limits).
    pub fn new(config: &Config) -> Result<Self, ClosedLoopError> {
        if config.robot.profile != RobotProfile::Gantry2 {
            return Err(ClosedLoopError::Profile(config.robot.profile));
        }
        let sim = Simulator::new(config)?;
        let smoother = JointSmoother::new(
            &JointLimits::GANTRY2,
            config.robot.limit_scale,
            sim.tick_dt(),
        )?;
        Ok(Self {
            sim,
            smoother,
            table: TableFrame::default(),
            seq: 0,
            goal: ndap_rt::task::pusht::GOAL_POSE,
        })
    }

    pub fn simulator(&self) -> &Simulator {
        &self.sim
    }

    /// Runs the episode of `seed` (the task's seeded reset) until success
    /// or the task's time limit. The expert is reset first.
    pub fn run_episode(
        &mut self,
        expert: &mut Expert,
        seed: u64,
        record: bool,
    ) -> Result<EpisodeOutcome, ClosedLoopError> {
        self.sim.reset_seeded(seed)?;
        self.run(expert, seed, record)
    }

    /// Like [`Self::run_episode`] from a given start.
    pub fn run_from(
        &mut self,
        expert: &mut Expert,
        block: Pose2,
        pusher_xy: [f64; 2],
        record: bool,
    ) -> Result<EpisodeOutcome, ClosedLoopError> {
        self.sim.reset_to(block, pusher_xy)?;
        self.run(expert, 0, record)
    }

    fn run(
        &mut self,
        expert: &mut Expert,
        seed: u64,
        record: bool,
    ) -> Result<EpisodeOutcome, ClosedLoopError> {
        expert.reset();
        self.smoother.sync_to(&self.sim.state().q)?;
        // A new episode: the arm saw a teleport, so its command history starts over.
        self.sim.command_source_changed();
        let ticks_per_decision = (super::DECISION_PERIOD / self.sim.tick_dt()).round() as u64;
        let mut out = EpisodeOutcome {
            seed,
            success: false,
            time: 0.0,
            final_coverage: 0.0,
            max_coverage: 0.0,
            decisions: 0,
            decide_seconds: 0.0,
            worst_decide_seconds: 0.0,
            trace: Vec::new(),
        };
        let mut target = [0.0; 2];
        let mut k = 0u64;
        loop {
            let s = *self.sim.state();
            let block = Pose2::new(s.object_pose[0], s.object_pose[1], s.object_pose[2]);
            if s.status_flags & (status::REFLEX_STOP | status::COMMUNICATION_STOP) != 0 {
                return Err(ClosedLoopError::ArmStopped {
                    fault: s.fault_code,
                    time: self.sim.episode().ticks as f64 * self.sim.tick_dt(),
                });
            }
            let episode = *self.sim.episode();
            if episode.done() {
                out.success = episode.success;
                out.time = episode.ticks as f64 * self.sim.tick_dt();
                out.final_coverage = episode.coverage;
                out.max_coverage = episode.max_coverage;
                if record {
                    out.trace.push(TraceStep {
                        block,
                        pusher: s.ee_xy,
                        target: s.ee_xy,
                        coverage: s.coverage,
                        phase: expert.phase(),
                        decide_seconds: 0.0,
                    });
                }
                return Ok(out);
            }
            if k.is_multiple_of(ticks_per_decision) {
                let t0 = Instant::now();
                target = expert.act(block, s.ee_xy, self.goal);
                let dt = t0.elapsed().as_secs_f64();
                out.decisions += 1;
                out.decide_seconds += dt;
                out.worst_decide_seconds = out.worst_decide_seconds.max(dt);
                if record {
                    out.trace.push(TraceStep {
                        block,
                        pusher: s.ee_xy,
                        target,
                        coverage: s.coverage,
                        phase: expert.phase(),
                        decide_seconds: dt,
                    });
                }
            }
            // gantry2 IK: the joints are the table coordinates, clamped onto
            // the workspace.
            let (xy, _) = self.table.clamp_xy(target);
            let mut q_target = [0.0; MAX_DOF];
            q_target[..2].copy_from_slice(&xy);
            let mut q = [0.0; MAX_DOF];
            let mut dq = [0.0; MAX_DOF];
            self.smoother.track(&q_target, &mut q, &mut dq)?;
            self.seq += 1;
            let command = JointCommand {
                n_joints: 2,
                seq: self.seq,
                state_seq: s.seq,
                q,
                dq,
                mode_flags: mode::POSITION,
                ..JointCommand::zeroed()
            };
            self.sim.tick(Some(&command));
            k += 1;
        }
    }
}
