//! The dynamics model's input features and output residual, both in the
//! block's body frame.
//!
//! # Why the block frame
//! Quasi-static pushing on a uniform table does not depend on where the block
//! is or which way it faces: translate or rotate the whole scene (block,
//! pusher and the pusher's target) and the motion translates and rotates
//! with it. Expressing the pusher, the action and the predicted residual in
//! the block's frame makes the network see every such copy as the same
//! input, so translation and rotation augmentation of the training data is
//! implied and needs no extra samples. θ itself never enters the features
//! (only through the rotation), so no (cos, sin) encoding of it is needed.
//!
//! The invariance is broken by the table's walls (inner faces at 7 and
//! 504 mm), which the features do not see: near a wall the model predicts
//! the free-table motion. The random pusher and MPPI keep their targets at
//! least 20 mm inside the table, and the block's walls are rarely reached.
//!
//! # The contact gate
//! The block moves only while it is pushed (quasi-static contact). When
//! the pusher's whole path over the step (from where it is to its target)
//! stays farther than [`CONTACT_GATE_MM`] from the T's centre, no contact
//! is possible and the block's residual is set to exactly zero, in training
//! and at run time alike ([`may_touch`]). Without it, a ReLU network
//! extrapolates small motions to pushers far outside the data, and MPPI
//! exploits exactly those phantom pushes (observed: plans that wave the
//! pusher 100 mm away from the block, the update collapsing onto one
//! sample). The gate radius covers the T's circumscribed circle (76.5 mm
//! around (0, 45) mm), the pusher's radius (15 mm) and 10 mm of slack for
//! the servo's path not being exactly straight.
//!
//! State rows are `[block x mm, block y mm, θ rad, pusher x mm, pusher y mm]`
//! ([`STATE_LAYOUT`]); an action is the pusher target `[x mm, y mm]`.

use crate::obs::{ACTION_DIM, STATE_DIM};

/// The state layout a model was trained on, recorded in its file.
pub const STATE_LAYOUT: &str = "block_xy_mm,block_theta_rad,pusher_xy_mm";
/// The action layout, recorded in the file.
pub const ACTION_LAYOUT: &str = "pusher_target_xy_mm";
/// Version of [`features`] / [`decode`]; bump when either changes meaning.
pub const FEATURE_VERSION: u32 = 1;
/// Names of the feature columns, recorded in the file.
pub const FEATURE_NAMES: &str = "pusher_local_x_mm,pusher_local_y_mm,action_local_x_mm,\
action_local_y_mm,step_local_x_mm,step_local_y_mm";
/// Names of the residual columns, recorded in the file.
pub const RESIDUAL_NAMES: &str =
    "d_block_local_x_mm,d_block_local_y_mm,d_theta_rad,d_pusher_local_x_mm,d_pusher_local_y_mm";

/// Centre of the T's circumscribed circle in the body frame, mm.
pub const GATE_CENTRE_MM: [f32; 2] = [0.0, 45.0];
/// Distance from [`GATE_CENTRE_MM`] beyond which the pusher cannot touch
/// the block: 76.5 (circumradius) + 15 (pusher) + 10 (slack) mm.
pub const CONTACT_GATE_MM: f32 = 101.5;

/// Number of input features.
pub const FEAT_DIM: usize = 6;
/// Number of residual outputs: block (dx, dy, dθ) and pusher (dx, dy).
pub const OUT_DIM: usize = 5;

/// Rotates a table-frame vector into the frame with heading (c, s).
#[inline(always)]
fn to_local(c: f32, s: f32, v: [f32; 2]) -> [f32; 2] {
    [c * v[0] + s * v[1], -s * v[0] + c * v[1]]
}

/// Rotates a frame vector back to the table frame.
#[inline(always)]
fn to_table(c: f32, s: f32, v: [f32; 2]) -> [f32; 2] {
    [c * v[0] - s * v[1], s * v[0] + c * v[1]]
}

/// The features of (state, action), given θ's (cos, sin) (callers that
/// already have them avoid a second `sin_cos`): the pusher and the target
/// relative to the block origin, and the commanded step (target − pusher),
/// all rotated into the block frame. The step is a linear combination of
/// the other two, but handing it to the network directly saves it from
/// having to learn the subtraction (it decides whether contact happens).
#[inline(always)]
pub fn features_cs(
    s: &[f32; STATE_DIM],
    a: &[f32; ACTION_DIM],
    c: f32,
    sn: f32,
) -> [f32; FEAT_DIM] {
    let p = to_local(c, sn, [s[3] - s[0], s[4] - s[1]]);
    let t = to_local(c, sn, [a[0] - s[0], a[1] - s[1]]);
    [p[0], p[1], t[0], t[1], t[0] - p[0], t[1] - p[1]]
}

/// [`features_cs`] with θ's (cos, sin) computed here.
#[inline]
pub fn features(s: &[f32; STATE_DIM], a: &[f32; ACTION_DIM]) -> [f32; FEAT_DIM] {
    let (sn, c) = s[2].sin_cos();
    features_cs(s, a, c, sn)
}

