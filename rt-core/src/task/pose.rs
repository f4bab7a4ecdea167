//! Planar rigid-body pose `(x, y, θ)` and its transform helpers.

use core::f64::consts::{PI, TAU};

/// A planar pose: the position of a body frame's origin in the table frame
/// (metres) and the rotation from the body frame to the table frame
/// (radians, counter-clockwise).
///
/// For the Push-T block the origin is the reference's body origin (the middle
/// of the bar's outer edge), not its centre of gravity; see
/// `task::pusht`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose2 {
    /// Origin x in the table frame, m.
    pub x: f64,
    /// Origin y in the table frame, m.
    pub y: f64,
    /// Rotation body → table, rad. Not wrapped: a body that turned twice
    /// reads 4π, as in the reference's raw pymunk angle.
    pub theta: f64,
}

impl Pose2 {
    /// The identity pose (origin, no rotation).
    pub const IDENTITY: Pose2 = Pose2::new(0.0, 0.0, 0.0);

    /// A pose from its components (m, m, rad).
    pub const fn new(x: f64, y: f64, theta: f64) -> Self {
        Self { x, y, theta }
    }

    /// The position `[x, y]`.
    pub const fn xy(&self) -> [f64; 2] {
        [self.x, self.y]
    }

    /// `(cos θ, sin θ)`.
    #[inline]
    pub fn cos_sin(&self) -> (f64, f64) {
        let (s, c) = self.theta.sin_cos();
        (c, s)
    }

    /// Maps a point from the body frame to the table frame: `R(θ) p + t`.
    #[inline]
    pub fn transform_point(&self, p: [f64; 2]) -> [f64; 2] {
        let (c, s) = self.cos_sin();
        [c * p[0] - s * p[1] + self.x, s * p[0] + c * p[1] + self.y]
    }

    /// Rotates a vector from the body frame to the table frame (no translation).
    #[inline]
    pub fn rotate_vector(&self, v: [f64; 2]) -> [f64; 2] {
        let (c, s) = self.cos_sin();
        [c * v[0] - s * v[1], s * v[0] + c * v[1]]
    }

    /// Maps a point from the table frame to the body frame: `R(θ)ᵀ (p − t)`.
    #[inline]
    pub fn inverse_transform_point(&self, p: [f64; 2]) -> [f64; 2] {
        let (c, s) = self.cos_sin();
        let dx = p[0] - self.x;
        let dy = p[1] - self.y;
        [c * dx + s * dy, -s * dx + c * dy]
    }

    /// Composition `self ∘ other`: `other` is expressed in `self`'s frame,
    /// the result in `self`'s parent frame.
    #[inline]
    pub fn compose(&self, other: &Pose2) -> Pose2 {
        let [x, y] = self.transform_point([other.x, other.y]);
        Pose2::new(x, y, self.theta + other.theta)
    }

    /// The inverse transform, so that `p.compose(&p.inverse())` is the identity.
    #[inline]
    pub fn inverse(&self) -> Pose2 {
        let [x, y] = self.inverse_transform_point([0.0, 0.0]);
        Pose2::new(x, y, -self.theta)
    }

    /// This pose expressed in `base`'s frame: `base⁻¹ ∘ self`.
    #[inline]
    pub fn relative_to(&self, base: &Pose2) -> Pose2 {
        base.inverse().compose(self)
    }

    /// Euclidean distance between the two origins, m.
    #[inline]
    pub fn distance(&self, other: &Pose2) -> f64 {
        (self.x - other.x).hypot(self.y - other.y)
    }

    /// Absolute angle between the two orientations, wrapped to `[0, π]`.
    #[inline]
    pub fn angle_error(&self, other: &Pose2) -> f64 {
        wrap_angle(self.theta - other.theta).abs()
    }

    /// The same pose with θ wrapped to `(−π, π]`.
    #[inline]
    pub fn wrapped(&self) -> Pose2 {
        Pose2::new(self.x, self.y, wrap_angle(self.theta))
    }

    /// True when all three components are finite.
    #[inline]
    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.theta.is_finite()
    }
}

/// Wraps an angle to `(−π, π]`.
#[inline]
pub fn wrap_angle(a: f64) -> f64 {
    let w = a - TAU * ((a + PI) / TAU).floor();
    // `w` is in [−π, π); move the closed end to +π so that ±π map to π.
    if w <= -PI { w + TAU } else { w }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn close(a: [f64; 2], b: [f64; 2], tol: f64) -> bool {
        (a[0] - b[0]).abs() <= tol && (a[1] - b[1]).abs() <= tol
    }

    #[test]
    fn transform_of_known_point() {
        let p = Pose2::new(1.0, 2.0, PI / 2.0);
        assert!(close(p.transform_point([1.0, 0.0]), [1.0, 3.0], 1e-15));
        assert!(close(
            p.inverse_transform_point([1.0, 3.0]),
            [1.0, 0.0],
            1e-15
        ));
    }

    #[test]
    fn wrap_angle_range() {
        assert_eq!(wrap_angle(PI), PI);
        assert_eq!(wrap_angle(-PI), PI);
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(0.5 - 4.0 * PI) - 0.5).abs() < 1e-12);
    }

    proptest! {
        #[test]
        fn inverse_round_trip(x in -1.0..1.0f64, y in -1.0..1.0f64, th in -10.0..10.0f64,
                              px in -1.0..1.0f64, py in -1.0..1.0f64) {
            let p = Pose2::new(x, y, th);
            let q = p.inverse_transform_point(p.transform_point([px, py]));
            prop_assert!(close(q, [px, py], 1e-12));
            let id = p.compose(&p.inverse());
            prop_assert!(id.x.abs() < 1e-12 && id.y.abs() < 1e-12 && id.theta.abs() < 1e-12);
        }

        #[test]
        fn compose_matches_sequential_transform(a in -3.0..3.0f64, b in -3.0..3.0f64,
                                                px in -1.0..1.0f64, py in -1.0..1.0f64) {
            let p = Pose2::new(0.3, -0.2, a);
            let q = Pose2::new(-0.1, 0.4, b);
            let lhs = p.compose(&q).transform_point([px, py]);
            let rhs = p.transform_point(q.transform_point([px, py]));
            prop_assert!(close(lhs, rhs, 1e-12));
            let r = p.compose(&q).relative_to(&p);
            prop_assert!((r.x - q.x).abs() < 1e-12 && (r.y - q.y).abs() < 1e-12);
        }

        #[test]
        fn wrap_is_in_range_and_equivalent(a in -100.0..100.0f64) {
            let w = wrap_angle(a);
            prop_assert!(w > -PI && w <= PI);
            prop_assert!((w.sin() - a.sin()).abs() < 1e-9 && (w.cos() - a.cos()).abs() < 1e-9);
        }
    }
}
