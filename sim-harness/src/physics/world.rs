//! [`PushTWorld`]: the T-block, the walls (and Insert-T's slot fixture) and
//! the kinematic pusher in rapier2d.

use super::params::{InvalidPhysicsParam, PhysicsParams};
use ndap_rt::task::insertt;
use ndap_rt::task::pusht::{BAR, GOAL_POSE, STEM, WALL_RADIUS, WALLS};
use ndap_rt::task::{Pose2, wrap_angle};
use rapier2d::prelude::*;

/// The Push-T world: one dynamic T-block, four static walls and a kinematic
/// position-based pusher disk, stepped at the simulator tick.
///
/// Deterministic: the same `new`/`reset`/`step` sequence gives bit-identical
/// poses (rapier's `enhanced-determinism`, a single thread, and a `reset`
/// that rebuilds the world rather than teleporting bodies, so no contact
/// cache survives from an earlier episode). `Clone` copies the full state,
/// so a privileged expert can roll a copy forward as ground truth.
pub struct PushTWorld {
    params: PhysicsParams,
    integration: IntegrationParameters,
    pipeline: PhysicsPipeline,
    islands: IslandManager,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
    bodies: RigidBodySet,
    colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    soft_bodies: SoftBodySet,
    ccd: CCDSolver,
    block: RigidBodyHandle,
    pusher: RigidBodyHandle,
    /// Ticks since the last reset.
    tick: u64,
    /// The block angle, unwrapped (rapier stores a unit complex number, so
    /// its angle reads in (−π, π]; the reference reports pymunk's raw angle).
    block_theta: f64,
    /// The last pusher position handed to `step` (or `reset`), m.
    commanded_pusher: [f64; 2],
}

impl Clone for PushTWorld {
    fn clone(&self) -> Self {
        Self {
            params: self.params,
            integration: self.integration,
            // The pipeline holds only scratch buffers (rapier's docs), so a
            // fresh one continues the simulation identically.
            pipeline: PhysicsPipeline::new(),
            islands: self.islands.clone(),
            broad_phase: self.broad_phase.clone(),
            narrow_phase: self.narrow_phase.clone(),
            bodies: self.bodies.clone(),
            colliders: self.colliders.clone(),
            impulse_joints: self.impulse_joints.clone(),
            multibody_joints: self.multibody_joints.clone(),
            soft_bodies: self.soft_bodies.clone(),
            ccd: self.ccd.clone(),
            block: self.block,
            pusher: self.pusher,
            tick: self.tick,
            block_theta: self.block_theta,
            commanded_pusher: self.commanded_pusher,
        }
    }
}

fn v2(p: [f64; 2]) -> Vector {
    Vector::new(p[0] as f32, p[1] as f32)
}

impl PushTWorld {
    /// Default start: the reference's `_setup` poses, block at (256, 300) mm,
    /// angle 0, pusher at (256, 400) mm.
    pub const DEFAULT_BLOCK: Pose2 = Pose2::new(0.256, 0.300, 0.0);
    /// See [`Self::DEFAULT_BLOCK`].
    pub const DEFAULT_PUSHER: [f64; 2] = [0.256, 0.400];

    /// A world with the block and pusher at the reference's default start.
    ///
    /// # Panics
    /// If `params` fails [`PhysicsParams::validate`]; use [`Self::try_new`]
    /// for parameters that come from a user.
    pub fn new(params: &PhysicsParams) -> Self {
        match Self::try_new(params) {
            Ok(w) => w,
            Err(e) => panic!("PushTWorld::new: {e}"),
        }
    }

    /// Like [`Self::new`], with a typed error for out-of-range parameters.
    pub fn try_new(params: &PhysicsParams) -> Result<Self, InvalidPhysicsParam> {
        params.validate()?;
        Ok(Self::build(
            params,
            Self::DEFAULT_BLOCK,
            Self::DEFAULT_PUSHER,
        ))
    }

