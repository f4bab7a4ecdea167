//! MPPI on a known analytic model (a block pushed directly by a point
//! pusher) and on the learned runtime: it reaches a target, the warm start
//! shifts the plan, NaN rollouts are discarded, bounds hold, a seed fixes
//! the result, and a replan never allocates.

use ndap_config::MppiConfig;
use ndap_models::dynamics::{BatchDynamics, DynamicsRuntime, DynamicsWeights, Normaliser};
use ndap_models::kernels::Isa;
use ndap_models::mppi::{ACTION_MAX_MM, ACTION_MIN_MM, Mppi, MppiError, MppiPlanner};
use ndap_models::obs::TaskState;
use ndap_models::planner::{ActionChunk, PlanError, PlanInput, PlanOutcome, Planner};
use ndap_rt::alloc_count::{CountingAllocator, thread_allocations};
use ndap_rt::task::Pose2;

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

/// The known analytic model: the pusher (a 15 mm disk) goes exactly to its
/// target, in 5 mm sub-steps; wherever it overlaps the T, the T is
/// translated straight out of it along the contact normal (no rotation, no
/// friction): a block "pushed directly".
struct PointPush {
    capacity: usize,
    /// When set, every rollout step whose target lies right of this x (mm)
    /// returns NaN (a model that blows up in part of the state space).
    poison_right_of: Option<f32>,
}

const RADIUS: f32 = 15.0;
const RECTS: [[f32; 4]; 2] = [[-60.0, 60.0, 0.0, 30.0], [-15.0, 15.0, 30.0, 120.0]];

/// Moves the block out of a pusher at `p`.
fn separate(b: &mut [f32; 2], theta: f32, p: [f32; 2]) {
    let (sn, c) = theta.sin_cos();
    for _ in 0..2 {
        let d = [p[0] - b[0], p[1] - b[1]];
        let q = [c * d[0] + sn * d[1], -sn * d[0] + c * d[1]];
        let (mut best, mut dist) = ([0.0f32; 2], f32::INFINITY);
        for r in RECTS {
            let cl = [q[0].clamp(r[0], r[1]), q[1].clamp(r[2], r[3])];
            let e = (q[0] - cl[0]).hypot(q[1] - cl[1]);
            if e < dist {
                (best, dist) = (cl, e);
            }
        }
        if !(1e-6..RADIUS).contains(&dist) {
            return;
        }
        let nl = [(q[0] - best[0]) / dist, (q[1] - best[1]) / dist];
        let n = [c * nl[0] - sn * nl[1], sn * nl[0] + c * nl[1]];
        let pen = RADIUS - dist;
        b[0] -= n[0] * pen;
        b[1] -= n[1] * pen;
    }
}

fn point_push(s: &[f32; 5], a: &[f32; 2]) -> [f32; 5] {
    let mut b = [s[0], s[1]];
    let (p0, len) = ([s[3], s[4]], (a[0] - s[3]).hypot(a[1] - s[4]));
    let n = ((len / 5.0).ceil() as usize).max(1);
    for i in 1..=n {
        let f = i as f32 / n as f32;
        separate(
            &mut b,
            s[2],
            [p0[0] + f * (a[0] - p0[0]), p0[1] + f * (a[1] - p0[1])],
        );
    }
    [b[0], b[1], s[2], a[0], a[1]]
}

impl BatchDynamics for PointPush {
    fn capacity(&self) -> usize {
        self.capacity
    }

    fn step_batch(&mut self, states: &[[f32; 5]], actions: &[[f32; 2]], next: &mut [[f32; 5]]) {
        for i in 0..states.len() {
            next[i] = point_push(&states[i], &actions[i]);
            if self.poison_right_of.is_some_and(|x| actions[i][0] > x) {
                next[i][0] = f32::NAN;
            }
        }
    }
}

/// The defaults, with the approach weight these analytic cases were
/// written for (the shipped 3.0 is tuned for the simulator, where the
/// pusher starts far from the block; here it starts next to it), and plain
/// MPPI: the cases that test push primitives turn them on themselves.
fn cfg() -> MppiConfig {
    MppiConfig {
        // The toy model's scenarios (80 replans to a target, 60 into a
        // corner) are sized for a 12-step horizon; the shipped default is
        // tuned for the learned model, not for these mechanics.
        horizon_steps: 12,
        weight_approach: 0.2,
        primitives: 0,
        ..MppiConfig::default()
    }
}

fn mppi(cfg: &MppiConfig) -> Mppi<PointPush> {
    let model = PointPush {
        capacity: cfg.samples as usize,
        poison_right_of: None,
    };
    Mppi::new(cfg, model).unwrap()
}

