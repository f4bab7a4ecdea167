//! The config schema. Field names carry their unit (`_hz`, `_mm`, `_deg`,
//! `_s`) because an operator edits these files by hand and a bare number
//! invites unit mistakes. Internally ndap works in SI units (m, rad, s).

use crate::PhysicsConfig;
use serde::{Deserialize, Serialize};

/// The whole config file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    #[serde(rename = "loop", default)]
    pub servo_loop: LoopConfig,
    #[serde(default)]
    pub robot: RobotConfig,
    #[serde(default)]
    pub ipc: IpcConfig,
    #[serde(default)]
    pub sim: SimConfig,
    #[serde(default)]
    pub task: TaskConfig,
    #[serde(default)]
    pub safety: SafetyConfig,
    #[serde(default)]
    pub planner: PlannerConfig,
    #[serde(default)]
    pub mppi: MppiConfig,
    #[serde(default)]
    pub recorder: RecorderConfig,
    /// The directory relative weights paths are resolved against: the
    /// config file's own (`Config::load`), not a field of the file.
    #[serde(skip)]
    pub base_dir: std::path::PathBuf,
}

/// What wakes the servo loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Trigger {
    /// Absolute deadlines on CLOCK_MONOTONIC (`clock_nanosleep`, TIMER_ABSTIME).
    Clock,
    /// Wake on each new state message (ros2_control's blocking read mode).
    State,
    /// One cycle per simulator tick; used by deterministic evaluation.
    Lockstep,
}

/// `[loop]`: the servo loop and its real-time settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoopConfig {
    /// Servo rate, 10..=10000 Hz (1 kHz matches a Franka's control interface).
    pub rate_hz: u32,
    pub trigger: Trigger,
    /// SCHED_FIFO priority, 1..=99.
    pub priority: u8,
    /// CPU the servo thread is pinned to; `None` leaves placement to the kernel.
    pub cpu: Option<u32>,
    /// CPUs of ndapd's non-real-time threads (the control thread, the
    /// dump thread, and the planner unless `planner.cpu` places it); empty
    /// means every allowed CPU but `cpu`. See docs/operations.md, "CPU
    /// partitioning".
    pub control_cpus: Vec<u32>,
    /// Refuse to start when mlockall, SCHED_FIFO or the affinity cannot be had.
    pub require_rt: bool,
    /// After publishing a cycle's command, compute the next cycle's ruckig
    /// trajectory ahead when the next cycle's input is already known (on
    /// the servo thread, off the receive → publish path); the commands are
    /// bit for bit the same either way (docs/performance.md, "Which cycles
    /// are the tail").
    pub stage_trajectories: bool,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            rate_hz: 1000,
            trigger: Trigger::Clock,
            priority: 80,
            cpu: None,
            control_cpus: Vec::new(),
            require_rt: false,
            stage_trajectories: true,
        }
    }
}

/// The robot the daemon drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RobotProfile {
    /// 7-DoF Franka-Panda-like arm with a parallel gripper (0–80 mm).
    Panda7,
    /// 2-axis planar XY stage (the pusher of the classic Push-T setup).
    Gantry2,
}

impl RobotProfile {
    pub fn n_joints(self) -> usize {
        match self {
            RobotProfile::Panda7 => 7,
            RobotProfile::Gantry2 => 2,
        }
    }
    pub fn has_gripper(self) -> bool {
        matches!(self, RobotProfile::Panda7)
    }
    pub fn name(self) -> &'static str {
        match self {
            RobotProfile::Panda7 => "panda7",
            RobotProfile::Gantry2 => "gantry2",
        }
    }
}

/// `[robot]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotConfig {
    pub profile: RobotProfile,
    /// Fraction of the hardware velocity/acceleration/jerk limits the daemon
    /// plans with, 0.05..=1.0. Below 1 it leaves headroom so a command never
    /// grazes the arm's reflex thresholds.
    pub limit_scale: f64,
    /// Height of the pusher disk above the table, 0..=100 mm (for panda7 the
    /// flange sits a further 190 mm higher: the tool length).
    pub pusher_height_mm: f64,
}

