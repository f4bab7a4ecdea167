//! The planner task: steps the loaded [`Planner`] once per planner period
//! with the newest task state, and hands its chunks to the servo loop.
//!
//! [`PlannerDriver`] is the one implementation of a planner period: the
//! per-RUN bookkeeping (reset on a new RUN, the tick count, mode switches,
//! chunk numbering with `seq` and the RUN's id). ndapd's planner thread,
//! ndapd's servo thread in lockstep, and the offline lockstep rig
//! (`ndap_tools::lockstep`, what `ndap eval` and `ndap collect` run) all
//! step it.
//!
//! With the clock or state trigger it runs on its own thread at
//! `planner.rate_hz`, soft real-time: it reads the servo loop's newest
//! [`PlannerInput`] and writes a [`ChunkMsg`], both through seqlocks, so
//! neither side ever waits for the other. If a step runs late, the servo
//! loop simply keeps executing the chunk it has. With the lockstep trigger
//! the servo thread steps the same driver inline, on the [`PlanClock`]'s
//! periods of servo cycles, which keeps lockstep runs deterministic.

use std::ops::DerefMut;
use std::sync::atomic::Ordering;

use ndap_models::planner::{PlanError, PlanInput, PlanMode, PlanOutcome, Planner};
use ndap_rt::clock::PeriodicClock;
use ndap_rt::plan::{ActionChunk, TaskState};
use ndap_rt::wire::{monotonic_ns, thread_cpu_ns};

use crate::handoff::{ChunkMsg, PlannerInput, SeqWriter, Shared};

/// Counters the status shows.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PlannerCounters {
    pub steps: u64,
    pub chunks: u64,
    /// Steps whose output was discarded (bad input, NaN).
    pub errors: u64,
    /// Changes of mode (NDAP: MPPI ⇄ policy).
    pub mode_switches: u64,
}

/// What one planner step did.
#[derive(Debug, Clone, Copy)]
pub struct Step {
    /// The step's tick in its RUN (0: the RUN's first step).
    pub tick: u64,
    /// The planner's mode after the step.
    pub mode: PlanMode,
    /// A new chunk to hand over, `None` to keep the current one, or an
    /// error (the output is discarded and counted).
    pub result: Result<Option<ChunkMsg>, PlanError>,
}

impl Step {
    pub fn chunk(&self) -> Option<&ChunkMsg> {
        self.result.as_ref().ok().and_then(Option::as_ref)
    }
}

/// One planner and its per-RUN bookkeeping. `P` is the planner's owner: a
/// `Box<dyn Planner>` in ndapd, a `&mut dyn Planner` lent for one episode
/// in the lockstep rig.
pub struct PlannerDriver<P = Box<dyn Planner>> {
    planner: P,
    run_id: Option<u64>,
    /// The seed every new RUN begins with (`Planner::begin_episode`): the
    /// lockstep rig's episode seed. `None` (ndapd): each RUN begins the
    /// episode numbered by its run id, so no two RUNs share a noise stream.
    episode_seed: Option<u64>,
    tick: u64,
    chunk: ActionChunk,
    seq: u64,
    mode: Option<PlanMode>,
    counters: PlannerCounters,
}

