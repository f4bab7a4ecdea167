//! The demonstrations' state tube: every block pose the demonstrations
//! passed through, widened by a margin.
//!
//! The few-shot policy was fitted to these states and nothing else, so
//! "the block is in the tube" is the policy's premise once it has taken
//! over from MPPI (see `ndap`). R (the hull of the demos'
//! *initial* poses, [`crate::region`]) only covers where the demos start;
//! the tube also covers the way to the goal, which every successful
//! episode must travel.
//!
//! The tube is the union of capsules of radius `margin_mm` around the
//! segments between consecutive demo poses, in the support region's
//! scaled metric (x mm, y mm, θ·[`MM_PER_RAD`]). Segments rather than
//! points, so a fast demo (a few mm or degrees per 10 Hz step) leaves no
//! gaps. Angles are compared per segment (each step's rotation is far
//! below π at 10 Hz), so a demo that turns through ±180° stays connected.
//!
//! It is stored as JSON in the policy file's metadata (`state_tube`, set by
//! `ndap train dp` and copied by `ndap train distill`), next to R, so a
//! deployed policy carries the states it was trained on.

use ndap_rt::task::{Pose2, wrap_angle};
use serde::{Deserialize, Serialize};

use crate::data::TrajectorySet;
use crate::obs::TaskState;
use crate::region::MM_PER_RAD;

/// Most poses a tube keeps (30 demos of 30 s at 10 Hz is 9 000); a query
/// scans all of them, about 20 ns each.
pub const MAX_POSES: usize = 12_000;

/// Consecutive demo poses closer than this (scaled mm) are merged: a demo
/// that stands still adds nothing to the tube but query time.
const MIN_SPACING_MM: f64 = 1.0;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TubeError {
    #[error("a state tube needs at least one demonstration with at least one state")]
    Empty,
    #[error(
        "a state tube holds at most {MAX_POSES} poses, got {0} (after merging poses < 1 mm apart)"
    )]
    TooMany(usize),
    #[error("demonstration {demo}, state {state} is not finite")]
    NotFinite { demo: usize, state: usize },
    #[error("margin_mm = {0}: must be in 0..=200")]
    Margin(f64),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateTube {
    /// One polyline per demonstration: block poses `[x mm, y mm, θ rad]`.
    paths: Vec<Vec<[f64; 3]>>,
    /// Radius of the tube around the polylines, scaled mm.
    pub margin_mm: f64,
}

impl StateTube {
    /// The tube of the block poses (m, rad) of each path.
    pub fn from_paths(paths: &[Vec<Pose2>], margin_mm: f64) -> Result<Self, TubeError> {
        let mut kept = Vec::with_capacity(paths.len());
        for (demo, path) in paths.iter().enumerate() {
            let mut out: Vec<[f64; 3]> = Vec::with_capacity(path.len());
            for (state, p) in path.iter().enumerate() {
                if !p.is_finite() {
                    return Err(TubeError::NotFinite { demo, state });
                }
                let q = [p.x * 1e3, p.y * 1e3, wrap_angle(p.theta)];
                let last = path.len() - 1;
                // Keep the first and last pose, and every pose that moved.
                if state == 0
                    || state == last
                    || out.last().is_none_or(|o| gap_mm(o, &q) >= MIN_SPACING_MM)
                {
                    out.push(q);
                }
            }
            if !out.is_empty() {
                kept.push(out);
            }
        }
        Self::checked(kept, margin_mm)
    }

    /// The tube of stored paths, if they hold at least one pose, no more
    /// than [`MAX_POSES`], all finite.
    fn checked(paths: Vec<Vec<[f64; 3]>>, margin_mm: f64) -> Result<Self, TubeError> {
        if !(0.0..=200.0).contains(&margin_mm) {
            return Err(TubeError::Margin(margin_mm));
        }
        for (demo, path) in paths.iter().enumerate() {
            if let Some(state) = path.iter().position(|q| !q.iter().all(|v| v.is_finite())) {
                return Err(TubeError::NotFinite { demo, state });
            }
        }
        let n: usize = paths.iter().map(Vec::len).sum();
        if n == 0 {
            return Err(TubeError::Empty);
        }
        if n > MAX_POSES {
            return Err(TubeError::TooMany(n));
        }
        Ok(Self { paths, margin_mm })
    }