impl Default for RobotConfig {
    fn default() -> Self {
        Self {
            profile: RobotProfile::Panda7,
            limit_scale: 0.5,
            pusher_height_mm: 10.0,
        }
    }
}

/// `[ipc]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IpcConfig {
    /// Instance name; services are `ndap/<instance>/state`, `…/command`,
    /// `…/control`, `…/sim`. 1..=32 characters of `[A-Za-z0-9_-]`.
    pub instance: String,
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self {
            instance: "default".to_string(),
        }
    }
}

impl IpcConfig {
    pub fn service(&self, leaf: &str) -> String {
        format!("ndap/{}/{}", self.instance, leaf)
    }
}

/// How ndap-sim advances time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SimMode {
    /// Ticks on absolute wall-clock deadlines.
    Realtime,
    /// Waits for one command per tick: deterministic, faster than real time.
    Lockstep,
}

/// `[sim]`: the simulator harness.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Arm emulation rate, 100..=10000 Hz.
    pub rate_hz: u32,
    pub mode: SimMode,
    pub seed: u64,
    /// Consecutive missed commands after which the arm stops, 1..=1000
    /// (a Franka stops after 20).
    pub missed_command_limit: u32,
    /// Joint servo bandwidth: how fast the joints follow the commanded
    /// positions, 1..=1000 Hz.
    pub servo_bandwidth_hz: f64,
    /// Gripper speed, 1..=200 mm/s.
    pub gripper_speed_mm_s: f64,
    /// Reproduce the reference Push-T's centre-of-gravity and inertia quirks.
    pub reference_quirks: bool,
    /// In lockstep, how long a tick waits for its command before counting a
    /// miss, 1..=60000 ms.
    pub lockstep_timeout_ms: u32,
    /// CPU `ndap-sim --realtime` pins itself to (the robot's stand-in
    /// shares the servo thread's CPU in the two-CPU partition); `None`
    /// leaves placement to the kernel.
    pub cpu: Option<u32>,
    /// `[sim.physics]`: friction, mass properties, pusher size, damping.
    pub physics: PhysicsConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            rate_hz: 1000,
            mode: SimMode::Realtime,
            seed: 0,
            missed_command_limit: 20,
            servo_bandwidth_hz: 60.0,
            gripper_speed_mm_s: 50.0,
            reference_quirks: true,
            lockstep_timeout_ms: 1000,
            cpu: None,
            physics: PhysicsConfig::default(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TaskName {
    PushT,
    /// Push-T's table and block with a slot fixture at the goal: success
    /// is the T seated in the slot (`ndap_rt::task::insertt`).
    InsertT,
}

impl TaskName {
    pub const ALL: [TaskName; 2] = [TaskName::PushT, TaskName::InsertT];

    pub fn name(self) -> &'static str {
        match self {
            TaskName::PushT => "push-t",
            TaskName::InsertT => "insert-t",
        }
    }

    /// The file name of the task's shipped diffusion policy (in
    /// `models/weights/`; docs/results.md, "Shipped weights"). The
    /// dynamics model is the same for both tasks.
    pub fn shipped_policy(self) -> &'static str {
        match self {
            TaskName::PushT => "pusht_fewshot_trim_2step.safetensors",
            TaskName::InsertT => "insertt_fewshot_handover_2step.safetensors",
        }
    }

    /// The shipped `planner.policy_candidates` of the task. Push-T chooses
    /// among 8 samples with a learned dynamics model (NDAP 0.807 with 4,
    /// 0.850 with 8 over 300 episodes with the trim-pauses policy on the
    /// selector's own model: docs/results.md, "Pauses"); Insert-T runs its
    /// policy alone, because the models have never seen the slot's walls
    /// (0.94 → 0.89 with 4): docs/results.md, "Choosing among the policy's
    /// samples again".
    pub fn shipped_policy_candidates(self) -> u32 {
        match self {
            TaskName::PushT => 8,
            TaskName::InsertT => 1,
        }
    }

    /// The task called `name`, or an error that lists the valid names.
    pub fn parse(name: &str) -> Result<TaskName, String> {
        Self::ALL
            .into_iter()
            .find(|t| t.name() == name)
            .ok_or_else(|| "unknown task; valid tasks: push-t, insert-t".to_string())
    }
}

