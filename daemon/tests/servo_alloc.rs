//! The real-time rule, proved: after start-up the servo loop makes zero
//! system allocations and takes zero page faults per cycle.
//!
//! The test runs the real servo loop (`servo::run`: iceoryx2 ports, clock,
//! validation, supervisor, IK, ruckig, limits, publish) in-process against a
//! fake robot thread, warms it up, then measures 10 000 more cycles in GOTO
//! (so IK and smoothing do real work every cycle), with a new GOTO target
//! every 1000 cycles, so that ruckig's new trajectories are computed ahead
//! after the publish and swapped in (`loop.stage_trajectories`, on by
//! default): the staged path is measured too. The flight recorder is
//! attached, as in ndapd, so its per-cycle write is measured too.

use ndap_config::{Config, RobotProfile};
use ndap_daemon::controller::Controller;
use ndap_daemon::handoff::{self, Tagged};
use ndap_daemon::rt_setup;
use ndap_daemon::servo::{self, LoopStats, ServoPorts};
use ndap_rt::ipc;
use ndap_rt::profile::{kinematics_for, settle_ik};
use ndap_rt::recorder::FlightRecorder;
use ndap_rt::rt_alloc::{self, RtPoolAllocator};
use ndap_rt::supervisor::Request;
use ndap_rt::wire::{self, RobotState};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

#[global_allocator]
static ALLOC: RtPoolAllocator = RtPoolAllocator;

/// A robot that publishes a valid state every 200 µs and follows the
/// commanded joints exactly (perfect tracking is enough for this test).
fn fake_robot(
    instance: String,
    profile: RobotProfile,
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let node = ipc::node("fake-robot").unwrap();
        let state_pub = ipc::state_service(&node, &instance)
            .unwrap()
            .publisher_builder()
            .create()
            .unwrap();
        let cmd_sub = ipc::command_service(&node, &instance)
            .unwrap()
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .unwrap();
        let config = Config {
            robot: ndap_config::RobotConfig {
                profile,
                ..Default::default()
            },
            ..Config::shipped_default()
        };
        let mut kin = kinematics_for(&config.robot);
        let mut s = RobotState::zeroed();
        s.n_joints = kin.n_joints() as u32;
        s.q = settle_ik(&mut kin, [0.2, 0.2]).unwrap();
        let mut seq = 0;
        while !stop.load(Ordering::Relaxed) {
            while let Ok(Some(c)) = cmd_sub.receive() {
                s.q = c.q;
                s.dq = c.dq;
            }
            seq += 1;
            s.seq = seq;
            s.stamp_ns = wire::monotonic_ns();
            s.ee_xy = kin.ee_xy_table(&s.q);
            let _ = state_pub.send_copy(s);
            std::thread::sleep(Duration::from_micros(200));
        }
    })
}