    /// The tube of a demonstration set's block states.
    pub fn from_demos(set: &TrajectorySet, margin_mm: f64) -> Result<Self, TubeError> {
        let paths: Vec<Vec<Pose2>> = set
            .episodes
            .iter()
            .map(|e| {
                e.states
                    .iter()
                    .map(|s| TaskState::from_row(s).block)
                    .collect()
            })
            .collect();
        Self::from_paths(&paths, margin_mm)
    }

    /// Parses and checks a tube stored as JSON (what a policy file holds).
    pub fn from_json(json: &str) -> Result<Self, String> {
        let t: Self = serde_json::from_str(json).map_err(|e| e.to_string())?;
        Self::checked(t.paths, t.margin_mm).map_err(|e| e.to_string())
    }

    /// Poses kept (after merging near-duplicates).
    pub fn len(&self) -> usize {
        self.paths.iter().map(Vec::len).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.paths.is_empty()
    }

    /// Distance (scaled mm) from `pose` to the nearest demo segment; 0 on
    /// a demo path. Does not allocate.
    pub fn distance_mm(&self, pose: &Pose2) -> f64 {
        let q = [pose.x * 1e3, pose.y * 1e3, pose.theta];
        let mut best = f64::INFINITY;
        for path in &self.paths {
            if let [only] = path.as_slice() {
                best = best.min(gap_mm(only, &q));
            }
            for w in path.windows(2) {
                best = best.min(segment_distance_mm(&w[0], &w[1], &q));
            }
        }
        best
    }

    /// Within `margin_mm` of a demo path.
    pub fn contains(&self, pose: &Pose2) -> bool {
        self.distance_mm(pose) <= self.margin_mm
    }

    /// The distances of `poses` to the nearest demo path (scaled mm), for
    /// fitting a tube to where a policy is seen to succeed: each quantile
    /// of [`TubeDistances`] is the margin that would hold that share.
    pub fn distances_of(&self, poses: &[Pose2]) -> TubeDistances {
        let mut sorted: Vec<f64> = poses.iter().map(|p| self.distance_mm(p)).collect();
        sorted.sort_by(f64::total_cmp);
        TubeDistances { sorted }
    }
}

/// Distances to a tube's paths, sorted (see [`StateTube::distances_of`]).
#[derive(Debug, Clone, PartialEq)]
pub struct TubeDistances {
    sorted: Vec<f64>,
}

impl TubeDistances {
    /// The smallest margin holding `share` (0..=1) of the poses; `None`
    /// without poses or with a share outside 0..=1.
    pub fn quantile(&self, share: f64) -> Option<f64> {
        let d = &self.sorted;
        if d.is_empty() || !(0.0..=1.0).contains(&share) {
            return None;
        }
        let i = ((share * d.len() as f64).ceil() as usize).clamp(1, d.len()) - 1;
        Some(d[i])
    }
}

/// Scaled distance between two `[x mm, y mm, θ rad]` poses.
fn gap_mm(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    let dt = wrap_angle(b[2] - a[2]) * MM_PER_RAD;
    ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2) + dt * dt).sqrt()
}

