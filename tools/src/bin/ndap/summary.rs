//! What `ndap eval` writes per method: the summary row of a run (the
//! table, the JSON file, and the figures of `plots.rs` read it).

use ndap_config::perturb::BucketRow;
use ndap_rt::stats::Histogram;
use ndap_tools::lockstep::PlannerTimes;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EvalSummary {
    pub label: String,
    /// Empty in files written before the task was recorded.
    #[serde(default)]
    pub task: String,
    pub method: String,
    pub weights: String,
    pub reset: String,
    pub episodes: usize,
    pub success_rate: f64,
    pub mean_max_coverage: f64,
    /// Diffusion Policy's Push-T score: the mean over episodes of
    /// min(1, max coverage / 0.95). Files written before it have 0.
    #[serde(default)]
    pub dp_score: f64,
    pub mean_time_to_success_s: Option<f64>,
    pub planner_errors: u64,
    pub reflex_stops: usize,
    /// With a watched region: the fraction of episodes whose block entered
    /// R, and the fraction inside R at the end.
    pub entered_region_rate: Option<f64>,
    pub inside_region_at_end_rate: Option<f64>,
    pub mean_time_to_region_s: Option<f64>,
    pub seconds_per_episode: f64,
    pub interrupted: bool,
    /// With `--region support`: the rejection sampler's counts.
    #[serde(default)]
    pub support_draws: Option<SupportDraws>,
    /// The `--perturb` spec, if any, and success by bucket of each of its
    /// ranged knobs (each episode's drawn values are in its `physics`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub perturb: Option<String>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub buckets: Vec<BucketRow>,
    /// How long the planner's steps took on the rig, on this machine (the
    /// only field that the seeds do not fix).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub planner_times: Option<PlannerTimesSummary>,
}

/// Percentiles of one set of planner step times, ms.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct StepTimes {
    pub steps: u64,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub p999_ms: f64,
    pub max_ms: f64,
}

impl StepTimes {
    /// `None` for an empty histogram.
    pub fn of(h: &Histogram) -> Option<Self> {
        let s = h.summary();
        let ms = |ns: u64| ns as f64 * 1e-6;
        (s.count > 0).then(|| Self {
            steps: s.count,
            p50_ms: ms(s.p50_ns),
            p99_ms: ms(s.p99_ns),
            p999_ms: ms(s.p999_ns),
            max_ms: ms(s.max_ns),
        })
    }
}

/// The planner's steps over a run's episodes, timed on the rig as ndapd
/// times its own (`ndap_tools::lockstep::PlannerTimes`): wall and thread
/// CPU time of every step, and the CPU time of MPPI's and of the policy's.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct PlannerTimesSummary {
    pub wall: Option<StepTimes>,
    pub cpu: Option<StepTimes>,
    pub cpu_mppi: Option<StepTimes>,
    pub cpu_policy: Option<StepTimes>,
}

impl PlannerTimesSummary {
    pub fn of(t: &PlannerTimes) -> Self {
        Self {
            wall: StepTimes::of(&t.wall),
            cpu: StepTimes::of(&t.cpu),
            cpu_mppi: StepTimes::of(&t.cpu_mppi),
            cpu_policy: StepTimes::of(&t.cpu_policy),
        }
    }
}

/// Starts drawn from the policy's support region by rejection from its
/// bounding box: how many were kept and how many rejected on the way.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct SupportDraws {
    pub accepted: usize,
    pub rejected: usize,
}
