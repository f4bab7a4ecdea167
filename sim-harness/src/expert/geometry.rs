//! Block geometry for the expert: the faces it can push on, clearance tests
//! for the pusher's travel, and shortest collision-free travel paths.
//!
//! Everything is in metres. Body-frame quantities refer to the block's body
//! frame of [`ndap_rt::task::pusht`] (bar x ∈ [−60, 60] mm, y ∈ [0, 30] mm;
//! stem x ∈ [−15, 15] mm, y ∈ [30, 120] mm).

use ndap_rt::task::Pose2;
use ndap_rt::task::pusht::{BAR, Rect, STEM, TABLE_SIZE};

/// One straight face of the T in the body frame, with its outward normal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Face {
    pub a: [f64; 2],
    pub b: [f64; 2],
    pub normal: [f64; 2],
}

const fn face(a: [f64; 2], b: [f64; 2], normal: [f64; 2]) -> Face {
    Face { a, b, normal }
}

/// The eight faces of the T, counter-clockwise from the bar's outer edge.
/// Faces 3-4 and 6-7 meet in the two concave corners beside the stem.
pub const FACES: [Face; 8] = [
    face([BAR.x_min, 0.0], [BAR.x_max, 0.0], [0.0, -1.0]),
    face([BAR.x_max, 0.0], [BAR.x_max, BAR.y_max], [1.0, 0.0]),
    face([BAR.x_max, BAR.y_max], [STEM.x_max, BAR.y_max], [0.0, 1.0]),
    face(
        [STEM.x_max, STEM.y_min],
        [STEM.x_max, STEM.y_max],
        [1.0, 0.0],
    ),
    face(
        [STEM.x_max, STEM.y_max],
        [STEM.x_min, STEM.y_max],
        [0.0, 1.0],
    ),
    face(
        [STEM.x_min, STEM.y_max],
        [STEM.x_min, STEM.y_min],
        [-1.0, 0.0],
    ),
    face([STEM.x_min, BAR.y_max], [BAR.x_min, BAR.y_max], [0.0, 1.0]),
    face([BAR.x_min, BAR.y_max], [BAR.x_min, 0.0], [-1.0, 0.0]),
];

/// The T's convex hull in the body frame, counter-clockwise.
pub const HULL: [[f64; 2]; 6] = [
    [BAR.x_min, 0.0],
    [BAR.x_max, 0.0],
    [BAR.x_max, BAR.y_max],
    [STEM.x_max, STEM.y_max],
    [STEM.x_min, STEM.y_max],
    [BAR.x_min, BAR.y_max],
];

#[inline]
pub fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

#[inline]
pub fn add(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] + b[0], a[1] + b[1]]
}

#[inline]
pub fn scale(a: [f64; 2], k: f64) -> [f64; 2] {
    [a[0] * k, a[1] * k]
}

#[inline]
pub fn dot(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

#[inline]
pub fn norm(a: [f64; 2]) -> f64 {
    a[0].hypot(a[1])
}

#[inline]
pub fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    norm(sub(a, b))
}

/// `v` rotated counter-clockwise by `angle`.
#[inline]
pub fn rotate(v: [f64; 2], angle: f64) -> [f64; 2] {
    let (s, c) = angle.sin_cos();
    [c * v[0] - s * v[1], s * v[0] + c * v[1]]
}

/// Distance from point `p` to segment `ab`.
pub fn point_segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let ab = sub(b, a);
    let len2 = dot(ab, ab);
    let t = if len2 > 0.0 {
        (dot(sub(p, a), ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    dist(p, add(a, scale(ab, t)))
}

/// Whether segment `ab` meets the closed rectangle (Liang-Barsky clipping).
fn segment_hits_rect(a: [f64; 2], b: [f64; 2], r: &Rect) -> bool {
    let d = sub(b, a);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [
        (-d[0], a[0] - r.x_min),
        (d[0], r.x_max - a[0]),
        (-d[1], a[1] - r.y_min),
        (d[1], r.y_max - a[1]),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return false;
            }
        } else {
            let t = q / p;
            if p < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
            if t0 > t1 {
                return false;
            }
        }
    }
    true
}

