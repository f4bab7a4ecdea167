//! Franka-Panda-like 7-DoF arm: forward kinematics, geometric Jacobian and an
//! incremental damped-least-squares IK for ndap's pushing task.
//!
//! # Kinematics
//! Craig (modified) DH, as in Franka's documentation: the transform from frame
//! `i−1` to frame `i` is `Rx(αᵢ)·Tx(aᵢ)·Rz(θᵢ)·Tz(dᵢ)` with the `(a, d, α)` of
//! row `i` of [`PANDA7_DH`]; the flange adds `Tz(0.107)`. Joint `i` rotates
//! about the z axis of frame `i`, so frame `i`'s z axis and origin are all the
//! Jacobian needs. Everything is in the robot **base frame** unless a name
//! says `table`.
//!
//! # IK task (5-D)
//! The policy gives the pusher's `(x, y)` on the table. The flange must sit at
//! a fixed height above that point ([`Panda7Mount::flange_height_m`]) and
//! point straight down. That is 3 position rows plus 2 tilt rows (the angular
//! velocity about the two horizontal axes); the yaw about the vertical is left
//! free. The pusher is a round disk, so its yaw changes nothing at the table,
//! and pinning it would spend one of the arm's two redundant DoF on a
//! quantity no one looks at while joint 7 (±2.9 rad) wound up over the
//! workspace. With a 5-D task, the 2-D nullspace carries a posture term toward
//! [`Panda7Mount::q_ready`] (which also holds the yaw *near* its nominal value,
//! through joint 7) and a joint-limit repulsion; the result is then clamped
//! hard inside the position limits.
//!
//! The solver is incremental: seeded with the previous cycle's solution it
//! converges in one or two Newton steps, and the iteration count is bounded
//! by [`Panda7IkConfig::max_iters`]. Nothing allocates: the task Jacobian is
//! a 5×7 `SMatrix` and the normal equations a 5×5 Cholesky.

use nalgebra::{
    Cholesky, IsometryMatrix3, Matrix3, Point3, Rotation3, SMatrix, Translation3, Vector3,
};

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};

use super::limits::{PANDA7_DOF, PANDA7_Q_MAX, PANDA7_Q_MIN};
use super::{IkReport, TableFrame};

/// A pose (rotation matrix + translation). Rotation matrices rather than
/// quaternions because FK composes DH matrices and the Jacobian reads their
/// columns directly.
pub type Pose = IsometryMatrix3<f64>;
/// Geometric Jacobian at the flange, base frame: rows 0–2 linear velocity of
/// the flange origin, rows 3–5 angular velocity.
pub type Jacobian = SMatrix<f64, 6, PANDA7_DOF>;
/// Joint positions (rad).
pub type Joints = [f64; PANDA7_DOF];

/// One row of the Craig DH table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DhRow {
    /// Link length along the previous x axis (m).
    pub a: f64,
    /// Link offset along the joint's z axis (m).
    pub d: f64,
    /// Link twist about the previous x axis (rad).
    pub alpha: f64,
}

/// Franka Panda DH parameters (Craig convention), joints 1–7.
pub const PANDA7_DH: [DhRow; PANDA7_DOF] = [
    DhRow {
        a: 0.0,
        d: 0.333,
        alpha: 0.0,
    },
    DhRow {
        a: 0.0,
        d: 0.0,
        alpha: -FRAC_PI_2,
    },
    DhRow {
        a: 0.0,
        d: 0.316,
        alpha: FRAC_PI_2,
    },
    DhRow {
        a: 0.0825,
        d: 0.0,
        alpha: FRAC_PI_2,
    },
    DhRow {
        a: -0.0825,
        d: 0.384,
        alpha: -FRAC_PI_2,
    },
    DhRow {
        a: 0.0,
        d: 0.0,
        alpha: FRAC_PI_2,
    },
    DhRow {
        a: 0.088,
        d: 0.0,
        alpha: FRAC_PI_2,
    },
];
/// Flange offset along joint 7's axis (m).
pub const PANDA7_FLANGE_D: f64 = 0.107;

