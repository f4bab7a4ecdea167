//! In-process lockstep episodes: the simulator core and the servo-cycle
//! controller, stepped one tick each, with a planner stepped every planner
//! period. Nothing here reads a port, and the only clock read (timing each
//! planner step, [`PlannerTimes`]) never feeds back, so an episode is a pure
//! function of (config, initial state, planner seed), which is what makes
//! data collection and evaluation reproducible.
//!
//! It runs the same code the processes run (`ndap_sim::Simulator` is the
//! core of ndap-sim, [`Controller`] the core of ndapd's servo loop), minus
//! iceoryx2: the planner's output goes through the controller's chunk,
//! IK, ruckig and the limits, and the emulated arm's reflexes stay armed. An
//! episode with a reflex stop is reported as such, never silently
//! continued.

use crate::mcap_export::{EpisodeExtras, PlannerStep, StepOutcome};
use ndap_config::Config;
use ndap_config::perturb::{PerturbSpec, Perturbation};
use ndap_models::data::Trajectory;
use ndap_models::obs::action_from_m;
use ndap_models::planner::{PlanMode, Planner};
use ndap_models::region::SupportRegion;
use ndap_rt::plan::TaskState;
use ndap_rt::recorder::{CycleRecord, Dump, FlightRecorder};
use ndap_rt::stats::Histogram;
use ndap_rt::supervisor::{Request, SupervisorState};
use ndap_rt::task::Pose2;
use ndap_rt::wire::{monotonic_ns, status, thread_cpu_ns};
use ndap_sim::Simulator;
use ndap_sim::episode::InitialState;
use serde::Serialize;
use std::path::Path;
use std::sync::Arc;

use ndap_daemon::controller::{Controller, Event};
use ndap_daemon::handoff::{ChunkInbox, ChunkMsg, PlannerInput};
use ndap_daemon::planner_task::{PlanClock, PlannerDriver};

/// Servo cycles allowed for the daemon to accept its first state and start
/// RUN after a reset.
const START_CYCLES: u32 = 50;
/// Servo cycles allowed to brake to rest at the end of an episode.
const STOP_CYCLES: u32 = 10_000;

