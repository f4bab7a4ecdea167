//! Does an MPPI setting fit the planner period on this machine?
//!
//! K × H × iterations sample-steps per replan are only worth configuring if
//! a replan finishes well inside the planner period; otherwise the servo
//! loop runs out of chunk and holds (what `ndap demo` showed on a slow
//! kernel). At start-up the planner times a few real replans on the model
//! it will use (the rollouts, the costs and the update, i.e. everything a
//! tick does) and refuses a setting whose fastest replan takes more than
//! [`PERIOD_FRACTION`] of the period. The fastest, not the median: the
//! check is about what the machine can do, and a busy neighbour at start-up
//! should not refuse a setting that fits.

use std::time::Instant;

use super::MppiError;
use super::planner::MppiPlanner;
use crate::dynamics::BatchDynamics;
use crate::obs::TaskState;
use crate::planner::{ActionChunk, PlanInput, Planner};
use ndap_rt::task::Pose2;

/// Share of the planner period one replan may take.
pub const PERIOD_FRACTION: f64 = 0.7;

/// Replans timed at start-up.
const TIMED_REPLANS: usize = 5;

/// What the start-up measurement found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplanBudget {
    /// K × H × iterations.
    pub sample_steps: u64,
    /// The fastest of the timed replans, s.
    pub replan_s: f64,
    /// Sample-steps per second over that replan (rollout and costs).
    pub sample_steps_per_s: f64,
    pub period_s: f64,
}

impl ReplanBudget {
    /// Fraction of the period a replan takes.
    pub fn load(&self) -> f64 {
        self.replan_s / self.period_s
    }
}

/// Times a few replans of `planner` from a block in mid-table with the
/// pusher beside it, then resets it. Refuses (naming the fields) a setting
/// whose fastest replan takes more than [`PERIOD_FRACTION`] of `period_s`.
pub fn check_fits<D: BatchDynamics>(
    planner: &mut MppiPlanner<D>,
    period_s: f64,
) -> Result<ReplanBudget, MppiError> {
    let state = TaskState {
        block: Pose2::new(0.256, 0.256, 0.3),
        pusher_xy: [0.17, 0.25],
    };
    let mut chunk = ActionChunk::default();
    let mut best = f64::INFINITY;
    for tick in 0..TIMED_REPLANS as u64 {
        let t0 = Instant::now();
        // An error (a model producing NaN here) is the model's problem, not
        // the budget's; its time still counts.
        let _ = planner.step(&PlanInput { state, tick }, &mut chunk);
        best = best.min(t0.elapsed().as_secs_f64());
    }
    planner.reset();
    let m = planner.mppi();
    let sample_steps = m.sample_steps_per_replan();
    let budget = ReplanBudget {
        sample_steps,
        replan_s: best,
        sample_steps_per_s: sample_steps as f64 / best.max(1e-9),
        period_s,
    };
    if best > PERIOD_FRACTION * period_s {
        return Err(MppiError::Config {
            field: "mppi.samples × mppi.horizon_steps × mppi.iterations",
            why: format!(
                "{} × {} × {} = {sample_steps} sample-steps per replan take {:.1} ms at the {:.0} sample-steps/s measured at start-up, more than {:.0} % of the {:.0} ms planner period; lower one of them to at most {:.0} sample-steps",
                m.samples(),
                m.horizon(),
                m.iterations(),
                best * 1e3,
                budget.sample_steps_per_s,
                PERIOD_FRACTION * 100.0,
                period_s * 1e3,
                budget.sample_steps_per_s * PERIOD_FRACTION * period_s
            ),
        });
    }
    Ok(budget)
}
