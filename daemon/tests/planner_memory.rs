//! The real-time rule for the planner thread, proved as the servo's is
//! (`servo_alloc.rs`): after start-up (the malloc recipe, the model loaded,
//! the warm-up), NDAP's steps (MPPI replans on the learned dynamics, the
//! hand-off test against R and the state tube, the policy's chunks) take
//! zero page faults and map or unmap nothing.
//!
//! One test function: the malloc recipe is process-wide, and the mapping
//! count is too, so nothing else may run beside it.

use ndap_config::{Config, PlannerMethod};
use ndap_daemon::planning::load_planner;
use ndap_daemon::rt_setup::{self, RtReport, mapping_count, thread_page_faults};
use ndap_models::obs::TaskState;
use ndap_models::planner::{ActionChunk, PlanInput, PlanMode};
use ndap_rt::task::Pose2;

#[test]
fn ndap_steps_fault_and_map_nothing_after_start_up() {
    let mut report = RtReport::default();
    rt_setup::configure_malloc(&mut report);
    assert!(report.ok(), "{:?}", report.problems);

    // The recipe itself: a large block no longer gets a mapping of its own.
    let before = mapping_count().unwrap();
    let block = std::hint::black_box(vec![1u8; 8 << 20]);
    assert_eq!(
        mapping_count().unwrap(),
        before,
        "8 MiB came from a new mapping"
    );
    drop(block);
    assert_eq!(
        mapping_count().unwrap(),
        before,
        "freeing 8 MiB unmapped memory"
    );

    // The file, so its relative weights paths resolve from config/.
    let mut config = Config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../config/ndap.toml"))
        .expect("the shipped config");
    config.planner.method = PlannerMethod::Ndap;
    let mut planner = load_planner(&config).expect("the shipped NDAP planner loads");
    rt_setup::prefault_stack(256 * 1024);

    // A block far from R (MPPI drives), then one inside R's centre (the
    // policy takes over): both planners' steady state is measured.
    let far = TaskState {
        block: Pose2::new(0.35, 0.15, 1.0),
        pusher_xy: [0.1, 0.1],
    };
    let mut chunk = ActionChunk::default();
    let mut step =
        |planner: &mut Box<dyn ndap_models::planner::Planner>, tick: u64, state: &TaskState| {
            planner
                .step(
                    &PlanInput {
                        state: *state,
                        tick,
                    },
                    &mut chunk,
                )
                .expect("a finite state plans");
        };
    // Warm-up: the first replans and samples of each planner.
    for tick in 0..5 {
        step(&mut planner, tick, &far);
    }
    let region_centre =
        ndap_daemon::planning::load_region(&ndap_daemon::planning::WeightsFile::policy(&config))
            .unwrap()
            .center();
    let inside = TaskState {
        block: region_centre,
        pusher_xy: [region_centre.x - 0.06, region_centre.y],
    };
    for tick in 5..25 {
        step(&mut planner, tick, &inside);
    }
    assert_eq!(planner.mode(), PlanMode::Policy, "the policy has the block");

    // Measured: a new episode from MPPI to the hand-over and on.
    let maps = mapping_count().unwrap();
    let (minor, major) = thread_page_faults();
    for tick in 0..30 {
        step(&mut planner, tick, &far);
    }
    for tick in 30..90 {
        step(&mut planner, tick, &inside);
    }
    let (minor_after, major_after) = thread_page_faults();
    let maps_after = mapping_count().unwrap();
    assert_eq!(planner.mode(), PlanMode::Policy);
    assert_eq!(
        (minor_after - minor, major_after - major),
        (0, 0),
        "page faults (minor, major) in 90 planner steps"
    );
    assert_eq!(
        maps_after, maps,
        "mappings added or removed by planner steps"
    );
}
