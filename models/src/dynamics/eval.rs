//! Held-out evaluation of a dynamics model: one-step and H-step open-loop
//! keypoint errors, next to the zero-motion baseline (predict that the block
//! stays where it is), which is the bar any model must clear. Random
//! interactions leave the block still for many steps, so the errors are
//! also reported on the steps where the block really moved (contact).

use serde::Serialize;

use super::file::DynamicsWeights;
use super::runtime::{BatchDynamics, DynamicsRuntime};
use crate::data::TrajectorySet;
use crate::obs::STATE_DIM;
use ndap_rt::task::pusht::KEYPOINTS9_LOCAL_MM;

/// Steps of the open-loop evaluation.
pub const EVAL_HORIZON: usize = 10;
/// A step counts as "the block moved" when some keypoint moved more than
/// this (mm) over it.
pub const MOVED_MM: f64 = 0.5;

/// Mean and 90th percentile of per-sample errors, mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ErrorStats {
    pub n: usize,
    pub mean_mm: f64,
    pub p90_mm: f64,
}

impl ErrorStats {
    fn of(mut v: Vec<f64>) -> Self {
        if v.is_empty() {
            return Self {
                n: 0,
                mean_mm: f64::NAN,
                p90_mm: f64::NAN,
            };
        }
        v.sort_by(f64::total_cmp);
        let p90 = v[((v.len() as f64 * 0.9).ceil() as usize).clamp(1, v.len()) - 1];
        Self {
            n: v.len(),
            mean_mm: v.iter().sum::<f64>() / v.len() as f64,
            p90_mm: p90,
        }
    }
}

/// A model's error next to the zero-motion baseline's, on the same samples.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Versus {
    pub model: ErrorStats,
    pub zero_motion: ErrorStats,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DynamicsReport {
    pub episodes: usize,
    pub transitions: usize,
    pub horizon: usize,
    /// Block keypoint error (mean over the 9 keypoints, mm) one step ahead.
    pub one_step: Versus,
    /// The same, only on steps where the block moved.
    pub one_step_moving: Versus,
    /// Block keypoint error after `horizon` open-loop steps (model fed its
    /// own predictions), over every window of that length.
    pub multi_step: Versus,
    /// The same, only on windows over which the block moved.
    pub multi_step_moving: Versus,
    /// Pusher position error one step ahead, mm (baseline: the pusher stays).
    pub pusher_one_step: Versus,
}

impl DynamicsReport {
    pub fn print_table(&self) {
        println!(
            "dynamics on {} held-out episodes ({} transitions)",
            self.episodes, self.transitions
        );
        println!(
            "{:<28} {:>8} {:>10} {:>10} {:>12} {:>12}",
            "block keypoint error", "n", "mean mm", "p90 mm", "zero mean", "zero p90"
        );
        let h = format!("{}-step open loop", self.horizon);
        let hm = format!("{}-step, block moved", self.horizon);
        for (name, v) in [
            ("1-step", &self.one_step),
            ("1-step, block moved", &self.one_step_moving),
            (h.as_str(), &self.multi_step),
            (hm.as_str(), &self.multi_step_moving),
            ("pusher 1-step", &self.pusher_one_step),
        ] {
            println!(
                "{:<28} {:>8} {:>10.2} {:>10.2} {:>12.2} {:>12.2}",
                name,
                v.model.n,
                v.model.mean_mm,
                v.model.p90_mm,
                v.zero_motion.mean_mm,
                v.zero_motion.p90_mm
            );
        }
    }
}

/// Mean distance between the 9 keypoints of two block poses, mm.
pub fn keypoint_error_mm(a: &[f32; STATE_DIM], b: &[f32; STATE_DIM]) -> f64 {
    let (sa, ca) = f64::from(a[2]).sin_cos();
    let (sb, cb) = f64::from(b[2]).sin_cos();
    let mut sum = 0.0;
    for k in KEYPOINTS9_LOCAL_MM {
        let dx =
            (ca * k[0] - sa * k[1] + f64::from(a[0])) - (cb * k[0] - sb * k[1] + f64::from(b[0]));
        let dy =
            (sa * k[0] + ca * k[1] + f64::from(a[1])) - (sb * k[0] + cb * k[1] + f64::from(b[1]));
        sum += dx.hypot(dy);
    }
    sum / 9.0
}