/// Where episode resets draw the object's initial pose from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ResetDistribution {
    /// The reference Push-T distribution (block xy in 100..400 mm, uniform angle).
    Reference,
    /// Uniform inside `[task.region]` (the few-shot support region).
    Region,
}

/// `[task.region]`: a box in (x, y, θ) around a centre pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RegionConfig {
    pub x_mm: f64,
    pub y_mm: f64,
    pub theta_deg: f64,
    pub half_width_x_mm: f64,
    pub half_width_y_mm: f64,
    pub half_width_theta_deg: f64,
}

impl Default for RegionConfig {
    fn default() -> Self {
        // Close to the goal, but not on it, so the policy has work to do.
        Self {
            x_mm: 200.0,
            y_mm: 300.0,
            theta_deg: 0.0,
            half_width_x_mm: 25.0,
            half_width_y_mm: 25.0,
            half_width_theta_deg: 20.0,
        }
    }
}

/// `[task]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TaskConfig {
    pub name: TaskName,
    /// Episode length, 1..=600 s (the reference uses 30 s).
    pub max_seconds: f64,
    /// Coverage above which an episode succeeds, 0.5..=1.0.
    pub success_coverage: f64,
    pub reset: ResetDistribution,
    pub region: RegionConfig,
}

impl Config {
    /// Points the config at the task called `name`: a task other than the
    /// config's gets that task's shipped settings ([`TaskConfig::defaults_for`],
    /// e.g. insert-t's region, which push-t's would overlap the fixture of)
    /// and its shipped policy ([`TaskName::shipped_policy`]), in the
    /// directory of the configured `planner.policy_weights` (where the
    /// config keeps the shipped weights: `../models/weights/` in the
    /// repository, the install prefix's when installed); the same task
    /// keeps the config's own `[task]` and policy.
    pub fn select_task(&mut self, name: &str) -> Result<(), String> {
        let task = TaskName::parse(name)?;
        if task != self.task.name {
            self.task = TaskConfig::defaults_for(task);
            let policy = std::path::Path::new(&self.planner.policy_weights);
            self.planner.policy_weights = policy
                .with_file_name(task.shipped_policy())
                .display()
                .to_string();
            self.planner.policy_candidates = task.shipped_policy_candidates();
        }
        Ok(())
    }
}

impl TaskConfig {
    /// The shipped settings of `name`: Insert-T's few-shot region lies
    /// below and right of the slot, the stem already pointing at it, so the
    /// policy's job is the approach and the insertion.
    pub fn defaults_for(name: TaskName) -> Self {
        match name {
            TaskName::PushT => Self::default(),
            TaskName::InsertT => Self {
                name,
                region: RegionConfig {
                    x_mm: 340.0,
                    y_mm: 172.0,
                    theta_deg: 45.0,
                    half_width_x_mm: 20.0,
                    half_width_y_mm: 20.0,
                    half_width_theta_deg: 15.0,
                },
                ..Self::default()
            },
        }
    }
}

impl Default for TaskConfig {
    fn default() -> Self {
        Self {
            name: TaskName::PushT,
            max_seconds: 30.0,
            success_coverage: 0.95,
            reset: ResetDistribution::Reference,
            region: RegionConfig::default(),
        }
    }
}

/// `[safety]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// Cycles without a new state sequence number before the daemon brakes
    /// and faults, 1..=10000.
    pub stale_cycles: u32,
    /// Leave FAULT for IDLE by itself once fresh, valid state returns.
    pub auto_recover: bool,
    /// Largest accepted |joint velocity| in a state, as a multiple of the
    /// hardware limit, 1.0..=10.0; beyond it a state is rejected as corrupt.
    pub state_velocity_tolerance: f64,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            stale_cycles: 50,
            auto_recover: false,
            state_velocity_tolerance: 1.5,
        }
    }
}