impl<P> PlannerDriver<P>
where
    P: DerefMut,
    P::Target: Planner,
{
    pub fn new(planner: P) -> Self {
        Self {
            planner,
            run_id: None,
            episode_seed: None,
            tick: 0,
            chunk: ActionChunk::default(),
            seq: 0,
            mode: None,
            counters: PlannerCounters::default(),
        }
    }

    /// Every RUN from now on begins the planner's episode `seed`
    /// (`Planner::begin_episode`) instead of the episode its run id
    /// numbers: seeded evaluation episodes.
    pub fn with_episode_seed(mut self, seed: u64) -> Self {
        self.episode_seed = Some(seed);
        self
    }

    pub fn name(&self) -> &'static str {
        self.planner.name()
    }

    pub fn planner(&self) -> &P::Target {
        &self.planner
    }

    pub fn counters(&self) -> &PlannerCounters {
        &self.counters
    }

    /// The mode of the newest chunk, as its wire code (0: none yet).
    pub fn mode_code(&self) -> u32 {
        self.mode.map_or(0, PlanMode::code)
    }

    /// Runs the planner on a plausible state and resets it, so buffers,
    /// gemm packing space and lazy tables exist before the first real step.
    pub fn warm_up(&mut self) {
        let state = TaskState {
            block: ndap_rt::task::pusht::GOAL_POSE,
            pusher_xy: [0.1, 0.1],
        };
        let mut chunk = ActionChunk::default();
        for tick in 0..2 {
            let _ = self.planner.step(&PlanInput { state, tick }, &mut chunk);
        }
        self.planner.reset();
    }

    /// One planner period: the step it made, if it made one (not in RUN,
    /// or no task state: none).
    pub fn on_period(&mut self, input: &PlannerInput) -> Option<Step> {
        if !input.running {
            self.run_id = None;
            return None;
        }
        if self.run_id != Some(input.run_id) {
            // Not a plain reset: that restarts every RUN on the same noise
            // stream (episode 0), and one stream's luck then decides every
            // episode. With NDAP's shipped weights, stream 0 for all 30
            // episodes succeeded in 1 of them where each episode's own
            // stream succeeded in 13 (docs/results.md, "One noise stream").
            self.planner
                .begin_episode(self.episode_seed.unwrap_or(input.run_id));
            self.run_id = Some(input.run_id);
            self.tick = 0;
        }
        let state = input.state?;
        let tick = self.tick;
        self.tick += 1;
        self.counters.steps += 1;
        let outcome = self
            .planner
            .step(&PlanInput { state, tick }, &mut self.chunk);
        let mode = self.planner.mode();
        if self.mode.is_some_and(|m| m != mode) {
            self.counters.mode_switches += 1;
        }
        self.mode = Some(mode);
        let result = match outcome {
            Ok(PlanOutcome::NewChunk) => {
                self.seq += 1;
                self.counters.chunks += 1;
                Ok(Some(ChunkMsg {
                    seq: self.seq,
                    run_id: input.run_id,
                    planned_period: input.period,
                    chunk: self.chunk,
                }))
            }
            Ok(PlanOutcome::Keep) => Ok(None),
            Err(e) => {
                self.counters.errors += 1;
                Err(e)
            }
        };
        Some(Step { tick, mode, result })
    }

    /// Publishes counters and the mode for the status snapshot.
    pub fn publish_counters(&self, shared: &Shared) {
        shared
            .planner_mode
            .store(self.mode_code(), Ordering::Relaxed);
        shared
            .planner_switches
            .store(self.counters.mode_switches, Ordering::Relaxed);
        if let Some(c) = self.planner.handoff_counts() {
            shared.planner_handoffs.store(c.handoffs, Ordering::Relaxed);
            shared
                .planner_fallbacks
                .store(c.fallbacks, Ordering::Relaxed);
        }
        shared
            .planner_errors
            .store(self.counters.errors, Ordering::Relaxed);
    }
}

/// When a planner stepped inline by the servo cycles runs: on the first
/// cycle of each RUN, then every `cycles_per_plan` cycles (none outside
/// RUN). ndapd's servo thread in lockstep and the lockstep rig both ask it.
#[derive(Debug, Clone, Copy)]
pub struct PlanClock {
    cycles_per_plan: u64,
    run_id: Option<u64>,
    cycle: u64,
}

impl PlanClock {
    /// `servo_rate_hz / planner_rate_hz` cycles per planner period.
    pub fn new(servo_rate_hz: u32, planner_rate_hz: u32) -> Self {
        Self {
            cycles_per_plan: u64::from(servo_rate_hz / planner_rate_hz.max(1)).max(1),
            run_id: None,
            cycle: 0,
        }
    }

    /// Called once per servo cycle, before it: is a planner period due?
    pub fn due(&mut self, input: &PlannerInput) -> bool {
        if !input.running {
            self.run_id = None;
            return false;
        }
        if self.run_id != Some(input.run_id) {
            self.run_id = Some(input.run_id);
            self.cycle = 0;
        }
        let due = self.cycle.is_multiple_of(self.cycles_per_plan);
        self.cycle += 1;
        due
    }
}

