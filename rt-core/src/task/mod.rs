//! Task geometry: planar poses, the Push-T task (T-block shape, goal,
//! walls, keypoints, exact goal coverage), Insert-T's slot fixture, and the
//! scene's mirror symmetry.
//!
//! Everything here is plain `f64` arithmetic on fixed-size arrays, so the
//! servo loop and the planner may call it without allocating.
//!
//! Units are SI (metres, radians) in the table frame: the table's corner is
//! the origin, x and y span `[0, TABLE_SIZE]`. The reference Push-T
//! environments work in pixels; ndap maps 1 px = 1 mm = 0.001 m, so a
//! reference pose `(x_px, y_px, θ)` is `Pose2::new(x_px * 1e-3, y_px * 1e-3, θ)`.

pub mod insertt;
pub mod mirror;
pub mod polygon;
pub mod pose;
pub mod pusht;

pub use pose::{Pose2, wrap_angle};
