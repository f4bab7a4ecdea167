//! The support region R: where the few-shot policy can be trusted.
//!
//! NDAP defines R as the convex hull of the demonstrations' initial object
//! configurations and s_R as their mean. Configurations are (x, y, θ); the
//! hull lives in scaled coordinates (mm, mm, θ·[`MM_PER_RAD`]) so a degree
//! of rotation weighs about as much as a millimetre of translation, and θ is
//! unwrapped around the demonstrations' circular mean so a region that
//! straddles ±180° stays one region.
//!
//! Membership is "within `margin` of the hull": the distance from a
//! configuration to the hull, computed by Frank–Wolfe on the simplex of
//! hull weights (no facet enumeration, so degenerate hulls — one, two or
//! three demonstrations, all coplanar — work the same as full ones). The
//! margin makes the region a little larger than the data, as the paper's
//! region is a hull of *initial* states while the policy also copes with
//! states its own pushes pass through.

use ndap_rt::task::{Pose2, wrap_angle};
use serde::{Deserialize, Serialize};

/// Scale of θ in the hull's coordinates: 1 rad ≙ 57.3 mm, so 1° ≙ 1 mm.
pub const MM_PER_RAD: f64 = 180.0 / core::f64::consts::PI;

/// Most configurations a region holds (the paper uses up to 30 demos).
pub const MAX_POINTS: usize = 256;

/// The first point with the least `key` (in `f64::total_cmp`'s order, as
/// `Iterator::min_by` would pick it), computing each key once: MPPI runs
/// this 13 times per sample step, and `min_by` with a key inside the
/// comparison computed every key twice.
#[inline]
fn first_min_by_key(pts: &[[f64; 3]], key: impl Fn(&[f64; 3]) -> f64) -> &[f64; 3] {
    let (first, rest) = pts.split_first().expect("a region is never empty");
    let (mut best, mut best_key) = (first, key(first));
    for p in rest {
        let k = key(p);
        if k.total_cmp(&best_key).is_lt() {
            best = p;
            best_key = k;
        }
    }
    best
}

/// Frank–Wolfe iterations per membership query: the distance it reports is
/// an upper bound that tightens as 1/k; at 400 it is within a fraction of a
/// millimetre for regions of a few tens of mm.
const FW_ITERATIONS: usize = 400;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RegionError {
    #[error("a support region needs at least one configuration")]
    Empty,
    #[error("a support region holds at most {MAX_POINTS} configurations, got {0}")]
    TooMany(usize),
    #[error("configuration {0} is not finite")]
    NotFinite(usize),
    #[error("margin_mm = {0}: must be in 0..=200")]
    Margin(f64),
    #[error(
        "{0} configuration(s): planning into R needs at least {DIM} (its dimension: x, y, θ), so R has an inside to plan into; collect more demonstrations"
    )]
    TooFew(usize),
}

/// R's dimension: (x, y, θ).
pub const DIM: usize = 3;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SupportRegion {
    /// Hull points in scaled coordinates [x mm, y mm, (θ − θ_ref)·MM_PER_RAD].
    points: Vec<[f64; 3]>,
    /// The circular mean of the configurations' angles, rad.
    theta_ref: f64,
    /// Slack around the hull, in scaled mm.
    pub margin_mm: f64,
}

impl SupportRegion {
    /// R from initial block poses (m, rad).
    pub fn from_poses(poses: &[Pose2], margin_mm: f64) -> Result<Self, RegionError> {
        if poses.is_empty() {
            return Err(RegionError::Empty);
        }
        if poses.len() > MAX_POINTS {
            return Err(RegionError::TooMany(poses.len()));
        }
        if let Some(i) = poses.iter().position(|p| !p.is_finite()) {
            return Err(RegionError::NotFinite(i));
        }
        if !(0.0..=200.0).contains(&margin_mm) {
            return Err(RegionError::Margin(margin_mm));
        }
        let (s, c) = poses.iter().fold((0.0, 0.0), |(s, c), p| {
            (s + p.theta.sin(), c + p.theta.cos())
        });
        let theta_ref = s.atan2(c);
        let points = poses.iter().map(|p| scaled(p, theta_ref)).collect();
        Ok(Self {
            points,
            theta_ref,
            margin_mm,
        })
    }

    /// Parses and checks a region stored as JSON (what a policy file holds).
    pub fn from_json(json: &str) -> Result<Self, String> {
        let r: Self = serde_json::from_str(json).map_err(|e| e.to_string())?;
        if r.points.is_empty() {
            return Err(RegionError::Empty.to_string());
        }
        if r.points.len() > MAX_POINTS {
            return Err(RegionError::TooMany(r.points.len()).to_string());
        }
        if let Some(i) = r
            .points
            .iter()
            .position(|p| !p.iter().all(|v| v.is_finite()))
        {
            return Err(RegionError::NotFinite(i).to_string());
        }
        if !(0.0..=200.0).contains(&r.margin_mm) || !r.theta_ref.is_finite() {
            return Err(RegionError::Margin(r.margin_mm).to_string());
        }
        Ok(r)
    }

