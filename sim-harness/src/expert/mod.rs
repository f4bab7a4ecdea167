//! A privileged push-t expert for collecting demonstrations.
//!
//! # Method: push primitives scored on the true physics
//! Push-T's contact is quasi-static and frictionless (see
//! [`crate::physics::params`]): the block moves only while the pusher
//! presses on it, along the contact normal, and stops the moment the pusher
//! stops. So a demonstration is a sequence of *straight pushes*, each
//! preceded by a collision-free *travel* to where it starts, and the block's
//! pose after a push depends only on the pusher's path, not on its speed.
//! The expert plans exactly that, greedily, one push at a time:
//!
//! 1. **Candidates.** Start points are sampled every
//!    [`ExpertParams::contact_spacing`] along the T's eight faces, standing
//!    off by [`ExpertParams::clearance`]; from each, pushes into the face at
//!    a few angles to its normal (an angled push slides along the face, so
//!    it also moves the contact point). When the pusher is already at the
//!    block, pushes from where it stands are candidates too (no travel).
//!    Sample positions and angles are jittered by the seeded RNG, so
//!    repeated plans try new candidates and different seeds give different
//!    (equally valid) demonstrations.
//! 2. **Ground truth.** Each candidate is rolled out on a private
//!    [`PushTWorld`] with the simulator's physics parameters, at a coarse
//!    step ([`ExpertParams::rollout_step`] of pusher travel per rapier
//!    step, 8× the arm's 0.25 mm per tick; the block then ends within
//!    0.6 mm / 0.4° of where the 1 kHz simulation puts it after a 70 mm
//!    push, see the test in [`rollout`]). Because the block is at rest
//!    whenever the pusher stops, every prefix of a rollout is itself an
//!    action: one rollout scores all push lengths.
//! 3. **Score.** The rate of progress `ln(E / E₀) / time`, where `E` is
//!    the area-averaged RMS displacement to the goal with rotation weighted
//!    as coverage weighs it ([`cost::PoseError`]), `E₀` its value now, and
//!    `time` the travel plus push time ([`rollout::LogErrorRate`]). A rate,
//!    so that a quick push that achieves nothing never beats a slower one
//!    that helps; logarithmic, so that the trade-off is the same far from
//!    the goal and at the last millimetre. Stopping points whose coverage
//!    already exceeds [`ExpertParams::success_coverage`] beat everything
//!    else, the quickest first.
//! 4. **Execution.** Travel follows the shortest path around the block's
//!    convex hull inflated by the clearance ([`geometry::TravelPlanner`]),
//!    re-planned from the measured pusher position every decision; the push
//!    streams targets along its line. When a push ends (or the block moved
//!    during travel), the expert plans again from the measured state, so
//!    errors of the coarse rollouts and of the arm's tracking are corrected
//!    by the next push.
//!
//! # Why not MPPI over target sequences
//! Sampling target sequences spends most of its rollouts on pusher motions
//! that never touch the block, or touch it at random places, and its cost
//! needs a hand-made term to bring the pusher to a good contact. Sampling
//! *contacts* puts every rollout at the block, geometry solves the travel
//! exactly, and a greedy choice among ~150 pushes with an exact physics
//! preview reaches the 1-2 mm / 1-2° that coverage > 0.95 needs.
//!
//! # Timing and results
//! Only decisions that plan run rollouts (~150 of 10-40 rapier steps of
//! ~3 µs, 10-30 ms); decisions that continue a travel or a push cost
//! microseconds, and an episode plans only when a push ends (5-10 times).
//! `cargo run --release -p ndap-sim --example expert_eval -- --n 300` on the
//! gantry2 closed loop ([`closed_loop`]) solved 300/300 episodes from the
//! region R (mean 3.8 s to success, slowest 6.2 s) and 300/300 from the full
//! reset distribution (mean 5.7 s, slowest 11.2 s). Decisions took 1.3-1.5 ms
//! on average on the idle 2-core machine; with it loaded 2.5× over, the mean
//! was 2.3-2.9 ms and the 99th percentile 30 ms (planning decisions).

pub mod closed_loop;
pub mod cost;
pub mod geometry;
pub mod rollout;

