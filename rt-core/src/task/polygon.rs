//! Allocation-free convex polygon clipping (Sutherland–Hodgman) and areas.
//!
//! Only what exact Push-T coverage needs: the intersection of two convex
//! quadrilaterals. Clipping a convex n-gon by one half-plane adds at most one
//! vertex, so a quad clipped by the four edges of another quad has at most
//! 4 + 4 = 8 vertices, and a fixed `[[f64; 2]; 8]` holds every result.

/// Capacity of a [`ConvexPoly`]: the most vertices a quad ∩ quad can have.
pub const MAX_VERTS: usize = 8;

/// Two consecutive output vertices closer than this (squared, m²) are merged.
///
/// Why: when a vertex lies on a clip line (the normal case for identical or
/// edge-sharing rectangles, e.g. the block exactly at the goal), its signed
/// distance is a rounding residue of either sign, and Sutherland–Hodgman may
/// emit both the vertex and an "intersection" on top of it. Merging such
/// duplicates keeps the vertex count within [`MAX_VERTS`]; it changes the
/// area by at most the rounding residue. Table coordinates are below 1 m, so
/// 1e-24 m² (1 pm) is far above f64 rounding and far below any real feature.
const MERGE_EPS2: f64 = 1e-24;

/// A convex polygon with at most [`MAX_VERTS`] vertices, stored inline.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConvexPoly {
    pts: [[f64; 2]; MAX_VERTS],
    n: usize,
}

impl ConvexPoly {
    /// The empty polygon.
    pub const EMPTY: ConvexPoly = ConvexPoly {
        pts: [[0.0; 2]; MAX_VERTS],
        n: 0,
    };

    /// A polygon from a convex quadrilateral (either orientation).
    pub fn from_quad(q: &[[f64; 2]; 4]) -> Self {
        let mut p = Self::EMPTY;
        p.pts[..4].copy_from_slice(q);
        p.n = 4;
        p
    }

    /// The vertices, in order.
    pub fn vertices(&self) -> &[[f64; 2]] {
        &self.pts[..self.n]
    }

    /// Number of vertices.
    pub fn len(&self) -> usize {
        self.n
    }

    /// True when there are no vertices.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Signed area (shoelace): positive for counter-clockwise order.
    pub fn signed_area(&self) -> f64 {
        signed_area(self.vertices())
    }

    /// Unsigned area.
    pub fn area(&self) -> f64 {
        self.signed_area().abs()
    }

    fn push(&mut self, p: [f64; 2]) {
        if self.n > 0 {
            let q = self.pts[self.n - 1];
            let (dx, dy) = (p[0] - q[0], p[1] - q[1]);
            if dx * dx + dy * dy <= MERGE_EPS2 {
                return;
            }
        }
        // In exact arithmetic the bound in the module docs makes this always
        // true; with rounding, only a sliver of rounding-residue size could
        // try to exceed it, and dropping its extra vertex is harmless.
        if self.n < MAX_VERTS {
            self.pts[self.n] = p;
            self.n += 1;
        }
    }

    /// Keeps the part of `self` on the left of the directed line `a → b`
    /// (`side > 0` means left, scaled by `orient` so the caller can clip by
    /// clockwise polygons too).
    fn clip_half_plane(&self, a: [f64; 2], b: [f64; 2], orient: f64) -> ConvexPoly {
        let mut out = Self::EMPTY;
        let n = self.n;
        if n == 0 {
            return out;
        }
        let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
        let side = |p: [f64; 2]| orient * (ex * (p[1] - a[1]) - ey * (p[0] - a[0]));
        let mut prev = self.pts[n - 1];
        let mut d_prev = side(prev);
        for i in 0..n {
            let cur = self.pts[i];
            let d_cur = side(cur);
            // An intersection only for a strict sign change: a vertex exactly
            // on the line is kept as a vertex, never duplicated.
            if (d_prev > 0.0 && d_cur < 0.0) || (d_prev < 0.0 && d_cur > 0.0) {
                let t = d_prev / (d_prev - d_cur);
                out.push([
                    prev[0] + t * (cur[0] - prev[0]),
                    prev[1] + t * (cur[1] - prev[1]),
                ]);
            }
            if d_cur >= 0.0 {
                out.push(cur);
            }
            prev = cur;
            d_prev = d_cur;
        }
        // The merge in `push` only looks back one vertex; close the ring too.
        if out.n > 1 {
            let (f, l) = (out.pts[0], out.pts[out.n - 1]);
            let (dx, dy) = (f[0] - l[0], f[1] - l[1]);
            if dx * dx + dy * dy <= MERGE_EPS2 {
                out.n -= 1;
            }
        }
        out
    }

