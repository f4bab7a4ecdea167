//! The in-process lockstep rig: a planner's chunks go through the real
//! controller (IK, ruckig, limits) into the real simulator core, handed
//! over by the daemon's own planner hand-off (an NDAP episode on the rig
//! and on ndapd's lockstep servo path gives the same commands).

mod common;

use common::{AsMppi, Square};
use ndap_config::perturb::{PerturbSpec, Perturbation};
use ndap_config::{Config, PlannerMethod, RobotProfile};
use ndap_daemon::controller::Controller;
use ndap_daemon::handoff::{self, ChunkInbox, PlannerInput};
use ndap_daemon::planner_task::{PlanClock, PlannerCounters, PlannerDriver, PlannerEnd};
use ndap_daemon::planning::load_planner;
use ndap_daemon::servo;
use ndap_models::obs::action_to_m;
use ndap_models::planner::Planner;
use ndap_rt::plan::TaskState;
use ndap_rt::recorder::{CycleRecord, FlightRecorder, flags};
use ndap_rt::supervisor::{Request, SupervisorState};
use ndap_rt::task::Pose2;
use ndap_sim::Simulator;
use ndap_sim::episode::{InitialState, sample_initial_state};
use ndap_tools::lockstep::{ChunkDelay, EpisodeBatch, LockstepRig, run_parallel};
use std::sync::atomic::{AtomicBool, Ordering};

fn config(profile: RobotProfile) -> Config {
    let mut c = Config::shipped_default();
    c.robot.profile = profile;
    c.task.max_seconds = 4.0;
    c
}

fn init() -> InitialState {
    InitialState {
        block: Pose2::new(0.38, 0.38, 0.3),
        pusher_xy: [0.1, 0.1],
    }
}

#[test]
fn chunks_drive_the_arm_without_a_reflex_and_episodes_repeat_bit_for_bit() {
    for profile in [RobotProfile::Panda7, RobotProfile::Gantry2] {
        let mut rig = LockstepRig::new(&config(profile)).unwrap();
        let mut planner = Square { chunks: 0 };
        let a = rig
            .run_episode(1, init(), &mut planner, true, None)
            .unwrap();
        assert!(!a.reflex_stop, "{profile:?}: the arm reflex-stopped");
        assert!(a.completed_in_run, "{profile:?}");
        assert_eq!(a.planner_errors, 0);
        let t = a.trajectory.as_ref().unwrap();
        assert_eq!(t.states.len(), t.actions.len() + 1);
        assert!(
            (38..=41).contains(&t.actions.len()),
            "{} steps in 4 s",
            t.actions.len()
        );
        // The pusher follows the chunk: by the end of each 8-step chunk it
        // is close to that chunk's last target.
        for k in 1..4 {
            let target = action_to_m(t.actions[8 * k - 1]);
            let reached = TaskState::from_row(&t.states[8 * k]).pusher_xy;
            let d = ((target[0] - reached[0]).powi(2) + (target[1] - reached[1]).powi(2)).sqrt();
            assert!(
                d < 0.03,
                "{profile:?}: chunk {k} ended {:.1} mm from its target",
                d * 1e3
            );
        }
        // A second episode on the same rig, from the same state, repeats it.
        let b = rig
            .run_episode(1, init(), &mut planner, true, None)
            .unwrap();
        assert_eq!(a.trajectory, b.trajectory, "{profile:?}");
    }
}

/// The physics each episode ran on, and its 10 Hz states (without the
/// seed, which would tell episodes apart by itself).
fn perturbed_batch(
    config: &Config,
    spec: Option<&PerturbSpec>,
    threads: usize,
) -> Vec<(Option<Perturbation>, Vec<[f32; 5]>)> {
    // The block sits on the square's second side, so the sweep pushes it.
    let pushed = InitialState {
        block: Pose2::new(0.25, 0.19, 0.0),
        pusher_xy: [0.1, 0.1],
    };
    let episodes: Vec<(u64, InitialState)> = (0..3).map(|s| (100 + s, pushed)).collect();
    let batch = EpisodeBatch {
        config,
        episodes: &episodes,
        threads,
        record: true,
        region: None,
        stop_in_region: false,
        perturb: spec,
        mcap: None,
        chunk_delay: ChunkDelay::default(),
    };
    run_parallel(
        &batch,
        || Box::new(Square { chunks: 0 }),
        &|_, _| {},
        &AtomicBool::new(false),
    )
    .unwrap()
    .into_iter()
    .map(|r| {
        let r = r.expect("every episode ran");
        assert!(!r.reflex_stop && r.completed_in_run);
        (r.physics, r.trajectory.expect("recorded").states)
    })
    .collect()
}

