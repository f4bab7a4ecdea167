//! Start-up and shutdown of ndapd: config, real-time set-up, the servo
//! thread, the control thread; and a clean, braked exit.

use crate::control::ControlThread;
use crate::controller::Controller;
use crate::handoff::{self, Handoff};
use crate::planner_task::{self, PlanClock, PlannerDriver, PlannerEnd};
use crate::rt_setup::{self, RtReport};
use crate::servo::{self, LoopStats, ServoPorts};
use anyhow::{Context, Result, bail};
use ndap_config::{Config, Trigger};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, mpsc};

/// Stack prefaulted for the servo thread.
const SERVO_STACK: usize = 1024 * 1024;
/// Stack prefaulted for the planner thread (the networks' buffers are on
/// the heap, preallocated; the stack only holds the call frames).
const PLANNER_STACK: usize = 1024 * 1024;

pub struct DaemonOptions {
    pub config: Config,
    pub config_path: Option<PathBuf>,
    /// Exit after this many servo cycles (tests, benchmarks).
    pub max_cycles: Option<u64>,
}

/// Runs the daemon until SIGTERM/SIGINT (or `max_cycles`); returns after the
/// arm has been braked and both threads have stopped.
pub fn run(options: DaemonOptions) -> Result<()> {
    let DaemonOptions {
        config,
        config_path,
        max_cycles,
    } = options;
    let instance = config.ipc.instance.clone();
    ndap_rt::signals::install_termination_handlers();
    ndap_rt::signals::install_reload_handler();

    // The allocator before anything allocates much: the models' buffers
    // then come from the one heap that is never trimmed.
    let mut report = RtReport::default();
    rt_setup::configure_malloc(&mut report);
    // The planner first: a missing or mismatched model stops start-up
    // here, before any port or thread exists.
    let planner = crate::planning::load_planner(&config).context("cannot load the planner")?;
    let mut driver = PlannerDriver::new(planner);
    driver.warm_up();
    tracing::info!(
        "planner: {} at {} Hz ({})",
        driver.name(),
        config.planner.rate_hz,
        config.planner.method.name()
    );

    rt_setup::lock_memory(&mut report);

    let Handoff {
        shared,
        servo: mut servo_channels,
        control: control_channels,
        chunk,
    } = handoff::leak_new();
    // The planner's end (its driver and the chunk's one writer) goes to
    // the thread that steps it. Lockstep runs the planner inline on the
    // servo thread, every planner period of cycles from the start of each
    // RUN, so a lockstep run stays deterministic.
    let planner_end = PlannerEnd {
        driver,
        chunk,
        clock: PlanClock::new(config.servo_loop.rate_hz, config.planner.rate_hz),
        stats_resets: 0,
    };
    let lockstep = config.servo_loop.trigger == Trigger::Lockstep;
    let (mut inline_planner, thread_planner) = if lockstep {
        (Some(planner_end), None)
    } else {
        (None, Some(planner_end))
    };
    // The flight recorder's ring: allocated and touched here (mlockall
    // above keeps it resident), written by the servo thread only.
    let capacity = config.recorder.capacity(config.servo_loop.rate_hz);
    let recorder = (capacity > 0).then(|| ndap_rt::recorder::FlightRecorder::new(capacity));
    let record_writer = recorder.as_ref().and_then(|r| r.writer());
    let (ready_tx, ready_rx) = mpsc::channel::<Result<RtReport, String>>();
    let done = Arc::new(AtomicBool::new(false));

    let servo_config = config.clone();
    let servo_done = done.clone();
    let servo = std::thread::Builder::new()
        .name("ndapd-servo".into())
        .stack_size(SERVO_STACK * 2)
        .spawn(move || {
            let config = servo_config;
            let mut rt = RtReport::default();
            rt_setup::set_fifo(config.servo_loop.priority, &mut rt);
            if let Some(cpu) = config.servo_loop.cpu {
                rt_setup::set_affinity("the servo thread", &[cpu], &mut rt);
            }
            rt_setup::prefault_stack(SERVO_STACK);
            let mut ports = match ServoPorts::open(&config.ipc.instance) {
                Ok(p) => p,
                Err(e) => {
                    let _ = ready_tx.send(Err(e.to_string()));
                    servo_done.store(true, Ordering::SeqCst);
                    return;
                }
            };
            let mut controller = Controller::new(&config);
            if let Some(w) = record_writer {
                controller.attach_recorder(w);
            }
            let mut stats = LoopStats::new();
            let _ = ready_tx.send(Ok(rt));
            // From here on, small allocations (iceoryx2's per-loan cell)
            // come from the preallocated pool.
            ndap_rt::rt_alloc::enter_rt_pool();
            servo::run(
                &config,
                &mut ports,
                &mut controller,
                shared,
                &mut servo_channels,
                &mut stats,
                max_cycles,
                inline_planner.as_mut(),
            );
            ndap_rt::rt_alloc::leave_rt_pool();
            servo_done.store(true, Ordering::SeqCst);
        })
        .context("cannot spawn the servo thread")?;

    let servo_report = match ready_rx.recv() {
        Ok(Ok(r)) => r,
        Ok(Err(e)) => {
            let _ = servo.join();
            bail!("{e}");
        }
        Err(_) => {
            let _ = servo.join();
            bail!("the servo thread died during start-up");
        }
    };
    report.problems.extend(servo_report.problems);
    // A placement this machine cannot give is a real-time set-up that
    // cannot be had: refused under loop.require_rt, else a warning.
    report.problems.extend(
        config
            .check_cpus(&ndap_rt::cpus::online())
            .iter()
            .map(|p| p.to_string()),
    );
    if !report.ok() {
        if config.servo_loop.require_rt {
            shared.exit.store(true, Ordering::SeqCst);
            ndap_rt::signals::request_termination();
            let _ = servo.join();
            bail!(
                "real-time set-up failed and loop.require_rt = true:\n  - {}",
                report.problems.join("\n  - ")
            );
        }
        for p in &report.problems {
            tracing::warn!("real-time: {p} (continuing: loop.require_rt = false)");
        }
    }
    tracing::info!(
        "ndapd: instance '{instance}', {} at {} Hz, trigger {:?}",
        config.robot.profile.name(),
        config.servo_loop.rate_hz,
        config.servo_loop.trigger
    );

    // The servo thread inherited the process's policy and set its own;
    // this thread is not real-time. Placed before it starts the planner,
    // so an unpinned planner keeps to the same CPUs (never the servo's
    // when `loop.cpu` is set), as do the dump thread and whatever else it
    // starts (config/src/cpus.rs).
    rt_setup::set_normal_scheduling();
    match rt_setup::place_control_thread(&config) {
        Ok(cpus) => tracing::info!(
            "CPUs: servo {}, planner {}, control and dump threads {}",
            config
                .servo_loop
                .cpu
                .map_or("unpinned".to_string(), |c| c.to_string()),
            config
                .planner
                .cpu
                .map_or_else(|| ndap_config::cpus::list_text(&cpus), |c| c.to_string()),
            ndap_config::cpus::list_text(&cpus)
        ),
        Err(why) => tracing::warn!("non-real-time threads: {why}"),
    }

    let planner_thread = match thread_planner {
        Some(mut end) => {
            let planner_config = config.clone();
            Some(
                std::thread::Builder::new()
                    .name("ndapd-planner".into())
                    .stack_size(PLANNER_STACK * 2)
                    .spawn(move || {
                        let c = planner_config;
                        // Soft real-time, but in the normal class: a replan
                        // can take longer than its period (250 ms per
                        // 100 ms period was measured for `ndap` on a 2-core
                        // machine), and at a real-time priority it would
                        // hold a core that long, starving a robot driver
                        // at SCHED_OTHER into a stale FAULT. In the normal
                        // class the kernel shares the core; the servo loop
                        // (SCHED_FIFO) still preempts it, and a late chunk
                        // only means the servo keeps executing the current
                        // one (docs/operations.md, "Scheduling").
                        rt_setup::set_normal_scheduling();
                        let mut rt = RtReport::default();
                        if let Some(cpu) = c.planner.cpu {
                            rt_setup::set_affinity("the planner thread", &[cpu], &mut rt);
                        }
                        for p in &rt.problems {
                            tracing::warn!("planner thread: {p}");
                        }
                        rt_setup::prefault_stack(PLANNER_STACK);
                        planner_task::run_thread(&mut end, shared, c.planner.rate_hz);
                    })
                    .context("cannot spawn the planner thread")?,
            )
        }
        None => None,
    };

    let mut control = match ControlThread::open(
        &instance,
        config.task.name.name(),
        control_channels,
        config_path,
    ) {
        Ok(c) => match recorder {
            Some(r) => c.with_recorder(
                crate::recording::Dumper::new(&config, r),
                config.recorder.dump_on_fault,
            ),
            None => c,
        },
        Err(e) => {
            shared.exit.store(true, Ordering::SeqCst);
            let _ = servo.join();
            return Err(e.context("cannot start the control service"));
        }
    };
    control.run(shared, || done.load(Ordering::SeqCst));
    servo
        .join()
        .map_err(|_| anyhow::anyhow!("the servo thread panicked"))?;
    shared.exit.store(true, Ordering::SeqCst);
    if let Some(p) = planner_thread {
        p.join()
            .map_err(|_| anyhow::anyhow!("the planner thread panicked"))?;
    }
    let s = crate::control::current_status(shared);
    tracing::info!(
        "ndapd: stopped in {} after {} cycles",
        crate::control::state_name(s.supervisor_state),
        s.cycles
    );
    Ok(())
}