/// Distance from segment `ab` to the rectangle (0 if they meet). Two
/// disjoint convex sets in the plane, one a segment, are closest at an
/// endpoint of the segment or a corner of the rectangle.
fn segment_rect_distance(a: [f64; 2], b: [f64; 2], r: &Rect) -> f64 {
    if segment_hits_rect(a, b, r) {
        return 0.0;
    }
    let mut d = r.distance_to(a).min(r.distance_to(b));
    for c in r.corners() {
        d = d.min(point_segment_distance(c, a, b));
    }
    d
}

/// Distance from the table-frame segment `ab` to the T at `pose`.
pub fn segment_block_distance(pose: &Pose2, a: [f64; 2], b: [f64; 2]) -> f64 {
    let la = pose.inverse_transform_point(a);
    let lb = pose.inverse_transform_point(b);
    segment_rect_distance(la, lb, &BAR).min(segment_rect_distance(la, lb, &STEM))
}

/// The point of the T at `pose` nearest to the table-frame point `p`, and the
/// unit outward direction from it towards `p` (table frame). Inside the T
/// the direction points away from the bar/stem junction, a usable guess.
pub fn nearest_on_block(pose: &Pose2, p: [f64; 2]) -> ([f64; 2], [f64; 2]) {
    let q = pose.inverse_transform_point(p);
    let clamp = |r: &Rect| [q[0].clamp(r.x_min, r.x_max), q[1].clamp(r.y_min, r.y_max)];
    let (cb, cs) = (clamp(&BAR), clamp(&STEM));
    let near = if dist(q, cb) <= dist(q, cs) { cb } else { cs };
    let mut n = sub(q, near);
    let len = norm(n);
    n = if len > 1e-9 {
        scale(n, 1.0 / len)
    } else {
        let away = sub(q, [0.0, BAR.y_max]);
        let l = norm(away);
        if l > 1e-9 {
            scale(away, 1.0 / l)
        } else {
            [0.0, -1.0]
        }
    };
    (pose.transform_point(near), pose.rotate_vector(n))
}

/// Whether a table-frame point is a usable pusher target: inside the table
/// with `margin` to spare (targets outside would be clamped by IK).
pub fn on_table(p: [f64; 2], margin: f64) -> bool {
    let (lo, hi) = (margin, TABLE_SIZE - margin);
    (lo..=hi).contains(&p[0]) && (lo..=hi).contains(&p[1])
}

/// The travel ring: a polygon around the T's convex hull at distance at
/// least `offset` everywhere (body frame), so that its edges are always
/// clear of the block by `offset`.
pub fn travel_ring(offset: f64, max_arc: f64) -> Vec<[f64; 2]> {
    let n = HULL.len();
    let normal = |i: usize| {
        let (a, b) = (HULL[i], HULL[(i + 1) % n]);
        let d = sub(b, a);
        let l = norm(d);
        [d[1] / l, -d[0] / l]
    };
    let mut ring = Vec::new();
    for (i, &vertex) in HULL.iter().enumerate() {
        // Vertex i joins edge i-1 (incoming) and edge i (outgoing).
        let n_in = normal((i + n - 1) % n);
        let n_out = normal(i);
        let a_in = n_in[1].atan2(n_in[0]);
        let mut turn = n_out[1].atan2(n_out[0]) - a_in;
        while turn < 0.0 {
            turn += core::f64::consts::TAU;
        }
        let k = (turn / max_arc).ceil().max(1.0) as usize;
        // Vertices of a polygon circumscribing the rounded corner: the
        // chords between them then stay outside the circle of `offset`.
        let r = offset / (0.5 * turn / k as f64).cos();
        for j in 0..=k {
            let a = a_in + turn * j as f64 / k as f64;
            ring.push(add(vertex, [r * a.cos(), r * a.sin()]));
        }
    }
    ring
}

