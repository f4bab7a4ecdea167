//! MPPI on a known analytic model (a block pushed directly by a point
//! pusher) and on the learned runtime: it reaches a target, the warm start
//! shifts the plan, NaN rollouts are discarded, bounds hold, a seed fixes
//! the result, and a replan never allocates.

use ndap_config::MppiConfig;
use ndap_models::dynamics::{BatchDynamics, DynamicsRuntime, DynamicsWeights, Normaliser};
use ndap_models::mppi::{ACTION_MAX_MM, ACTION_MIN_MM, Mppi, MppiError, MppiPlanner};
use ndap_models::obs::TaskState;
use ndap_models::planner::{ActionChunk, PlanError, PlanInput, PlanOutcome, Planner};
use ndap_rt::alloc_count::{CountingAllocator, thread_allocations};
use ndap_rt::task::Pose2;

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

/// The pusher goes exactly to its target; the block (its pose origin) is a
/// point kept `REACH` mm from the pusher: when the pusher comes closer, the
/// block is pushed straight away from it. The block never turns.
struct PointPush {
    capacity: usize,
    /// When set, every rollout step whose target lies right of x = 300 mm
    /// returns NaN (a model that blows up in part of the state space).
    poison_right_of: Option<f32>,
}

const REACH: f32 = 40.0;

fn point_push(s: &[f32; 5], a: &[f32; 2]) -> [f32; 5] {
    let (dx, dy) = (s[0] - a[0], s[1] - a[1]);
    let d = dx.hypot(dy);
    let (bx, by) = if d < REACH && d > 1e-6 {
        (a[0] + dx / d * REACH, a[1] + dy / d * REACH)
    } else {
        (s[0], s[1])
    };
    [bx, by, s[2], a[0], a[1]]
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

fn cfg() -> MppiConfig {
    MppiConfig::default()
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
fn run(m: &mut Mppi<PointPush>, mut s: [f32; 5], target: &[f32; 3], ticks: usize) -> ([f32; 5], Vec<[f32; 2]>) {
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
    // The pusher starts on the wrong side: it must go around the block
    // (approach term) and then push it toward the target (pose term).
    let start = [180.0, 190.0, TARGET[2], 120.0, 330.0];
    let d0 = (start[0] - TARGET[0]).hypot(start[1] - TARGET[1]);
    let (end, _) = run(&mut m, start, &TARGET, 80);
    let d = (end[0] - TARGET[0]).hypot(end[1] - TARGET[1]);
    assert!(d < 8.0, "block {d:.1} mm from the target (started {d0:.1} mm away)");
    assert_eq!(m.stats().replans, 80);
    assert_eq!(m.stats().non_finite, 0);
    assert!(m.stats().last_ess >= 1.0 && m.stats().last_ess <= 256.0);
}

#[test]
fn the_warm_start_shifts_the_previous_plan() {
    let mut c = cfg();
    c.seed = 3;
    let mut m = mppi(&c);
    let start = [180.0, 190.0, TARGET[2], 120.0, 330.0];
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
    assert!(cold.iter().all(|a| a == &[s[3], s[4]]), "{cold:?}");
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
    let mut m = mppi(&c);
    // A target in the corner: the best plans would leave the table.
    let target = [10.0, 10.0, 0.3];
    let mut s = [60.0, 60.0, 0.3, 200.0, 150.0];
    let mut prev = [s[3], s[4]];
    for tick in 0..40 {
        let plan = m.replan(&s, &target).unwrap().to_vec();
        let mut p = prev;
        for (t, a) in plan.iter().enumerate() {
            let step = (a[0] - p[0]).hypot(a[1] - p[1]);
            assert!(step <= 15.0 + 1e-3, "tick {tick} step {t}: {step} mm");
            assert!(
                a.iter().all(|v| (ACTION_MIN_MM..=ACTION_MAX_MM).contains(v)),
                "tick {tick} step {t}: {a:?} off the table"
            );
            p = *a;
        }
        prev = plan[0];
        s = point_push(&s, &plan[0]);
    }
    // It did push toward the corner, as far as the table allows.
    assert!(s[0] < 60.0 && s[1] < 60.0, "{s:?}");
}

#[test]
fn a_seed_fixes_the_plans_and_another_seed_changes_them() {
    let start = [180.0, 190.0, TARGET[2], 120.0, 330.0];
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
    let m = PointPush {
        capacity: 256,
        poison_right_of: None,
    };
    let c = MppiConfig {
        temperature: 0.0,
        ..cfg()
    };
    let err = Mppi::new(&c, m).err().unwrap().to_string();
    assert!(err.contains("mppi.temperature"), "{err}");
}

#[test]
fn a_replan_on_the_learned_runtime_never_allocates() {
    let w = DynamicsWeights::random_init(&[256, 256], Normaliser::identity(), 4);
    let c = cfg();
    let m = Mppi::new(&c, DynamicsRuntime::new(&w, c.samples as usize)).unwrap();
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
    assert_eq!(thread_allocations() - before, 0, "allocations in 10 replans");
    assert_eq!(chunk.len, 4);
    assert!(chunk.is_valid(0.512, 0.0));
    // The chunk is the head of the plan, in metres.
    let plan = planner.mppi().plan();
    for (t, a) in chunk.targets().iter().zip(plan) {
        assert!((t[0] - f64::from(a[0]) * 1e-3).abs() < 1e-9);
    }
}