    /// Refuses a region MPPI cannot plan into: fewer configurations than
    /// [`DIM`].
    pub fn check_plannable(&self) -> Result<(), RegionError> {
        if self.points.len() < DIM {
            return Err(RegionError::TooFew(self.points.len()));
        }
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The configurations' positions (x, y) in mm: R's projection on the
    /// table, for plots.
    pub fn xy_mm(&self) -> impl Iterator<Item = [f64; 2]> + '_ {
        self.points.iter().map(|p| [p[0], p[1]])
    }

    /// s_R: the mean configuration.
    pub fn center(&self) -> Pose2 {
        let n = self.points.len() as f64;
        let m = self
            .points
            .iter()
            .fold([0.0; 3], |a, p| [a[0] + p[0], a[1] + p[1], a[2] + p[2]]);
        Pose2::new(
            m[0] / n * 1e-3,
            m[1] / n * 1e-3,
            wrap_angle(self.theta_ref + m[2] / n / MM_PER_RAD),
        )
    }

    /// Distance (scaled mm) from `pose` to the hull; 0 inside. Does not
    /// allocate: the planner calls it every tick.
    pub fn distance_mm(&self, pose: &Pose2) -> f64 {
        self.nearest(pose, FW_ITERATIONS).1
    }

    /// The hull point nearest `pose` by `iterations` of Frank–Wolfe (as
    /// scaled coordinates relative to `pose`: the step to take, x mm, y mm
    /// and θ in scaled mm), and its length, an upper bound on the distance
    /// that tightens as 1/`iterations`. MPPI calls it for every sample step
    /// with a few iterations; it never allocates.
    pub fn nearest(&self, pose: &Pose2, iterations: usize) -> ([f64; 3], f64) {
        let q = scaled(pose, self.theta_ref);
        let pts = &self.points;
        // Start at the nearest hull point, then Frank–Wolfe on the
        // weights: move toward the point that most decreases ‖x − q‖².
        let d2 = |a: &[f64; 3]| (0..3).map(|k| (a[k] - q[k]).powi(2)).sum::<f64>();
        let mut x = *first_min_by_key(pts, d2);
        for _ in 0..iterations {
            let g = [x[0] - q[0], x[1] - q[1], x[2] - q[2]];
            let dot = |a: &[f64; 3]| g[0] * a[0] + g[1] * a[1] + g[2] * a[2];
            let s = first_min_by_key(pts, dot);
            let d = [s[0] - x[0], s[1] - x[1], s[2] - x[2]];
            let dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
            if dd < 1e-18 {
                break;
            }
            // Exact line search on the segment x → s.
            let t = (-(g[0] * d[0] + g[1] * d[1] + g[2] * d[2]) / dd).clamp(0.0, 1.0);
            if t <= 0.0 {
                break;
            }
            for k in 0..3 {
                x[k] += t * d[k];
            }
        }
        let step = [x[0] - q[0], x[1] - q[1], x[2] - q[2]];
        (step, d2(&x).sqrt())
    }

    /// Inside R: within `margin_mm` (plus `extra_mm`, for hysteresis) of the hull.
    pub fn contains(&self, pose: &Pose2, extra_mm: f64) -> bool {
        self.distance_mm(pose) <= self.margin_mm + extra_mm
    }

    /// [`Self::sample_uniform`] on a ChaCha8 stream of its own for `seed`.
    pub fn sample_seeded(&self, seed: u64, max_draws: usize) -> Option<(Pose2, usize)> {
        use rand::SeedableRng;
        self.sample_uniform(&mut rand_chacha::ChaCha8Rng::seed_from_u64(seed), max_draws)
    }

    /// A configuration drawn uniformly from R (hull plus margin) by
    /// rejection from R's bounding box in scaled coordinates, and how many
    /// draws were rejected before it. `None` after `max_draws` rejections.
    pub fn sample_uniform(
        &self,
        rng: &mut impl rand::Rng,
        max_draws: usize,
    ) -> Option<(Pose2, usize)> {
        let m = self.margin_mm;
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in &self.points {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k] - m);
                hi[k] = hi[k].max(p[k] + m);
            }
        }
        for rejected in 0..max_draws {
            let q: [f64; 3] = core::array::from_fn(|k| {
                if hi[k] > lo[k] {
                    rng.random_range(lo[k]..hi[k])
                } else {
                    lo[k]
                }
            });
            let pose = Pose2::new(
                q[0] * 1e-3,
                q[1] * 1e-3,
                wrap_angle(self.theta_ref + q[2] / MM_PER_RAD),
            );
            if self.contains(&pose, 0.0) {
                return Some((pose, rejected));
            }
        }
        None
    }
}

