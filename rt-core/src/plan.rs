//! The planner contract: what the servo loop offers the planner (a
//! [`TaskState`] per planner period), what the planner hands back (an
//! [`ActionChunk`]), and their sizes. The models implement it, the
//! daemon's controller executes it, the flight recorder stores it and the
//! offline tools replay it, all from these definitions.
//!
//! Units are SI in the table frame (`crate::task`): metres and radians.

use crate::task::Pose2;

/// The longest chunk: the diffusion policy's prediction horizon, and the
/// chunk a flight record keeps.
pub const MAX_CHUNK: usize = 16;

/// Values in a task state's stored row ([`TaskState::to_row`]): block x,
/// y (mm), θ (rad), pusher x, y (mm).
pub const STATE_DIM: usize = 5;

/// What the planner sees of the world at one planner period (metres,
/// radians).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskState {
    pub block: Pose2,
    pub pusher_xy: [f64; 2],
}

impl TaskState {
    /// The stored form, mm and rad (the models' and the data files' units).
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

/// Pusher targets in the table frame, metres, one per planner period:
/// step `i` is the target for the `i`-th period after the chunk is handed
/// over; when a chunk runs out, the servo loop holds its last target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActionChunk {
    pub targets_m: [[f64; 2]; MAX_CHUNK],
    pub len: usize,
}

impl Default for ActionChunk {
    fn default() -> Self {
        Self {
            targets_m: [[0.0; 2]; MAX_CHUNK],
            len: 0,
        }
    }
}

impl ActionChunk {
    pub fn targets(&self) -> &[[f64; 2]] {
        &self.targets_m[..self.len]
    }

    /// Every target finite and on the table (with `margin_m` slack).
    pub fn is_valid(&self, table_m: f64, margin_m: f64) -> bool {
        self.len > 0
            && self.len <= MAX_CHUNK
            && self
                .targets()
                .iter()
                .flatten()
                .all(|v| v.is_finite() && (-margin_m..=table_m + margin_m).contains(v))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_round_trip_and_a_chunk_must_lie_on_the_table() {
        let s = TaskState {
            block: Pose2::new(0.2, 0.3, 0.5),
            pusher_xy: [0.1, 0.4],
        };
        let back = TaskState::from_row(&s.to_row());
        assert!((back.block.x - 0.2).abs() < 1e-6 && (back.pusher_xy[1] - 0.4).abs() < 1e-6);
        let mut c = ActionChunk::default();
        assert!(!c.is_valid(0.5, 0.0), "an empty chunk");
        c.len = 2;
        c.targets_m[..2].copy_from_slice(&[[0.1, 0.1], [0.2, 0.2]]);
        assert!(c.is_valid(0.5, 0.0));
        c.targets_m[1] = [0.6, 0.2];
        assert!(!c.is_valid(0.5, 0.0) && c.is_valid(0.5, 0.1));
        c.targets_m[1] = [f64::NAN, 0.2];
        assert!(!c.is_valid(0.5, 0.1));
    }
}