const TARGET: [f32; 3] = [256.0, 256.0, std::f32::consts::FRAC_PI_4];

/// Closed loop on the true point-push physics for `ticks`; returns the
/// final state and every plan's first action.
fn run(
    m: &mut Mppi<PointPush>,
    mut s: [f32; 5],
    target: &[f32; 3],
    ticks: usize,
) -> ([f32; 5], Vec<[f32; 2]>) {
    let mut firsts = Vec::new();
    for _ in 0..ticks {
        let a = m.replan(&s, target).unwrap()[0];
        firsts.push(a);
        s = point_push(&s, &a);
    }
    (s, firsts)
}

#[test]
fn mppi_pushes_a_point_block_to_the_target() {
    let mut m = mppi(&cfg());
    // The pusher starts 80 mm off the block: it must come to the block
    // (approach term), find the faces whose pushes lead to the target and
    // push (pose term) until the T sits on it.
    let start = [180.0, 190.0, TARGET[2], 60.0, 120.0];
    let d0 = (start[0] - TARGET[0]).hypot(start[1] - TARGET[1]);
    let (end, _) = run(&mut m, start, &TARGET, 80);
    let d = (end[0] - TARGET[0]).hypot(end[1] - TARGET[1]);
    println!("final {end:?}: {d:.2} mm from the target");
    assert!(
        d < 8.0,
        "block {d:.1} mm from the target (started {d0:.1} mm away)"
    );
    assert_eq!(m.stats().replans, 80);
    assert_eq!(m.stats().non_finite, 0);
    assert!(m.stats().last_ess >= 1.0 && m.stats().last_ess <= 256.0);
}

#[test]
fn the_warm_start_shifts_the_previous_plan() {
    let mut c = cfg();
    c.seed = 3;
    let mut m = mppi(&c);
    let start = [180.0, 190.0, TARGET[2], 60.0, 120.0];
    let (s, _) = run(&mut m, start, &TARGET, 6);
    let plan = m.plan().to_vec();
    let h = plan.len();
    assert_eq!(h, 12);
    // Without noise every sample is the (shifted) plan, so a replan must
    // return exactly the previous plan moved one step, its last action
    // repeated.
    m.set_noise_sigma_mm(0.0);
    let next = m.replan(&s, &TARGET).unwrap().to_vec();
    for t in 0..h {
        let want = plan[(t + 1).min(h - 1)];
        let got = next[t];
        assert!(
            (got[0] - want[0]).abs() < 1e-3 && (got[1] - want[1]).abs() < 1e-3,
            "step {t}: {got:?} vs {want:?}"
        );
    }
    // A cold start has nothing to shift: it holds the pusher.
    m.reset();
    let cold = m.replan(&s, &TARGET).unwrap().to_vec();
    assert!(
        cold.iter()
            .all(|a| (a[0] - s[3]).abs() < 1e-3 && (a[1] - s[4]).abs() < 1e-3),
        "{cold:?}"
    );
    // `shift_plan` on its own does the same shift.
    let mut m = mppi(&c);
    run(&mut m, start, &TARGET, 3);
    let before = m.plan().to_vec();
    m.shift_plan();
    let after = m.plan();
    assert_eq!(&after[..h - 1], &before[1..]);
    assert_eq!(after[h - 1], before[h - 1]);
}

#[test]
fn a_committed_step_is_kept_exactly_and_the_rest_is_replanned() {
    let start = [180.0, 190.0, TARGET[2], 60.0, 120.0];
    for primitives in [0, 16] {
        let c = MppiConfig {
            committed_steps: 1,
            primitives,
            seed: 5,
            ..cfg()
        };
        let mut m = mppi(&c);
        let (s, _) = run(&mut m, start, &TARGET, 6);
        let plan = m.plan().to_vec();
        let next = m.replan(&s, &TARGET).unwrap().to_vec();
        // The step the servo executes while this replan runs: the previous
        // plan's second, bit for bit, in every sample and so in the plan.
        assert_eq!(next[0], plan[1], "primitives {primitives}");
        // The steps after it are planned, not only shifted.
        assert!(
            (1..next.len() - 1).any(|t| next[t] != plan[t + 1]),
            "primitives {primitives}: the replan changed nothing"
        );
    }
    // Without the setting the first step is replanned too.
    let mut m = mppi(&MppiConfig { seed: 5, ..cfg() });
    let (s, _) = run(&mut m, start, &TARGET, 6);
    let plan = m.plan().to_vec();
    let next = m.replan(&s, &TARGET).unwrap().to_vec();
    assert_ne!(next[0], plan[1]);
}