use crate::physics::{PhysicsParams, PushTWorld};
use cost::PoseError;
use geometry::{
    FACES, TravelPlanner, add, dist, dot, nearest_on_block, on_table, rotate, scale, sub,
};
use ndap_rt::task::Pose2;
use ndap_rt::task::pusht::{PUSHER_RADIUS, TABLE_SIZE, distance_to_block};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rollout::{LogErrorRate, Push, PushOutcome, evaluate};

/// The expert's decision period: one target per 100 ms (10 Hz).
pub const DECISION_PERIOD: f64 = 0.1;

/// Tuning of the [`Expert`]. Lengths in metres, angles in radians, times in
/// seconds. `Default` is the tuned setting.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExpertParams {
    /// Physics step of the rollout world, s. The contact is quasi-static,
    /// so it barely matters; what matters is [`Self::rollout_step`].
    pub rollout_dt: f64,
    /// Pusher travel per rollout physics step while near the block, m.
    pub rollout_step: f64,
    /// Gap kept between the pusher disk and the block while travelling,
    /// and the stand-off of a push's start point from its face, m.
    pub clearance: f64,
    /// How far ahead of the pusher each travel target lies, m (per
    /// decision, so this sets the travel speed).
    pub travel_step: f64,
    /// How far ahead of the pusher each push target lies, m.
    pub push_step: f64,
    /// Spacing of sampled push start points along the faces, m.
    pub contact_spacing: f64,
    /// Number of push directions per start point, spread over
    /// ±[`Self::push_angle`] around the face's inward normal.
    pub push_angles: usize,
    /// See [`Self::push_angles`], rad.
    pub push_angle: f64,
    /// Number of push directions tried from the pusher's own position when
    /// it is at the block, spread over ±[`Self::continue_angle`].
    pub continue_angles: usize,
    /// See [`Self::continue_angles`], rad.
    pub continue_angle: f64,
    /// Jitter of sampled positions (fraction of the spacing) and angles
    /// (fraction of the angular spacing), 0..=1.
    pub jitter: f64,
    /// Longest push evaluated, m (after contact).
    pub max_push: f64,
    /// Time added to every candidate's duration in the progress rate (see
    /// [`rollout::LogErrorRate`]), s: keeps tiny pushes from winning on
    /// noise.
    pub min_time: f64,
    /// Extra time charged for a travel (the arm's acceleration and the stop
    /// before the push), s.
    pub travel_overhead: f64,
    /// Weight of rotation in the pose error: a rotation Δθ counts like a
    /// displacement of `rotation_radius · √(2(1 − cos Δθ))`, m.
    pub rotation_radius: f64,
    /// Added to the pose error inside the log of the score, m: below this
    /// the planner stops caring about further precision.
    pub error_floor: f64,
    /// Coverage the planner counts as solved (above the task's 0.95, as a
    /// margin against rollout error).
    pub success_coverage: f64,
    /// A travel has arrived when the pusher is this close to the push's
    /// start, m.
    pub arrive_tolerance: f64,
    /// A push is over when the pusher is this close to its end, m.
    pub done_tolerance: f64,
    /// A travel is re-planned when the block moved this much since the
    /// plan, m; a turn counts as the arc it sweeps 60 mm from the origin
    /// (the T's size).
    pub replan_shift: f64,
    /// Plan from scratch at every decision, with the same candidate jitter
    /// each time, instead of carrying a push plan between decisions. The
    /// target is then a function of the measured state (and the seed), not
    /// of a hidden plan: what a policy that sees only observations can
    /// imitate. Costs one planning (10-30 ms) per decision.
    pub replan_every_decision: bool,
}

impl Default for ExpertParams {
    fn default() -> Self {
        Self {
            rollout_dt: 0.01,
            rollout_step: 0.002,
            clearance: 0.010,
            travel_step: 0.025,
            push_step: 0.015,
            contact_spacing: 0.010,
            push_angles: 3,
            push_angle: 30f64.to_radians(),
            continue_angles: 7,
            continue_angle: 60f64.to_radians(),
            jitter: 1.0,
            max_push: 0.06,
            min_time: 0.2,
            travel_overhead: 0.3,
            rotation_radius: 0.062,
            error_floor: 0.0005,
            success_coverage: 0.96,
            arrive_tolerance: 0.004,
            done_tolerance: 0.001,
            replan_shift: 0.001,
            replan_every_decision: false,
        }
    }
}