/// Shortest travel paths from one start point around the block, over the
/// travel ring (a visibility graph of the ring's vertices plus the start and
/// the goal). Reuses its buffers from one decision to the next.
#[derive(Debug, Clone)]
pub struct TravelPlanner {
    ring_body: Vec<[f64; 2]>,
    ring: Vec<[f64; 2]>,
    usable: Vec<bool>,
    cost: Vec<f64>,
    prev: Vec<usize>,
    done: Vec<bool>,
    pose: Pose2,
    start: [f64; 2],
    start_clearance: f64,
    clearance: f64,
}

/// `prev` marker of a ring vertex entered straight from the start.
const FROM_START: usize = usize::MAX;

impl TravelPlanner {
    /// A planner whose ring keeps `ring_offset` from the block (pusher
    /// centre to block) and whose shortcuts keep `clearance`.
    pub fn new(ring_offset: f64, clearance: f64) -> Self {
        let ring_body = travel_ring(ring_offset, 30f64.to_radians());
        let n = ring_body.len();
        Self {
            ring_body,
            ring: vec![[0.0; 2]; n],
            usable: vec![false; n],
            cost: vec![f64::INFINITY; n],
            prev: vec![FROM_START; n],
            done: vec![false; n],
            pose: Pose2::IDENTITY,
            start: [0.0; 2],
            start_clearance: clearance,
            clearance,
        }
    }

    /// Required clearance of a segment leaving `p`: the full clearance, or
    /// less when `p` itself is closer (the pusher just finished a push and
    /// may leave the block along any path that does not come closer).
    fn clearance_at(&self, p: [f64; 2]) -> f64 {
        let d = ndap_rt::task::pusht::distance_to_block(&self.pose, p);
        self.clearance.min(d - 2e-4)
    }

    fn clear(&self, a: [f64; 2], b: [f64; 2], need: f64) -> bool {
        segment_block_distance(&self.pose, a, b) >= need
    }

    /// Shortest distances from `start` to every ring vertex with the block
    /// at `pose` (Dijkstra over the ring; the graph has ~25 nodes).
    pub fn prepare(&mut self, pose: &Pose2, start: [f64; 2]) {
        self.pose = *pose;
        self.start = start;
        self.start_clearance = self.clearance_at(start);
        let n = self.ring_body.len();
        for i in 0..n {
            self.ring[i] = pose.transform_point(self.ring_body[i]);
            self.usable[i] = on_table(self.ring[i], 0.0);
            self.done[i] = false;
            self.prev[i] = FROM_START;
            self.cost[i] =
                if self.usable[i] && self.clear(start, self.ring[i], self.start_clearance) {
                    dist(start, self.ring[i])
                } else {
                    f64::INFINITY
                };
        }
        loop {
            let mut best = None;
            for i in 0..n {
                if !self.done[i]
                    && self.cost[i].is_finite()
                    && best.is_none_or(|b: usize| self.cost[i] < self.cost[b])
                {
                    best = Some(i);
                }
            }
            let Some(u) = best else { break };
            self.done[u] = true;
            for v in [(u + 1) % n, (u + n - 1) % n] {
                if self.usable[v] && !self.done[v] {
                    let c = self.cost[u] + dist(self.ring[u], self.ring[v]);
                    if c < self.cost[v] {
                        self.cost[v] = c;
                        self.prev[v] = u;
                    }
                }
            }
        }
    }

    /// Length of the shortest path from the prepared start to `goal`, and
    /// the ring vertex it enters `goal` from (`None`: straight there).
    fn route(&self, goal: [f64; 2]) -> Option<(f64, Option<usize>)> {
        let goal_clearance = self.clearance_at(goal);
        if self.clear(self.start, goal, self.start_clearance.min(goal_clearance)) {
            return Some((dist(self.start, goal), None));
        }
        let mut best: Option<(f64, Option<usize>)> = None;
        for (i, &v) in self.ring.iter().enumerate() {
            if !self.cost[i].is_finite() {
                continue;
            }
            let c = self.cost[i] + dist(v, goal);
            if best.is_none_or(|(b, _)| c < b) && self.clear(v, goal, goal_clearance) {
                best = Some((c, Some(i)));
            }
        }
        best
    }

    /// Length of the shortest collision-free path to `goal`, if any.
    pub fn length_to(&self, goal: [f64; 2]) -> Option<f64> {
        self.route(goal).map(|(l, _)| l)
    }

