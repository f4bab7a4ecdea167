//! Physics knobs for [`super::PushTWorld`], with defaults that match the
//! reference Push-T environment.
//!
//! # How the reference gets quasi-static contact
//! Read from gym-pusht 0.1.8 `gym_pusht/envs/pusht.py` and pymunk 6
//! (Chipmunk 7.0.3), and checked on the installed package:
//! - `space.damping = 0`. Chipmunk integrates a dynamic body's velocity as
//!   `v ← v·damping^dt + (g + F/m)·dt`, and `0^dt = 0`, so **every substep
//!   starts with the block at rest**: its velocity is wiped before the
//!   contact solver runs, and the only motion it gets in a substep is what
//!   the contact impulses give it. That is the whole quasi-static mechanism:
//!   no floor friction, no damping constraint, no forces.
//! - Gravity 0; every shape's friction is **0** (the env writes
//!   `body.friction = 1`, a plain Python attribute on the *body* that pymunk
//!   never reads; shapes keep their default 0), elasticity 0. Contacts are
//!   therefore frictionless and inelastic: pusher–block and block–wall.
//! - The agent is a kinematic circle (radius 15) whose velocity the env sets
//!   by PD at 100 Hz, `v += (100·(target − pos) + 20·(0 − v))·dt`, 10
//!   substeps per 10 Hz action. ndap replaces that PD loop by the arm: the
//!   pusher here just follows the end-effector position it is given.
//! - Block: mass 1, centre of gravity (0, 45), moment 3000 (twice the bar's
//!   moment about the origin: the reference passes the bar's vertices for
//!   both shapes). With velocities wiped, the mass scale is irrelevant; the
//!   CoG and inertia decide how a push splits into translation and rotation.
//! - Solver: 10 iterations, collision slop 0.1 px, bias `(1 − 0.1)^60`,
//!   i.e. 6.1 % of the penetration beyond the slop corrected per 10 ms step.
//!
//! ndap reproduces this by zeroing the block's velocity before every rapier
//! step ([`PhysicsParams::wipe_velocity`]), frictionless multiplicative
//! friction, the reference's mass properties ([`PhysicsParams::reference_quirks`]),
//! contact tolerances in millimetres rather than rapier's metre-scale
//! defaults, contacts recomputed every step, and stiff soft-contacts that
//! approximate the reference's rigid velocity constraint.

use ndap_config::SimConfig;
use ndap_rt::task::pusht::{
    BLOCK_MASS, PUSHER_RADIUS, REFERENCE_COG, REFERENCE_INERTIA, TRUE_COM, TRUE_INERTIA,
};