/// An [`ExpertParams`] field outside its allowed range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("expert parameter `{field}` = {value} is out of range: must be {allowed}")]
pub struct InvalidExpertParam {
    pub field: &'static str,
    pub value: f64,
    pub allowed: &'static str,
}

impl ExpertParams {
    /// Checks every field (the first bad one is reported).
    pub fn validate(&self) -> Result<(), InvalidExpertParam> {
        let check = |ok: bool, field, value: f64, allowed| {
            if ok {
                Ok(())
            } else {
                Err(InvalidExpertParam {
                    field,
                    value,
                    allowed,
                })
            }
        };
        let pos = |v: f64| v.is_finite() && v > 0.0;
        let nonneg = |v: f64| v.is_finite() && v >= 0.0;
        check(
            pos(self.rollout_dt) && self.rollout_dt <= 0.1,
            "rollout_dt",
            self.rollout_dt,
            "in (0, 0.1] s",
        )?;
        check(
            pos(self.rollout_step) && self.rollout_step <= 0.01,
            "rollout_step",
            self.rollout_step,
            "in (0, 0.01] m",
        )?;
        check(
            pos(self.clearance) && self.clearance <= 0.05,
            "clearance",
            self.clearance,
            "in (0, 0.05] m",
        )?;
        check(
            pos(self.travel_step) && self.travel_step <= 0.1,
            "travel_step",
            self.travel_step,
            "in (0, 0.1] m",
        )?;
        check(
            pos(self.push_step) && self.push_step <= 0.1,
            "push_step",
            self.push_step,
            "in (0, 0.1] m",
        )?;
        check(
            self.contact_spacing.is_finite() && self.contact_spacing >= 0.002,
            "contact_spacing",
            self.contact_spacing,
            ">= 0.002 m",
        )?;
        check(
            (1..=64).contains(&self.push_angles),
            "push_angles",
            self.push_angles as f64,
            "in 1..=64",
        )?;
        check(
            nonneg(self.push_angle) && self.push_angle < 1.5,
            "push_angle",
            self.push_angle,
            "in [0, 1.5) rad",
        )?;
        check(
            self.continue_angles <= 64,
            "continue_angles",
            self.continue_angles as f64,
            "in 0..=64",
        )?;
        check(
            nonneg(self.continue_angle) && self.continue_angle < 1.5,
            "continue_angle",
            self.continue_angle,
            "in [0, 1.5) rad",
        )?;
        check(
            (0.0..=1.0).contains(&self.jitter),
            "jitter",
            self.jitter,
            "in [0, 1]",
        )?;
        check(
            pos(self.max_push) && self.max_push <= 0.3,
            "max_push",
            self.max_push,
            "in (0, 0.3] m",
        )?;
        check(
            pos(self.min_time),
            "min_time",
            self.min_time,
            "finite and > 0",
        )?;
        check(
            nonneg(self.travel_overhead),
            "travel_overhead",
            self.travel_overhead,
            "finite and >= 0",
        )?;
        check(
            nonneg(self.rotation_radius),
            "rotation_radius",
            self.rotation_radius,
            "finite and >= 0",
        )?;
        check(
            pos(self.error_floor),
            "error_floor",
            self.error_floor,
            "finite and > 0",
        )?;
        check(
            (0.0..=1.0).contains(&self.success_coverage),
            "success_coverage",
            self.success_coverage,
            "in [0, 1]",
        )?;
        check(
            pos(self.arrive_tolerance),
            "arrive_tolerance",
            self.arrive_tolerance,
            "finite and > 0",
        )?;
        check(
            pos(self.done_tolerance),
            "done_tolerance",
            self.done_tolerance,
            "finite and > 0",
        )?;
        check(
            pos(self.replan_shift),
            "replan_shift",
            self.replan_shift,
            "finite and > 0",
        )
    }
}

