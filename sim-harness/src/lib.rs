//! ndap-sim: the simulator harness.
//!
//! - [`arm`]: joint-position interface emulation with Franka-like reflexes.
//! - [`gripper`]: the parallel gripper.
//! - [`physics`]: the Push-T block in rapier2d.
//! - [`episode`]: seeded resets, coverage and success.
//! - [`expert`]: a privileged push-t expert for demonstrations.
//! - [`faults`]: fault injection on the state stream.
//! - [`fidelity`]: replaying gym-pusht's recorded rollouts (`docs/sim-fidelity.md`).
//! - [`simulator`]: the I/O-free core that ticks all of the above.
//! - [`ports`]: its iceoryx2 ports.
//! - [`latency_probe`]: state → answering command latency (`ndap bench latency`).

pub mod arm;
pub mod episode;
pub mod expert;
pub mod faults;
pub mod fidelity;
pub mod gripper;
pub mod latency_probe;
pub mod physics;
pub mod ports;
pub mod simulator;

pub use simulator::Simulator;