/// Physics parameters of [`super::PushTWorld`]. `Default` is the setting
/// that matches gym-pusht best (see `docs/sim-fidelity.md`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PhysicsParams {
    /// The simulator tick that one [`super::PushTWorld::step`] advances, s.
    pub tick_dt: f64,
    /// Rapier runs once every this many ticks, with `dt = tick_dt × n`.
    /// 1 (rapier every tick) keeps the pusher's contact motion at the arm's
    /// rate; 10 reproduces the reference's 100 Hz physics rate.
    pub ticks_per_step: u32,
    /// Use the reference's mass properties: centre of gravity (0, 45) mm and
    /// inertia 0.003 kg·m² (twice the bar's moment). `false` uses the true
    /// uniform-T values: centre of mass (0, 40.71) mm, 0.00193 kg·m².
    pub reference_quirks: bool,
    /// Zero the block's velocity before every rapier step: the reference's
    /// `space.damping = 0` (see the module docs). `false` keeps momentum,
    /// so the block slides after a push (not Push-T).
    pub wipe_velocity: bool,
    /// Pusher–block friction coefficient (the reference: 0). Combined by
    /// product, as Chipmunk does.
    pub pusher_friction: f64,
    /// Block–wall friction coefficient (the reference: 0). Combined by product.
    pub wall_friction: f64,
    /// Rapier solver substeps per step (`num_solver_iterations`).
    pub solver_iterations: usize,
    /// Penetration tolerated without correction, m (rapier's
    /// `allowed_linear_error`; the reference's collision slop is 0.1 mm).
    pub allowed_linear_error: f64,
    /// Speculative contact distance, m (rapier's `prediction_distance`).
    pub prediction_distance: f64,
    /// Natural frequency of rapier's soft contact (penetration recovery), Hz.
    pub contact_natural_frequency: f64,
    /// Damping ratio of rapier's soft contact.
    pub contact_damping_ratio: f64,
    /// Natural frequency of rapier's soft contact against fixed bodies
    /// (block–wall), Hz; same damping ratio.
    pub wall_contact_natural_frequency: f64,
    /// Cap on the velocity rapier uses to push penetrating bodies apart, m/s.
    pub max_corrective_velocity: f64,
    /// Insert-T: the static slot fixture at the goal (`ndap_rt::task::insertt`).
    pub slot_fixture: bool,
    /// Radius of the pusher disk, m (the reference: 15 mm,
    /// [`ndap_rt::task::pusht::PUSHER_RADIUS`]).
    pub pusher_radius: f64,
    /// Shift of the block's centre of mass from the one
    /// [`Self::reference_quirks`] selects, body frame, m.
    pub com_offset: [f64; 2],
    /// Factor on the block's moment of inertia about its centre of mass.
    pub inertia_scale: f64,
    /// Linear and angular damping of the block, 1/s (rapier's
    /// `v ← v / (1 + dt·damping)` per step). Only matters without
    /// [`Self::wipe_velocity`].
    pub damping_per_s: f64,
}

impl Default for PhysicsParams {
    /// Tuned against gym-pusht on `sim-harness/fidelity/reference_rollouts.json`
    /// and checked on the held-out `reference_rollouts_heldout.json` (see
    /// `docs/sim-fidelity.md`). What mattered, in order:
    /// 1. `contact_recycling` off (set in the world, not a knob): rapier's
    ///    default reuses a contact's normal until the pair moves 5 cm, which
    ///    glued the pusher to corners it should slide round (70 mm errors).
    /// 2. `reference_quirks = true`: the true CoM and inertia double the error.
    /// 3. Stiff contacts: rapier's default softness (30 Hz, ratio 10) lets the
    ///    velocity-wiped block lag the pusher by millimetres at a 1 ms step;
    ///    the reference's contact is a rigid velocity constraint. 200 Hz for
    ///    the pusher and 1000 Hz against the walls bring the median error at
    ///    1 s from 1.8 mm to 0.2 mm (100–1000 Hz all give 0.22–0.26 mm).
    ///
    /// Slop, prediction distance, corrective-velocity cap, damping ratio and
    /// solver iterations (1–8) changed the medians by ≤ 0.01 mm.
    fn default() -> Self {
        Self {
            tick_dt: 1e-3,
            // Rapier every tick: the pusher follows the arm at its own rate
            // and the object pose in the 1 kHz state stream moves every tick.
            // Matching the reference's 100 Hz (10) is as accurate (see docs).
            ticks_per_step: 1,
            reference_quirks: true,
            wipe_velocity: true,
            pusher_friction: 0.0,
            wall_friction: 0.0,
            solver_iterations: 4,
            // The reference's collision slop (0.1 px = 0.1 mm).
            allowed_linear_error: 1e-4,
            // Above the pusher's travel in one tick (1 mm at 1 m/s), so a
            // contact exists before the disk reaches the block.
            prediction_distance: 2e-3,
            contact_natural_frequency: 200.0,
            contact_damping_ratio: 10.0,
            wall_contact_natural_frequency: 1000.0,
            max_corrective_velocity: 1.0,
            slot_fixture: false,
            pusher_radius: PUSHER_RADIUS,
            com_offset: [0.0; 2],
            inertia_scale: 1.0,
            damping_per_s: 0.0,
        }
    }
}