/// The physics of the expert's rollouts: the simulator's `physics` with the
/// tick replaced by [`ExpertParams::rollout_dt`], rapier every tick, and a
/// contact prediction distance that covers one rollout step.
pub fn rollout_physics(params: &ExpertParams, physics: &PhysicsParams) -> PhysicsParams {
    PhysicsParams {
        tick_dt: params.rollout_dt,
        ticks_per_step: 1,
        // Contacts must be found before the pusher's next step reaches the
        // block, and a rollout step is far longer than a 1 ms tick.
        prediction_distance: physics
            .prediction_distance
            .max(1.5 * params.rollout_step)
            .min(0.049),
        ..*physics
    }
}

/// Why [`Expert::try_new`] refused its arguments.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExpertError {
    #[error(transparent)]
    Params(#[from] InvalidExpertParam),
    #[error("rollout physics: {0}")]
    Physics(#[from] crate::physics::InvalidPhysicsParam),
}

/// One planned push: travel to `start` (unless the pusher is there), then
/// move along `dir` for `length`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Plan {
    start: [f64; 2],
    dir: [f64; 2],
    length: f64,
    /// The block pose the plan was made for.
    block: Pose2,
    /// Decisions spent executing it.
    age: u32,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Mode {
    Idle,
    Travel(Plan),
    Push(Plan),
}

/// What the expert is doing (after its latest decision).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// No plan (before the first decision, or no usable push was found).
    Idle,
    /// Travelling to the start of the planned push.
    Travel,
    /// Pushing.
    Push,
}

/// Counters of an [`Expert`] since construction.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ExpertStats {
    /// Calls of [`Expert::act`].
    pub decisions: u64,
    /// Decisions that planned a new push.
    pub plans: u64,
    /// Push rollouts run.
    pub rollouts: u64,
    /// Plans that found no usable push (the expert then held still).
    pub failed_plans: u64,
}

/// The privileged push-t expert; see the module docs.
pub struct Expert {
    params: ExpertParams,
    world: PushTWorld,
    travel: TravelPlanner,
    seed: u64,
    rng: ChaCha8Rng,
    mode: Mode,
    last_target: [f64; 2],
    stats: ExpertStats,
}

impl Expert {
    /// An expert whose rollouts use `physics` (the simulator's parameters;
    /// the tick is replaced by [`ExpertParams::rollout_dt`]) and whose
    /// sampling is seeded by `seed`.
    ///
    /// # Panics
    /// On invalid parameters; see [`Self::try_new`].
    pub fn new(params: ExpertParams, physics: &PhysicsParams, seed: u64) -> Self {
        match Self::try_new(params, physics, seed) {
            Ok(e) => e,
            Err(e) => panic!("Expert::new: {e}"),
        }
    }

    /// Like [`Self::new`], with a typed error.
    pub fn try_new(
        params: ExpertParams,
        physics: &PhysicsParams,
        seed: u64,
    ) -> Result<Self, ExpertError> {
        params.validate()?;
        let rollout_physics = rollout_physics(&params, physics);
        let world = PushTWorld::try_new(&rollout_physics)?;
        Ok(Self {
            params,
            world,
            travel: TravelPlanner::new(
                PUSHER_RADIUS + params.clearance,
                PUSHER_RADIUS + 0.5 * params.clearance,
            ),
            seed,
            rng: ChaCha8Rng::seed_from_u64(seed),
            mode: Mode::Idle,
            last_target: [0.5 * TABLE_SIZE; 2],
            stats: ExpertStats::default(),
        })
    }

    /// Forgets the current plan and restarts the random stream from the
    /// seed, so an episode's actions depend only on the seed and the states.
    pub fn reset(&mut self) {
        self.mode = Mode::Idle;
        self.last_target = [0.5 * TABLE_SIZE; 2];
        self.rng = ChaCha8Rng::seed_from_u64(self.seed);
    }

    /// Like [`Self::reset`] with a new seed.
    pub fn reset_with_seed(&mut self, seed: u64) {
        self.seed = seed;
        self.reset();
    }

    pub fn params(&self) -> &ExpertParams {
        &self.params
    }

    pub fn stats(&self) -> &ExpertStats {
        &self.stats
    }