fn pusher_error_mm(a: &[f32; STATE_DIM], b: &[f32; STATE_DIM]) -> f64 {
    f64::from(a[3] - b[3]).hypot(f64::from(a[4] - b[4]))
}

/// Largest keypoint displacement between two poses, mm (the "moved" test).
fn max_keypoint_move_mm(a: &[f32; STATE_DIM], b: &[f32; STATE_DIM]) -> f64 {
    let (sa, ca) = f64::from(a[2]).sin_cos();
    let (sb, cb) = f64::from(b[2]).sin_cos();
    KEYPOINTS9_LOCAL_MM
        .iter()
        .map(|k| {
            let dx = (ca * k[0] - sa * k[1] + f64::from(a[0]))
                - (cb * k[0] - sb * k[1] + f64::from(b[0]));
            let dy = (sa * k[0] + ca * k[1] + f64::from(a[1]))
                - (sb * k[0] + cb * k[1] + f64::from(b[1]));
            dx.hypot(dy)
        })
        .fold(0.0, f64::max)
}

/// Errors of `model` on every transition and every `EVAL_HORIZON`-step
/// window of `held_out`.
pub fn evaluate(model: &DynamicsWeights, held_out: &TrajectorySet) -> DynamicsReport {
    const BATCH: usize = 1024;
    let mut rt = DynamicsRuntime::new(model, BATCH);
    let h = EVAL_HORIZON;
    // Every window start (episode, t); a 1-step window is a transition.
    let starts = |len: usize| -> Vec<(usize, usize)> {
        held_out
            .episodes
            .iter()
            .enumerate()
            .flat_map(|(e, ep)| {
                (0..(ep.actions.len() + 1).saturating_sub(len)).map(move |t| (e, t))
            })
            .collect()
    };
    let mut one = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut multi = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut pusher = (Vec::new(), Vec::new());
    let mut cur = vec![[0.0f32; STATE_DIM]; BATCH];
    let mut next = vec![[0.0f32; STATE_DIM]; BATCH];
    let mut acts = vec![[0.0f32; 2]; BATCH];
    for (len, out) in [(1usize, &mut one), (h, &mut multi)] {
        for chunk in starts(len).chunks(BATCH) {
            let n = chunk.len();
            for (j, &(e, t)) in chunk.iter().enumerate() {
                cur[j] = held_out.episodes[e].states[t];
            }
            for k in 0..len {
                for (j, &(e, t)) in chunk.iter().enumerate() {
                    acts[j] = held_out.episodes[e].actions[t + k];
                }
                rt.step_batch(&cur[..n], &acts[..n], &mut next[..n]);
                std::mem::swap(&mut cur, &mut next);
            }
            for (j, &(e, t)) in chunk.iter().enumerate() {
                let ep = &held_out.episodes[e];
                let (start, truth) = (&ep.states[t], &ep.states[t + len]);
                let (m, z) = (
                    keypoint_error_mm(&cur[j], truth),
                    keypoint_error_mm(start, truth),
                );
                out.0.push(m);
                out.1.push(z);
                let moved = (0..len).any(|k| {
                    max_keypoint_move_mm(&ep.states[t + k], &ep.states[t + k + 1]) > MOVED_MM
                });
                if moved {
                    out.2.push(m);
                    out.3.push(z);
                }
                if len == 1 {
                    pusher.0.push(pusher_error_mm(&cur[j], truth));
                    pusher.1.push(pusher_error_mm(start, truth));
                }
            }
        }
    }
    let vs = |m, z| Versus {
        model: ErrorStats::of(m),
        zero_motion: ErrorStats::of(z),
    };
    DynamicsReport {
        episodes: held_out.episodes.len(),
        transitions: held_out.total_actions(),
        horizon: h,
        one_step: vs(one.0, one.1),
        one_step_moving: vs(one.2, one.3),
        multi_step: vs(multi.0, multi.1),
        multi_step_moving: vs(multi.2, multi.3),
        pusher_one_step: vs(pusher.0, pusher.1),
    }
}