#[derive(Debug, thiserror::Error)]
pub enum LockstepError {
    #[error("the simulator could not start: {0}")]
    Sim(#[from] ndap_sim::simulator::SimError),
    #[error("the controller did not enter RUN after a reset (state {0})")]
    NotRunning(&'static str),
    #[error("cannot record the episode as MCAP: {0}")]
    Export(String),
}

/// One finished episode.
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct EpisodeResult {
    pub seed: u64,
    /// Initial block pose (x mm, y mm, θ deg) and pusher (mm).
    pub initial_block: [f64; 3],
    pub initial_pusher: [f64; 2],
    pub success: bool,
    pub max_coverage: f64,
    pub final_coverage: f64,
    /// Simulated seconds until coverage first exceeded the threshold.
    pub time_to_success_s: Option<f64>,
    pub seconds: f64,
    /// Planner steps whose output was discarded (NaN, invalid chunk).
    pub planner_errors: u64,
    /// Times the chunk ran out before a new one came.
    pub chunks_exhausted: u64,
    /// Changes of the planner's mode (NDAP: MPPI ⇄ policy).
    pub mode_switches: u64,
    /// The arm's reflex stopped the episode (a limit broken): a bug, if ever.
    pub reflex_stop: bool,
    /// The episode ended in RUN (no fault, no brake).
    pub completed_in_run: bool,
    /// With a region to watch: simulated seconds until the block first was
    /// inside it, and whether it was inside at the end.
    pub entered_region_s: Option<f64>,
    pub inside_region_at_end: Option<bool>,
    /// With `--perturb`: the physics values this episode drew.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub physics: Option<Perturbation>,
    /// With `--record-mcap`: the episode's MCAP file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mcap: Option<String>,
    #[serde(skip)]
    pub trajectory: Option<Trajectory>,
    /// With a trajectory: the planner mode that made each of its actions
    /// (NDAP alternates MPPI and the policy).
    #[serde(skip)]
    pub trajectory_modes: Vec<PlanMode>,
    /// With [`LockstepRig::record_episodes`]: every servo cycle of the
    /// episode and every planner step.
    #[serde(skip)]
    pub recording: Option<EpisodeRecording>,
    /// How long each planner step took on this machine (not part of the
    /// outcome, so not written: the same seeds give the same episode, not
    /// the same times).
    #[serde(skip)]
    pub planner_times: PlannerTimes,
}

/// The planner's steps of an episode timed as ndapd times them
/// (`daemon/src/planner_task.rs`: every period that stepped, its wall time
/// and the thread's CPU time), and the CPU time split by the mode that
/// stepped: the work ndapd's planner thread does, on the states of a real
/// episode, without the daemon around it.
#[derive(Debug, Clone, Copy, Default)]
pub struct PlannerTimes {
    pub wall: Histogram,
    pub cpu: Histogram,
    pub cpu_mppi: Histogram,
    pub cpu_policy: Histogram,
}

impl PlannerTimes {
    fn record(&mut self, mode: PlanMode, wall_ns: u64, cpu_ns: u64) {
        self.wall.record(wall_ns);
        self.cpu.record(cpu_ns);
        match mode {
            PlanMode::Mppi => self.cpu_mppi.record(cpu_ns),
            PlanMode::Policy | PlanMode::Scripted => self.cpu_policy.record(cpu_ns),
        }
    }

    pub fn merge(&mut self, other: &PlannerTimes) {
        self.wall.merge(&other.wall);
        self.cpu.merge(&other.cpu);
        self.cpu_mppi.merge(&other.cpu_mppi);
        self.cpu_policy.merge(&other.cpu_policy);
    }
}

/// One episode's servo cycles (from the simulator's reset to the end) and
/// planner steps, for an MCAP recording.
#[derive(Debug, Clone)]
pub struct EpisodeRecording {
    pub records: Vec<CycleRecord>,
    pub planner_steps: Vec<PlannerStep>,
    /// The ring the records were kept in (records).
    pub capacity: usize,
}

/// Cycles of slack in an episode's ring beyond its time limit (the start-up
/// cycles before RUN and the episode's last cycle).
const RECORDING_SLACK_CYCLES: usize = START_CYCLES as usize + 100;

/// Servo cycles between a planner step and the controller taking its
/// chunk, by the mode that made it: a live ndapd's MPPI replan takes
/// 10–25 ms, its policy step about 1 ms, so one delay for both would
/// overstate the policy's.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ChunkDelay {
    pub mppi_cycles: u64,
    pub policy_cycles: u64,
}

impl ChunkDelay {
    /// The same delay for every chunk.
    pub fn uniform(cycles: u64) -> Self {
        Self {
            mppi_cycles: cycles,
            policy_cycles: cycles,
        }
    }

    /// The delay of a chunk made in `mode` (a scripted planner's counts as
    /// the policy's).
    pub fn of(&self, mode: PlanMode) -> u64 {
        match mode {
            PlanMode::Mppi => self.mppi_cycles,
            PlanMode::Policy | PlanMode::Scripted => self.policy_cycles,
        }
    }
}

/// A simulator and a controller that run episodes back to back, as the two
/// processes would across `ndap-sim` resets.
pub struct LockstepRig {
    config: Config,
    sim: Simulator,
    controller: Controller,
    /// End an episode the moment the block is inside the watched region
    /// (reach-R measurements: what happens after is not measured).
    stop_in_region: bool,
    /// Servo cycles between a planner step and the controller taking its
    /// chunk (0: at once, as ndapd's servo thread does in lockstep). Stands
    /// in for a live planner's latency: the chunk keeps its schedule (it is
    /// taken with that age), and the previous chunk runs meanwhile.
    chunk_delay: ChunkDelay,
    /// With [`Self::record_episodes`]: the controller's flight recorder.
    recorder: Option<Arc<FlightRecorder>>,
}

impl LockstepRig {
    pub fn new(config: &Config) -> Result<Self, LockstepError> {
        Ok(Self {
            config: config.clone(),
            sim: Simulator::new(config)?,
            controller: Controller::new(config),
            stop_in_region: false,
            chunk_delay: ChunkDelay::default(),
            recorder: None,
        })
    }

