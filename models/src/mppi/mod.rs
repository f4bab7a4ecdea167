//! Model-predictive path integral control on the learned dynamics: push
//! the block toward a target pose (the support region's centre s_R, or the
//! task goal) from wherever it is.
//!
//! - [`noise`]: seeded Gaussian draws and AR(1) time-correlated noise.
//! - [`cost`]: keypoint pose or distance to R, approach, smoothness and
//!   pusher-placement costs.
//! - [`planner`]: [`Mppi`] (warm start, temperature-weighted update, bounds,
//!   NaN handling) and [`MppiPlanner`], its [`crate::planner::Planner`].
//! - [`primitives`]: push primitives (a contact, reached around the block,
//!   then pushed) as proposals among the first iteration's samples.
//! - [`budget`]: the start-up check that a replan fits the planner period.
//! - [`bench`]: replan latency, rollout throughput against the measured
//!   single-core roof, and the same rollout in candle.

pub mod bench;
pub mod budget;
pub mod cost;
pub mod noise;
pub mod planner;
pub mod primitives;

pub use bench::{MppiBenchReport, bench_mppi};
pub use cost::RegionGoal;
pub use planner::{Mppi, MppiPlanner, MppiStats, PlannerTarget};

/// Pusher targets stay in `[ACTION_MIN_MM, ACTION_MAX_MM]` on both axes
/// (the random pusher uses the same box): the pusher's centre 20 mm inside
/// the table's edge puts its disk (radius 15 mm) at most 2 mm past the
/// walls' inner faces (7 and 504 mm), so it can reach a block lying against
/// a wall without ever driving into the wall.
pub const ACTION_MIN_MM: f32 = 20.0;
pub const ACTION_MAX_MM: f32 = 492.0;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MppiError {
    #[error("{field}: {why}")]
    Config { field: &'static str, why: String },
    #[error("the state or target is not finite")]
    BadState,
    #[error("a rollout produced NaN or Inf; the replan was discarded and the previous plan kept")]
    NonFinite,
}
