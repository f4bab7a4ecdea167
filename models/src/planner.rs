//! The planner interface: what the 10 Hz planner task drives, whichever
//! method sits behind it (diffusion policy, MPPI, NDAP, the privileged
//! expert or the random-interaction pusher used for data collection).
//!
//! The planner is stepped once per 10 Hz tick with the newest task state.
//! It either keeps the chunk the servo loop is executing, or writes a new
//! one. Step `i` of a chunk is the pusher target for the `i`-th 100 ms slot
//! after the chunk is handed over; when a chunk runs out, the servo loop
//! holds its last target. `step` must not allocate once the planner is warm:
//! the daemon's planner thread runs it under the real-time rules.

use crate::obs::TaskState;

/// The chunk and its size are the planner contract of `ndap_rt::plan`,
/// re-exported here so the models' callers name them with the planner.
pub use ndap_rt::plan::{ActionChunk, MAX_CHUNK};

/// One 10 Hz tick's input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanInput {
    pub state: TaskState,
    /// 10 Hz ticks since the episode (or RUN) started; 0 on the first step.
    pub tick: u64,
}

/// Which method produced the current chunk (shown by `ndapctl status`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PlanMode {
    Policy,
    Mppi,
    Scripted,
}

impl PlanMode {
    /// Wire code in `StatusSnapshot::mode`: 1 policy, 2 mppi, 3 scripted (0: none).
    pub const fn code(self) -> u32 {
        match self {
            PlanMode::Policy => 1,
            PlanMode::Mppi => 2,
            PlanMode::Scripted => 3,
        }
    }

    pub const fn name(self) -> &'static str {
        match self {
            PlanMode::Policy => "dp",
            PlanMode::Mppi => "mppi",
            PlanMode::Scripted => "scripted",
        }
    }
}

/// What a step did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlanOutcome {
    /// Keep executing the current chunk.
    Keep,
    /// `chunk` holds a new chunk, to execute from now on.
    NewChunk,
}

/// A step that produced nothing usable. The caller keeps the previous chunk
/// and counts the event; it never reaches a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PlanError {
    #[error("the task state is not finite")]
    BadInput,
    #[error("the network produced NaN or Inf")]
    NonFinite,
}

/// NDAP's hand-off counters, counted over the planner's life (resets do not
/// clear them, so `ndapctl status` shows them since start-up).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct HandoffCounts {
    /// MPPI handed the block, inside R, to the policy.
    pub handoffs: u64,
    /// The policy gave the block back to MPPI: it had left the
    /// demonstrations' state tube for longer than the allowed time.
    pub fallbacks: u64,
}

/// The planner seed of an episode: SplitMix64 of the planner's base seed
/// and the episode's seed, so every episode draws its own noise stream
/// (and the same episode always draws the same one).
pub fn episode_seed(base: u64, episode: u64) -> u64 {
    splitmix(base ^ splitmix(episode.wrapping_add(0x9e37_79b9_7f4a_7c15)))
}

/// SplitMix64's finaliser.
pub fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

pub trait Planner: Send {
    /// Short name for logs and results (`dp`, `mppi`, `ndap`, `expert`, ...).
    fn name(&self) -> &'static str;
    /// Forget the history: a new episode starts, with the noise stream the
    /// planner was built with.
    fn reset(&mut self);
    /// A new episode with its own seed: a planner that draws noise (DART
    /// perturbations, sampling noise) derives its stream from
    /// `episode_seed`, so episodes do not share one noise sequence and a
    /// result does not depend on which rig ran which episode. The default
    /// is a plain [`Planner::reset`].
    fn begin_episode(&mut self, episode_seed: u64) {
        let _ = episode_seed;
        self.reset();
    }
    /// NDAP's hand-off counters; `None` for a planner that never hands off.
    fn handoff_counts(&self) -> Option<HandoffCounts> {
        None
    }
    /// The method behind the newest chunk.
    fn mode(&self) -> PlanMode;
    /// One 10 Hz tick.
    fn step(
        &mut self,
        input: &PlanInput,
        chunk: &mut ActionChunk,
    ) -> Result<PlanOutcome, PlanError>;
    /// The action a recording should keep for the last step, when it is not
    /// the one executed: a demonstrator under DART noise ([`crate::dart`])
    /// executes a perturbed target but labels the step with its intended one.
    /// `None` (every planner but such a demonstrator): record what runs.
    fn recorded_target_m(&self) -> Option<[f64; 2]> {
        None
    }
}