    /// What the latest decision is doing.
    pub fn phase(&self) -> Phase {
        match self.mode {
            Mode::Idle => Phase::Idle,
            Mode::Travel(_) => Phase::Travel,
            Mode::Push(_) => Phase::Push,
        }
    }

    /// The push being travelled to or executed: start, unit direction and
    /// length (table frame, m).
    pub fn current_push(&self) -> Option<([f64; 2], [f64; 2], f64)> {
        match self.mode {
            Mode::Idle => None,
            Mode::Travel(p) | Mode::Push(p) => Some((p.start, p.dir, p.length)),
        }
    }

    /// One 10 Hz decision: the pusher target (table frame, metres) to hold
    /// for the next 100 ms, given the measured block pose and pusher
    /// position (metres, radians) and the goal.
    ///
    /// Non-finite inputs (a corrupt measurement) drop the plan and repeat
    /// the previous target (the table centre before the first), so the
    /// output is always a finite point on the table.
    pub fn act(&mut self, block: Pose2, pusher_xy: [f64; 2], goal: Pose2) -> [f64; 2] {
        self.stats.decisions += 1;
        if !(block.is_finite() && goal.is_finite() && pusher_xy.iter().all(|v| v.is_finite())) {
            self.mode = Mode::Idle;
            return self.last_target;
        }
        let t = self.decide(&block, pusher_xy, &goal);
        self.last_target = [t[0].clamp(0.0, TABLE_SIZE), t[1].clamp(0.0, TABLE_SIZE)];
        self.last_target
    }

    fn decide(&mut self, block: &Pose2, p: [f64; 2], goal: &Pose2) -> [f64; 2] {
        if self.params.replan_every_decision {
            self.mode = Mode::Idle;
            self.rng = ChaCha8Rng::seed_from_u64(self.seed);
        }
        let mut planned = false;
        loop {
            match self.mode {
                Mode::Travel(mut plan) => {
                    // The push was planned for the block where it was: if
                    // the travel grazed it, plan again. A travel that takes
                    // over 8 s is lost: plan again too.
                    let moved = dist(plan.block.xy(), block.xy()) > self.params.replan_shift
                        || (plan.block.theta - block.theta).abs() * 0.06 > self.params.replan_shift;
                    if moved || plan.age > 80 {
                        self.mode = Mode::Idle;
                        continue;
                    }
                    if dist(p, plan.start) < self.params.arrive_tolerance {
                        plan.age = 0;
                        self.mode = Mode::Push(plan);
                        continue;
                    }
                    self.travel.prepare(block, p);
                    match self.travel.point_along(plan.start, self.params.travel_step) {
                        Some(t) => {
                            plan.age += 1;
                            self.mode = Mode::Travel(plan);
                            return t;
                        }
                        None => {
                            self.mode = Mode::Idle;
                            continue;
                        }
                    }
                }
                Mode::Push(mut plan) => {
                    let s = dot(sub(p, plan.start), plan.dir);
                    let max_age = 20 + (plan.length / self.params.push_step).ceil() as u32 * 2;
                    if s >= plan.length - self.params.done_tolerance || plan.age > max_age {
                        self.mode = Mode::Idle;
                        continue;
                    }
                    plan.age += 1;
                    self.mode = Mode::Push(plan);
                    let along = (s.max(0.0) + self.params.push_step).min(plan.length);
                    return add(plan.start, scale(plan.dir, along));
                }
                Mode::Idle => {
                    if planned {
                        // Nothing to do (no usable push): hold still.
                        return p;
                    }
                    planned = true;
                    self.mode = match self.plan(block, p, goal) {
                        Some((plan, true)) => Mode::Push(plan),
                        Some((plan, false)) => Mode::Travel(plan),
                        None => {
                            self.stats.failed_plans += 1;
                            Mode::Idle
                        }
                    };
                }
            }
        }
    }

