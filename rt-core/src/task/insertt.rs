//! The Insert-T task: the Push-T table and T-block, plus a static slot
//! fixture at the goal. The fixture is a pocket for the T's stem: two jaws
//! `CLEARANCE` wider than the stem on each side, closed at the far end, with
//! a face the bar comes to rest against. The T goes in stem first along the
//! goal frame's +y axis; success means it is seated: the whole stem inside
//! the pocket and the bar within `SEATED_GAP` of the face.
//!
//! A planar slot cannot be the T's full outline (the bar's shoulders would
//! lock it out from every direction), so the fixture holds the stem, as a
//! peg-in-hole insertion does; the clearance makes it an alignment task:
//! ±4 mm laterally and about ±5° in angle over the 90 mm stem.
//!
//! Geometry is in the goal frame (the block frame of a block at the goal
//! pose, metres); [`fixture_quads`] maps it to the table frame.

use super::pose::Pose2;
use super::pusht::{BLOCK_PARTS, GOAL_POSE, MM, PUSHER_RADIUS, Rect, STEM};
use crate::task::polygon::quad_intersection_area;

/// Gap between the stem and each jaw when centred, m.
pub const CLEARANCE: f64 = 4.0 * MM;
/// The fixture's face sits this far above the bar of a block at the goal
/// pose, so the exact goal pose is free of contact, m.
pub const FACE_GAP: f64 = 1.0 * MM;
/// Seated: the bar at most this far from the face, m.
pub const SEATED_GAP: f64 = 4.0 * MM;
/// Half-width of the fixture across the stem, m.
const HALF_WIDTH: f64 = 75.0 * MM;
/// The fixture's far edge (goal frame y), m.
const BACK: f64 = 140.0 * MM;
/// Depth of the pocket's closed end behind the stem's tip, m.
const TIP_ROOM: f64 = 10.0 * MM;

const FACE_Y: f64 = STEM.y_min + FACE_GAP;
const JAW_INNER_X: f64 = STEM.x_max + CLEARANCE;
const POCKET_END_Y: f64 = STEM.y_max + FACE_GAP + TIP_ROOM;

/// The fixture's solid parts, goal frame: left jaw, right jaw, closed end.
pub const FIXTURE: [Rect; 3] = [
    Rect {
        x_min: -HALF_WIDTH,
        x_max: -JAW_INNER_X,
        y_min: FACE_Y,
        y_max: BACK,
    },
    Rect {
        x_min: JAW_INNER_X,
        x_max: HALF_WIDTH,
        y_min: FACE_Y,
        y_max: BACK,
    },
    Rect {
        x_min: -JAW_INNER_X,
        x_max: JAW_INNER_X,
        y_min: POCKET_END_Y,
        y_max: BACK,
    },
];

/// The fixture's parts as table-frame quads (counter-clockwise corners).
pub fn fixture_quads() -> [[[f64; 2]; 4]; 3] {
    FIXTURE.map(|r| r.corners().map(|c| GOAL_POSE.transform_point(c)))
}

/// True when the T at `block` is seated in the slot: its four stem corners
/// lie between the jaws (within 0.5 mm of numerical slack on the contact)
/// and its bar is within [`SEATED_GAP`] of the face.
pub fn seated(block: &Pose2) -> bool {
    let rel = block.relative_to(&GOAL_POSE);
    let slack = 0.5 * MM;
    let stem_inside = STEM.corners().iter().all(|&c| {
        let p = rel.transform_point(c);
        p[0].abs() <= JAW_INNER_X + slack && p[1] <= POCKET_END_Y + slack
    });
    // The bar's top edge (block y = STEM.y_min) at both stem corners.
    let bar_close = [STEM.x_min, STEM.x_max].iter().all(|&x| {
        let p = rel.transform_point([x, STEM.y_min]);
        p[1] >= FACE_Y - SEATED_GAP && p[1] <= FACE_Y + slack
    });
    stem_inside && bar_close
}

/// Area (m²) the T at `block` would share with the fixture: zero for every
/// pose the physics can reach, positive for a reset that must be redrawn.
pub fn overlap_area(block: &Pose2) -> f64 {
    let fixture = fixture_quads();
    BLOCK_PARTS
        .iter()
        .map(|part| part.corners().map(|c| block.transform_point(c)))
        .map(|q| {
            fixture
                .iter()
                .map(|f| quad_intersection_area(&q, f))
                .sum::<f64>()
        })
        .sum()
}

/// True when a pusher disk at `p` (table frame, m) would overlap the fixture.
pub fn pusher_overlaps(p: [f64; 2]) -> bool {
    FIXTURE.iter().any(|r| {
        let q = GOAL_POSE.inverse_transform_point(p);
        let dx = (r.x_min - q[0]).max(q[0] - r.x_max).max(0.0);
        let dy = (r.y_min - q[1]).max(q[1] - r.y_max).max(0.0);
        dx * dx + dy * dy < PUSHER_RADIUS * PUSHER_RADIUS
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::task::pusht::TABLE_SIZE;

    #[test]
    fn the_goal_pose_is_seated_and_free_of_the_fixture() {
        assert!(seated(&GOAL_POSE));
        assert_eq!(overlap_area(&GOAL_POSE), 0.0);
    }

    #[test]
    fn seated_needs_depth_and_alignment() {
        let in_goal = |dx: f64, dy: f64, dth: f64| GOAL_POSE.compose(&Pose2::new(dx, dy, dth));
        // Slid along the stem axis: 2.5 mm out is seated, 10 mm out is not.
        assert!(seated(&in_goal(0.0, -2.5 * MM, 0.0)));
        assert!(!seated(&in_goal(0.0, -10.0 * MM, 0.0)));
        // Sideways within the clearance, and beyond it.
        assert!(seated(&in_goal(3.5 * MM, 0.0, 0.0)));
        assert!(!seated(&in_goal(8.0 * MM, 0.0, 0.0)));
        // Rotated by 10° the stem's tip would be inside a jaw.
        assert!(!seated(&in_goal(0.0, 0.0, 10f64.to_radians())));
    }

    #[test]
    fn the_fixture_is_on_the_table_and_overlaps_a_block_on_it() {
        for q in fixture_quads() {
            for c in q {
                assert!(
                    c.iter().all(|v| (0.02..TABLE_SIZE - 0.02).contains(v)),
                    "{c:?}"
                );
            }
        }
        // A block pushed 60 mm too deep sits inside the closed end.
        let deep = GOAL_POSE.compose(&Pose2::new(0.0, 60.0 * MM, 0.0));
        assert!(overlap_area(&deep) > 1e-4);
        let far = Pose2::new(0.40, 0.12, 0.3);
        assert_eq!(overlap_area(&far), 0.0);
        assert!(pusher_overlaps(GOAL_POSE.transform_point([0.0, 0.135])));
        assert!(!pusher_overlaps([0.45, 0.05]));
    }
}
