//! `[sim.physics]`: the physical properties of the simulated Push-T table a
//! user would vary to test a policy's robustness, in user units, with one
//! table of allowed ranges shared by config validation and `--perturb`
//! specs (`perturb`).
//!
//! The defaults are the values that match gym-pusht
//! (`sim-harness/src/physics/params.rs`, `docs/sim-fidelity.md`): contacts
//! without friction, the reference's mass properties unchanged, a 15 mm
//! pusher, and the block's velocity wiped before every physics step
//! (the reference's `space.damping = 0`).

use serde::{Deserialize, Serialize};
use std::ops::RangeInclusive;

/// `[sim.physics]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PhysicsConfig {
    /// Pusher–block friction coefficient (product rule, as Chipmunk).
    pub pusher_friction: f64,
    /// Block–wall (and Insert-T fixture) friction coefficient.
    pub wall_friction: f64,
    /// Shift of the block's centre of mass across the T (body x), mm, from
    /// the reference's (0, 45) mm (or the true (0, 40.71) mm without
    /// `sim.reference_quirks`).
    pub com_offset_x_mm: f64,
    /// Shift of the block's centre of mass along the stem (body y), mm.
    pub com_offset_y_mm: f64,
    /// Factor on the block's moment of inertia about its centre of mass.
    pub inertia_scale: f64,
    /// Radius of the pusher disk, mm.
    pub pusher_radius_mm: f64,
    /// Zero the block's velocity before every physics step: quasi-static
    /// pushing, the reference's `space.damping = 0`. `false` lets the block
    /// keep momentum, slowed only by `damping_per_s`.
    pub wipe_velocity: bool,
    /// Linear and angular damping of the block by the table, 1/s, with
    /// `wipe_velocity = false` (rapier's `v ← v / (1 + dt·damping)`).
    pub damping_per_s: f64,
}

impl Default for PhysicsConfig {
    fn default() -> Self {
        Self {
            pusher_friction: 0.0,
            wall_friction: 0.0,
            com_offset_x_mm: 0.0,
            com_offset_y_mm: 0.0,
            inertia_scale: 1.0,
            pusher_radius_mm: 15.0,
            wipe_velocity: true,
            damping_per_s: 0.0,
        }
    }
}

/// Friction coefficients: 0 (the reference) up to rubber on wood.
pub const FRICTION_RANGE: RangeInclusive<f64> = 0.0..=2.0;
/// The centre of mass stays inside the T's outline (the bar is 30 mm deep,
/// the stem 30 mm wide).
pub const COM_OFFSET_MM_RANGE: RangeInclusive<f64> = -20.0..=20.0;
pub const INERTIA_SCALE_RANGE: RangeInclusive<f64> = 0.25..=4.0;
/// At most 20 mm: episode resets keep 5 mm between the block and the
/// nominal 15 mm disk (`sim-harness/src/episode.rs`), so a larger disk
/// could start an episode inside the block.
pub const PUSHER_RADIUS_MM_RANGE: RangeInclusive<f64> = 5.0..=20.0;
/// Up to 1000/s: at a 1 ms step that removes half the velocity per step,
/// already close to wiping it.
pub const DAMPING_PER_S_RANGE: RangeInclusive<f64> = 0.0..=1000.0;