#[test]
fn a_nan_rollout_discards_the_replan_keeps_the_plan_and_counts() {
    let mut m = mppi(&cfg());
    // Block right of the pusher, target further right: the good pushes
    // lead right, into the poisoned region.
    let s = [250.0, 256.0, 0.0, 200.0, 256.0];
    let target = [330.0, 256.0, 0.0];
    m.replan(&s, &target).unwrap();
    let kept = m.plan().to_vec();
    m.model_mut().poison_right_of = Some(200.0);
    assert_eq!(m.replan(&s, &target), Err(MppiError::NonFinite));
    assert_eq!(m.plan(), &kept[..]);
    assert_eq!(m.stats().non_finite, 1);
    assert_eq!(m.stats().replans, 1);
    // Healthy again: replanning resumes from the kept plan.
    m.model_mut().poison_right_of = None;
    m.replan(&s, &target).unwrap();
    assert_eq!(m.stats().replans, 2);
    // A bad state is refused before any rollout and is not a NaN rollout.
    let bad = [f32::NAN, 256.0, 0.0, 200.0, 256.0];
    assert_eq!(m.replan(&bad, &target), Err(MppiError::BadState));
    assert_eq!(m.stats().non_finite, 1);

    // Through the Planner interface: an error, and the chunk untouched.
    let model = PointPush {
        capacity: 256,
        poison_right_of: Some(200.0),
    };
    let mut p = MppiPlanner::new(
        Mppi::new(&cfg(), model).unwrap(),
        Pose2::new(0.33, 0.256, 0.0),
        4,
    )
    .unwrap();
    let mut chunk = ActionChunk::default();
    let input = PlanInput {
        state: TaskState::from_row(&s),
        tick: 0,
    };
    assert_eq!(p.step(&input, &mut chunk), Err(PlanError::NonFinite));
    assert_eq!(chunk, ActionChunk::default());
}

#[test]
fn every_plan_respects_the_step_bound_and_the_table() {
    let mut c = cfg();
    c.max_step_mm = 15.0;
    c.noise_sigma_mm = 60.0; // wild samples, so the bounds have work to do
    // Selective (2 % of each iteration's cost spread): the update follows
    // the best samples, which run at the bound, instead of averaging
    // saturated samples of many directions into a shorter step.
    c.temperature = 0.02;
    let mut m = mppi(&c);
    // The block in a far corner with its target off the table: the plans
    // rush at the block as fast as allowed and then push into the corner.
    let target = [500.0, 500.0, 0.3];
    let mut s = [440.0, 440.0, 0.3, 60.0, 100.0];
    let mut prev = [s[3], s[4]];
    let mut at_limit = 0;
    for tick in 0..60 {
        let plan = m.replan(&s, &target).unwrap().to_vec();
        let mut p = prev;
        for (t, a) in plan.iter().enumerate() {
            let step = (a[0] - p[0]).hypot(a[1] - p[1]);
            assert!(step <= 15.0 + 1e-3, "tick {tick} step {t}: {step} mm");
            at_limit += usize::from(step > 12.0);
            assert!(
                a.iter()
                    .all(|v| (ACTION_MIN_MM..=ACTION_MAX_MM).contains(v)),
                "tick {tick} step {t}: {a:?} off the table"
            );
            p = *a;
        }
        prev = plan[0];
        s = point_push(&s, &plan[0]);
    }
    // The bound was doing work: many plan steps ran close to the limit (an
    // average of saturated samples is a little shorter than each).
    assert!(
        at_limit > 100,
        "{at_limit} of 720 plan steps near the step limit"
    );
    // And the block really went for the off-table target.
    assert!(s[0] > 480.0 && s[1] > 480.0, "{s:?}");
}

#[test]
fn a_seed_fixes_the_plans_and_another_seed_changes_them() {
    let start = [180.0, 190.0, TARGET[2], 60.0, 120.0];
    let mut c = cfg();
    c.seed = 11;
    let (_, a) = run(&mut mppi(&c), start, &TARGET, 10);
    let (_, b) = run(&mut mppi(&c), start, &TARGET, 10);
    assert_eq!(a, b);
    c.seed = 12;
    let (_, other) = run(&mut mppi(&c), start, &TARGET, 10);
    assert_ne!(a, other);
    // `reset` restarts the stream: the same plans again.
    let mut m = mppi(&MppiConfig { seed: 11, ..cfg() });
    run(&mut m, start, &TARGET, 4);
    m.reset();
    let (_, again) = run(&mut m, start, &TARGET, 10);
    assert_eq!(a, again);
}

