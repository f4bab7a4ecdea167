//! The servo loop in the benchmark's own process, side by side with
//! cyclictest: the part of `ndap bench latency` that counts allocations
//! (through the process's counting allocator) and times each stage.
//!
//! One phase runs, at the same time, on the same machine:
//! - `ndap-sim --realtime` as a separate process (the robot);
//! - the real servo loop (`servo::run`: ports, validation, supervisor, IK,
//!   ruckig, limits, publish) on a SCHED_FIFO thread at the configured rate,
//!   driven through GOTO targets all over the table so IK and smoothing work
//!   every cycle;
//! - `cyclictest` at the same rate and priority, for the machine's floor.
//!
//! Then, in the same thread, each stage is timed on its own. Timing on a
//! shared VM is noisy: read the numbers as distributions and ratios
//! measured together, not as absolute guarantees.
//!
//! The loop stages the next cycle's ruckig trajectory after each publish
//! (`loop.stage_trajectories`), so the report shows that work too, next to
//! the whole cycle: moved off the receive → publish path is not removed
//! from the period. `NDAP_BENCH_NO_STAGING=1` runs the phase without it.

use super::children::{self, output_to};
use super::cyclictest::{Cyclictest, INSTALL_HINT};
use super::summary_json;
use anyhow::{Context, Result, bail};
use ndap_config::{Config, RobotProfile};
use ndap_daemon::controller::Controller;
use ndap_daemon::handoff::{self, Tagged};
use ndap_daemon::rt_setup::{self, RtReport};
use ndap_daemon::servo::{self, LoopStats, ServoPorts};
use ndap_rt::limits::JointSmoother;
use ndap_rt::profile::{hardware_limits, kinematics_for, settle_ik};
use ndap_rt::stats::Histogram;
use ndap_rt::supervisor::Request;
use ndap_rt::wire::{JointCommand, LatencySummary};
use serde_json::{Value, json};
use std::path::PathBuf;
use std::time::{Duration, Instant};

pub struct LoopBenchOptions {
    pub seconds: f64,
    pub rate_hz: u32,
    pub priority: u8,
    pub cpu: Option<u32>,
    pub profile: RobotProfile,
    pub sim_binary: PathBuf,
    /// Where the phase's config, logs and cyclictest output go.
    pub work_dir: PathBuf,
}

/// What the phase measured: its JSON report (also printed as a table) and
/// the distributions for the plot.
pub struct LoopBenchResult {
    pub report: Value,
    pub wakeup: Histogram,
    pub cyclictest: Option<Histogram>,
}