/// Which planner RUN drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlannerMethod {
    /// The distilled diffusion policy alone.
    Dp,
    /// MPPI on the learned dynamics, targeting the task goal.
    Mppi,
    /// NDAP: MPPI toward the support region's centre, the policy inside it.
    Ndap,
}

impl PlannerMethod {
    pub fn name(self) -> &'static str {
        match self {
            PlannerMethod::Dp => "dp",
            PlannerMethod::Mppi => "mppi",
            PlannerMethod::Ndap => "ndap",
        }
    }
}

/// What `method = "mppi"` plans toward.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MppiTarget {
    /// The task's goal pose (the paper's model-based planning baseline).
    Goal,
    /// The support region's centre s_R, stored with the policy weights
    /// (what NDAP's MPPI mode does).
    Region,
}

/// `[planner]`: the 10 Hz planner task and the models it loads at start-up.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerConfig {
    pub method: PlannerMethod,
    /// Planner rate, 1..=50 Hz (the models are trained at 10 Hz).
    pub rate_hz: u32,
    /// Diffusion-policy weights (safetensors with metadata); relative paths
    /// are relative to the config file's directory (`paths.rs`).
    pub policy_weights: String,
    /// Dynamics-model weights for MPPI.
    pub dynamics_weights: String,
    /// Dynamics-model weights the policy's chunk selector rolls its
    /// candidates out on (read only with `policy_candidates` > 1; may name
    /// the same file as `dynamics_weights`). The selector rolls out a
    /// handful of sequences, not MPPI's thousands, so it can afford a
    /// larger, more precise model.
    pub select_dynamics_weights: String,
    /// CPU the planner thread is pinned to; `None` leaves placement to the kernel.
    pub cpu: Option<u32>,
    pub mppi_target: MppiTarget,
    /// The diffusion policy samples a new chunk every this many planner
    /// ticks; 0 means the policy's own `n_action_steps` (DP's default, 8).
    /// Fewer closes the loop sooner at the cost of more network runs.
    pub policy_replan_steps: u32,
    /// Chunks the policy samples per replan; with more than 1, each is
    /// rolled out on the selector's dynamics model
    /// (`select_dynamics_weights`) and the one ending nearest the goal is
    /// executed. 1 runs the policy alone; 8 is the shipped push-t default
    /// ([`TaskName::shipped_policy_candidates`]; docs/results.md, "Pauses").
    pub policy_candidates: u32,
    /// NDAP: planner ticks the block may stay outside the demonstrations'
    /// state tube (and outside R) before MPPI takes back over, 1..=600.
    pub fallback_ticks: u32,
}

impl PlannerConfig {
    /// `task`'s shipped policy, seen from a config file in config/.
    pub fn shipped_policy_path(task: TaskName) -> String {
        format!("../models/weights/{}", task.shipped_policy())
    }
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            method: PlannerMethod::Dp,
            rate_hz: 10,
            policy_weights: Self::shipped_policy_path(TaskName::PushT),
            dynamics_weights: "../models/weights/pusht_dynamics.safetensors".into(),
            select_dynamics_weights: "../models/weights/pusht_select_dynamics.safetensors".into(),
            cpu: None,
            mppi_target: MppiTarget::Goal,
            policy_replan_steps: 4,
            policy_candidates: TaskName::PushT.shipped_policy_candidates(),
            // models/src/ndap/handoff.rs DEFAULT_EXIT_TICKS (docs/results.md,
            // "Falling back sooner").
            fallback_ticks: 5,
        }
    }
}

