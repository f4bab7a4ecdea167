//! The planner task: steps the loaded [`Planner`] once per planner period
//! with the newest task state, and hands its chunks to the servo loop.
//!
//! With the clock or state trigger it runs on its own thread at
//! `planner.rate_hz`, soft real-time: it reads the servo loop's newest
//! [`PlannerInput`] and writes a [`ChunkMsg`], both through seqlocks, so
//! neither side ever waits for the other. If a step runs late, the servo
//! loop simply keeps executing the chunk it has. With the lockstep trigger
//! the servo thread steps the same [`PlannerDriver`] inline every planner
//! period of servo cycles, which keeps lockstep runs deterministic.

use std::sync::atomic::Ordering;

use ndap_models::obs::TaskState;
use ndap_models::planner::{ActionChunk, PlanInput, PlanMode, PlanOutcome, Planner};
use ndap_rt::clock::PeriodicClock;
use ndap_rt::wire::monotonic_ns;

use crate::servo::Shared;

/// What the servo loop offers the planner, every cycle.
#[derive(Debug, Clone, Copy, Default)]
pub struct PlannerInput {
    /// The supervisor is in RUN.
    pub running: bool,
    /// Counts entries into RUN: a new value means "start from scratch".
    pub run_id: u64,
    pub state: Option<TaskState>,
}

/// A chunk for RUN number `run_id`; `seq` increases with every chunk.
#[derive(Debug, Clone, Copy, Default)]
pub struct ChunkMsg {
    pub seq: u64,
    pub run_id: u64,
    pub chunk: ActionChunk,
}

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

/// One planner and its per-RUN bookkeeping.
pub struct PlannerDriver {
    planner: Box<dyn Planner>,
    run_id: Option<u64>,
    tick: u64,
    chunk: ActionChunk,
    seq: u64,
    mode: Option<PlanMode>,
    counters: PlannerCounters,
}

impl PlannerDriver {
    pub fn new(planner: Box<dyn Planner>) -> Self {
        Self {
            planner,
            run_id: None,
            tick: 0,
            chunk: ActionChunk::default(),
            seq: 0,
            mode: None,
            counters: PlannerCounters::default(),
        }
    }

    pub fn name(&self) -> &'static str {
        self.planner.name()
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

    /// One planner period. Returns a new chunk to hand over, if any.
    pub fn on_period(&mut self, input: &PlannerInput) -> Option<ChunkMsg> {
        if !input.running {
            self.run_id = None;
            return None;
        }
        if self.run_id != Some(input.run_id) {
            self.planner.reset();
            self.run_id = Some(input.run_id);
            self.tick = 0;
        }
        let state = input.state?;
        let step = PlanInput {
            state,
            tick: self.tick,
        };
        self.tick += 1;
        self.counters.steps += 1;
        let outcome = self.planner.step(&step, &mut self.chunk);
        let mode = self.planner.mode();
        if self.mode.is_some_and(|m| m != mode) {
            self.counters.mode_switches += 1;
        }
        self.mode = Some(mode);
        match outcome {
            Ok(PlanOutcome::NewChunk) => {
                self.seq += 1;
                self.counters.chunks += 1;
                Some(ChunkMsg {
                    seq: self.seq,
                    run_id: input.run_id,
                    chunk: self.chunk,
                })
            }
            Ok(PlanOutcome::Keep) => None,
            Err(_) => {
                self.counters.errors += 1;
                None
            }
        }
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

/// The planner thread's loop, until `shared.exit`.
pub fn run_thread(driver: &mut PlannerDriver, shared: &Shared, rate_hz: u32) {
    let mut clock = PeriodicClock::from_rate_hz(rate_hz);
    let mut stats_resets = 0;
    while !shared.exit.load(Ordering::Relaxed) {
        clock.wait();
        let input = shared.planner_input.read();
        let started = monotonic_ns();
        let out = driver.on_period(&input);
        // `ndapctl stats --reset`: this thread writes the planner's
        // histogram, so it starts it over (at its next period).
        let resets = shared.stats_reset_requests.load(Ordering::Relaxed);
        if resets != stats_resets {
            stats_resets = resets;
            shared.planner_latency.reset();
        }
        if input.running && input.state.is_some() {
            shared
                .planner_latency
                .record(monotonic_ns().saturating_sub(started));
        }
        if let Some(msg) = out {
            shared.chunk.write(&msg);
        }
        driver.publish_counters(shared);
    }
}