// cos α and sin α of the rows above, exact. `FRAC_PI_2.cos()` is 6e-17, not
// 0, and would leave a spurious coupling in every frame (checked in a test).
const COS_ALPHA: [f64; PANDA7_DOF] = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
const SIN_ALPHA: [f64; PANDA7_DOF] = [0.0, -1.0, 1.0, 1.0, -1.0, 1.0, 1.0];

/// Length of the pusher tool from the flange to the bottom of the pusher disk
/// (m): the Franka Hand's 0.1034 m flange-to-fingertip-centre offset plus an
/// 87 mm rod held between the fingers.
pub const PANDA7_PUSHER_TOOL_LENGTH_M: f64 = 0.19;

/// All joint frames and the flange, in the base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Panda7Frames {
    /// `joints[i]` is the DH frame of joint `i + 1`: its z axis is that
    /// joint's axis and its origin lies on the axis.
    pub joints: [Pose; PANDA7_DOF],
    /// The flange frame (z axis out of the flange).
    pub flange: Pose,
}

/// Forward kinematics: every joint frame and the flange, in the base frame.
pub fn fk_frames(q: &Joints) -> Panda7Frames {
    let mut r = Matrix3::identity();
    let mut p = Vector3::zeros();
    let mut joints = [Pose::identity(); PANDA7_DOF];
    for i in 0..PANDA7_DOF {
        let (st, ct) = q[i].sin_cos();
        let (ca, sa) = (COS_ALPHA[i], SIN_ALPHA[i]);
        let DhRow { a, d, .. } = PANDA7_DH[i];
        // Rx(α)·Tx(a)·Rz(θ)·Tz(d), written out.
        #[rustfmt::skip]
        let ri = Matrix3::new(
            ct,      -st,      0.0,
            st * ca, ct * ca, -sa,
            st * sa, ct * sa,  ca,
        );
        let pi = Vector3::new(a, -sa * d, ca * d);
        p += r * pi;
        r *= ri;
        joints[i] = pose(&r, &p);
    }
    let flange_p = p + r.column(2) * PANDA7_FLANGE_D;
    Panda7Frames {
        joints,
        flange: pose(&r, &flange_p),
    }
}

#[inline]
fn pose(r: &Matrix3<f64>, p: &Vector3<f64>) -> Pose {
    Pose::from_parts(Translation3::from(*p), Rotation3::from_matrix_unchecked(*r))
}

/// The flange pose in the base frame.
#[inline]
pub fn fk_flange(q: &Joints) -> Pose {
    fk_frames(q).flange
}

/// Geometric Jacobian at the flange origin, base frame.
#[inline]
pub fn jacobian(q: &Joints) -> Jacobian {
    jacobian_from_frames(&fk_frames(q))
}

/// Geometric Jacobian from already computed frames (the IK reuses its FK).
pub fn jacobian_from_frames(f: &Panda7Frames) -> Jacobian {
    let pe = f.flange.translation.vector;
    let mut j = Jacobian::zeros();
    for (i, fr) in f.joints.iter().enumerate() {
        let z: Vector3<f64> = fr.rotation.matrix().column(2).into_owned();
        let v = z.cross(&(pe - fr.translation.vector));
        j.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
        j.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
    }
    j
}

/// Where the arm stands relative to the table, and how high it holds the
/// flange. Every placement constant lives here.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Panda7Mount {
    /// The table workspace.
    pub table: TableFrame,
    /// Base-frame origin in the table frame (m). z is the base plate's height
    /// relative to the table surface (negative: below it).
    pub base_xyz_table_m: [f64; 3],
    /// Rotation of the base frame about the table's z axis (rad). The base is
    /// level: its z axis is the table's z axis.
    pub base_yaw_rad: f64,
    /// Height of the flange above the table surface (m), held during pushing.
    pub flange_height_m: f64,
    /// Nominal posture: flange straight down over the table centre, elbow up,
    /// the hand's fingers along table x. The IK's nullspace pulls toward it
    /// and the daemon moves here before a task starts.
    pub q_ready: Joints,
}