/// `[mppi]`: the sampling planner on the learned dynamics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MppiConfig {
    /// Sampled action sequences per iteration (K), 8..=8192.
    pub samples: u32,
    /// Planning horizon in 10 Hz steps (H), 1..=64.
    pub horizon_steps: u32,
    /// Update iterations per replan, 1..=32 (each warm-starts the next).
    pub iterations: u32,
    /// Temperature λ of the exponential weights, as a fraction of each
    /// iteration's cost spread (max − min): weights exp(−(c − min)/(λ·spread)).
    /// 1e-3..=10.
    pub temperature: f64,
    /// Standard deviation of the action noise per step, 0.1..=200 mm.
    pub noise_sigma_mm: f64,
    /// Correlation of consecutive noise steps (AR(1) coefficient), 0..=0.99.
    pub noise_correlation: f64,
    /// Largest pusher-target move per 10 Hz step, 1..=100 mm (the action bound).
    pub max_step_mm: f64,
    /// Cost weights: object pose (keypoint) error, the closest the pusher
    /// comes to the object over the horizon, and action smoothness; each
    /// 0..=1000.
    pub weight_pose: f64,
    pub weight_approach: f64,
    pub weight_smooth: f64,
    /// Planning into R: the keypoint distance to s_R, relative to the
    /// distance to R (a tie-breaker toward R's centre), 0..=10.
    pub weight_center: f64,
    /// Planning into R: the terminal cost of a pusher not lined up behind
    /// the block on the way to R, 0..=1000.
    pub weight_behind: f64,
    /// Shift the previous plan into the next replan (off: every replan
    /// starts from the pusher at rest; for measuring the warm start).
    pub warm_start: bool,
    /// Push primitives among the K samples of each replan's first
    /// iteration (0 = off): contacts on the T's faces reached around the
    /// block, then pushed (models/src/mppi/primitives.rs). The best one
    /// replaces the plan only when it beats every perturbed plan.
    pub primitives: u32,
    /// Steps at the start of the warm-started plan that a replan keeps as
    /// they are, 0..=4 (0: off). With 1, a replan leaves alone the step the
    /// servo loop executes while the replan runs and plans from the step
    /// after it, so a chunk that arrives late (a live planner's latency,
    /// below one period) changes no target mid-step. The price is one
    /// period of reaction. docs/planner.md, "Late chunks".
    pub committed_steps: u32,
    /// Seed of the sampling noise (each episode mixes in its own seed).
    pub seed: u64,
}

impl Default for MppiConfig {
    fn default() -> Self {
        Self {
            samples: 256,
            horizon_steps: 20,
            iterations: 2,
            temperature: 0.1,
            noise_sigma_mm: 8.0,
            noise_correlation: 0.5,
            max_step_mm: 25.0,
            weight_pose: 1.0,
            weight_approach: 3.0,
            weight_smooth: 0.05,
            weight_center: 0.1,
            weight_behind: 1.0,
            warm_start: true,
            primitives: 32,
            committed_steps: 0,
            seed: 0,
        }
    }
}

/// `[recorder]`: the flight recorder, a preallocated ring of the last
/// cycles (inputs, command, mode, timings) dumped to a file on FAULT and on
/// `ndapctl dump` (docs/flight-recorder.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderConfig {
    /// Seconds of servo cycles kept, 0..=60 (0 turns the recorder off). The
    /// ring holds `seconds × loop.rate_hz` records of 880 bytes, allocated
    /// and touched at start-up: 10 s at 1 kHz is 8.8 MB.
    pub seconds: f64,
    /// Directory the dumps are written to (created if missing).
    pub dump_dir: String,
    /// Dump automatically when the supervisor enters FAULT, and when the
    /// arm stops by itself without a FAULT (a communication stop in RUN).
    pub dump_on_fault: bool,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            seconds: 10.0,
            dump_dir: "/var/tmp/ndap".into(),
            dump_on_fault: true,
        }
    }
}

impl RecorderConfig {
    /// Records the ring holds at `rate_hz` (0: the recorder is off).
    pub fn capacity(&self, rate_hz: u32) -> usize {
        (self.seconds * f64::from(rate_hz)).round() as usize
    }
}