#[test]
fn bad_configs_are_refused_by_field() {
    let m = PointPush {
        capacity: 64,
        poison_right_of: None,
    };
    let err = Mppi::new(&cfg(), m).err().unwrap().to_string();
    assert!(err.contains("mppi.samples") && err.contains("64"), "{err}");
    // (a bad setting, the field its error names, a value it quotes)
    let cases = [
        (
            MppiConfig {
                temperature: 0.0,
                ..cfg()
            },
            "mppi.temperature",
            "0",
        ),
        // Sample 0 is the current plan: at most K − 1 primitives.
        (
            MppiConfig {
                primitives: 256,
                ..cfg()
            },
            "mppi.primitives",
            "256",
        ),
        // A replan that commits to its whole horizon plans nothing.
        (
            MppiConfig {
                committed_steps: 12,
                ..cfg()
            },
            "mppi.committed_steps",
            "12",
        ),
    ];
    for (c, field, value) in cases {
        let m = PointPush {
            capacity: 256,
            poison_right_of: None,
        };
        let err = Mppi::new(&c, m).err().unwrap().to_string();
        assert!(err.contains(field) && err.contains(value), "{err}");
    }
}

#[test]
fn a_replan_on_the_learned_runtime_never_allocates_on_every_path() {
    for isa in Isa::available() {
        replan_never_allocates(isa);
    }
}

fn replan_never_allocates(isa: Isa) {
    for primitives in [0, 32] {
        replan_never_allocates_with(isa, primitives);
    }
}

fn replan_never_allocates_with(isa: Isa, primitives: u32) {
    let w = DynamicsWeights::random_init(&[256, 256], Normaliser::identity(), 4);
    let c = MppiConfig {
        primitives,
        ..cfg()
    };
    let m = Mppi::new(&c, DynamicsRuntime::with_isa(&w, c.samples as usize, isa)).unwrap();
    let mut planner = MppiPlanner::towards_goal(m, 4).unwrap();
    let mut chunk = ActionChunk::default();
    let mut input = PlanInput {
        state: TaskState {
            block: Pose2::new(0.2, 0.3, 0.4),
            pusher_xy: [0.15, 0.2],
        },
        tick: 0,
    };
    assert_eq!(planner.step(&input, &mut chunk), Ok(PlanOutcome::NewChunk));
    let before = thread_allocations();
    for tick in 1..=10 {
        input.tick = tick;
        input.state.pusher_xy[0] += 0.002;
        assert_eq!(planner.step(&input, &mut chunk), Ok(PlanOutcome::NewChunk));
    }
    assert_eq!(
        thread_allocations() - before,
        0,
        "{isa}, {primitives} primitives: allocations in 10 replans"
    );
    assert_eq!(chunk.len, 4);
    assert!(chunk.is_valid(0.512, 0.0));
    // The chunk is the head of the plan, in metres.
    let plan = planner.mppi().plan();
    for (t, a) in chunk.targets().iter().zip(plan) {
        assert!((t[0] - f64::from(a[0]) * 1e-3).abs() < 1e-9);
    }
}

#[test]
fn a_plan_the_pusher_has_left_behind_is_dropped() {
    let mut m = mppi(&cfg());
    let start = [180.0, 190.0, TARGET[2], 60.0, 120.0];
    run(&mut m, start, &TARGET, 5);
    // Something else moved the pusher 200 mm: the first target must be
    // bounded from where the pusher is, not from the old plan.
    let moved = [180.0, 190.0, TARGET[2], 300.0, 400.0];
    let a = m.replan(&moved, &TARGET).unwrap()[0];
    let step = (a[0] - 300.0).hypot(a[1] - 400.0);
    assert!(step <= 25.0 + 1e-3, "first step {step} mm from the pusher");
}

#[test]
fn mppi_pushes_a_point_block_into_the_support_region() {
    use ndap_models::mppi::RegionGoal;
    use ndap_models::region::SupportRegion;
    // R: a ±10 mm, ±10° box around (300 mm, 300 mm, 45°), 5 mm margin. The
    // point push cannot turn the block, so the start has R's angle; what
    // is tested is that the distance to R (not to s_R) drives the block in.
    let mut corners = Vec::new();
    for x in [290.0, 310.0] {
        for y in [290.0, 310.0] {
            for t in [35.0f64, 55.0] {
                corners.push(Pose2::new(x * 1e-3, y * 1e-3, t.to_radians()));
            }
        }
    }
    let goal = RegionGoal::new(SupportRegion::from_poses(&corners, 5.0).unwrap()).unwrap();
    let mut m = mppi(&cfg());
    let mut s = [200.0, 210.0, std::f32::consts::FRAC_PI_4, 80.0, 140.0];
    let inside = |s: &[f32; 5]| {
        let b = TaskState::from_row(s).block;
        goal.region().contains(&b, 0.0)
    };
    let entered = (0..100).find(|_| {
        let a = m.replan_into(&s, &goal).unwrap()[0];
        s = point_push(&s, &a);
        inside(&s)
    });
    let d = goal.region().distance_mm(&TaskState::from_row(&s).block);
    assert!(
        entered.is_some(),
        "never entered R in 100 ticks: {d:.1} scaled mm from the hull at {s:?}"
    );
    assert_eq!(m.stats().non_finite, 0);
}