#[test]
fn a_perturbed_batch_repeats_from_its_seeds_on_any_thread_count() {
    let config = config(RobotProfile::Panda7);
    // Every episode starts from the same state and sweeps the same path:
    // only the block's world differs.
    let spec = PerturbSpec::parse("radius_mm=10:20,com_mm=-10:10,inertia=0.5:2").unwrap();
    let one = perturbed_batch(&config, Some(&spec), 1);
    assert_eq!(one, perturbed_batch(&config, Some(&spec), 2));
    for (i, (physics, _)) in one.iter().enumerate() {
        assert_eq!(physics.as_ref(), Some(&spec.draw(100 + i as u64)));
    }
    // The drawn worlds change what happens: the three episodes differ from
    // each other and from the unperturbed one, which records no physics.
    let nominal = perturbed_batch(&config, None, 2);
    assert!(nominal.iter().all(|(p, _)| p.is_none()));
    assert_eq!(nominal[0].1, nominal[1].1);
    for i in 0..3 {
        assert_ne!(one[i].1, nominal[i].1, "episode {i}");
        assert_ne!(
            one[i].1,
            one[(i + 1) % 3].1,
            "episodes {i} and {}",
            (i + 1) % 3
        );
    }
}

/// One NDAP episode as the daemon runs it in lockstep: the simulator core
/// and a controller stepped one tick each, with ndapd's servo-side
/// hand-off ([`servo::hand_over_chunk`]: the inline planner's end with its
/// clock, the chunk seqlock from [`handoff::leak_new`], the inbox), the
/// requests handed over between two cycles as the servo loop applies them.
/// Its every cycle's record (inputs and command), the driver's counters and
/// the mode switches the status would show.
fn daemon_path_episode(
    config: &Config,
    seed: u64,
    init: InitialState,
    planner: Box<dyn Planner>,
) -> (Vec<CycleRecord>, PlannerCounters, u64) {
    let mut sim = Simulator::new(config).unwrap();
    let mut controller = Controller::new(config);
    let rec = FlightRecorder::new(20_000);
    controller.attach_recorder(rec.writer().unwrap());
    let handoff::Handoff {
        shared,
        servo: mut channels,
        chunk,
        ..
    } = handoff::leak_new();
    let mut end = PlannerEnd {
        driver: PlannerDriver::new(planner).with_episode_seed(seed),
        chunk,
        clock: PlanClock::new(config.servo_loop.rate_hz, config.planner.rate_hz),
        stats_resets: 0,
    };
    let mut inbox = ChunkInbox::default();
    // One servo cycle as `servo::run` has it: the hand-off, the cycle, the
    // command to the simulator, the planner input for the next period.
    let mut cycle = |controller: &mut Controller, sim: &mut Simulator| {
        servo::hand_over_chunk(controller, shared, &mut inbox, Some(&mut end));
        let command = controller.cycle(Some(sim.state()), &mut |_| {}).copied();
        sim.tick(command.as_ref());
        channels.planner_input.write(&PlannerInput::of(controller));
    };
    let idle = |c: &Controller| c.supervisor().state() == SupervisorState::Idle;
    // The rig's episode frame, with requests handed over between cycles as
    // the servo loop applies them: STOP and brake to IDLE, the
    // simulator's reset, IDLE on the new state, START.
    if controller.request(Request::Stop, &mut |_| {}).is_ok() {
        cycle(&mut controller, &mut sim);
        while !idle(&controller) {
            cycle(&mut controller, &mut sim);
        }
    }
    sim.reset(init, sim.episode().index + 1).unwrap();
    cycle(&mut controller, &mut sim);
    while !idle(&controller) {
        cycle(&mut controller, &mut sim);
    }
    controller.request(Request::Start, &mut |_| {}).unwrap();
    loop {
        cycle(&mut controller, &mut sim);
        if sim.episode().done() {
            break;
        }
    }
    let switches = shared.planner_switches.load(Ordering::Relaxed);
    (rec.snapshot().values, *end.driver.counters(), switches)
}

