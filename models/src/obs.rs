//! The task state, observation and action layout every model shares.
//!
//! Learning happens in the reference Push-T's units: millimetres (1 px =
//! 1 mm) and radians. The daemon and the simulator work in metres; the
//! conversion happens here and nowhere else.

use ndap_rt::task::pusht::{GOAL_POSE, keypoints9};
use serde::{Deserialize, Serialize};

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

/// The frame a policy sees the world and writes its targets in.
///
/// All three hold the same information; they differ in what a network has
/// to learn. The idea of the block frame: in the table frame a push against
/// a block turned by 20° looks nothing like the same push against an
/// unturned one, in the block frame it is the same numbers (the goal is
/// fixed on the table, so the goal seen from the block still says where
/// the block is). Measured on the few-shot push-t data, neither other
/// frame fits or succeeds better than the table's (docs/results.md, "Other
/// frames for the policy"), which stays the default.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObsFrame {
    /// The reference Push-T's: the block's 9 keypoints and the pusher, and
    /// pusher targets, all on the table (files that predate the field).
    #[default]
    Table,
    /// Each observation step in the frame of that step's block: the goal
    /// pose's 9 keypoints and the pusher; a chunk's targets in the frame of
    /// the newest observation's block.
    Block,
    /// The table's observation; a chunk's targets relative to the newest
    /// observed pusher position (a shift, no rotation). A chunk spans
    /// ±60 mm where the table spans 500, so the same normalised error is
    /// 8× fewer millimetres.
    Pusher,
}

impl ObsFrame {
    pub fn name(self) -> &'static str {
        match self {
            ObsFrame::Table => "table",
            ObsFrame::Block => "block",
            ObsFrame::Pusher => "pusher",
        }
    }

    pub fn parse(name: &str) -> Result<Self, String> {
        match name {
            "table" => Ok(ObsFrame::Table),
            "block" => Ok(ObsFrame::Block),
            "pusher" => Ok(ObsFrame::Pusher),
            other => Err(format!("{other:?} is not a frame (table, block or pusher)")),
        }
    }
}

/// The observation of `state` in `frame` (see [`ObsFrame`]), mm.
pub fn observation_in(frame: ObsFrame, state: &TaskState, out: &mut [f32; OBS_DIM]) {
    match frame {
        ObsFrame::Table | ObsFrame::Pusher => observation(state, out),
        ObsFrame::Block => {
            let block = &state.block;
            for (i, p) in keypoints9(&GOAL_POSE).iter().enumerate() {
                let q = block.inverse_transform_point(*p);
                out[2 * i] = (q[0] * 1e3) as f32;
                out[2 * i + 1] = (q[1] * 1e3) as f32;
            }
            let q = block.inverse_transform_point(state.pusher_xy);
            out[18] = (q[0] * 1e3) as f32;
            out[19] = (q[1] * 1e3) as f32;
        }
    }
}

/// A table target (mm) as `frame` writes it, seen from `from` (the newest
/// observation's state).
pub fn action_to_frame(
    frame: ObsFrame,
    from: &TaskState,
    a: [f32; ACTION_DIM],
) -> [f32; ACTION_DIM] {
    match frame {
        ObsFrame::Table => a,
        ObsFrame::Block => action_from_m(from.block.inverse_transform_point(action_to_m(a))),
        ObsFrame::Pusher => {
            let p = action_from_m(from.pusher_xy);
            [a[0] - p[0], a[1] - p[1]]
        }
    }
}

/// A target written in `frame` from `from` back on the table (mm).
pub fn action_from_frame(
    frame: ObsFrame,
    from: &TaskState,
    a: [f32; ACTION_DIM],
) -> [f32; ACTION_DIM] {
    match frame {
        ObsFrame::Table => a,
        ObsFrame::Block => action_from_m(from.block.transform_point(action_to_m(a))),
        ObsFrame::Pusher => {
            let p = action_from_m(from.pusher_xy);
            [a[0] + p[0], a[1] + p[1]]
        }
    }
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

    #[test]
    fn the_block_frame_sees_the_same_scene_the_same_from_any_block_pose() {
        // A scene and the same scene turned and moved as a whole (block,
        // pusher, and so the goal too) look the same in the block frame;
        // here the goal stays, so compare a block at the goal with the
        // pusher beside it against the same relative layout elsewhere:
        // the pusher's coordinates agree, the goal's do not.
        let at_goal = TaskState {
            block: GOAL_POSE,
            pusher_xy: GOAL_POSE.transform_point([0.0, -0.04]),
        };
        let mut o = [0.0; OBS_DIM];
        observation_in(ObsFrame::Block, &at_goal, &mut o);
        // At the goal the goal's keypoints are the block's own local ones.
        for (i, k) in ndap_rt::task::pusht::KEYPOINTS9_LOCAL_MM.iter().enumerate() {
            assert!((f64::from(o[2 * i]) - k[0]).abs() < 1e-3);
            assert!((f64::from(o[2 * i + 1]) - k[1]).abs() < 1e-3);
        }
        assert!((o[18] - 0.0).abs() < 1e-3 && (o[19] + 40.0).abs() < 1e-3);
        let elsewhere = Pose2::new(0.1, 0.35, -0.7);
        let moved = TaskState {
            block: elsewhere,
            pusher_xy: elsewhere.transform_point([0.0, -0.04]),
        };
        let mut m = [0.0; OBS_DIM];
        observation_in(ObsFrame::Block, &moved, &mut m);
        assert!((m[18] - o[18]).abs() < 1e-3 && (m[19] - o[19]).abs() < 1e-3);
        assert!((m[0] - o[0]).abs() > 10.0);
        // The table frame is the reference observation, unchanged.
        let mut t = [0.0; OBS_DIM];
        let mut r = [0.0; OBS_DIM];
        observation_in(ObsFrame::Table, &moved, &mut t);
        observation(&moved, &mut r);
        assert_eq!(t, r);
    }

    #[test]
    fn a_target_goes_into_each_frame_and_back() {
        let from = TaskState {
            block: Pose2::new(0.21, 0.33, 0.4),
            pusher_xy: [0.17, 0.25],
        };
        let a = [180.0f32, 260.0];
        for frame in [ObsFrame::Block, ObsFrame::Pusher] {
            let f = action_to_frame(frame, &from, a);
            assert!((f[0] - a[0]).abs() > 1.0, "{frame:?} changes the numbers");
            let back = action_from_frame(frame, &from, f);
            assert!((back[0] - a[0]).abs() < 1e-3 && (back[1] - a[1]).abs() < 1e-3);
        }
        let rel = action_to_frame(ObsFrame::Pusher, &from, a);
        assert!((rel[0] - 10.0).abs() < 1e-3 && (rel[1] - 10.0).abs() < 1e-3);
        assert_eq!(action_to_frame(ObsFrame::Table, &from, a), a);
        assert_eq!(ObsFrame::parse("block"), Ok(ObsFrame::Block));
        assert_eq!(ObsFrame::parse("pusher"), Ok(ObsFrame::Pusher));
        let err = ObsFrame::parse("goal").unwrap_err();
        assert!(err.contains("table, block or pusher"), "{err}");
    }
}