fn run_case(profile: RobotProfile) {
    let instance = format!("alloc-{}-{}", std::process::id(), profile.name());
    let mut config = Config::shipped_default();
    config.robot.profile = profile;
    config.ipc.instance = instance.clone();
    config.servo_loop.rate_hz = 5000;
    let stop = Arc::new(AtomicBool::new(false));
    let robot = fake_robot(instance.clone(), profile, stop.clone());

    let handoff::Handoff {
        shared,
        servo: mut servo_ch,
        control: mut control_ch,
        ..
    } = handoff::leak_new();
    let mut ports = ServoPorts::open(&instance).unwrap();
    let mut controller = Controller::new(&config);
    // The ring is allocated and touched here, at start-up, as in ndapd.
    let recorder = FlightRecorder::new(4_000);
    controller.attach_recorder(recorder.writer().unwrap());
    let mut stats = LoopStats::new();
    rt_setup::prefault_stack(512 * 1024);
    rt_alloc::enter_rt_pool();
    // `$cycles` cycles of the loop.
    macro_rules! run {
        ($cycles:expr) => {
            servo::run(
                &config,
                &mut ports,
                &mut controller,
                shared,
                &mut servo_ch,
                &mut stats,
                Some($cycles),
                None,
            )
        };
    }
    // A GOTO request, then `$cycles` cycles (the first takes the request).
    // The queues are preallocated: enqueuing allocates nothing either.
    macro_rules! goto_then_run {
        ($id:expr, $target:expr, $cycles:expr) => {{
            control_ch
                .requests
                .enqueue(Tagged {
                    id: $id,
                    value: Request::Goto($target),
                })
                .unwrap();
            run!($cycles);
            while control_ch.replies.dequeue().is_some() {}
        }};
    }

    // Warm-up: reach IDLE, then start a GOTO.
    run!(2000);
    assert_eq!(
        controller.supervisor().state().name(),
        "IDLE",
        "the loop never went IDLE"
    );
    goto_then_run!(1, [0.35, 0.3], 1000);
    while control_ch.events.dequeue().is_some() {}

    let (in_use_before, _, _) = rt_alloc::pool_usage();
    let sys_before = rt_alloc::thread_system_allocations();
    let pool_before = rt_alloc::thread_pool_allocations();
    let (minor_before, major_before) = rt_setup::thread_page_faults();
    let published_before = controller.counters().commands_published;
    let recorded_before = recorder.written();
    let staging_before = controller.staging_counters();
    let targets = [[0.1, 0.4], [0.4, 0.1], [0.3, 0.3], [0.12, 0.15]];
    for (id, target) in (2..).zip(targets.iter().cycle().take(10)) {
        goto_then_run!(id, *target, 1_000);
    }
    let staging = controller.staging_counters();
    let sys = rt_alloc::thread_system_allocations() - sys_before;
    let pool = rt_alloc::thread_pool_allocations() - pool_before;
    let (minor, major) = rt_setup::thread_page_faults();
    let (in_use_after, _, _) = rt_alloc::pool_usage();
    let published = controller.counters().commands_published - published_before;
    let recorded = recorder.written() - recorded_before;
    rt_alloc::leave_rt_pool();
    stop.store(true, Ordering::Relaxed);
    robot.join().unwrap();

    let (_, high_water, exhausted) = rt_alloc::pool_usage();
    let staged_hits = staging.hits - staging_before.hits;
    println!(
        "{}: 10000 cycles, {published} commands, {staged_hits} staged trajectories used: system allocations {sys}, pool allocations {pool} (high water {high_water} blocks), page faults {} minor {} major",
        profile.name(),
        minor - minor_before,
        major - major_before
    );
    assert!(
        staged_hits >= 10,
        "the staged path was not exercised: {staging:?}"
    );
    assert_eq!(published, 10_000, "every cycle publishes in GOTO");
    assert_eq!(recorded, 10_000, "every cycle is recorded");
    let window = recorder.snapshot();
    assert_eq!(
        window.values.len(),
        4_000,
        "the ring wrapped and kept its capacity"
    );
    assert_eq!(
        window.values.last().unwrap().cycle + 1,
        controller.counters().cycles,
        "the newest record is the last cycle"
    );
    assert_eq!(sys, 0, "the servo loop allocated from the system allocator");
    // iceoryx2's one cell per loaned sample, from the pool, and nothing else.
    assert_eq!(pool, published, "pool allocations per cycle");
    // Every pool block is returned within its cycle: nothing accumulates.
    assert_eq!(
        in_use_after, in_use_before,
        "pool blocks leaked during steady state"
    );
    assert!(
        high_water < rt_alloc::BLOCKS / 4,
        "pool high water {high_water}"
    );
    assert_eq!(exhausted, 0);
    assert_eq!(major - major_before, 0);
    assert_eq!(minor - minor_before, 0, "page faults in steady state");
}

/// One test for both profiles, run one after the other: the pool's in-use
/// count is process-wide, so two loops at once would blur each other's.
#[test]
fn servo_loop_makes_no_system_allocations() {
    run_case(RobotProfile::Panda7);
    run_case(RobotProfile::Gantry2);
}