    fn build(params: &PhysicsParams, block: Pose2, pusher_xy: [f64; 2]) -> Self {
        let p = *params;
        let integration = IntegrationParameters {
            dt: p.physics_dt() as f32,
            num_solver_iterations: p.solver_iterations.max(1),
            // Metres are the length unit; the tolerances below are given in
            // metres directly rather than through rapier's normalised
            // defaults (5 mm slop, 20 mm prediction), which are sized for
            // metre-scale objects, not a 120 mm block.
            length_unit: 1.0,
            normalized_allowed_linear_error: p.allowed_linear_error as f32,
            normalized_prediction_distance: p.prediction_distance as f32,
            normalized_max_corrective_velocity: p.max_corrective_velocity as f32,
            // Rapier 0.36 reuses a contact pair's points and normal until the
            // pair has moved `contact_recycle_distance` (5 cm at length unit
            // 1). A pusher sliding around the block's corner moves far less
            // than that, so the stale normal would glue it to the corner and
            // drag the block along instead of letting it slide off: measured
            // 70 mm of error on a corner push. Always recompute contacts.
            contact_recycling: false,
            contact_softness: SpringCoefficients::new(
                p.contact_natural_frequency as f32,
                p.contact_damping_ratio as f32,
            ),
            static_contact_softness: SpringCoefficients::new(
                p.wall_contact_natural_frequency as f32,
                p.contact_damping_ratio as f32,
            ),
            ..IntegrationParameters::default()
        };

        let mut bodies = RigidBodySet::new();
        let mut colliders = ColliderSet::new();

        // Walls: the reference's segments of radius 2 mm are capsules.
        let ground = bodies.insert(RigidBodyBuilder::fixed());
        for [a, b] in WALLS {
            colliders.insert_with_parent(
                ColliderBuilder::capsule_from_endpoints(v2(a), v2(b), WALL_RADIUS as f32)
                    .friction(p.wall_friction as f32)
                    .friction_combine_rule(CoefficientCombineRule::Multiply)
                    .restitution(0.0),
                ground,
                &mut bodies,
            );
        }

        // Insert-T's slot fixture: solid cuboids on the ground body, with the
        // walls' friction and stiffness (it is as rigid as they are).
        if p.slot_fixture {
            for part in insertt::FIXTURE {
                colliders.insert_with_parent(
                    ColliderBuilder::cuboid(0.5 * part.width() as f32, 0.5 * part.height() as f32)
                        .position(Pose::new(
                            v2(GOAL_POSE.transform_point(part.centroid())),
                            GOAL_POSE.theta as f32,
                        ))
                        .friction(p.wall_friction as f32)
                        .friction_combine_rule(CoefficientCombineRule::Multiply)
                        .restitution(0.0),
                    ground,
                    &mut bodies,
                );
            }
        }

        // Block: mass properties set explicitly (the colliders carry no
        // density), so the reference's CoG/inertia quirk can be reproduced.
        let mp = p.block_mass_props();
        let block_handle = bodies.insert(
            RigidBodyBuilder::dynamic()
                .pose(Pose::new(v2(block.xy()), block.theta as f32))
                .additional_mass_properties(MassProperties::new(
                    v2(mp.com),
                    mp.mass as f32,
                    mp.inertia as f32,
                ))
                // The table's drag, for a block that keeps its momentum
                // (zero, and irrelevant, when its velocity is wiped).
                .linear_damping(p.damping_per_s as f32)
                .angular_damping(p.damping_per_s as f32)
                // A resting block must never be put to sleep: the pusher's
                // first touch would then depend on island wake-up logic.
                .can_sleep(false),
        );
        for r in [BAR, STEM] {
            colliders.insert_with_parent(
                ColliderBuilder::cuboid(0.5 * r.width() as f32, 0.5 * r.height() as f32)
                    .translation(v2(r.centroid()))
                    .density(0.0)
                    // The block carries the neutral factor 1; the other
                    // collider's coefficient is then the pair's (product rule).
                    .friction(1.0)
                    .friction_combine_rule(CoefficientCombineRule::Multiply)
                    .restitution(0.0),
                block_handle,
                &mut bodies,
            );
        }

        let pusher_handle =
            bodies.insert(RigidBodyBuilder::kinematic_position_based().translation(v2(pusher_xy)));
        colliders.insert_with_parent(
            ColliderBuilder::ball(p.pusher_radius as f32)
                .density(0.0)
                .friction(p.pusher_friction as f32)
                .friction_combine_rule(CoefficientCombineRule::Multiply)
                .restitution(0.0),
            pusher_handle,
            &mut bodies,
        );

        Self {
            params: p,
            integration,
            pipeline: PhysicsPipeline::new(),
            islands: IslandManager::new(),
            broad_phase: BroadPhaseBvh::new(),
            narrow_phase: NarrowPhase::new(),
            bodies,
            colliders,
            impulse_joints: ImpulseJointSet::new(),
            multibody_joints: MultibodyJointSet::new(),
            soft_bodies: SoftBodySet::new(),
            ccd: CCDSolver::new(),
            block: block_handle,
            pusher: pusher_handle,
            tick: 0,
            block_theta: block.theta,
            commanded_pusher: pusher_xy,
        }
    }

