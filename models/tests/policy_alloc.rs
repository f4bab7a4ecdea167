//! The real-time rule for the diffusion planner: after construction, `step`
//! makes zero heap allocations — on ticks that only record the observation
//! and on ticks that sample a new chunk — for the 1-step and 2-step
//! distilled samplers and the 8-step DDIM teacher, on every kernel path
//! this CPU runs. No warm-up step is needed: the runtime warms its kernels
//! in its constructor.

use ndap_models::kernels::Isa;
use ndap_models::obs::TaskState;
use ndap_models::planner::{ActionChunk, PlanInput, PlanOutcome, Planner};
use ndap_models::policy::init::clone_varmap;
use ndap_models::policy::synthetic::synthetic_demos;
use ndap_models::policy::train::TrainLength;
use ndap_models::policy::{
    DiffusionPlanner, Parameterisation, SamplerKind, SamplerSpec, TrainOptions, TrainedPolicy,
    train_dp,
};
use ndap_rt::alloc_count::{CountingAllocator, thread_allocations};
use ndap_rt::task::Pose2;

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

/// Tick `tick` of a scripted episode: the block turning, the pusher moving.
fn moving(tick: u64) -> PlanInput {
    PlanInput {
        state: TaskState {
            block: Pose2::new(0.25, 0.25, 0.1 * tick as f64),
            pusher_xy: [0.1 + 0.002 * tick as f64, 0.3],
        },
        tick,
    }
}

#[test]
fn planner_steps_allocate_nothing_for_every_sampler() {
    // The counter sees this thread's allocations (so a zero below means something).
    let probe = thread_allocations();
    drop(std::hint::black_box(vec![1u8; 64]));
    assert_eq!(thread_allocations(), probe + 1);

    let mut o = TrainOptions::tiny();
    o.optim.length = TrainLength::Steps(3);
    o.optim.batch_size = 8;
    let base = train_dp(&o, &synthetic_demos(2, 12, 4), false).unwrap();
    let student = |ts: Vec<usize>| SamplerSpec {
        kind: SamplerKind::Distilled,
        timesteps: ts,
        parameterisation: Parameterisation::V,
        clip_sample: true,
    };
    let specs = [
        student(vec![84]),
        student(vec![84, 36]),
        SamplerSpec::ddim(100, 8),
    ];
    for (isa, spec) in Isa::available()
        .into_iter()
        .flat_map(|isa| specs.iter().map(move |s| (isa, s.clone())))
    {
        let mut meta = base.meta.clone();
        meta.sampler = spec.clone();
        let p = TrainedPolicy {
            meta,
            weights: clone_varmap(&base.weights).unwrap(),
            losses: vec![],
        };
        let mut planner = DiffusionPlanner::with_isa(&p, 1, isa).unwrap();
        let mut chunk = ActionChunk::default();
        let before = thread_allocations();
        let mut new_chunks = 0;
        for tick in 0..40u64 {
            if planner.step(&moving(tick), &mut chunk).unwrap() == PlanOutcome::NewChunk {
                new_chunks += 1;
            }
        }
        planner.reset();
        let allocs = thread_allocations() - before;
        println!(
            "{isa} {:?} {:?}: 40 steps, {new_chunks} chunks, {allocs} allocations",
            spec.kind, spec.timesteps
        );
        assert_eq!(new_chunks, 5);
        assert_eq!(allocs, 0, "{isa} {:?}", spec.timesteps);
    }
}

#[test]
fn a_planner_choosing_among_samples_on_the_learned_model_allocates_nothing() {
    use ndap_models::dynamics::file::{DynamicsSpec, DynamicsWeights};
    use ndap_models::dynamics::runtime::DynamicsRuntime;
    use ndap_models::policy::select::ChunkSelector;

    let mut o = TrainOptions::tiny();
    o.optim.length = TrainLength::Steps(3);
    o.optim.batch_size = 8;
    let p = train_dp(&o, &synthetic_demos(2, 12, 4), false).unwrap();
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/weights/pusht_dynamics.safetensors"
    );
    let weights = DynamicsWeights::load(std::path::Path::new(path), &DynamicsSpec::current())
        .expect("the shipped dynamics model loads");
    let selector = ChunkSelector::new(Box::new(DynamicsRuntime::new(&weights, 4)), 4).unwrap();
    let mut planner = DiffusionPlanner::new(&p, 1).unwrap();
    planner.set_selector(selector);
    let mut chunk = ActionChunk::default();
    let before = thread_allocations();
    for tick in 0..40u64 {
        planner.step(&moving(tick), &mut chunk).unwrap();
        assert!(
            chunk.targets_m[..chunk.len]
                .iter()
                .flatten()
                .all(|v| v.is_finite())
        );
    }
    let allocs = thread_allocations() - before;
    let stats = planner.select_stats().unwrap();
    println!("40 steps choosing among 4 samples: {stats:?}, {allocs} allocations");
    assert_eq!(stats.choices, 5, "one choice per new chunk");
    assert_eq!(allocs, 0);
}
