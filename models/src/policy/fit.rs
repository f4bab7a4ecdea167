//! Does a policy fit its own data? The open-loop half of the fit report.
//!
//! For every training window the policy is sampled on the window's
//! conditioning, exactly as the planner samples it in closed loop, and the
//! executed slice (steps `n_obs − 1 .. n_obs − 1 + n_action` of the
//! sequence) is compared with the demonstration's actions at the same
//! ticks. The error is the Euclidean distance of the pusher targets, mm.
//! A policy that cannot reproduce the targets of the windows it was trained
//! on cannot replay its demonstrations, whatever happens after tick 0, so
//! this is the first number to look at before blaming a budget or the data.
//!
//! Two trivial predictors put the numbers in scale: "stay" (every target is
//! the current pusher position) and "constant velocity" (the pusher keeps
//! its last observed displacement per tick).
//!
//! The closed-loop half (replay from every demonstration's start) needs the
//! simulator and lives with the evaluation tools.

use serde::Serialize;

use super::PolicyError;
use super::dataset::Windows;
use super::file::TrainedPolicy;
use super::noise::GaussianRng;
use super::sampler::RuntimeSampler;
use crate::data::TrajectorySet;
use crate::obs::{ACTION_DIM, OBS_DIM, ObsFrame, action_from_frame};

/// Error distribution of one predictor over every executed target of every
/// window, mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ErrorStats {
    pub n: usize,
    pub mean_mm: f64,
    pub p50_mm: f64,
    pub p90_mm: f64,
    pub p99_mm: f64,
}

impl ErrorStats {
    /// Statistics of `errors` (sorted in place). `None` when empty.
    pub fn of(errors: &mut [f64]) -> Option<Self> {
        if errors.is_empty() {
            return None;
        }
        errors.sort_by(f64::total_cmp);
        let n = errors.len();
        let q = |p: f64| errors[((n - 1) as f64 * p).round() as usize];
        Some(Self {
            n,
            mean_mm: errors.iter().sum::<f64>() / n as f64,
            p50_mm: q(0.5),
            p90_mm: q(0.9),
            p99_mm: q(0.99),
        })
    }
}

/// The open-loop fit of a policy on a trajectory set.
#[derive(Debug, Clone, Serialize)]
pub struct OpenLoopFit {
    pub windows: usize,
    /// Every executed target of every window.
    pub policy: ErrorStats,
    /// Only the first executed target (the one the arm acts on at once).
    pub policy_first_step: ErrorStats,
    /// Per window, the mean error of its executed targets: the worst
    /// windows show where in the episodes the policy does not fit.
    pub worst_windows: Vec<WindowError>,
    pub stay: ErrorStats,
    pub constant_velocity: ErrorStats,
    /// Network evaluations per sample (the sampler the policy file names).
    pub nfe: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct WindowError {
    pub episode: usize,
    pub tick: usize,
    pub mean_mm: f64,
}

/// Samples `policy` (with its own sampler, seeded by `seed`) on every
/// window of `data` and reports the executed targets' errors.
pub fn open_loop_fit(
    policy: &TrainedPolicy,
    data: &TrajectorySet,
    seed: u64,
) -> Result<OpenLoopFit, PolicyError> {
    let h = policy.meta.horizons;
    // Errors and the trivial predictors are measured on the table; the
    // network is conditioned in its own frame and its targets brought back.
    let raw = Windows::new(data, h, ObsFrame::Table)?;
    let seen = Windows::new(data, h, policy.meta.frame())?;
    let mut sampler = RuntimeSampler::new(policy)?;
    let norm = &policy.meta.normalizer;
    let mut rng = GaussianRng::new(seed);
    let mut cond = vec![0.0f32; raw.cond_dim()];
    let mut out = vec![0.0f32; sampler.sample_len()];
    let first = h.n_obs_steps - 1;
    let n_exec = h.n_action_steps;

    let mut errs = Vec::with_capacity(raw.len() * n_exec);
    let mut first_errs = Vec::with_capacity(raw.len());
    let mut stay = Vec::with_capacity(raw.len() * n_exec);
    let mut cv = Vec::with_capacity(raw.len() * n_exec);
    let mut per_window = Vec::with_capacity(raw.len());
    for i in 0..raw.len() {
        cond.copy_from_slice(seen.cond_row(i));
        norm.obs.normalize(&mut cond);
        sampler.sample(&cond, &mut rng, &mut out);
        if out.iter().any(|v| !v.is_finite()) {
            return Err(PolicyError::Data(format!(
                "the policy produced NaN or Inf on window {i} (episode {}, tick {})",
                raw.origin[i].0, raw.origin[i].1
            )));
        }
        norm.action.unnormalize(&mut out);
        for a in out.chunks_exact_mut(ACTION_DIM) {
            let t = action_from_frame(seen.frame, &seen.seen_from[i], [a[0], a[1]]);
            a.copy_from_slice(&t);
        }
        let want = raw.action_row(i);
        // The pusher is the observation's last two values (obs layout in
        // `crate::obs`): newest and previous observation.
        let c = raw.cond_row(i);
        let newest = &c[c.len() - OBS_DIM..];
        let pusher = [newest[OBS_DIM - 2], newest[OBS_DIM - 1]];
        let prev = if h.n_obs_steps >= 2 {
            let p = &c[c.len() - 2 * OBS_DIM..c.len() - OBS_DIM];
            [p[OBS_DIM - 2], p[OBS_DIM - 1]]
        } else {
            pusher
        };
        let vel = [pusher[0] - prev[0], pusher[1] - prev[1]];
        let mut window_sum = 0.0;
        for s in 0..n_exec {
            let j = (first + s) * ACTION_DIM;
            let target = [want[j], want[j + 1]];
            let e = dist(&out[j..j + 2], &target);
            errs.push(e);
            window_sum += e;
            if s == 0 {
                first_errs.push(e);
            }
            stay.push(dist(&pusher, &target));
            let k = (s + 1) as f32;
            cv.push(dist(
                &[pusher[0] + k * vel[0], pusher[1] + k * vel[1]],
                &target,
            ));
        }
        per_window.push(WindowError {
            episode: raw.origin[i].0,
            tick: raw.origin[i].1,
            mean_mm: window_sum / n_exec as f64,
        });
    }
    per_window.sort_by(|a, b| b.mean_mm.total_cmp(&a.mean_mm));
    per_window.truncate(10);
    let stats = |v: &mut Vec<f64>| ErrorStats::of(v).expect("Windows::new refuses an empty set");
    Ok(OpenLoopFit {
        windows: raw.len(),
        policy: stats(&mut errs),
        policy_first_step: stats(&mut first_errs),
        worst_windows: per_window,
        stay: stats(&mut stay),
        constant_velocity: stats(&mut cv),
        nfe: sampler.nfe(),
    })
}

fn dist(a: &[f32], b: &[f32]) -> f64 {
    let dx = f64::from(a[0]) - f64::from(b[0]);
    let dy = f64::from(a[1]) - f64::from(b[1]);
    (dx * dx + dy * dy).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_are_order_statistics_of_the_errors() {
        let mut v: Vec<f64> = (1..=100).rev().map(f64::from).collect();
        let s = ErrorStats::of(&mut v).unwrap();
        assert_eq!(s.n, 100);
        assert!((s.mean_mm - 50.5).abs() < 1e-12);
        assert_eq!(s.p50_mm, 51.0);
        assert_eq!(s.p90_mm, 90.0);
        assert_eq!(s.p99_mm, 99.0);
        assert!(ErrorStats::of(&mut []).is_none());
    }
}