    /// The intersection of `self` with the convex quadrilateral `clip`
    /// (either orientation), by Sutherland–Hodgman.
    pub fn clip_by_quad(&self, clip: &[[f64; 2]; 4]) -> ConvexPoly {
        let orient = if signed_area(clip) >= 0.0 { 1.0 } else { -1.0 };
        let mut p = *self;
        for i in 0..4 {
            p = p.clip_half_plane(clip[i], clip[(i + 1) % 4], orient);
            if p.n < 3 {
                return Self::EMPTY;
            }
        }
        p
    }
}

/// Signed shoelace area of a closed polygon (positive when counter-clockwise).
pub fn signed_area(pts: &[[f64; 2]]) -> f64 {
    let n = pts.len();
    if n < 3 {
        return 0.0;
    }
    let mut twice = 0.0;
    let mut prev = pts[n - 1];
    for &p in pts {
        twice += prev[0] * p[1] - p[0] * prev[1];
        prev = p;
    }
    0.5 * twice
}

/// Exact (to rounding) area of the intersection of two convex quadrilaterals.
pub fn quad_intersection_area(a: &[[f64; 2]; 4], b: &[[f64; 2]; 4]) -> f64 {
    ConvexPoly::from_quad(a).clip_by_quad(b).area()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(x0: f64, y0: f64, s: f64) -> [[f64; 2]; 4] {
        [[x0, y0], [x0 + s, y0], [x0 + s, y0 + s], [x0, y0 + s]]
    }

    #[test]
    fn overlapping_squares() {
        let a = square(0.0, 0.0, 2.0);
        let b = square(1.0, 1.0, 2.0);
        assert!((quad_intersection_area(&a, &b) - 1.0).abs() < 1e-15);
        // Clockwise clip polygon gives the same answer.
        let mut bc = b;
        bc.reverse();
        assert!((quad_intersection_area(&a, &bc) - 1.0).abs() < 1e-15);
    }

    #[test]
    fn disjoint_and_touching() {
        let a = square(0.0, 0.0, 1.0);
        assert_eq!(quad_intersection_area(&a, &square(3.0, 0.0, 1.0)), 0.0);
        assert!(quad_intersection_area(&a, &square(1.0, 0.0, 1.0)).abs() < 1e-15);
    }

    #[test]
    fn identical_and_contained() {
        let a = square(0.1, 0.2, 0.3);
        assert!((quad_intersection_area(&a, &a) - 0.09).abs() < 1e-15);
        let inner = square(0.2, 0.3, 0.1);
        assert!((quad_intersection_area(&a, &inner) - 0.01).abs() < 1e-15);
        assert!((quad_intersection_area(&inner, &a) - 0.01).abs() < 1e-15);
    }

    #[test]
    fn octagon_from_rotated_square() {
        // A square rotated 45° about the centre of an equal square: the
        // intersection is a regular octagon with 8 vertices, the maximum.
        let a = square(-1.0, -1.0, 2.0);
        let r = core::f64::consts::SQRT_2;
        let b = [[r, 0.0], [0.0, r], [-r, 0.0], [0.0, -r]];
        let p = ConvexPoly::from_quad(&a).clip_by_quad(&b);
        assert_eq!(p.len(), 8);
        // Area of the square minus four corner triangles with legs 2 − √2.
        let leg = 2.0 - r;
        let expected = 4.0 - 4.0 * 0.5 * leg * leg;
        assert!((p.area() - expected).abs() < 1e-14, "{}", p.area());
    }
}
