//! The task state, observation and action layout every model shares.
//!
//! Learning happens in the reference Push-T's units: millimetres (1 px =
//! 1 mm) and radians. The daemon and the simulator work in metres; the
//! conversion happens here and nowhere else.

use ndap_rt::task::pusht::keypoints9;

/// The planner's rate: one observation and one action step per 100 ms,
/// as in the reference environment (10 physics substeps per action there).
pub const PLANNER_RATE_HZ: u32 = 10;

/// The rate of model files that predate their `planner_rate_hz` field:
/// every one of them was trained on 10 Hz data.
pub fn legacy_planner_rate_hz() -> u32 {
    10
}

/// The planner contract's task state and its stored row (block x, y (mm),
/// θ (rad), pusher x, y (mm)) are defined in `ndap_rt::plan`.
pub use ndap_rt::plan::{STATE_DIM, TaskState};

/// Diffusion-policy observation: the 9 block keypoints (mm) and the pusher (mm).
pub const OBS_DIM: usize = 20;
/// An action: the pusher's target in the table plane, mm.
pub const ACTION_DIM: usize = 2;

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
    use ndap_rt::task::Pose2;

    #[test]
    fn observation_ends_with_the_pusher() {
        // The state's row round trip is `ndap_rt::plan`'s test.
        let s = TaskState {
            block: Pose2::new(0.2, 0.3, 0.5),
            pusher_xy: [0.1, 0.4],
        };
        let mut o = [0.0; OBS_DIM];
        observation(&s, &mut o);
        assert_eq!([o[18], o[19]], [100.0, 400.0]);
        assert!(o.iter().all(|v| v.is_finite()));
    }
}