impl Default for Panda7Mount {
    /// The base stands 0.12 m outside the middle of the table's y = 0 edge,
    /// facing +y, with its base plate 0.32 m below the table surface; the
    /// flange is held 0.20 m above the table (0.19 m tool + 10 mm pusher
    /// clearance). Why these numbers is in `docs/frames.md`: in short, a
    /// Panda holding its flange vertical reaches a ring around its base that
    /// is only about 0.4 m deep when the wrist works at shoulder height, and
    /// a 512 mm square seen from outside one edge needs a ring 0.55 m deep.
    /// Mounting the base low puts the wrist 0.29 m *above* the shoulder (the
    /// folded, ready-like posture), which widens the ring enough and keeps
    /// the arm short of full stretch over the far corners.
    fn default() -> Self {
        Self {
            table: TableFrame::default(),
            base_xyz_table_m: [0.256, -0.12, -0.32],
            base_yaw_rad: FRAC_PI_2,
            flange_height_m: PANDA7_PUSHER_TOOL_LENGTH_M + 0.010,
            // Solved for the table centre with this mount: joints 1, 3, 5 = 0
            // keep the arm in its vertical plane of symmetry, q6 = q2 − q4
            // points the flange down, q7 = π/4 aligns the hand's fingers with
            // table x.
            q_ready: [0.0, -0.580942, 0.0, -2.402676, 0.0, 1.821734, FRAC_PI_4],
        }
    }
}

impl Panda7Mount {
    /// The same mount with the pusher disk `h` metres above the table (the
    /// config's `robot.pusher_height_mm`): the flange goes `h` + tool length
    /// up, and `q_ready` is re-solved so it stays flange-down over the table
    /// centre at the new height (a start-up computation, not for the servo
    /// loop).
    pub fn with_pusher_height_m(mut self, h: f64) -> Self {
        self.flange_height_m = PANDA7_PUSHER_TOOL_LENGTH_M + h;
        // Pure task solve (no posture pull) from the old ready pose: the
        // target stays in the arm's plane of symmetry, so joints 1, 3, 5
        // stay 0 and q7 stays π/4.
        let config = Panda7IkConfig {
            max_iters: 200,
            min_iters: 3,
            pos_tol_m: 1e-9,
            tilt_tol_rad: 1e-9,
            posture_gain: 0.0,
            ..Panda7IkConfig::default()
        };
        let mut ik = Panda7Ik::new(self, config);
        let mut q = self.q_ready;
        if ik.solve_cold(self.table.centre(), &mut q).is_ok() {
            self.q_ready = q;
        }
        self
    }

    /// Pose of the base frame in the table frame.
    pub fn base_in_table(&self) -> Pose {
        let [x, y, z] = self.base_xyz_table_m;
        Pose::from_parts(
            Translation3::new(x, y, z),
            Rotation3::from_axis_angle(&Vector3::z_axis(), self.base_yaw_rad),
        )
    }

    /// Flange pose in the table frame.
    pub fn flange_in_table(&self, q: &Joints) -> Pose {
        self.base_in_table() * fk_flange(q)
    }

    /// The end effector in the table plane: the flange origin projected onto
    /// the table (m, table frame). The pusher disk is centred there.
    pub fn ee_xy_table(&self, q: &Joints) -> [f64; 2] {
        let p = self.flange_in_table(q).translation.vector;
        [p.x, p.y]
    }

    /// The flange's 3-D target in the base frame for a table point.
    pub fn flange_target_base(&self, xy_table_m: [f64; 2]) -> Vector3<f64> {
        let p = Point3::new(xy_table_m[0], xy_table_m[1], self.flange_height_m);
        self.base_in_table().inverse_transform_point(&p).coords
    }
}

/// The end effector in the table plane for the default mount (see
/// [`Panda7Mount::ee_xy_table`]).
pub fn ee_xy_table(q: &Joints) -> [f64; 2] {
    Panda7Mount::default().ee_xy_table(q)
}