    /// Plans the next push. Returns it and whether it starts where the
    /// pusher is (no travel).
    fn plan(&mut self, block: &Pose2, p: [f64; 2], goal: &Pose2) -> Option<(Plan, bool)> {
        self.stats.plans += 1;
        let prm = self.params;
        let error = PoseError::new(*goal, prm.rotation_radius);
        let push_speed = prm.push_step / DECISION_PERIOD;
        let travel_speed = prm.travel_step / DECISION_PERIOD;
        let log_e0 = (error.of(block) + prm.error_floor).ln();
        let score = |lead_time: f64| LogErrorRate {
            error: &error,
            log_e0,
            floor: prm.error_floor,
            min_time: prm.min_time,
            lead_time,
            push_speed,
            // Coverage > 0.95 needs E below ~3 mm; the bound only saves
            // polygon clipping on hopeless poses.
            success_check_below: 0.008,
            success_coverage: prm.success_coverage,
        };
        let mut best: Option<(PushOutcome, Push, bool)> = None;
        let mut consider = |o: Option<PushOutcome>, push: Push, here: bool| {
            if let Some(o) = o
                && best.is_none_or(|(b, _, _)| o.score < b.score)
            {
                best = Some((o, push, here));
            }
        };

        // Pushes from where the pusher stands, when it is at the block.
        let gap = distance_to_block(block, p) - PUSHER_RADIUS;
        if gap < prm.clearance + 0.005 && prm.continue_angles > 0 {
            let (_, out) = nearest_on_block(block, p);
            let inward = scale(out, -1.0);
            let n = prm.continue_angles;
            let spacing = if n > 1 {
                2.0 * prm.continue_angle / (n - 1) as f64
            } else {
                0.0
            };
            let sc = score(0.0);
            for k in 0..n {
                let jitter = self.rng.random_range(-0.5..=0.5) * prm.jitter * spacing;
                let angle = if n > 1 {
                    -prm.continue_angle + spacing * k as f64
                } else {
                    0.0
                } + jitter;
                let push = Push {
                    start: p,
                    dir: rotate(inward, angle),
                    max_length: gap.max(0.0) / angle.cos().max(0.3) + prm.max_push,
                };
                self.stats.rollouts += 1;
                let o = evaluate(&mut self.world, block, &push, prm.rollout_step, &sc);
                consider(o, push, true);
            }
        }

        // Pushes from sampled start points on every face, after a travel.
        self.travel.prepare(block, p);
        let standoff = PUSHER_RADIUS + prm.clearance;
        let n_ang = prm.push_angles;
        let ang_spacing = if n_ang > 1 {
            2.0 * prm.push_angle / (n_ang - 1) as f64
        } else {
            0.0
        };
        for face in FACES {
            let along = sub(face.b, face.a);
            let len = geometry::norm(along);
            let unit = scale(along, 1.0 / len);
            let mut t = self.rng.random_range(0.0..1.0) * prm.jitter * prm.contact_spacing
                + 0.5 * (1.0 - prm.jitter) * prm.contact_spacing;
            while t < len {
                let contact = add(face.a, scale(unit, t));
                t += prm.contact_spacing;
                let start = block.transform_point(add(contact, scale(face.normal, standoff)));
                if !on_table(start, 0.0) || distance_to_block(block, start) < standoff - 1e-4 {
                    continue;
                }
                let Some(travel) = self.travel.length_to(start) else {
                    continue;
                };
                let sc = score(travel / travel_speed + prm.travel_overhead);
                for k in 0..n_ang {
                    let jitter = self.rng.random_range(-0.5..=0.5) * prm.jitter * ang_spacing;
                    let angle = if n_ang > 1 {
                        -prm.push_angle + ang_spacing * k as f64
                    } else {
                        0.0
                    } + jitter;
                    let dir_body = rotate(scale(face.normal, -1.0), angle);
                    let push = Push {
                        start,
                        dir: block.rotate_vector(dir_body),
                        max_length: prm.clearance / angle.cos().max(0.3) + prm.max_push,
                    };
                    self.stats.rollouts += 1;
                    let o = evaluate(&mut self.world, block, &push, prm.rollout_step, &sc);
                    consider(o, push, false);
                }
            }
        }

        let (o, push, here) = best?;
        Some((
            Plan {
                start: push.start,
                dir: push.dir,
                length: o.length,
                block: *block,
                age: 0,
            },
            here,
        ))
    }
}