    /// The parameters this world was built with.
    pub fn params(&self) -> &PhysicsParams {
        &self.params
    }

    /// Starts a new episode: block at `block`, pusher at `pusher_xy` (m),
    /// everything at rest.
    ///
    /// This rebuilds the world (it allocates; call it between episodes, not
    /// in the tick loop), so that no contact cache or warm-start impulse of
    /// the previous episode can leak into the next: a reset world behaves
    /// bit for bit like a new one.
    pub fn reset(&mut self, block: Pose2, pusher_xy: [f64; 2]) {
        *self = Self::build(&self.params, block, pusher_xy);
    }

    /// Like [`Self::reset`], into a world with other parameters (a
    /// perturbed episode). Nothing changes when `params` is invalid.
    pub fn reset_with(
        &mut self,
        params: &PhysicsParams,
        block: Pose2,
        pusher_xy: [f64; 2],
    ) -> Result<(), InvalidPhysicsParam> {
        params.validate()?;
        *self = Self::build(params, block, pusher_xy);
        Ok(())
    }

    /// Advances one simulator tick with the pusher driven to `pusher_xy` (m)
    /// by the end of the tick.
    ///
    /// Rapier runs on every `ticks_per_step`-th tick; in between the target
    /// is only stored. Before each rapier step the block's velocity is wiped
    /// (when `wipe_velocity`), as the reference's `damping = 0` does, so the
    /// block moves exactly as far as the contacts push it during that step.
    pub fn step(&mut self, pusher_xy: [f64; 2]) {
        self.commanded_pusher = pusher_xy;
        self.tick += 1;
        if !self
            .tick
            .is_multiple_of(u64::from(self.params.ticks_per_step.max(1)))
        {
            return;
        }
        if let Some(pusher) = self.bodies.get_mut(self.pusher) {
            pusher.set_next_kinematic_translation(v2(pusher_xy));
        }
        if self.params.wipe_velocity
            && let Some(block) = self.bodies.get_mut(self.block)
        {
            block.set_linvel(Vector::ZERO, false);
            block.set_angvel(0.0, false);
        }
        let before = self.raw_block_angle();
        self.pipeline.step(
            Vector::ZERO,
            &self.integration,
            &mut self.islands,
            &mut self.broad_phase,
            &mut self.narrow_phase,
            &mut self.bodies,
            &mut self.colliders,
            &mut self.impulse_joints,
            &mut self.multibody_joints,
            &mut self.soft_bodies,
            &mut self.ccd,
            &(),
            &(),
        );
        // A block turns far less than π per step, so the wrapped difference
        // is the true increment.
        self.block_theta += wrap_angle(self.raw_block_angle() - before);
    }

    fn raw_block_angle(&self) -> f64 {
        f64::from(self.bodies[self.block].rotation().angle())
    }

    /// The block's pose (body origin, unwrapped angle), table frame.
    pub fn block_pose(&self) -> Pose2 {
        let t = self.bodies[self.block].translation();
        Pose2::new(f64::from(t.x), f64::from(t.y), self.block_theta)
    }

    /// The block's velocity from the last rapier step: the linear velocity
    /// of its centre of mass (m/s) and its angular velocity (rad/s). With
    /// `wipe_velocity` this is exactly the motion the contacts gave it in
    /// that step, and zero once contact ends.
    pub fn block_velocity(&self) -> ([f64; 2], f64) {
        let b = &self.bodies[self.block];
        let v = b.linvel();
        ([f64::from(v.x), f64::from(v.y)], f64::from(b.angvel()))
    }

    /// The pusher's position in the physics world, m. With
    /// `ticks_per_step > 1` it lags [`Self::commanded_pusher`] until the
    /// next rapier step.
    pub fn pusher_xy(&self) -> [f64; 2] {
        let t = self.bodies[self.pusher].translation();
        [f64::from(t.x), f64::from(t.y)]
    }

    /// The last pusher target handed to `step` or `reset`, m.
    pub fn commanded_pusher(&self) -> [f64; 2] {
        self.commanded_pusher
    }

    /// Ticks since the last reset.
    pub fn tick(&self) -> u64 {
        self.tick
    }

    /// Simulated time since the last reset, s.
    pub fn time(&self) -> f64 {
        self.tick as f64 * self.params.tick_dt
    }

    /// True when the pusher disk and the block are touching or overlapping
    /// (geometric test on the current poses, with 0.1 mm of tolerance).
    pub fn in_contact(&self) -> bool {
        let d = ndap_rt::task::pusht::distance_to_block(&self.block_pose(), self.pusher_xy());
        d <= self.params.pusher_radius + 1e-4
    }
}