    /// The point `step` metres along the shortest path to `goal` (the goal
    /// itself when the path is shorter), or `None` when unreachable.
    pub fn point_along(&self, goal: [f64; 2], step: f64) -> Option<[f64; 2]> {
        let (_, last) = self.route(goal)?;
        // Waypoints after the start, in order: the ring vertices back from
        // `last` to the entry vertex, then the goal.
        let mut chain = [0usize; 64];
        let mut k = 0;
        let mut v = last;
        while let Some(i) = v {
            if k == chain.len() {
                break;
            }
            chain[k] = i;
            k += 1;
            v = (self.prev[i] != FROM_START).then_some(self.prev[i]);
        }
        let mut from = self.start;
        let mut left = step;
        for j in (0..k).rev() {
            let to = self.ring[chain[j]];
            let l = dist(from, to);
            if l >= left {
                return Some(add(from, scale(sub(to, from), left / l)));
            }
            left -= l;
            from = to;
        }
        let l = dist(from, goal);
        Some(if l > left {
            add(from, scale(sub(goal, from), left / l))
        } else {
            goal
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndap_rt::task::pusht::{PUSHER_RADIUS, distance_to_block};

    #[test]
    fn faces_lie_on_the_block_boundary_with_outward_normals() {
        let pose = Pose2::IDENTITY;
        for f in FACES {
            let mid = scale(add(f.a, f.b), 0.5);
            assert!(distance_to_block(&pose, mid) < 1e-12);
            assert!(distance_to_block(&pose, add(mid, scale(f.normal, 1e-3))) > 0.9e-3);
            assert_eq!(
                distance_to_block(&pose, sub(mid, scale(f.normal, 1e-3))),
                0.0
            );
        }
    }

    #[test]
    fn segment_distance_matches_sampling() {
        let pose = Pose2::new(0.25, 0.25, 0.7);
        let mut rng = 12345u64;
        let mut next = || {
            rng = rng
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (rng >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..500 {
            let a = [0.1 + 0.3 * next(), 0.1 + 0.3 * next()];
            let b = [0.1 + 0.3 * next(), 0.1 + 0.3 * next()];
            let exact = segment_block_distance(&pose, a, b);
            let sampled = (0..=2000)
                .map(|k| {
                    let t = k as f64 / 2000.0;
                    distance_to_block(&pose, add(a, scale(sub(b, a), t)))
                })
                .fold(f64::INFINITY, f64::min);
            assert!(exact <= sampled + 1e-12, "{exact} > {sampled}");
            assert!(sampled - exact < 2e-4, "{exact} vs {sampled}");
        }
    }

    #[test]
    fn ring_keeps_its_offset() {
        let offset = PUSHER_RADIUS + 0.01;
        let ring = travel_ring(offset, 30f64.to_radians());
        let pose = Pose2::IDENTITY;
        for i in 0..ring.len() {
            let (a, b) = (ring[i], ring[(i + 1) % ring.len()]);
            assert!(segment_block_distance(&pose, a, b) >= offset - 1e-12);
        }
    }

    #[test]
    fn travel_paths_go_around_the_block() {
        let pose = Pose2::new(0.25, 0.25, 0.3);
        let clearance = PUSHER_RADIUS + 0.005;
        let mut tp = TravelPlanner::new(PUSHER_RADIUS + 0.01, clearance);
        // From one side of the bar to the opposite side of the stem.
        let start = pose.transform_point([0.0, -0.05]);
        let goal = pose.transform_point([0.0, 0.16]);
        tp.prepare(&pose, start);
        let len = tp.length_to(goal).unwrap();
        assert!(len > dist(start, goal) + 0.02, "{len}");
        // Walk the path in small steps: it never comes close to the block.
        let mut p = start;
        for _ in 0..400 {
            tp.prepare(&pose, p);
            let q = tp.point_along(goal, 0.005).unwrap();
            assert!(segment_block_distance(&pose, p, q) >= clearance - 1e-9);
            p = q;
            if dist(p, goal) < 1e-9 {
                break;
            }
        }
        assert!(dist(p, goal) < 1e-9, "did not arrive");
    }
}