/// A [`PhysicsParams`] field outside its allowed range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("physics parameter `{field}` = {value} is out of range: must be {allowed}")]
pub struct InvalidPhysicsParam {
    /// The field's name.
    pub field: &'static str,
    /// Its value, formatted.
    pub value: String,
    /// The allowed range, in words.
    pub allowed: &'static str,
}

/// Mass properties of the block in its body frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BlockMassProps {
    /// Mass, kg.
    pub mass: f64,
    /// Centre of mass in the body frame, m.
    pub com: [f64; 2],
    /// Moment of inertia about `com`, kg·m².
    pub inertia: f64,
}

impl PhysicsParams {
    /// Physics step length, s.
    pub fn physics_dt(&self) -> f64 {
        self.tick_dt * f64::from(self.ticks_per_step.max(1))
    }

    /// Checks every field against its allowed range (the first bad one is
    /// reported).
    pub fn validate(&self) -> Result<(), InvalidPhysicsParam> {
        fn check(
            ok: bool,
            field: &'static str,
            value: impl core::fmt::Display,
            allowed: &'static str,
        ) -> Result<(), InvalidPhysicsParam> {
            if ok {
                Ok(())
            } else {
                Err(InvalidPhysicsParam {
                    field,
                    value: value.to_string(),
                    allowed,
                })
            }
        }
        let pos = |v: f64| v.is_finite() && v > 0.0;
        let nonneg = |v: f64| v.is_finite() && v >= 0.0;
        check(
            pos(self.tick_dt) && self.tick_dt <= 0.1,
            "tick_dt",
            self.tick_dt,
            "in (0, 0.1] s",
        )?;
        check(
            (1..=1000).contains(&self.ticks_per_step),
            "ticks_per_step",
            self.ticks_per_step,
            "in 1..=1000",
        )?;
        check(
            nonneg(self.pusher_friction),
            "pusher_friction",
            self.pusher_friction,
            "finite and >= 0",
        )?;
        check(
            nonneg(self.wall_friction),
            "wall_friction",
            self.wall_friction,
            "finite and >= 0",
        )?;
        check(
            (1..=64).contains(&self.solver_iterations),
            "solver_iterations",
            self.solver_iterations,
            "in 1..=64",
        )?;
        check(
            nonneg(self.allowed_linear_error) && self.allowed_linear_error < 0.01,
            "allowed_linear_error",
            self.allowed_linear_error,
            "in [0, 0.01) m",
        )?;
        check(
            nonneg(self.prediction_distance) && self.prediction_distance < 0.05,
            "prediction_distance",
            self.prediction_distance,
            "in [0, 0.05) m",
        )?;
        check(
            pos(self.contact_natural_frequency),
            "contact_natural_frequency",
            self.contact_natural_frequency,
            "finite and > 0 Hz",
        )?;
        check(
            nonneg(self.contact_damping_ratio),
            "contact_damping_ratio",
            self.contact_damping_ratio,
            "finite and >= 0",
        )?;
        check(
            pos(self.wall_contact_natural_frequency),
            "wall_contact_natural_frequency",
            self.wall_contact_natural_frequency,
            "finite and > 0 Hz",
        )?;
        check(
            pos(self.max_corrective_velocity),
            "max_corrective_velocity",
            self.max_corrective_velocity,
            "finite and > 0 m/s",
        )?;
        check(
            pos(self.pusher_radius) && self.pusher_radius <= 0.05,
            "pusher_radius",
            self.pusher_radius,
            "in (0, 0.05] m",
        )?;
        check(
            self.com_offset
                .iter()
                .all(|c| c.is_finite() && c.abs() <= 0.05),
            "com_offset",
            format!("{:?}", self.com_offset),
            "finite, each |component| <= 0.05 m",
        )?;
        check(
            pos(self.inertia_scale),
            "inertia_scale",
            self.inertia_scale,
            "finite and > 0",
        )?;
        check(
            nonneg(self.damping_per_s),
            "damping_per_s",
            self.damping_per_s,
            "finite and >= 0 1/s",
        )
    }