/// IK tuning. Gains are per iteration, so the nullspace motion per servo
/// cycle is bounded too.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Panda7IkConfig {
    /// Hard bound on iterations per call, hence on a call's worst-case time.
    /// Tracking a servo-rate target needs one; a cold start from the ready
    /// pose to anywhere on the table at most 10. The default leaves headroom
    /// for odd seeds and still bounds a call to a few tens of µs.
    pub max_iters: u32,
    /// Iterations run even when the seed already meets the tolerances, so the
    /// nullspace posture keeps improving while the target stands still.
    pub min_iters: u32,
    /// Position tolerance (m).
    pub pos_tol_m: f64,
    /// Tilt tolerance (rad).
    pub tilt_tol_rad: f64,
    /// Weight of the tilt rows (m per rad): a tilt θ moves the pusher tip by
    /// about `tool length · θ`, so the weight makes tilt and position errors
    /// comparable at the table.
    pub tilt_weight_m: f64,
    /// Damping λ of the least-squares step far from singularities.
    pub damping: f64,
    /// Extra damping blended in as the task manipulability
    /// `sqrt(det(J Jᵀ))` drops below `manipulability_threshold`, so a seed near
    /// a singularity (e.g. the straight-up zero pose) gives a bounded step.
    pub damping_singular: f64,
    /// See `damping_singular`. About 1/5 of the smallest value over the
    /// workspace (1.1e-3 with the default mount and weights), so the extra
    /// damping never slows the solver on the table.
    pub manipulability_threshold: f64,
    /// Largest joint step per iteration (rad); larger steps are scaled down
    /// as a whole, keeping their direction.
    pub max_step_rad: f64,
    /// Nullspace gain toward `q_ready` (fraction of the gap per iteration).
    pub posture_gain: f64,
    /// Nullspace push away from a limit at full depth of the band (rad per
    /// iteration).
    pub limit_gain: f64,
    /// Width of the repulsive band at each end of a joint's range, as a
    /// fraction of the range.
    pub limit_band_frac: f64,
    /// The hard clamp keeps joints this far inside the position limits (rad).
    pub clamp_margin_rad: f64,
}

impl Default for Panda7IkConfig {
    fn default() -> Self {
        Self {
            max_iters: 64,
            min_iters: 1,
            pos_tol_m: 1e-5,
            tilt_tol_rad: 1e-4,
            tilt_weight_m: PANDA7_PUSHER_TOOL_LENGTH_M,
            damping: 1e-3,
            damping_singular: 0.05,
            manipulability_threshold: 2e-4,
            max_step_rad: 0.2,
            posture_gain: 0.02,
            limit_gain: 0.05,
            limit_band_frac: 0.1,
            clamp_margin_rad: 0.01,
        }
    }
}

type TaskJacobian = SMatrix<f64, 5, PANDA7_DOF>;
type Task = SMatrix<f64, 5, 1>;
type JointVec = SMatrix<f64, PANDA7_DOF, 1>;

/// The incremental IK solver for one mount.
#[derive(Debug, Clone)]
pub struct Panda7Ik {
    mount: Panda7Mount,
    config: Panda7IkConfig,
    // Cached from the mount: table-frame down and two horizontal axes, all in
    // the base frame (the tilt rows of the task).
    down_base: Vector3<f64>,
    horiz_base: [Vector3<f64>; 2],
    // Hard clamp bounds.
    lo: Joints,
    hi: Joints,
}

impl Default for Panda7Ik {
    fn default() -> Self {
        Self::new(Panda7Mount::default(), Panda7IkConfig::default())
    }
}

impl Panda7Ik {
    pub fn new(mount: Panda7Mount, config: Panda7IkConfig) -> Self {
        let r_tb = mount.base_in_table().rotation.inverse();
        let down_base = r_tb * -Vector3::z();
        let horiz_base = [r_tb * Vector3::x(), r_tb * Vector3::y()];
        let mut lo = PANDA7_Q_MIN;
        let mut hi = PANDA7_Q_MAX;
        for i in 0..PANDA7_DOF {
            lo[i] += config.clamp_margin_rad;
            hi[i] -= config.clamp_margin_rad;
        }
        Self {
            mount,
            config,
            down_base,
            horiz_base,
            lo,
            hi,
        }
    }

    pub fn mount(&self) -> &Panda7Mount {
        &self.mount
    }

    pub fn config(&self) -> &Panda7IkConfig {
        &self.config
    }