/// The whole phase.
pub fn loop_bench(opts: &LoopBenchOptions) -> Result<LoopBenchResult> {
    if !(10..=10_000).contains(&opts.rate_hz) {
        bail!("--rate {}: must be in 10..=10000 Hz", opts.rate_hz);
    }
    if !(0.5..=600.0).contains(&opts.seconds) {
        bail!("--seconds {}: must be in 0.5..=600", opts.seconds);
    }
    let instance = format!("bench-loop-{}", std::process::id());
    let mut config = Config::shipped_default();
    config.ipc.instance = instance.clone();
    config.robot.profile = opts.profile;
    config.servo_loop.rate_hz = opts.rate_hz;
    config.servo_loop.priority = opts.priority;
    config.servo_loop.cpu = opts.cpu;
    config.sim.rate_hz = opts.rate_hz.max(100);
    if std::env::var_os("NDAP_BENCH_NO_STAGING").is_some() {
        config.servo_loop.stage_trajectories = false;
    }
    config
        .validate()
        .map_err(|p| anyhow::anyhow!("invalid bench config: {p:?}"))?;
    let file = opts.work_dir.join("servo-phase.toml");
    std::fs::write(&file, config.to_toml_string())?;
    let sim_log = opts.work_dir.join("servo-phase-ndap-sim.log");
    let _sim = children::spawn(
        "ndap-sim",
        &opts.sim_binary,
        &[
            "--config".into(),
            file.display().to_string(),
            "--realtime".into(),
        ],
        output_to(Some(&sim_log))?,
        None,
    )?;
    std::thread::sleep(Duration::from_millis(300));

    let mut rt = RtReport::default();
    rt_setup::lock_memory(&mut rt);
    let cyclic = Cyclictest::start(
        opts.rate_hz,
        opts.priority,
        opts.cpu,
        opts.seconds,
        &opts.work_dir.join("servo-phase-cyclictest.txt"),
    )?;
    let thread_config = config.clone();
    let seconds = opts.seconds;
    let servo = std::thread::Builder::new()
        .name("bench-servo".into())
        .stack_size(4 << 20)
        .spawn(move || servo_side(&thread_config, seconds, rt))
        .context("cannot spawn the servo thread")?;
    let servo_result = servo
        .join()
        .map_err(|_| anyhow::anyhow!("the servo thread panicked"))??;
    let cyclic_result = cyclic.map(|c| c.finish(Duration::from_secs(10)));
    let _ = std::fs::remove_file(&file);

    let ServoResult {
        wakeup,
        cycle,
        recalculating,
        staged_cycles,
        after_publish,
        period_work,
        overruns,
        missed,
        stages,
        faults,
        allocs,
        pool,
        cycles,
        rt_problems,
        robot_fault,
        published,
        final_state,
        smoothing,
        staging,
        staged_ik,
    } = servo_result;
    println!(
        "servo loop: {published} commands published in total, final state {final_state}; smoothing: {} tracking, {} braking/holding cycles, {} guard brakes, {} ruckig errors, {} ruckig recalculations ({:.1} % of its calls)",
        smoothing.tracks,
        smoothing.brakes,
        smoothing.guard_brakes,
        smoothing.smoothing_errors,
        smoothing.recalculations,
        100.0 * smoothing.recalculations as f64
            / (smoothing.tracks + smoothing.brakes).max(1) as f64
    );
    println!(
        "staging (loop.stage_trajectories = {}): {} trajectories computed after a publish for the next cycle, {} used by it, {} discarded (its input differed); {} recalculations in the cycle itself; IK answers staged {}, used by the next cycle instead of solving {}",
        config.servo_loop.stage_trajectories,
        staging.staged,
        staging.hits,
        staging.misses,
        smoothing.recalculations.saturating_sub(staging.hits),
        staged_ik.staged,
        staged_ik.used
    );
    let ours = wakeup.summary();
    let cyc = cycle.summary();
    println!(
        "servo loop in-process: {} at {} Hz, priority {}, {:.1} s, {} cycles ({}), GOTO sweeps across the table",
        opts.profile.name(),
        opts.rate_hz,
        opts.priority,
        opts.seconds,
        cycles,
        if rt_problems.is_empty() {
            "SCHED_FIFO + mlockall".to_string()
        } else {
            format!("RT set-up incomplete: {}", rt_problems.join("; "))
        }
    );
    println!();
    println!(
        "wake-up latency (µs)         {:>9} {:>9} {:>9} {:>9}",
        "p50", "p99", "p99.9", "max"
    );
    let row = |name: &str, s: &LatencySummary| {
        println!(
            "  {name:<26} {:>9.1} {:>9.1} {:>9.1} {:>9.1}",
            s.p50_ns as f64 / 1e3,
            s.p99_ns as f64 / 1e3,
            s.p999_ns as f64 / 1e3,
            s.max_ns as f64 / 1e3
        )
    };
    row("ndapd servo loop", &ours);
    let cyclic_json = match &cyclic_result {
        Some(Ok(r)) => {
            let c = r.latency.summary();
            row("cyclictest", &c);
            println!(
                "  ratio p99 ndapd/cyclictest {:.2}; p99 difference {:+.1} µs (target ≤ +20 µs)",
                ours.p99_ns as f64 / c.p99_ns.max(1) as f64,
                (ours.p99_ns as f64 - c.p99_ns as f64) / 1e3
            );
            summary_json(&c)
        }
        Some(Err(e)) => {
            println!("  cyclictest: {e}");
            Value::Null
        }
        None => {
            println!("  {INSTALL_HINT}");
            Value::Null
        }
    };
    println!(
        "  overruns: servo loop {overruns} ({missed} deadlines skipped); cyclictest wake-ups ≥ 1 period late: {}",
        match &cyclic_result {
            Some(Ok(r)) => r.over_period.to_string(),
            _ => "-".into(),
        }
    );
    println!();
    println!(
        "servo cycle compute (µs) {:>13} {:>9} {:>9} {:>9}",
        "p50", "p99", "p99.9", "max"
    );
    row("whole cycle", &cyc);
    row("  ruckig recalculated", &recalculating.summary());
    row("  used a staged trajectory", &staged_cycles.summary());
    // The work after the publish (the next cycle's staged trajectory) is
    // off the latency path but inside the period: shown, not hidden.
    row("after publish (staging)", &after_publish.summary());
    row("cycle + after publish", &period_work.summary());
    let tail = tail_attribution(&cycle, &recalculating);
    for t in &tail {
        println!(
            "  cycles above the whole cycle's {} ({:.1} µs): {}, of which {} recalculated a trajectory",
            t.quantile,
            t.threshold_ns as f64 / 1e3,
            t.cycles,
            t.recalculating
        );
    }
    for (name, h) in &stages {
        row(name, &h.summary());
    }
    println!(
        "  (reference workload: a fixed computation as long as the median cycle, timed the same way;"
    );
    println!("   its spread is the machine's noise floor, not the controller's)");
    println!(
        "  target: whole-cycle p99.9 ≤ 30 µs → {}",
        if cyc.p999_ns <= 30_000 {
            "met"
        } else {
            "missed"
        }
    );
    println!();
    println!(
        "steady state: {} system allocations, {} pool allocations (iceoryx2's per-loan cell), {} minor / {} major page faults",
        allocs, pool, faults.0, faults.1
    );
    if robot_fault != 0 {
        println!(
            "warning: the emulated arm reported fault {}",
            ndap_rt::wire::fault::name(robot_fault)
        );
    }
    let report = json!({
        "profile": opts.profile.name(),
        "rate_hz": opts.rate_hz,
        "priority": opts.priority,
        "seconds": opts.seconds,
        "cycles": cycles,
        "rt_problems": rt_problems,
        "wakeup_latency": { "ndapd_servo_loop": summary_json(&ours), "cyclictest": cyclic_json },
        "overruns": overruns,
        "cyclictest_over_period": match &cyclic_result { Some(Ok(r)) => json!(r.over_period), _ => Value::Null },
        "missed_cycles": missed,
        "cycle_compute": summary_json(&cyc),
        "cycle_compute_recalculating": summary_json(&recalculating.summary()),
        "cycle_compute_staged": summary_json(&staged_cycles.summary()),
        "after_publish": summary_json(&after_publish.summary()),
        "cycle_and_after_publish": summary_json(&period_work.summary()),
        "staging": {
            "enabled": config.servo_loop.stage_trajectories,
            "staged": staging.staged, "used": staging.hits, "discarded": staging.misses,
            "recalculations": smoothing.recalculations,
            "ik_staged": staged_ik.staged, "ik_used": staged_ik.used,
        },
        "cycle_tail": tail.iter().map(|t| json!({
            "quantile": t.quantile, "threshold_ns": t.threshold_ns,
            "cycles": t.cycles, "recalculating": t.recalculating,
        })).collect::<Vec<_>>(),
        "stages": stages.iter().map(|(n, h)| (n.to_string(), summary_json(&h.summary()))).collect::<serde_json::Map<_, _>>(),
        "steady_state": { "system_allocations": allocs, "pool_allocations": pool, "minor_faults": faults.0, "major_faults": faults.1 },
        "robot_fault": robot_fault,
    });
    Ok(LoopBenchResult {
        report,
        wakeup,
        cyclictest: match cyclic_result {
            Some(Ok(r)) => Some(r.latency),
            _ => None,
        },
    })
}