fn scaled(p: &Pose2, theta_ref: f64) -> [f64; 3] {
    [
        p.x * 1e3,
        p.y * 1e3,
        wrap_angle(p.theta - theta_ref) * MM_PER_RAD,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::f64::consts::PI;

    fn pose(x_mm: f64, y_mm: f64, deg: f64) -> Pose2 {
        Pose2::new(x_mm * 1e-3, y_mm * 1e-3, deg.to_radians())
    }

    #[test]
    fn a_box_of_corners_contains_its_inside_and_not_its_outside() {
        let mut corners = Vec::new();
        for x in [180.0, 220.0] {
            for y in [280.0, 320.0] {
                for t in [-20.0, 20.0] {
                    corners.push(pose(x, y, t));
                }
            }
        }
        let r = SupportRegion::from_poses(&corners, 0.0).unwrap();
        assert!(r.contains(&pose(200.0, 300.0, 0.0), 0.5));
        assert!(r.contains(&pose(181.0, 319.0, 19.0), 0.5));
        assert!(!r.contains(&pose(230.0, 300.0, 0.0), 0.5));
        assert!(!r.contains(&pose(200.0, 300.0, 30.0), 0.5));
        assert!((r.distance_mm(&pose(230.0, 300.0, 0.0)) - 10.0).abs() < 0.5);
        let c = r.center();
        assert!((c.x - 0.2).abs() < 1e-9 && (c.y - 0.3).abs() < 1e-9 && c.theta.abs() < 1e-9);
    }

    #[test]
    fn uniform_draws_lie_in_r_and_cover_it() {
        use rand::SeedableRng;
        // A thin triangle (in x, y) at one angle: most of its box is outside.
        let tri = [
            pose(100.0, 100.0, 0.0),
            pose(160.0, 100.0, 0.0),
            pose(100.0, 160.0, 0.0),
        ];
        let r = SupportRegion::from_poses(&tri, 2.0).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let (mut rejected, mut near_hypotenuse, n) = (0usize, 0usize, 2000);
        for _ in 0..n {
            let (p, rej) = r.sample_uniform(&mut rng, 10_000).unwrap();
            rejected += rej;
            assert!(r.contains(&p, 1e-9), "{p:?}");
            if p.x * 1e3 + p.y * 1e3 > 250.0 {
                near_hypotenuse += 1;
            }
        }
        // The box (64 × 64 × 4 scaled mm) is a bit over twice the region's
        // volume, so about half the draws are rejected; the far corner of
        // the triangle (x + y > 250 mm, ~15 % of its area with the margin)
        // is reached too.
        let rate = rejected as f64 / (rejected + n) as f64;
        assert!((0.3..0.8).contains(&rate), "rejection rate {rate}");
        assert!(near_hypotenuse > n / 20, "{near_hypotenuse}");
        // A region from one pose cannot be missed forever.
        let ball = SupportRegion::from_poses(&[pose(200.0, 300.0, 10.0)], 5.0).unwrap();
        assert!(ball.sample_uniform(&mut rng, 1000).is_some());
    }

    #[test]
    fn angles_wrap_around_pi() {
        let poses = [pose(100.0, 100.0, 170.0), pose(100.0, 100.0, -170.0)];
        let r = SupportRegion::from_poses(&poses, 1.0).unwrap();
        // 180° lies between them (through the wrap), 0° is far away.
        assert!(r.contains(&pose(100.0, 100.0, 180.0), 0.0));
        assert!(r.contains(&pose(100.0, 100.0, -175.0), 0.0));
        assert!(!r.contains(&pose(100.0, 100.0, 0.0), 0.0));
        assert!((r.center().theta.abs() - PI).abs() < 1e-9);
    }

    #[test]
    fn a_single_demonstration_is_a_ball_of_the_margin() {
        let r = SupportRegion::from_poses(&[pose(200.0, 300.0, 0.0)], 10.0).unwrap();
        assert!(r.contains(&pose(206.0, 300.0, 6.0), 0.0)); // √72 ≈ 8.5
        assert!(!r.contains(&pose(208.0, 300.0, 8.0), 0.0)); // √128 ≈ 11.3
        assert_eq!(SupportRegion::from_poses(&[], 1.0), Err(RegionError::Empty));
        assert_eq!(
            SupportRegion::from_poses(&[pose(0.0, f64::NAN, 0.0)], 1.0),
            Err(RegionError::NotFinite(0))
        );
    }
}