    /// Keeps every episode's servo cycles and planner steps from now on (in
    /// [`EpisodeResult::recording`]). The controller gets a flight recorder
    /// sized to one episode: `task.max_seconds` of cycles plus the start-up
    /// (an episode cannot be longer), which bounds a recording's size.
    pub fn record_episodes(&mut self) {
        let rate = f64::from(self.config.servo_loop.rate_hz);
        let capacity =
            (self.config.task.max_seconds * rate).ceil() as usize + RECORDING_SLACK_CYCLES;
        let rec = FlightRecorder::new(capacity);
        self.controller
            .attach_recorder(rec.writer().expect("a new recorder's writer"));
        self.recorder = Some(rec);
    }

    /// End each episode when the block enters the watched region.
    pub fn set_stop_in_region(&mut self, stop: bool) {
        self.stop_in_region = stop;
    }

    /// Hand every chunk to the controller this long after the planner step
    /// that made it (see the field).
    pub fn set_chunk_delay(&mut self, delay: ChunkDelay) {
        self.chunk_delay = delay;
    }

    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The arm's servo bandwidth and the object physics of the episodes
    /// from the next one on (a perturbed world; see
    /// `ndap_sim::Simulator::set_physics`).
    pub fn set_physics(&mut self, sim: &ndap_config::SimConfig) -> Result<(), LockstepError> {
        Ok(self.sim.set_physics(sim)?)
    }

    /// The controller, e.g. to attach a flight recorder before the first
    /// episode.
    pub fn controller_mut(&mut self) -> &mut Controller {
        &mut self.controller
    }