    /// One incremental solve: start at `q_seed` (clamped into the limits),
    /// run at least `min_iters` and at most `max_iters` damped Newton steps
    /// toward the flange target over `target_xy_table_m` (clamped onto the
    /// workspace), and write the result to `out`. The report's errors are
    /// measured at `out`. If the seed or the target is not finite, `out` is
    /// left untouched and `input_valid` is false.
    pub fn solve(
        &mut self,
        q_seed: &Joints,
        target_xy_table_m: [f64; 2],
        out: &mut Joints,
    ) -> IkReport {
        if !q_seed
            .iter()
            .chain(target_xy_table_m.iter())
            .all(|v| v.is_finite())
        {
            return IkReport {
                input_valid: false,
                ..IkReport::default()
            };
        }
        let c = self.config;
        let (xy, target_clamped) = self.mount.table.clamp_xy(target_xy_table_m);
        let p_des = self.mount.flange_target_base(xy);

        let q_seed = *q_seed;
        let mut q: Joints = std::array::from_fn(|i| q_seed[i].clamp(self.lo[i], self.hi[i]));

        let mut iterations = 0u32;
        let (pos_err, tilt_err, converged) = loop {
            let frames = fk_frames(&q);
            let p = frames.flange.translation.vector;
            let z_f: Vector3<f64> = frames.flange.rotation.matrix().column(2).into_owned();
            let e_pos = p_des - p;
            // Rotating z_f onto `down` needs an angular velocity along
            // z_f × down (magnitude sin of the tilt); it is horizontal.
            let e_rot = z_f.cross(&self.down_base);
            let pos_err = e_pos.norm();
            let tilt_err = e_rot.norm().atan2(z_f.dot(&self.down_base));
            let converged = pos_err <= c.pos_tol_m && tilt_err <= c.tilt_tol_rad;
            if (converged && iterations >= c.min_iters) || iterations >= c.max_iters {
                break (pos_err, tilt_err, converged);
            }

            let j = jacobian_from_frames(&frames);
            let mut jt = TaskJacobian::zeros();
            jt.fixed_view_mut::<3, PANDA7_DOF>(0, 0)
                .copy_from(&j.fixed_view::<3, PANDA7_DOF>(0, 0));
            let jw = j.fixed_view::<3, PANDA7_DOF>(3, 0);
            let mut e = Task::zeros();
            e.fixed_view_mut::<3, 1>(0, 0).copy_from(&e_pos);
            for (k, h) in self.horiz_base.iter().enumerate() {
                jt.set_row(3 + k, &(h.transpose() * jw * c.tilt_weight_m));
                e[3 + k] = h.dot(&e_rot) * c.tilt_weight_m;
            }

            let z = self.nullspace_goal(&q);
            let mut dq = self.step(&jt, &e, &z, &q);
            let m = dq.amax();
            if m > c.max_step_rad {
                dq *= c.max_step_rad / m;
            }
            for i in 0..PANDA7_DOF {
                q[i] = (q[i] + dq[i]).clamp(self.lo[i], self.hi[i]);
            }
            iterations += 1;
        };

        let joints_at_limit = (0..PANDA7_DOF)
            .filter(|&i| q[i] <= self.lo[i] || q[i] >= self.hi[i])
            .fold(0u8, |m, i| m | (1 << i));
        *out = q;
        IkReport {
            converged,
            input_valid: true,
            target_clamped,
            iterations,
            pos_err_m: pos_err,
            tilt_err_rad: tilt_err,
            joints_at_limit,
        }
    }

    /// A solve seeded with [`Panda7Mount::q_ready`]. DLS is a local method:
    /// from an arbitrary seed (say, a hyper-extended elbow resting on its q4
    /// limit) it can stall, so start-up and recovery paths solve from the
    /// ready pose, which reaches every table point within 10 iterations.
    pub fn solve_cold(&mut self, target_xy_table_m: [f64; 2], out: &mut Joints) -> IkReport {
        let seed = self.mount.q_ready;
        self.solve(&seed, target_xy_table_m, out)
    }

