//! Ground-truth dynamics for MPPI: the models' [`BatchDynamics`] over the
//! simulator's own physics, so `ndap eval --method mppi --dynamics oracle`
//! measures the planner apart from the learned model's error.
//!
//! Each of the K samples owns a copy of the rapier world
//! ([`ndap_sim::physics::PushTWorld`], as the privileged expert rolls one
//! out in `sim-harness/src/expert/rollout.rs`). A rollout's first step
//! rebuilds the sample's world at the planned-from state; later steps
//! continue it (a world is known to hold the state it last returned), so a
//! horizon is simulated without rebuilding.
//!
//! One 10 Hz step moves the pusher in a straight line from where it is to
//! its target in [`SUBSTEPS`] rapier steps of 10 ms (the reference's
//! 100 Hz physics rate; `sim-harness/src/physics/params.rs` measures it as
//! accurate as 1 kHz), with the contact prediction distance widened to one
//! substep's travel, as the expert's rollouts do. The one thing it does not
//! reproduce is the servo's path: in the rig the arm follows ruckig and may
//! lag its target by a few mm at the end of a step. The block's physics
//! (contacts, friction, walls, Insert-T's fixture) is exactly the
//! simulator's.
//!
//! Not real-time (a rebuild allocates, a rapier step is tens of µs): a
//! measuring instrument for lockstep evaluation only.

use ndap_config::Config;
use ndap_models::dynamics::BatchDynamics;
use ndap_models::mppi::{Mppi, MppiPlanner};
use ndap_models::obs::{ACTION_DIM, STATE_DIM};
use ndap_rt::task::Pose2;
use ndap_sim::physics::{PhysicsParams, PushTWorld};

/// Rapier steps per 10 Hz step.
pub const SUBSTEPS: u32 = 10;

pub struct OracleDynamics {
    worlds: Vec<PushTWorld>,
    /// The state each world holds (what it last returned); NaN when unknown.
    held: Vec<[f32; STATE_DIM]>,
}

/// The simulator's physics as the oracle steps it.
pub fn oracle_physics(config: &Config) -> PhysicsParams {
    let base = PhysicsParams {
        reference_quirks: config.sim.reference_quirks,
        slot_fixture: config.task.name == ndap_config::TaskName::InsertT,
        ..PhysicsParams::default()
    };
    let substep_s = 1.0 / f64::from(ndap_models::obs::PLANNER_RATE_HZ) / f64::from(SUBSTEPS);
    // A substep's pusher travel at the largest MPPI step must stay inside
    // the contact prediction distance, or a fast push tunnels into the T.
    let travel_m = config.mppi.max_step_mm * 1e-3 / f64::from(SUBSTEPS);
    PhysicsParams {
        tick_dt: substep_s,
        ticks_per_step: 1,
        prediction_distance: base.prediction_distance.max(1.5 * travel_m).min(0.049),
        ..base
    }
}

impl OracleDynamics {
    /// K worlds of `physics` for batches of up to `capacity` samples.
    pub fn new(physics: &PhysicsParams, capacity: usize) -> Self {
        let world = PushTWorld::new(physics);
        Self {
            worlds: vec![world; capacity],
            held: vec![[f32::NAN; STATE_DIM]; capacity],
        }
    }
}

impl BatchDynamics for OracleDynamics {
    fn capacity(&self) -> usize {
        self.worlds.len()
    }

    fn step_batch(
        &mut self,
        states: &[[f32; STATE_DIM]],
        actions: &[[f32; ACTION_DIM]],
        next: &mut [[f32; STATE_DIM]],
    ) {
        assert!(states.len() == actions.len() && states.len() <= self.worlds.len());
        for (i, (s, a)) in states.iter().zip(actions).enumerate() {
            let world = &mut self.worlds[i];
            let from = [f64::from(s[3]) * 1e-3, f64::from(s[4]) * 1e-3];
            if self.held[i] != *s {
                let block = Pose2::new(
                    f64::from(s[0]) * 1e-3,
                    f64::from(s[1]) * 1e-3,
                    f64::from(s[2]),
                );
                world.reset(block, from);
            }
            let to = [f64::from(a[0]) * 1e-3, f64::from(a[1]) * 1e-3];
            for k in 1..=SUBSTEPS {
                let f = f64::from(k) / f64::from(SUBSTEPS);
                world.step([
                    from[0] + f * (to[0] - from[0]),
                    from[1] + f * (to[1] - from[1]),
                ]);
            }
            let b = world.block_pose();
            let p = world.pusher_xy();
            next[i] = [
                (b.x * 1e3) as f32,
                (b.y * 1e3) as f32,
                b.theta as f32,
                (p[0] * 1e3) as f32,
                (p[1] * 1e3) as f32,
            ];
            self.held[i] = next[i];
        }
    }
}

/// MPPI as `planner.mppi_target` says, at the configured K, H and
/// iterations, on the oracle instead of the learned model.
pub fn oracle_mppi(config: &Config) -> anyhow::Result<MppiPlanner<OracleDynamics>> {
    let dynamics = OracleDynamics::new(&oracle_physics(config), config.mppi.samples as usize);
    let mppi = Mppi::new(&config.mppi, dynamics)?;
    Ok(ndap_daemon::planning::mppi_planner(config, mppi)?)
}