/// The planner's end of the hand-off: the driver and the one writer of
/// [`Shared::chunk`]. The planner thread holds it, or, in lockstep, the
/// servo thread (with the clock that says when a period is due).
pub struct PlannerEnd {
    pub driver: PlannerDriver,
    pub chunk: SeqWriter<'static, ChunkMsg>,
    pub clock: PlanClock,
    /// `Shared::stats_reset_requests` as last seen (`ndapctl stats
    /// --reset`); start at 0.
    pub stats_resets: u64,
}

impl PlannerEnd {
    /// One planner period: step, hand over the chunk, time the step,
    /// publish the counters.
    pub fn period(&mut self, input: &PlannerInput, shared: &Shared) {
        let started = monotonic_ns();
        let cpu_started = thread_cpu_ns();
        let step = self.driver.on_period(input);
        // `ndapctl stats --reset`: whoever holds this end writes the
        // planner's histograms, so it starts them over (at its next period).
        let resets = shared.stats_reset_requests.load(Ordering::Relaxed);
        if resets != self.stats_resets {
            self.stats_resets = resets;
            shared.planner_latency.reset();
            shared.planner_cpu.reset();
        }
        if step.is_some() {
            shared
                .planner_latency
                .record(monotonic_ns().saturating_sub(started));
            shared
                .planner_cpu
                .record(thread_cpu_ns().saturating_sub(cpu_started));
        }
        if let Some(msg) = step.as_ref().and_then(Step::chunk) {
            self.chunk.write(msg);
        }
        self.driver.publish_counters(shared);
    }
}

/// The planner thread's loop, until `shared.exit`.
pub fn run_thread(end: &mut PlannerEnd, shared: &Shared, rate_hz: u32) {
    let mut clock = PeriodicClock::from_rate_hz(rate_hz);
    while !shared.exit.load(Ordering::Relaxed) {
        clock.wait();
        let input = shared.planner_input.read();
        end.period(&input, shared);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndap_rt::task::Pose2;

    /// A planner that remembers the episode seeds it was begun with.
    #[derive(Default)]
    struct SeedLog {
        seeds: Vec<u64>,
    }

    impl Planner for SeedLog {
        fn name(&self) -> &'static str {
            "seed-log"
        }
        fn reset(&mut self) {
            self.seeds.push(u64::MAX);
        }
        fn begin_episode(&mut self, episode_seed: u64) {
            self.seeds.push(episode_seed);
        }
        fn mode(&self) -> PlanMode {
            PlanMode::Policy
        }
        fn step(
            &mut self,
            _input: &PlanInput,
            _chunk: &mut ActionChunk,
        ) -> Result<PlanOutcome, PlanError> {
            Ok(PlanOutcome::Keep)
        }
    }

    fn input(run_id: u64) -> PlannerInput {
        PlannerInput {
            running: true,
            run_id,
            state: Some(TaskState {
                block: Pose2::new(0.2, 0.3, 0.0),
                pusher_xy: [0.1, 0.1],
            }),
            period: 0,
        }
    }

    #[test]
    fn each_run_begins_its_own_noise_stream_unless_a_seed_is_given() {
        let log = |d: &PlannerDriver<Box<SeedLog>>| d.planner().seeds.clone();
        // ndapd: one begin per RUN, numbered by the RUN, never a reset.
        let driver = {
            let mut d = PlannerDriver::new(Box::new(SeedLog::default()));
            for run in [1, 1, 2, 3, 3] {
                d.on_period(&input(run));
            }
            d
        };
        assert_eq!(log(&driver), [1, 2, 3]);
        // The lockstep rig: the episode's seed for every RUN.
        let mut seeded = PlannerDriver::new(Box::new(SeedLog::default())).with_episode_seed(77);
        for run in [4, 5] {
            seeded.on_period(&input(run));
        }
        assert_eq!(log(&seeded), [77, 77]);
    }
}
