//! The task state, observation and action layout every model shares.
//!
//! Learning happens in the reference Push-T's units: millimetres (1 px =
//! 1 mm) and radians. The daemon and the simulator work in metres; the
//! conversion happens here and nowhere else.

use ndap_rt::task::Pose2;
use ndap_rt::task::pusht::keypoints9;

/// The planner's rate: one observation and one action step per 100 ms,
/// as in the reference environment (10 physics substeps per action there).
pub const PLANNER_RATE_HZ: u32 = 10;

/// The rate of model files that predate their `planner_rate_hz` field:
/// every one of them was trained on 10 Hz data.
pub fn legacy_planner_rate_hz() -> u32 {
    10
}

/// State stored per step: block x, y (mm), θ (rad), pusher x, y (mm).
pub const STATE_DIM: usize = 5;
/// Diffusion-policy observation: the 9 block keypoints (mm) and the pusher (mm).
pub const OBS_DIM: usize = 20;
/// An action: the pusher's target in the table plane, mm.
pub const ACTION_DIM: usize = 2;

/// What the planner sees of the world at one 10 Hz tick (metres, radians).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskState {
    pub block: Pose2,
    pub pusher_xy: [f64; 2],
}

impl TaskState {
    /// The stored form, mm and rad.
    pub fn to_row(&self) -> [f32; STATE_DIM] {
        [
            (self.block.x * 1e3) as f32,
            (self.block.y * 1e3) as f32,
            self.block.theta as f32,
            (self.pusher_xy[0] * 1e3) as f32,
            (self.pusher_xy[1] * 1e3) as f32,
        ]
    }

    pub fn from_row(r: &[f32; STATE_DIM]) -> Self {
        Self {
            block: Pose2::new(
                f64::from(r[0]) * 1e-3,
                f64::from(r[1]) * 1e-3,
                f64::from(r[2]),
            ),
            pusher_xy: [f64::from(r[3]) * 1e-3, f64::from(r[4]) * 1e-3],
        }
    }

    pub fn is_finite(&self) -> bool {
        self.block.is_finite() && self.pusher_xy.iter().all(|v| v.is_finite())
    }
}

/// The low-dimensional observation of the reference Push-T: 9 keypoints of
/// the block, then the pusher, all in mm.
pub fn observation(state: &TaskState, out: &mut [f32; OBS_DIM]) {
    for (i, p) in keypoints9(&state.block).iter().enumerate() {
        out[2 * i] = (p[0] * 1e3) as f32;
        out[2 * i + 1] = (p[1] * 1e3) as f32;
    }
    out[18] = (state.pusher_xy[0] * 1e3) as f32;
    out[19] = (state.pusher_xy[1] * 1e3) as f32;
}

/// An action in mm to the daemon's metres.
pub fn action_to_m(a: [f32; ACTION_DIM]) -> [f64; 2] {
    [f64::from(a[0]) * 1e-3, f64::from(a[1]) * 1e-3]
}

/// A pusher target in metres to the stored mm.
pub fn action_from_m(xy: [f64; 2]) -> [f32; ACTION_DIM] {
    [(xy[0] * 1e3) as f32, (xy[1] * 1e3) as f32]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_round_trip_and_observation_ends_with_the_pusher() {
        let s = TaskState {
            block: Pose2::new(0.2, 0.3, 0.5),
            pusher_xy: [0.1, 0.4],
        };
        let back = TaskState::from_row(&s.to_row());
        assert!((back.block.x - 0.2).abs() < 1e-6 && (back.pusher_xy[1] - 0.4).abs() < 1e-6);
        let mut o = [0.0; OBS_DIM];
        observation(&s, &mut o);
        assert_eq!([o[18], o[19]], [100.0, 400.0]);
        assert!(o.iter().all(|v| v.is_finite()));
    }
}