    /// These parameters with the user's `[sim]` settings: the mass-property
    /// quirks and every `[sim.physics]` knob (converted to SI units). The
    /// solver settings and the tick stay as they are.
    pub fn with_sim_config(self, sim: &SimConfig) -> Self {
        let p = &sim.physics;
        Self {
            reference_quirks: sim.reference_quirks,
            wipe_velocity: p.wipe_velocity,
            pusher_friction: p.pusher_friction,
            wall_friction: p.wall_friction,
            pusher_radius: p.pusher_radius_mm * 1e-3,
            com_offset: [p.com_offset_x_mm * 1e-3, p.com_offset_y_mm * 1e-3],
            inertia_scale: p.inertia_scale,
            damping_per_s: p.damping_per_s,
            ..self
        }
    }

    /// The block's mass properties under [`Self::reference_quirks`], with
    /// [`Self::com_offset`] and [`Self::inertia_scale`] applied.
    pub fn block_mass_props(&self) -> BlockMassProps {
        let (com, inertia) = if self.reference_quirks {
            (REFERENCE_COG, REFERENCE_INERTIA)
        } else {
            (TRUE_COM, TRUE_INERTIA)
        };
        BlockMassProps {
            mass: BLOCK_MASS,
            com: [com[0] + self.com_offset[0], com[1] + self.com_offset[1]],
            inertia: inertia * self.inertia_scale,
        }
    }

    /// Applies one `name=value` override (the fidelity example's `--set`).
    /// Names are the field names.
    pub fn set(&mut self, name: &str, value: &str) -> Result<(), String> {
        fn num<T: core::str::FromStr>(name: &str, v: &str) -> Result<T, String> {
            v.parse()
                .map_err(|_| format!("{name}: cannot parse {v:?} as a number"))
        }
        match name {
            "tick_dt" => self.tick_dt = num(name, value)?,
            "ticks_per_step" => self.ticks_per_step = num(name, value)?,
            "reference_quirks" => self.reference_quirks = parse_bool(name, value)?,
            "wipe_velocity" => self.wipe_velocity = parse_bool(name, value)?,
            "pusher_friction" => self.pusher_friction = num(name, value)?,
            "wall_friction" => self.wall_friction = num(name, value)?,
            "solver_iterations" => self.solver_iterations = num(name, value)?,
            "allowed_linear_error" => self.allowed_linear_error = num(name, value)?,
            "prediction_distance" => self.prediction_distance = num(name, value)?,
            "contact_natural_frequency" => self.contact_natural_frequency = num(name, value)?,
            "contact_damping_ratio" => self.contact_damping_ratio = num(name, value)?,
            "wall_contact_natural_frequency" => {
                self.wall_contact_natural_frequency = num(name, value)?
            }
            "max_corrective_velocity" => self.max_corrective_velocity = num(name, value)?,
            "slot_fixture" => self.slot_fixture = parse_bool(name, value)?,
            "pusher_radius" => self.pusher_radius = num(name, value)?,
            "com_offset_x" => self.com_offset[0] = num(name, value)?,
            "com_offset_y" => self.com_offset[1] = num(name, value)?,
            "inertia_scale" => self.inertia_scale = num(name, value)?,
            "damping_per_s" => self.damping_per_s = num(name, value)?,
            _ => return Err(format!("unknown physics parameter {name:?}")),
        }
        Ok(())
    }
}

fn parse_bool(name: &str, v: &str) -> Result<bool, String> {
    match v {
        "true" | "1" | "on" => Ok(true),
        "false" | "0" | "off" => Ok(false),
        _ => Err(format!("{name}: expected true/false, got {v:?}")),
    }
}