/// Scaled distance from `q` to the segment `a → b`, all `[x mm, y mm, θ rad]`,
/// in coordinates centred on `a` (θ differences wrapped, so the segment
/// turns the short way, as a 10 Hz step does).
fn segment_distance_mm(a: &[f64; 3], b: &[f64; 3], q: &[f64; 3]) -> f64 {
    let d = [
        b[0] - a[0],
        b[1] - a[1],
        wrap_angle(b[2] - a[2]) * MM_PER_RAD,
    ];
    let v = [
        q[0] - a[0],
        q[1] - a[1],
        wrap_angle(q[2] - a[2]) * MM_PER_RAD,
    ];
    let dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
    let t = if dd > 0.0 {
        ((v[0] * d[0] + v[1] * d[1] + v[2] * d[2]) / dd).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let e = [v[0] - t * d[0], v[1] - t * d[1], v[2] - t * d[2]];
    (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(x_mm: f64, y_mm: f64, deg: f64) -> Pose2 {
        Pose2::new(x_mm * 1e-3, y_mm * 1e-3, deg.to_radians())
    }

    #[test]
    fn the_covering_margin_is_a_quantile_of_the_distances() {
        let line = vec![pose(100.0, 100.0, 0.0), pose(300.0, 100.0, 0.0)];
        let t = StateTube::from_paths(&[line], 0.0).unwrap();
        // Poses 1, 2, …, 100 mm beside the line.
        let poses: Vec<Pose2> = (1..=100)
            .map(|k| pose(200.0, 100.0 + f64::from(k), 0.0))
            .collect();
        let d = t.distances_of(&poses);
        let m = |share| d.quantile(share).unwrap();
        assert!((m(0.9) - 90.0).abs() < 1e-9);
        assert!((m(1.0) - 100.0).abs() < 1e-9);
        assert!((m(0.0) - 1.0).abs() < 1e-9);
        assert_eq!(t.distances_of(&[]).quantile(0.9), None);
        assert_eq!(d.quantile(1.5), None);
    }

    #[test]
    fn the_tube_follows_the_segments_between_demo_states() {
        // One demo sliding 100 mm along x in two 50 mm steps, one turning.
        let slide = vec![
            pose(100.0, 100.0, 0.0),
            pose(150.0, 100.0, 0.0),
            pose(200.0, 100.0, 0.0),
        ];
        let turn = vec![pose(300.0, 300.0, 170.0), pose(300.0, 300.0, -170.0)];
        let t = StateTube::from_paths(&[slide, turn], 10.0).unwrap();
        // Between two states, 8 mm off the line: inside (no gap between samples).
        assert!(t.contains(&pose(125.0, 108.0, 0.0)));
        assert!((t.distance_mm(&pose(125.0, 108.0, 0.0)) - 8.0).abs() < 1e-9);
        // Past the end by 12 mm: outside.
        assert!(!t.contains(&pose(212.0, 100.0, 0.0)));
        // 15° off in angle on the path: outside (15 scaled mm).
        assert!(!t.contains(&pose(150.0, 100.0, 15.0)));
        // The turn crosses ±180° the short way: 180° lies on it, 0° does not.
        assert!(t.contains(&pose(300.0, 300.0, 180.0)));
        assert!(!t.contains(&pose(300.0, 300.0, 0.0)));
    }

    #[test]
    fn standing_still_is_merged_and_bad_input_is_refused() {
        let still = vec![pose(100.0, 100.0, 0.0); 50];
        let t = StateTube::from_paths(&[still], 5.0).unwrap();
        assert_eq!(t.len(), 2); // the first and the last
        assert!(t.contains(&pose(104.0, 100.0, 0.0)));
        assert_eq!(StateTube::from_paths(&[], 5.0), Err(TubeError::Empty));
        assert_eq!(StateTube::from_paths(&[vec![]], 5.0), Err(TubeError::Empty));
        assert_eq!(
            StateTube::from_paths(&[vec![pose(0.0, 0.0, 0.0), pose(f64::NAN, 0.0, 0.0)]], 5.0),
            Err(TubeError::NotFinite { demo: 0, state: 1 })
        );
        assert_eq!(
            StateTube::from_paths(&[vec![pose(0.0, 0.0, 0.0)]], -1.0),
            Err(TubeError::Margin(-1.0))
        );
        let json = serde_json::to_string(&t).unwrap();
        assert_eq!(StateTube::from_json(&json).unwrap(), t);
        assert!(StateTube::from_json(r#"{"paths":[],"margin_mm":5.0}"#).is_err());
    }
}