    /// Runs one episode from `init` with `planner`; `record` keeps the 10 Hz
    /// states and executed targets.
    pub fn run_episode(
        &mut self,
        seed: u64,
        init: InitialState,
        planner: &mut dyn Planner,
        record: bool,
        region: Option<&SupportRegion>,
    ) -> Result<EpisodeResult, LockstepError> {
        let mut exhausted = 0u64;
        let mut on_event = |e: Event| {
            if let Event::ChunkExhausted { .. } = e {
                exhausted += 1;
            }
        };
        // Stop whatever ran before (the previous episode ends in RUN) and
        // let it brake to IDLE *before* the reset, so every episode starts
        // the same way: one cycle to take the new state, then START.
        if self
            .controller
            .request(Request::Stop, &mut on_event)
            .is_ok()
        {
            self.cycle_until_idle(STOP_CYCLES, &mut on_event);
        }
        self.sim.reset(init, self.sim.episode().index + 1)?;
        // A recording starts with the reset (the previous episode's braking
        // belongs to that one).
        let first_cycle = self.controller.counters().cycles;
        let mut steps = self.recorder.as_ref().map(|_| Vec::new());
        let started = self.cycle_until_idle(START_CYCLES, &mut on_event)
            && self
                .controller
                .request(Request::Start, &mut on_event)
                .is_ok();
        if !started {
            return Err(LockstepError::NotRunning(
                self.controller.supervisor().state().name(),
            ));
        }
        // Episode time is counted from RUN; the few start-up ticks before
        // it (IDLE holds the arm still) do count against the episode limit.
        let start_tick = self.sim.episode().ticks;

        let mut modes = Vec::new();
        let mut traj = record.then(|| Trajectory {
            states: Vec::new(),
            actions: Vec::new(),
            success: false,
            max_coverage: 0.0,
            seed,
        });
        // The daemon's planner hand-off, stepped inline as ndapd's servo
        // thread steps it in lockstep: the same driver (RUN bookkeeping,
        // ticks, mode switches, chunk numbers), the same clock, the same
        // inbox (a chunk is taken once, and only for its RUN).
        let mut driver = PlannerDriver::new(planner).with_episode_seed(seed);
        let mut clock = PlanClock::new(self.config.servo_loop.rate_hz, self.config.planner.rate_hz);
        let mut inbox = ChunkInbox::default();
        // With a chunk delay: the newest chunk and the cycle it is due
        // (a newer one replaces it, as the daemon's seqlock would).
        let mut late: Option<(u64, ChunkMsg)> = None;
        let mut refused = 0u64;
        let mut reflex = false;
        let mut time_to_success = None;
        let mut entered_region = None;
        let mut planner_times = PlannerTimes::default();
        let dt = self.sim.tick_dt();
        loop {
            let input = PlannerInput::of(&self.controller);
            if clock.due(&input) {
                let state = input.state.unwrap_or(TaskState {
                    block: pose_of(self.sim.state().object_pose),
                    pusher_xy: self.sim.state().ee_xy,
                });
                if let Some(r) = region
                    && entered_region.is_none()
                    && r.contains(&state.block, 0.0)
                {
                    entered_region = Some((self.sim.episode().ticks - start_tick) as f64 * dt);
                }
                let (wall0, cpu0) = (monotonic_ns(), thread_cpu_ns());
                let stepped = driver.on_period(&input);
                let (wall, cpu) = (
                    monotonic_ns().saturating_sub(wall0),
                    thread_cpu_ns().saturating_sub(cpu0),
                );
                if let Some(step) = stepped {
                    planner_times.record(step.mode, wall, cpu);
                    let delay = self.chunk_delay.of(step.mode);
                    let outcome = match &step.result {
                        // Held for its delay; a refusal on delivery is
                        // counted then (the step's record says it planned).
                        Ok(Some(msg)) if delay > 0 => {
                            let due = self.controller.counters().cycles + delay;
                            late = Some((due, *msg));
                            StepOutcome::NewChunk
                        }
                        Ok(Some(msg)) => match inbox.take(msg, &mut self.controller) {
                            Some(Ok(())) => StepOutcome::NewChunk,
                            _ => {
                                refused += 1;
                                StepOutcome::Refused
                            }
                        },
                        Ok(None) => StepOutcome::Keep,
                        Err(_) => StepOutcome::Error,
                    };
                    if let Some(steps) = steps.as_mut() {
                        steps.push(PlannerStep {
                            // The cycle about to run: the one the chunk goes with.
                            cycle: self.controller.counters().cycles,
                            tick: step.tick,
                            mode: step.mode,
                            outcome,
                        });
                    }
                    if let (Some(t), Some(executed)) =
                        (traj.as_mut(), self.controller.next_chunk_target())
                    {
                        t.states.push(state.to_row());
                        modes.push(step.mode);
                        // A DART demonstrator executes a perturbed target and
                        // labels the step with the one it intended.
                        t.actions.push(action_from_m(
                            driver.planner().recorded_target_m().unwrap_or(executed),
                        ));
                    }
                }
            }
            if let Some((due, msg)) = late
                && self.controller.counters().cycles >= due
            {
                late = None;
                if !matches!(inbox.take(&msg, &mut self.controller), Some(Ok(()))) {
                    refused += 1;
                }
            }
            let cmd = self
                .controller
                .cycle(Some(self.sim.state()), &mut on_event)
                .copied();
            let s = self.sim.tick(cmd.as_ref());
            if s.status_flags & status::REFLEX_STOP != 0 {
                reflex = true;
            }
            let ep = self.sim.episode();
            if ep.success && time_to_success.is_none() {
                time_to_success = Some((ep.ticks - start_tick) as f64 * dt);
            }
            if ep.done() || reflex || (self.stop_in_region && entered_region.is_some()) {
                break;
            }
        }
        let ep = *self.sim.episode();
        let final_state = self.controller.task_state().unwrap_or(TaskState {
            block: pose_of(self.sim.state().object_pose),
            pusher_xy: self.sim.state().ee_xy,
        });
        if let Some(t) = traj.as_mut() {
            // States and actions pair up per tick; the final state closes it.
            t.states.truncate(t.actions.len());
            t.states.push(final_state.to_row());
            t.success = ep.success;
            t.max_coverage = ep.max_coverage as f32;
        }
        let recording = match (&self.recorder, steps) {
            (Some(rec), Some(planner_steps)) => {
                let mut records = rec.snapshot().values;
                records.retain(|r| r.cycle >= first_cycle);
                Some(EpisodeRecording {
                    records,
                    planner_steps,
                    capacity: rec.capacity(),
                })
            }
            _ => None,
        };
        Ok(EpisodeResult {
            seed,
            initial_block: [
                init.block.x * 1e3,
                init.block.y * 1e3,
                init.block.theta.to_degrees(),
            ],
            initial_pusher: [init.pusher_xy[0] * 1e3, init.pusher_xy[1] * 1e3],
            success: ep.success,
            max_coverage: ep.max_coverage,
            final_coverage: ep.coverage,
            time_to_success_s: time_to_success,
            seconds: (ep.ticks - start_tick) as f64 * dt,
            planner_errors: driver.counters().errors + refused,
            chunks_exhausted: exhausted,
            mode_switches: driver.counters().mode_switches,
            reflex_stop: reflex,
            completed_in_run: self.controller.supervisor().state() == SupervisorState::Run,
            entered_region_s: entered_region,
            inside_region_at_end: region.map(|r| r.contains(&final_state.block, 0.0)),
            physics: None,
            mcap: None,
            trajectory: traj,
            trajectory_modes: modes,
            recording,
            planner_times,
        })
    }
}

impl LockstepRig {
    /// Steps controller and simulator together until the supervisor is
    /// IDLE (at most `limit` cycles); whether it got there.
    fn cycle_until_idle(&mut self, limit: u32, on_event: &mut impl FnMut(Event)) -> bool {
        for _ in 0..limit {
            let cmd = self
                .controller
                .cycle(Some(self.sim.state()), on_event)
                .copied();
            self.sim.tick(cmd.as_ref());
            if self.controller.supervisor().state() == SupervisorState::Idle {
                return true;
            }
        }
        false
    }
}

fn pose_of(p: [f64; 3]) -> Pose2 {
    Pose2::new(p[0], p[1], p[2])
}

/// A batch of independent episodes for [`run_parallel`].
pub struct EpisodeBatch<'a> {
    pub config: &'a Config,
    pub episodes: &'a [(u64, InitialState)],
    pub threads: usize,
    /// Keep each episode's 10 Hz trajectory.
    pub record: bool,
    /// Watch when the block enters this region.
    pub region: Option<&'a SupportRegion>,
    /// End each episode when the block enters `region`.
    pub stop_in_region: bool,
    /// Draw each episode's physics from these ranges with its seed.
    pub perturb: Option<&'a PerturbSpec>,
    /// Write each episode as an MCAP file (see [`McapEpisodes`]).
    pub mcap: Option<McapEpisodes<'a>>,
    /// Hand each chunk over this long after its planner step (a live
    /// planner's latency; see [`LockstepRig::set_chunk_delay`]).
    pub chunk_delay: ChunkDelay,
}

