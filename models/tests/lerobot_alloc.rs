//! The real-time rule for an imported LeRobot policy (ConvTranspose1d
//! upsampler, LeRobot's normaliser rule, its DDIM sampler): after
//! construction, the diffusion planner's `step` makes zero heap
//! allocations, on every kernel path this CPU runs, as
//! `policy_alloc.rs` checks for ndap-trained policies.

use std::path::Path;

use ndap_models::kernels::Isa;
use ndap_models::obs::TaskState;
use ndap_models::planner::{ActionChunk, PlanInput, PlanOutcome, Planner};
use ndap_models::policy::DiffusionPlanner;
use ndap_models::policy::lerobot::import_lerobot;
use ndap_rt::alloc_count::{CountingAllocator, thread_allocations};
use ndap_rt::task::Pose2;

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

#[test]
fn imported_planner_steps_allocate_nothing() {
    let probe = thread_allocations();
    drop(std::hint::black_box(vec![1u8; 64]));
    assert_eq!(
        thread_allocations(),
        probe + 1,
        "the counter sees this thread"
    );

    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/lerobot/ckpt");
    let mut p = import_lerobot(&dir).unwrap();
    // The fixture's environment dimension 5 is constant: LeRobot's rule
    // sends any other value to ±1e10, which these made-up states would
    // hit. Give it a range so the chunks stay finite (the rule itself is
    // checked against LeRobot in lerobot_import.rs).
    p.meta.normalizer.obs.max[5] += 300.0;
    for isa in Isa::available() {
        let mut planner = DiffusionPlanner::with_isa(&p, 1, isa).unwrap();
        let mut chunk = ActionChunk::default();
        let before = thread_allocations();
        let mut new_chunks = 0;
        for tick in 0..40u64 {
            let input = PlanInput {
                state: TaskState {
                    block: Pose2::new(0.25, 0.25, 0.1 * tick as f64),
                    pusher_xy: [0.1 + 0.002 * tick as f64, 0.3],
                },
                tick,
            };
            if planner.step(&input, &mut chunk).unwrap() == PlanOutcome::NewChunk {
                new_chunks += 1;
            }
        }
        planner.reset();
        let allocs = thread_allocations() - before;
        println!(
            "{isa}: 40 steps, {new_chunks} chunks of {} evaluations, {allocs} allocations",
            planner.sampler().nfe()
        );
        assert_eq!(new_chunks, 5);
        assert_eq!(allocs, 0, "{isa}");
    }
}