    /// Secondary objective for the nullspace (a joint-space velocity per
    /// iteration): toward the ready posture, plus a push out of the band near
    /// each limit that grows linearly to `limit_gain` at the limit.
    fn nullspace_goal(&self, q: &Joints) -> JointVec {
        let c = &self.config;
        let q_nom = &self.mount.q_ready;
        JointVec::from_fn(|i, _| {
            let (lo, hi) = (PANDA7_Q_MIN[i], PANDA7_Q_MAX[i]);
            let band = c.limit_band_frac * (hi - lo);
            let mut g = c.posture_gain * (q_nom[i] - q[i]);
            if q[i] < lo + band {
                g += c.limit_gain * (lo + band - q[i]) / band;
            } else if q[i] > hi - band {
                g -= c.limit_gain * (q[i] - (hi - band)) / band;
            }
            g
        })
    }

    /// Damped least-squares step with nullspace projection:
    /// `dq = J⁺e + (I − J⁺J)z`, `J⁺ = Jᵀ(JJᵀ + λ²I)⁻¹`. A joint resting on
    /// its clamp that the step would drive further out is locked (its column
    /// zeroed) and the step recomputed, so the other joints take over its
    /// share instead of the clamp silently discarding it.
    fn step(&self, jt: &TaskJacobian, e: &Task, z: &JointVec, q: &Joints) -> JointVec {
        let c = &self.config;
        let mut locked = [false; PANDA7_DOF];
        let mut jm = *jt;
        let mut dq = JointVec::zeros();
        // One pass per newly locked joint at most; two passes is the norm.
        for _ in 0..=PANDA7_DOF {
            let jjt = jm * jm.transpose();
            let eye = SMatrix::<f64, 5, 5>::identity();
            let Some(mut chol) = Cholesky::new(jjt + eye * (c.damping * c.damping)) else {
                return JointVec::zeros();
            };
            // det(JJᵀ + λ²I) = Π Lᵢᵢ²; its square root is the manipulability.
            let w = chol.l_dirty().diagonal().product();
            if w < c.manipulability_threshold {
                let s = 1.0 - w / c.manipulability_threshold;
                let lambda2 = c.damping * c.damping + (c.damping_singular * s).powi(2);
                match Cholesky::new(jjt + eye * lambda2) {
                    Some(ch) => chol = ch,
                    None => return JointVec::zeros(),
                }
            }
            let dq_task = jm.transpose() * chol.solve(e);
            let dq_null = z - jm.transpose() * chol.solve(&(jm * z));
            dq = dq_task + dq_null;
            let mut newly_locked = false;
            for i in 0..PANDA7_DOF {
                if locked[i] {
                    dq[i] = 0.0;
                    continue;
                }
                let pushes_out =
                    (q[i] <= self.lo[i] && dq[i] < 0.0) || (q[i] >= self.hi[i] && dq[i] > 0.0);
                if pushes_out {
                    locked[i] = true;
                    newly_locked = true;
                    jm.column_mut(i).fill(0.0);
                }
            }
            if !newly_locked {
                break;
            }
        }
        for i in 0..PANDA7_DOF {
            if locked[i] {
                dq[i] = 0.0;
            }
        }
        dq
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_alpha_tables_match_dh() {
        for (i, row) in PANDA7_DH.iter().enumerate() {
            assert!(
                (row.alpha.cos() - COS_ALPHA[i]).abs() < 1e-15,
                "cos α{}",
                i + 1
            );
            assert!(
                (row.alpha.sin() - SIN_ALPHA[i]).abs() < 1e-15,
                "sin α{}",
                i + 1
            );
        }
    }

    #[test]
    fn ready_pose_is_flange_down_over_table_centre() {
        let m = Panda7Mount::default();
        let f = m.flange_in_table(&m.q_ready);
        let c = m.table.centre();
        let p = f.translation.vector;
        assert!(
            (p.x - c[0]).abs() < 1e-5 && (p.y - c[1]).abs() < 1e-5,
            "{p:?}"
        );
        assert!((p.z - m.flange_height_m).abs() < 1e-5, "{p:?}");
        assert!((f.rotation.matrix()[(2, 2)] + 1.0).abs() < 1e-9);
    }
}