/// How many of the cycles above a quantile of the whole cycle's time
/// recalculated a trajectory: whether the tail is ruckig's.
struct TailShare {
    quantile: &'static str,
    threshold_ns: u64,
    cycles: u64,
    recalculating: u64,
}

fn tail_attribution(cycle: &Histogram, recalculating: &Histogram) -> Vec<TailShare> {
    // Both histograms share the bucket layout, so "above the threshold"
    // means the same buckets in each.
    let above = |h: &Histogram, v: u64| h.buckets().filter(|&(u, _)| u > v).map(|(_, c)| c).sum();
    [("p99", 0.99), ("p99.9", 0.999)]
        .into_iter()
        .map(|(quantile, q)| {
            let threshold_ns = cycle.quantile(q);
            TailShare {
                quantile,
                threshold_ns,
                cycles: above(cycle, threshold_ns),
                recalculating: above(recalculating, threshold_ns),
            }
        })
        .collect()
}

struct ServoResult {
    wakeup: Histogram,
    cycle: Histogram,
    /// The cycles of `cycle` in which ruckig computed a new trajectory
    /// (in the cycle: not one staged after the previous cycle).
    recalculating: Histogram,
    /// The cycles of `cycle` that used a staged trajectory.
    staged_cycles: Histogram,
    /// The loop's work after each cycle's publish, and the two together.
    after_publish: Histogram,
    period_work: Histogram,
    overruns: u64,
    missed: u64,
    stages: Vec<(&'static str, Histogram)>,
    faults: (u64, u64),
    allocs: u64,
    pool: u64,
    cycles: u64,
    rt_problems: Vec<String>,
    robot_fault: u32,
    published: u64,
    final_state: &'static str,
    smoothing: ndap_rt::limits::SmootherCounters,
    staging: ndap_rt::smoothing::StagingCounters,
    staged_ik: ndap_daemon::controller::StagedIkCounters,
}

fn servo_side(config: &Config, seconds: f64, mut rt: RtReport) -> Result<ServoResult> {
    rt_setup::set_fifo(config.servo_loop.priority, &mut rt);
    if let Some(cpu) = config.servo_loop.cpu {
        rt_setup::set_affinity("the servo thread", &[cpu], &mut rt);
    }
    rt_setup::prefault_stack(1 << 20);
    let handoff::Handoff {
        shared,
        servo: mut servo_ch,
        control: mut control_ch,
        ..
    } = handoff::leak_new();
    let mut ports = ServoPorts::open(&config.ipc.instance)?;
    let mut controller = Controller::new(config);
    let rate = u64::from(config.servo_loop.rate_hz);
    let targets = [
        [0.06, 0.06],
        [0.45, 0.07],
        [0.44, 0.45],
        [0.07, 0.44],
        [0.256, 0.256],
        [0.35, 0.15],
    ];

    // Warm-up: reach IDLE.
    let mut warm = LoopStats::new();
    ndap_rt::rt_alloc::enter_rt_pool();
    servo::run(
        config,
        &mut ports,
        &mut controller,
        shared,
        &mut servo_ch,
        &mut warm,
        Some(rate / 2),
        None,
    );
    if controller.supervisor().state().name() != "IDLE" {
        bail!(
            "the servo loop did not reach IDLE (state {}); is ndap-sim running?",
            controller.supervisor().state().name()
        );
    }
    // Measure from here on: the warm-up's samples are discarded.
    shared.wakeup.reset();
    shared.cycle.reset();
    shared.cycle_recalculating.reset();
    shared.cycle_staged.reset();
    shared.after_publish.reset();
    shared.period_work.reset();
    let mut stats = LoopStats::new();
    let chunk = (rate * 3 / 4).max(1);
    let total = (seconds * rate as f64) as u64;
    let sys0 = ndap_rt::rt_alloc::thread_system_allocations();
    let pool0 = ndap_rt::rt_alloc::thread_pool_allocations();
    let f0 = rt_setup::thread_page_faults();
    let mut done = 0;
    let mut k = 0;
    let hold_only = std::env::var_os("NDAP_BENCH_HOLD_ONLY").is_some();
    // A Ctrl-C ends the measurement early; the caller stops everything.
    while done < total && !ndap_rt::signals::terminate_requested() {
        if !hold_only {
            let _ = control_ch.requests.enqueue(Tagged {
                id: k,
                value: Request::Goto(targets[k as usize % targets.len()]),
            });
        }
        k += 1;
        let n = chunk.min(total - done);
        servo::run(
            config,
            &mut ports,
            &mut controller,
            shared,
            &mut servo_ch,
            &mut stats,
            Some(n),
            None,
        );
        done += n;
        while control_ch.replies.dequeue().is_some() {}
        while control_ch.events.dequeue().is_some() {}
    }
    let allocs = ndap_rt::rt_alloc::thread_system_allocations() - sys0;
    let pool = ndap_rt::rt_alloc::thread_pool_allocations() - pool0;
    let f1 = rt_setup::thread_page_faults();
    let robot_fault = controller.last_state().map_or(0, |s| s.fault_code);
    let published = controller.counters().commands_published;
    let smoothing = *controller.smoother_counters();
    let staging = controller.staging_counters();
    let staged_ik = controller.staged_ik_counters();
    let final_state = controller.supervisor().state().name();

    // The machine's own noise on a cycle of the same length: the same
    // thread, rate and priority, each cycle a fixed arithmetic workload
    // calibrated to the servo cycle's median. Any spread in its timing is
    // the machine's (interrupts, VM exits), not the controller's.
    let wakeup = shared.wakeup.snapshot();
    let cycle = shared.cycle.snapshot();
    let recalculating = shared.cycle_recalculating.snapshot();
    let staged_cycles = shared.cycle_staged.snapshot();
    let after_publish = shared.after_publish.snapshot();
    let period_work = shared.period_work.snapshot();
    let target_ns = cycle.quantile(0.5).max(500);
    let spin = |iters: u64| {
        let mut x = 1.0f64;
        for i in 0..iters {
            x = std::hint::black_box(x * 1.000_000_1 + (i & 7) as f64 * 1e-9);
        }
        x
    };
    let mut iters = 1000u64;
    for _ in 0..20 {
        let t = Instant::now();
        std::hint::black_box(spin(iters));
        let ns = t.elapsed().as_nanos().max(1) as u64;
        iters = (iters * target_ns / ns).clamp(10, 10_000_000);
    }
    let mut reference = Histogram::new();
    let mut clock = ndap_rt::clock::PeriodicClock::from_rate_hz(config.servo_loop.rate_hz);
    for _ in 0..done {
        clock.wait();
        let t = Instant::now();
        std::hint::black_box(spin(iters));
        reference.record(t.elapsed().as_nanos() as u64);
    }

    // Stages on their own, in the same thread: IK toward a moving target,
    // smoothing toward a moving joint target, one publish.
    let mut kin = kinematics_for(&config.robot);
    let mut q = settle_ik(&mut kin, [0.2, 0.2]).context("IK start")?;
    let mut smoother = JointSmoother::new(
        hardware_limits(config.robot.profile),
        config.robot.limit_scale,
        1.0 / rate as f64,
    )?;
    smoother.sync_to(&q)?;
    let (mut ik_h, mut ruckig_h, mut pub_h) =
        (Histogram::new(), Histogram::new(), Histogram::new());
    let mut cmd = JointCommand {
        n_joints: kin.n_joints() as u32,
        ..JointCommand::zeroed()
    };
    for i in 0..20_000u64 {
        let t = i as f64 / rate as f64;
        let target = [
            0.256 + 0.15 * (0.5 * t).cos(),
            0.256 + 0.15 * (0.5 * t).sin(),
        ];
        let mut out = q;
        let t0 = Instant::now();
        kin.solve(&q, target, &mut out);
        ik_h.record(t0.elapsed().as_nanos() as u64);
        q = out;
        let (mut cq, mut cdq) = ([0.0; 7], [0.0; 7]);
        let t1 = Instant::now();
        let _ = smoother.track(&q, &mut cq, &mut cdq);
        ruckig_h.record(t1.elapsed().as_nanos() as u64);
        cmd.seq += 1;
        cmd.q = cq;
        let t2 = Instant::now();
        ports.publish(&cmd);
        pub_h.record(t2.elapsed().as_nanos() as u64);
    }
    ndap_rt::rt_alloc::leave_rt_pool();
    Ok(ServoResult {
        wakeup,
        cycle,
        recalculating,
        staged_cycles,
        after_publish,
        period_work,
        overruns: stats.overruns,
        missed: stats.missed_cycles,
        stages: vec![
            ("reference workload", reference),
            ("IK (moving target)", ik_h),
            ("ruckig + limits", ruckig_h),
            ("publish (loan+send)", pub_h),
        ],
        faults: (f1.0 - f0.0, f1.1 - f0.1),
        allocs,
        pool,
        cycles: done,
        rt_problems: rt.problems,
        robot_fault,
        published,
        final_state,
        smoothing,
        staging,
        staged_ik,
    })
}