impl<'a> EpisodeBatch<'a> {
    /// A batch that keeps every episode's trajectory (data collection and
    /// fit checks) and nothing else: no region, no perturbation, no MCAP.
    pub fn recorded(
        config: &'a Config,
        episodes: &'a [(u64, InitialState)],
        threads: usize,
    ) -> Self {
        Self {
            config,
            episodes,
            threads,
            record: true,
            region: None,
            stop_in_region: false,
            perturb: None,
            mcap: None,
            chunk_delay: ChunkDelay::default(),
        }
    }
}

/// Where [`run_parallel`] writes one MCAP per episode:
/// `<dir>/<prefix>seed<seed>.mcap`.
#[derive(Debug, Clone, Copy)]
pub struct McapEpisodes<'a> {
    pub dir: &'a Path,
    pub prefix: &'a str,
}

impl McapEpisodes<'_> {
    pub fn path(&self, seed: u64) -> std::path::PathBuf {
        self.dir.join(format!("{}seed{seed}.mcap", self.prefix))
    }
}

/// Writes `r`'s recording (taken out of it) as an MCAP file, off the
/// episode: the dump's topics plus the planner steps, the episode's result
/// as metadata.
pub fn write_episode_mcap(
    config: &Config,
    r: &mut EpisodeResult,
    path: &Path,
) -> Result<u64, LockstepError> {
    let rec = r.recording.take().ok_or_else(|| {
        LockstepError::Export("the episode was not recorded (LockstepRig::record_episodes)".into())
    })?;
    let dump = Dump {
        header: ndap_daemon::recording::header_for(
            config,
            rec.capacity,
            ndap_rt::recorder::reason::TEST,
        ),
        records: rec.records,
        checkpoints: Vec::new(),
    };
    r.mcap = Some(path.display().to_string());
    let result = serde_json::to_value(&*r).map_err(|e| LockstepError::Export(e.to_string()))?;
    crate::mcap_export::write_mcap_file(
        path,
        &dump,
        Some(&EpisodeExtras {
            planner_steps: &rec.planner_steps,
            result: &result,
        }),
    )
    .map_err(|e| LockstepError::Export(e.to_string()))?;
    std::fs::metadata(path)
        .map(|m| m.len())
        .map_err(|e| LockstepError::Export(format!("{}: {e}", path.display())))
}