/// R for the point-push cases: a ±10 mm, ±10° box around (x, y mm, 45°)
/// with a 5 mm margin.
fn point_region(x0: f64, y0: f64) -> ndap_models::mppi::RegionGoal {
    use ndap_models::mppi::RegionGoal;
    use ndap_models::region::SupportRegion;
    let mut corners = Vec::new();
    for x in [x0 - 10.0, x0 + 10.0] {
        for y in [y0 - 10.0, y0 + 10.0] {
            for t in [35.0f64, 55.0] {
                corners.push(Pose2::new(x * 1e-3, y * 1e-3, t.to_radians()));
            }
        }
    }
    RegionGoal::new(SupportRegion::from_poses(&corners, 5.0).unwrap()).unwrap()
}

/// Ticks until the block enters `goal` (None: not within `ticks`).
fn ticks_into_region(
    m: &mut Mppi<PointPush>,
    goal: &ndap_models::mppi::RegionGoal,
    mut s: [f32; 5],
    ticks: usize,
) -> Option<usize> {
    (0..ticks).find(|_| {
        let a = m.replan_into(&s, goal).unwrap()[0];
        s = point_push(&s, &a);
        goal.region().contains(&TaskState::from_row(&s).block, 0.0)
    })
}

#[test]
fn push_primitives_take_the_pusher_around_the_block_to_the_far_side() {
    // R lies right of the block and the pusher starts right of it too, on
    // the wrong side: the block can only get there after the pusher has
    // gone around it.
    let goal = point_region(330.0, 200.0);
    let start = [200.0, 200.0, std::f32::consts::FRAC_PI_4, 330.0, 260.0];
    let mut with = mppi(&MppiConfig {
        primitives: 32,
        ..cfg()
    });
    let entered = ticks_into_region(&mut with, &goal, start, 60);
    assert!(
        with.stats().primitive_wins > 0,
        "no primitive was ever adopted"
    );
    let entered = entered.expect("with primitives the block enters R within 60 ticks");
    let mut without = mppi(&cfg());
    let plain = ticks_into_region(&mut without, &goal, start, 60);
    assert!(
        plain.is_none_or(|t| t > entered),
        "primitives should get there first: {entered} ticks against {plain:?}"
    );
}

#[test]
fn with_the_shipped_approach_weight_the_planner_goes_around_instead_of_hovering() {
    // The block with R on each of its four sides, and the pusher next to
    // each of six faces, the wrong ones included: from a face that points
    // toward R hovering costs no approach at all, and R can only be
    // reached after a detour. Charged at every step, the detour cost more
    // than staying put, and MPPI took up to 57 ticks or never got there
    // (2 of these 24 starts in 80 ticks); charged as the closest gap of the
    // horizon, a detour that ends in a push costs nothing extra, and every
    // start enters within 28 ticks.
    let shipped = MppiConfig::default();
    let cfg = MppiConfig {
        horizon_steps: shipped.horizon_steps,
        weight_approach: shipped.weight_approach,
        primitives: shipped.primitives,
        ..cfg()
    };
    let mut slow = Vec::new();
    for r in [[330.0, 200.0], [200.0, 330.0], [80.0, 200.0], [200.0, 80.0]] {
        let goal = point_region(r[0], r[1]);
        for p in [
            [262.0, 222.0],
            [180.0, 140.0],
            [140.0, 200.0],
            [200.0, 280.0],
            [240.0, 300.0],
            [300.0, 200.0],
        ] {
            let start = [200.0, 200.0, std::f32::consts::FRAC_PI_4, p[0], p[1]];
            let entered = ticks_into_region(&mut mppi(&cfg), &goal, start, 40);
            if entered.is_none() {
                slow.push((r, p));
            }
        }
    }
    assert!(
        slow.is_empty(),
        "not in R within 40 ticks (R's centre, pusher start): {slow:?}"
    );
}
