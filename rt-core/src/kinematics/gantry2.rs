//! A 2-axis XY stage: the pusher of the classic Push-T setup.
//!
//! Joint 0 is the pusher's table-frame x and joint 1 its table-frame y (both
//! in metres): the stage's base frame *is* the table frame, so FK is the
//! identity and IK is a clamp. The API has the same shape as
//! [`super::panda7`] so the daemon and the simulator treat both profiles
//! alike.

use super::limits::{GANTRY2_DOF, GANTRY2_Q_MAX, GANTRY2_Q_MIN};
use super::{IkReport, TableFrame};

/// XY-stage kinematics.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Gantry2 {
    /// The workspace targets are clamped onto.
    pub table: TableFrame,
}

impl Gantry2 {
    /// The pusher's table-frame position at joint positions `q`.
    #[inline]
    pub fn fk(&self, q: &[f64; GANTRY2_DOF]) -> [f64; 2] {
        *q
    }

    /// The pusher's position projected onto the table (identical to [`Self::fk`]).
    #[inline]
    pub fn ee_xy_table(&self, q: &[f64; GANTRY2_DOF]) -> [f64; 2] {
        self.fk(q)
    }

    /// The table centre, the stage's nominal start position.
    #[inline]
    pub fn ready(&self) -> [f64; GANTRY2_DOF] {
        self.table.centre()
    }

    /// IK: the target, clamped onto the workspace (which lies inside the axis
    /// limits). `q_seed` is only checked for finiteness: the solution does not
    /// depend on it, but a NaN seed means the caller's state is corrupt, and
    /// the report says so just as the panda7 solver's does.
    pub fn solve(
        &mut self,
        q_seed: &[f64; GANTRY2_DOF],
        target_xy_table_m: [f64; 2],
        out: &mut [f64; GANTRY2_DOF],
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
        let (xy, target_clamped) = self.table.clamp_xy(target_xy_table_m);
        let mut joints_at_limit = 0u8;
        for i in 0..GANTRY2_DOF {
            // The workspace lies inside the axis limits, so this clamp only
            // matters if someone configures a larger table.
            out[i] = xy[i].clamp(GANTRY2_Q_MIN[i], GANTRY2_Q_MAX[i]);
            if out[i] != xy[i] {
                joints_at_limit |= 1 << i;
            }
        }
        let e = [out[0] - xy[0], out[1] - xy[1]];
        IkReport {
            converged: joints_at_limit == 0,
            input_valid: true,
            target_clamped,
            iterations: 1,
            pos_err_m: e[0].hypot(e[1]),
            tilt_err_rad: 0.0,
            joints_at_limit,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fk_is_identity_and_ik_clamps() {
        let mut g = Gantry2::default();
        assert_eq!(g.fk(&[0.1, 0.2]), [0.1, 0.2]);
        let mut out = [0.0; 2];
        let r = g.solve(&[0.0, 0.0], [0.3, 0.4], &mut out);
        assert!(r.is_ok() && !r.target_clamped);
        assert_eq!(out, [0.3, 0.4]);
        let r = g.solve(&[0.0, 0.0], [-0.1, 0.6], &mut out);
        assert!(r.is_ok() && r.target_clamped);
        assert_eq!(out, [0.0, 0.512]);
        let r = g.solve(&[f64::NAN, 0.0], [0.1, 0.1], &mut out);
        assert!(!r.input_valid);
        assert_eq!(out, [0.0, 0.512], "invalid input leaves out untouched");
    }

    #[test]
    fn workspace_is_inside_axis_limits() {
        let t = TableFrame::default();
        assert!(GANTRY2_Q_MIN.iter().all(|&v| v < 0.0));
        assert!(GANTRY2_Q_MAX[0] > t.size_x_m && GANTRY2_Q_MAX[1] > t.size_y_m);
    }
}