/// Runs the batch on `threads` rigs in parallel (each with its own planner
/// from `make_planner`), calling `on_done` in completion order. Results come
/// back in episode order; `stop` ends the run early (Ctrl-C), leaving `None`
/// for episodes not run. Episodes are independent, so the split over threads
/// does not change any result.
pub fn run_parallel<F>(
    batch: &EpisodeBatch<'_>,
    make_planner: F,
    on_done: &(dyn Fn(usize, &EpisodeResult) + Sync),
    stop: &std::sync::atomic::AtomicBool,
) -> Result<Vec<Option<EpisodeResult>>, LockstepError>
where
    F: Fn() -> Box<dyn Planner> + Sync,
{
    let EpisodeBatch {
        config,
        episodes,
        threads,
        record,
        region,
        stop_in_region,
        perturb,
        mcap,
        chunk_delay,
    } = *batch;
    use std::sync::Mutex;
    use std::sync::atomic::{AtomicUsize, Ordering};
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<EpisodeResult>>> = Mutex::new(vec![None; episodes.len()]);
    let first_error: Mutex<Option<LockstepError>> = Mutex::new(None);
    std::thread::scope(|scope| {
        for _ in 0..threads.max(1) {
            scope.spawn(|| {
                let mut rig = match LockstepRig::new(config) {
                    Ok(r) => r,
                    Err(e) => {
                        first_error.lock().unwrap().get_or_insert(e);
                        return;
                    }
                };
                rig.set_stop_in_region(stop_in_region);
                rig.set_chunk_delay(chunk_delay);
                if mcap.is_some() {
                    rig.record_episodes();
                }
                let mut planner = make_planner();
                loop {
                    if stop.load(Ordering::Relaxed) {
                        return;
                    }
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&(seed, init)) = episodes.get(i) else {
                        return;
                    };
                    let drawn = perturb.map(|spec| spec.draw(seed));
                    if let Some(d) = &drawn {
                        let mut sim = config.sim.clone();
                        d.apply(&mut sim);
                        if let Err(e) = rig.set_physics(&sim) {
                            first_error.lock().unwrap().get_or_insert(e);
                            return;
                        }
                    }
                    match rig.run_episode(seed, init, planner.as_mut(), record, region) {
                        Ok(mut r) => {
                            r.physics = drawn;
                            if let Some(m) = &mcap
                                && let Err(e) = write_episode_mcap(config, &mut r, &m.path(seed))
                            {
                                first_error.lock().unwrap().get_or_insert(e);
                                return;
                            }
                            on_done(i, &r);
                            results.lock().unwrap()[i] = Some(r);
                        }
                        Err(e) => {
                            first_error.lock().unwrap().get_or_insert(e);
                            return;
                        }
                    }
                }
            });
        }
    });
    if let Some(e) = first_error.into_inner().unwrap() {
        return Err(e);
    }
    Ok(results.into_inner().unwrap())
}