/// Whether the pusher's path over the step, from its position to its
/// target (both block frame, features 0..2 and 2..4), comes within
/// [`CONTACT_GATE_MM`] of the T's centre.
#[inline(always)]
pub fn may_touch(f: &[f32; FEAT_DIM]) -> bool {
    let (p, d) = ([f[0], f[1]], [f[4], f[5]]);
    let c = GATE_CENTRE_MM;
    let (cx, cy) = (c[0] - p[0], c[1] - p[1]);
    let dd = d[0] * d[0] + d[1] * d[1];
    let u = if dd > 0.0 {
        ((cx * d[0] + cy * d[1]) / dd).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (ex, ey) = (cx - u * d[0], cy - u * d[1]);
    // A NaN counts as "may touch", so it stays in the residual and the NaN
    // check downstream sees it.
    let d2 = ex * ex + ey * ey;
    d2 <= CONTACT_GATE_MM * CONTACT_GATE_MM || d2.is_nan()
}

/// The next state from the current one and a block-frame residual.
#[inline(always)]
pub fn decode_cs(s: &[f32; STATE_DIM], r: &[f32], c: f32, sn: f32) -> [f32; STATE_DIM] {
    let db = to_table(c, sn, [r[0], r[1]]);
    let dp = to_table(c, sn, [r[3], r[4]]);
    [
        s[0] + db[0],
        s[1] + db[1],
        s[2] + r[2],
        s[3] + dp[0],
        s[4] + dp[1],
    ]
}

/// [`decode_cs`] with θ's (cos, sin) computed here.
#[inline]
pub fn decode(s: &[f32; STATE_DIM], r: &[f32; OUT_DIM]) -> [f32; STATE_DIM] {
    let (sn, c) = s[2].sin_cos();
    decode_cs(s, r, c, sn)
}

/// The residual that takes `s` to `next` (the training target): the inverse
/// of [`decode`]. θ is not wrapped: the data's θ is continuous (a block that
/// turned once reads 2π), so the difference is the true rotation.
pub fn residual(s: &[f32; STATE_DIM], next: &[f32; STATE_DIM]) -> [f32; OUT_DIM] {
    let (sn, c) = s[2].sin_cos();
    let db = to_local(c, sn, [next[0] - s[0], next[1] - s[1]]);
    let dp = to_local(c, sn, [next[3] - s[3], next[4] - s[4]]);
    [db[0], db[1], next[2] - s[2], dp[0], dp[1]]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Moves the whole scene by a planar rigid motion (rotation `phi` about
    /// the origin, then translation `t`).
    fn moved(s: &[f32; 5], a: &[f32; 2], phi: f32, t: [f32; 2]) -> ([f32; 5], [f32; 2]) {
        let (sn, c) = phi.sin_cos();
        let m = |x: f32, y: f32| [c * x - sn * y + t[0], sn * x + c * y + t[1]];
        let b = m(s[0], s[1]);
        let p = m(s[3], s[4]);
        let q = m(a[0], a[1]);
        ([b[0], b[1], s[2] + phi, p[0], p[1]], q)
    }

    #[test]
    fn features_are_invariant_to_a_rigid_motion_of_the_scene() {
        let s = [200.0, 150.0, 0.7, 260.0, 120.0];
        let a = [250.0, 140.0];
        let f0 = features(&s, &a);
        for (phi, t) in [
            (1.3, [40.0, -20.0]),
            (-2.9, [0.0, 100.0]),
            (6.0, [-5.0, 3.0]),
        ] {
            let (s2, a2) = moved(&s, &a, phi, t);
            let f = features(&s2, &a2);
            for i in 0..FEAT_DIM {
                assert!((f[i] - f0[i]).abs() < 1e-3, "{i}: {} vs {}", f[i], f0[i]);
            }
        }
        // The step column is target − pusher in the block frame.
        assert!((f0[4] - (f0[2] - f0[0])).abs() < 1e-5);
        // Unrotated block: local = table offsets.
        let f = features(&[100.0, 100.0, 0.0, 130.0, 90.0], &[140.0, 95.0]);
        assert_eq!(f, [30.0, -10.0, 40.0, -5.0, 10.0, 5.0]);
    }

    #[test]
    fn the_gate_opens_only_near_the_block() {
        let at = |p: [f32; 2], a: [f32; 2]| features(&[0.0, 0.0, 0.0, p[0], p[1]], &[a[0], a[1]]);
        // Pusher touching the bar from below.
        assert!(may_touch(&at([0.0, -15.0], [0.0, -5.0])));
        // Far away and staying there.
        assert!(!may_touch(&at([0.0, -150.0], [20.0, -140.0])));
        // Far away, but the step sweeps past the block.
        assert!(may_touch(&at([-150.0, 40.0], [150.0, 40.0])));
        // Just outside the gate on the whole path (105 → 109 mm from the
        // centre).
        assert!(!may_touch(&at([0.0, -60.0], [30.0, -60.0])));
        assert!(may_touch(&at([f32::NAN, 0.0], [0.0, 0.0])));
    }

    #[test]
    fn decode_inverts_residual() {
        let s = [200.0, 150.0, -2.5, 260.0, 120.0];
        let next = [203.0, 149.0, -2.45, 270.0, 118.0];
        let r = residual(&s, &next);
        let back = decode(&s, &r);
        for i in 0..STATE_DIM {
            assert!((back[i] - next[i]).abs() < 1e-3, "{i}");
        }
        // The residual of a motion is the same for every rigid copy of it.
        let (s2, _) = moved(&s, &[0.0, 0.0], 0.9, [10.0, 20.0]);
        let (n2, _) = moved(&next, &[0.0, 0.0], 0.9, [10.0, 20.0]);
        let r2 = residual(&s2, &n2);
        for i in 0..OUT_DIM {
            assert!((r2[i] - r[i]).abs() < 1e-3, "{i}");
        }
    }
}
