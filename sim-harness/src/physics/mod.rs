//! Planar object physics for the simulator: the Push-T world in rapier2d.
//!
//! [`PushTWorld`] holds the T-block (dynamic), the reference's four static
//! walls and the pusher (a kinematic, position-based disk that the emulated
//! arm's end effector drives). It reproduces the reference environment's
//! quasi-static contact (gym-pusht / diffusion_policy, pymunk); see
//! [`params`] for how, and `docs/sim-fidelity.md` for the measured agreement.
//!
//! Units are SI (m, rad, s, kg); poses are [`ndap_rt::task::Pose2`] of the
//! block's body origin, exactly as the reference reports them.

pub mod params;
pub mod world;

pub use params::{InvalidPhysicsParam, PhysicsParams};
pub use world::PushTWorld;