#[test]
fn the_rig_and_the_daemons_lockstep_hand_off_give_the_same_commands() {
    let mut config = Config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../config/ndap.toml"))
        .expect("the shipped config");
    config.planner.method = PlannerMethod::Ndap;
    config.task.max_seconds = 8.0;
    // A start outside R: MPPI pushes, the policy takes over.
    let (seed, init) = (1000, sample_initial_state(&config.task, 1000));

    let mut rig = LockstepRig::new(&config).unwrap();
    let rec = FlightRecorder::new(20_000);
    rig.controller_mut().attach_recorder(rec.writer().unwrap());
    let mut planner = load_planner(&config).expect("the shipped NDAP weights load");
    let r = rig
        .run_episode(seed, init, planner.as_mut(), false, None)
        .unwrap();
    assert!(!r.reflex_stop && r.completed_in_run && r.planner_errors == 0);
    let rig_records = rec.snapshot().values;

    let planner = load_planner(&config).unwrap();
    let (daemon_records, counters, switches) = daemon_path_episode(&config, seed, init, planner);

    // Every cycle from the first on: the same chunk offered in the same
    // cycle, the same command.
    assert_eq!(rig_records.len(), daemon_records.len(), "cycles");
    let offered = |r: &CycleRecord| r.has(flags::CHUNK_OFFERED);
    let mut chunks = 0;
    for (a, b) in rig_records.iter().zip(&daemon_records) {
        assert_eq!(
            (a.flags, a.supervisor_state, a.chunk_result),
            (b.flags, b.supervisor_state, b.chunk_result),
            "cycle {}",
            a.cycle
        );
        if offered(a) {
            assert_eq!(a.chunk_targets_m, b.chunk_targets_m, "cycle {}", a.cycle);
            // In lockstep the planner reads the state of the cycle just
            // before the one that takes its chunk: no chunk is late.
            assert_eq!((a.chunk_age, b.chunk_age), (0, 0), "cycle {}", a.cycle);
            chunks += 1;
        }
        assert_eq!(a.command, b.command, "cycle {}", a.cycle);
    }
    assert!(chunks >= 20, "{chunks} chunks");
    // Modes counted and chunks numbered by the same driver.
    assert_eq!(r.mode_switches, counters.mode_switches);
    assert_eq!(switches, counters.mode_switches);
    assert_eq!(counters.chunks, chunks);
    assert_eq!(counters.errors, 0);
    // The rig times every step the driver took, as ndapd's planner thread
    // does, and files each under the mode that made it.
    let t = &r.planner_times;
    assert_eq!(t.cpu.count(), counters.steps);
    assert_eq!(t.wall.count(), counters.steps);
    assert_eq!(t.cpu_mppi.count() + t.cpu_policy.count(), counters.steps);
    // It starts outside R, so MPPI steps first; the policy steps only
    // after a hand-over.
    assert!(t.cpu_mppi.count() > 0, "{t:?}");
    assert_eq!(t.cpu_policy.count() == 0, r.mode_switches == 0, "{t:?}");
    println!(
        "{} cycles, {chunks} chunks, {} mode switches: identical",
        rig_records.len(),
        r.mode_switches
    );
}

/// The chunks a recording shows offered: (cycle, age).
fn offered(records: &[CycleRecord]) -> Vec<(u64, u32)> {
    records
        .iter()
        .filter(|r| r.has(flags::CHUNK_OFFERED))
        .map(|r| (r.cycle, r.chunk_age))
        .collect()
}

/// One 4 s episode of `planner` with `delay` on `config`: its cycles.
fn delayed_run(config: &Config, planner: &mut dyn Planner, delay: ChunkDelay) -> Vec<CycleRecord> {
    let mut rig = LockstepRig::new(config).unwrap();
    rig.set_chunk_delay(delay);
    let rec = FlightRecorder::new(20_000);
    rig.controller_mut().attach_recorder(rec.writer().unwrap());
    let r = rig.run_episode(1, init(), planner, false, None).unwrap();
    assert!(!r.reflex_stop && r.completed_in_run, "{delay:?}");
    rec.snapshot().values
}

#[test]
fn a_per_mode_delay_touches_only_the_chunks_of_its_mode() {
    let config = config(RobotProfile::Gantry2);
    let mppi_late = ChunkDelay {
        mppi_cycles: 30,
        policy_cycles: 0,
    };
    let at_once = delayed_run(&config, &mut Square { chunks: 0 }, ChunkDelay::default());
    // A scripted (policy-like) planner's chunks ignore MPPI's delay.
    let scripted = delayed_run(&config, &mut Square { chunks: 0 }, mppi_late);
    assert_eq!(offered(&scripted), offered(&at_once));
    // MPPI's arrive 30 cycles later, 30 periods old.
    let mppi = delayed_run(&config, &mut AsMppi(Square { chunks: 0 }), mppi_late);
    let (a, m) = (offered(&at_once), offered(&mppi));
    assert_eq!(a.len(), m.len());
    assert!(a.len() >= 4, "{} chunks in 4 s", a.len());
    for ((cycle_a, _), (cycle_m, age_m)) in a.iter().zip(&m) {
        assert_eq!((*cycle_m, *age_m), (cycle_a + 30, 30));
    }
}

#[test]
fn a_chunk_delay_hands_each_chunk_over_late_with_its_age() {
    let config = config(RobotProfile::Gantry2);
    let run = |delay: u64| {
        delayed_run(
            &config,
            &mut Square { chunks: 0 },
            ChunkDelay::uniform(delay),
        )
    };
    let at_once = run(0);
    let late = run(30);
    let (a, b) = (offered(&at_once), offered(&late));
    // Square plans a chunk every 8 planner ticks: 5 in 4 s.
    assert!(a.len() >= 4, "{} chunks in 4 s", a.len());
    assert_eq!(a.len(), b.len(), "every chunk still arrives");
    for ((cycle_a, age_a), (cycle_b, age_b)) in a.iter().zip(&b) {
        assert_eq!((*age_a, *age_b), (0, 30), "cycle {cycle_a}");
        assert_eq!(*cycle_b, cycle_a + 30, "offered 30 cycles later");
    }
    // The previous chunk runs meanwhile, so the commands differ (a delay
    // that changed nothing would measure nothing).
    assert!(
        at_once
            .iter()
            .zip(&late)
            .any(|(x, y)| x.command != y.command),
        "the delay changed no command"
    );
}
