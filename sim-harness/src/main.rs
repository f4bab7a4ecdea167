//! `ndap-sim`: the simulator process. See `ndap-sim --help`.

use anyhow::{Context, Result, bail};
use clap::Parser;
use ndap_config::{Config, SimMode};
use ndap_rt::clock::{MAX_CATCH_UP_PERIODS, PeriodicClock};
use ndap_rt::stats::Histogram;
use ndap_rt::task::Pose2;
use ndap_rt::wire::{
    self, JointCommand, RobotState, SimRequest, SimResponse, control_result, sim_op,
};
use ndap_rt::{profile, signals};
use ndap_sim::Simulator;
use ndap_sim::faults::{FaultInjector, Outgoing};
use ndap_sim::latency_probe::LatencyProbe;
use ndap_sim::ports::SimPorts;
use std::time::{Duration, Instant};

#[derive(Parser, Debug)]
#[command(
    name = "ndap-sim",
    version,
    about = "ndap simulator harness: emulated arm + gripper and Push-T physics over iceoryx2"
)]
struct Args {
    /// Config file (TOML). Default: the shipped config/ndap.toml.
    #[arg(long)]
    config: Option<std::path::PathBuf>,
    /// Instance name; overrides `ipc.instance`.
    #[arg(long)]
    instance: Option<String>,
    /// Wait for one command per tick (deterministic); overrides `sim.mode`.
    #[arg(long, conflicts_with = "realtime")]
    lockstep: bool,
    /// Tick on wall-clock deadlines; overrides `sim.mode`.
    #[arg(long)]
    realtime: bool,
    /// Task to simulate (push-t).
    #[arg(long)]
    task: Option<String>,
    /// Seed of the first episode's reset; overrides `sim.seed`.
    #[arg(long)]
    seed: Option<u64>,
    /// Exit after this many ticks (bounds test runs).
    #[arg(long)]
    max_ticks: Option<u64>,
    /// Benchmark: run N ticks against a scripted pusher motion, print the
    /// per-tick compute time (physics, arm, publish) and exit.
    #[arg(long, value_name = "N")]
    bench_ticks: Option<u64>,
    /// Fault injection: faults below start at this tick.
    #[arg(long, default_value_t = 0)]
    fault_at_tick: u64,
    /// Fault injection: drop N state messages.
    #[arg(long, value_name = "N")]
    drop_states: Option<u64>,
    /// Fault injection: freeze the state stream (same seq) for N ticks.
    #[arg(long, value_name = "N")]
    freeze_states: Option<u64>,
    /// Fault injection: delay each state by US microseconds for 1000 ticks.
    #[arg(long, value_name = "US")]
    delay_states_us: Option<u64>,
    /// Fault injection: publish NaN joint positions for N ticks.
    #[arg(long, value_name = "N")]
    nan_states: Option<u64>,
    /// Fault injection: publish out-of-range joint positions for N ticks.
    #[arg(long, value_name = "N")]
    out_of_range_states: Option<u64>,
    /// Fault injection: publish a wrong abi_version for N ticks.
    #[arg(long, value_name = "N")]
    bad_abi_states: Option<u64>,
    /// Fault injection: publish +Inf joint positions for N ticks.
    #[arg(long, value_name = "N")]
    inf_states: Option<u64>,
    /// Fault injection: hold back N states (at most 256), then publish them
    /// back to back in one tick.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(0..=wire::sim_fault::MAX_BURST))]
    burst_states: Option<u64>,
    /// Fault injection: after 20 normal ticks, re-publish an older state
    /// (a regressed sequence number) for N ticks.
    #[arg(long, value_name = "N")]
    replay_states: Option<u64>,
    /// Fault injection: exit abruptly (SIGKILL itself) at --fault-at-tick.
    #[arg(long)]
    crash: bool,
    /// Benchmark (realtime mode): measure state → answering command latency
    /// and write it as JSON to PATH (see `ndap bench latency`).
    #[arg(long, value_name = "PATH")]
    latency_probe: Option<std::path::PathBuf>,
    /// Length of the --latency-probe window, s (it starts 1 s after the
    /// first answered state).
    #[arg(long, value_name = "S", default_value_t = 10.0)]
    latency_probe_seconds: f64,
    /// Fraction of a period the --latency-probe waits (busy) for each
    /// answer, 0..=0.95; later answers are seen at the next tick.
    #[arg(long, value_name = "F", default_value_t = ndap_sim::latency_probe::SPIN_FRACTION)]
    latency_probe_spin: f64,
}

fn load_config(args: &Args) -> Result<Config> {
    let mut config = match &args.config {
        Some(path) => Config::load(path)?,
        None => Config::shipped_default(),
    };
    if let Some(i) = &args.instance {
        config.ipc.instance = i.clone();
    }
    if args.lockstep {
        config.sim.mode = SimMode::Lockstep;
    }
    if args.realtime {
        config.sim.mode = SimMode::Realtime;
    }
    if let Some(seed) = args.seed {
        config.sim.seed = seed;
    }
    if let Some(task) = &args.task {
        config
            .select_task(task)
            .map_err(|e| anyhow::anyhow!("--task {task:?}: {e}"))?;
    }
    // Overrides go through the same validation as the file.
    config
        .validate()
        .map_err(|problems| ndap_config::ConfigError::Invalid {
            file: "command-line overrides".into(),
            problems,
        })?;
    Ok(config)
}

fn faults_from(args: &Args) -> FaultInjector {
    let mut f = FaultInjector::new();
    f.start_at(args.fault_at_tick);
    use wire::sim_fault::*;
    for (kind, n) in [
        (DROP, args.drop_states),
        (FREEZE, args.freeze_states),
        (DELAY, args.delay_states_us),
        (NAN, args.nan_states),
        (OUT_OF_RANGE, args.out_of_range_states),
        (BAD_ABI, args.bad_abi_states),
        (INF, args.inf_states),
        (BURST, args.burst_states),
        (REPLAY, args.replay_states),
    ] {
        if let Some(n) = n {
            f.arm(kind, n);
        }
    }
    if args.crash {
        f.arm(CRASH, 0);
    }
    f
}

fn main() {
    let args = Args::parse();
    if let Err(e) = run(args) {
        eprintln!("ndap-sim: error: {e:#}");
        std::process::exit(2);
    }
}

/// Heap grown and touched at start-up (`ndap_rt::heap`): the physics still
/// allocates in its steady state (most likely rapier's contact manifolds), and this
/// serves its new high-water marks from resident pages, so the robot's
/// stand-in keeps a flat RSS through a soak. 8 MiB is about 60× the one
/// step a 30-minute soak measured without it.
const SIM_HEAP_RESERVE: usize = 8 << 20;

/// Stack touched (and locked) before the realtime loop: the physics' deepest
/// calls stay on pages that are already resident.
const SIM_STACK_PREFAULT: usize = 512 << 10;

fn run(args: Args) -> Result<()> {
    // First, before the physics world exists.
    for problem in ndap_rt::heap::configure_malloc(SIM_HEAP_RESERVE) {
        eprintln!("ndap-sim: warning: {problem}");
    }
    let config = load_config(&args)?;
    let mut sim = Simulator::new(&config).context("cannot start the simulator")?;
    if let Some(n) = args.bench_ticks {
        return bench(&config, sim, n);
    }
    if config.sim.mode == SimMode::Realtime
        && let Some(cpu) = config.sim.cpu
    {
        place_on(&config, cpu);
    }
    let mut ports = SimPorts::open(&config.ipc.instance)?;
    if config.sim.mode == SimMode::Realtime {
        // The robot's stand-in keeps real-time memory too: everything it
        // has mapped, the ports' segments included, locked and resident,
        // so a first-time code path mid-soak neither faults nor grows the
        // RSS (a 30-minute soak saw it step by 60 KiB at minute 20.9).
        if let Some(problem) = ndap_rt::heap::lock_all() {
            eprintln!("ndap-sim: warning: {problem}");
        }
        ndap_rt::heap::prefault_stack(SIM_STACK_PREFAULT);
    }
    signals::install_termination_handlers();
    let mut faults = faults_from(&args);
    eprintln!(
        "ndap-sim: instance '{}', {} at {} Hz, {} mode, episode seed {}",
        config.ipc.instance,
        config.robot.profile.name(),
        config.sim.rate_hz,
        match config.sim.mode {
            SimMode::Realtime => "realtime",
            SimMode::Lockstep => "lockstep",
        },
        config.sim.seed
    );
    let max_ticks = args.max_ticks.unwrap_or(u64::MAX);
    let mut probe = match &args.latency_probe {
        Some(path) => {
            if config.sim.mode != SimMode::Realtime {
                bail!("--latency-probe needs --realtime (lockstep waits for every command anyway)");
            }
            if !(args.latency_probe_seconds > 0.0 && args.latency_probe_seconds <= 3600.0) {
                bail!(
                    "--latency-probe-seconds {}: must be in (0, 3600]",
                    args.latency_probe_seconds
                );
            }
            if !(0.0..=0.95).contains(&args.latency_probe_spin) {
                bail!(
                    "--latency-probe-spin {}: must be in 0..=0.95 (a fraction of the period)",
                    args.latency_probe_spin
                );
            }
            Some(LatencyProbe::with_spin(
                path.clone(),
                args.latency_probe_seconds,
                args.latency_probe_spin,
            ))
        }
        None => None,
    };
    match config.sim.mode {
        SimMode::Realtime => run_realtime(
            &config,
            &mut sim,
            &mut ports,
            &mut faults,
            max_ticks,
            probe.as_mut(),
        ),
        SimMode::Lockstep => run_lockstep(&config, &mut sim, &mut ports, &mut faults, max_ticks),
    }
    eprintln!("ndap-sim: stopped after {} ticks", sim.tick_count());
    Ok(())
}

/// Pins the process to `sim.cpu` before it opens its ports, so every
/// thread it (or iceoryx2) starts stays there too. A CPU that is not online
/// or cannot be had is a warning, as in ndapd without `loop.require_rt`:
/// the robot's stand-in then runs where the kernel puts it.
fn place_on(config: &Config, cpu: u32) {
    for p in config
        .check_cpus(&ndap_rt::cpus::online())
        .into_iter()
        .filter(|p| p.path == "sim.cpu")
    {
        eprintln!("ndap-sim: warning: {p}");
    }
    match ndap_rt::cpus::pin("ndap-sim", &[cpu]) {
        Ok(()) => eprintln!("ndap-sim: on CPU {cpu} (sim.cpu)"),
        Err(e) => eprintln!("ndap-sim: warning: {e}"),
    }
}

fn publish(ports: &SimPorts, faults: &mut FaultInjector, tick: u64, state: &RobotState) {
    let delay = faults.delay_us(tick);
    if delay > 0 {
        std::thread::sleep(Duration::from_micros(delay));
    }
    match faults.apply(tick, state) {
        Outgoing::Publish(s) => ports.publish(&s),
        Outgoing::Drop => {}
        Outgoing::Burst => {
            for s in faults.released_burst() {
                ports.publish(s);
            }
        }
        Outgoing::Crash => {
            // SAFETY: plain syscall; we want to die exactly like `kill -9`.
            unsafe { libc::kill(libc::getpid(), libc::SIGKILL) };
        }
    }
}

fn take_command(ports: &mut SimPorts, sim: &mut Simulator) -> Option<JointCommand> {
    let r = ports.latest_command()?;
    if r.new_source {
        sim.command_source_changed();
    }
    Some(r.value)
}

fn run_realtime(
    config: &Config,
    sim: &mut Simulator,
    ports: &mut SimPorts,
    faults: &mut FaultInjector,
    max_ticks: u64,
    mut probe: Option<&mut LatencyProbe>,
) {
    let mut clock = PeriodicClock::from_rate_hz(config.sim.rate_hz);
    let period_ns = 1e9 / f64::from(config.sim.rate_hz);
    // A command the probe's wait picked up, applied at the next tick unless
    // a newer one arrives first.
    let mut held: Option<JointCommand> = None;
    publish(ports, faults, sim.tick_count(), sim.state());
    while !signals::terminate_requested() && sim.tick_count() < max_ticks {
        // Deadlines missed while the process was off the CPU are ticked
        // now, before the newest command is applied, so that the arm moves
        // as one with its own 1 kHz clock would. They are counted from the
        // periods since the last wake-up, which include a late wake-up's
        // own (`missed` alone counted them one tick too late, after the
        // command). The bound is the controller's catch-up bound: when the
        // whole VM stalls, ndapd catches its trajectory up by the same
        // periods, and a lower one (it was the arm's missed-command limit,
        // 20) left the arm behind a command 36–49 ms ahead in a soak, and
        // its joints surged to 9 rad/s.
        let missed = clock
            .wait()
            .periods
            .saturating_sub(1)
            .min(MAX_CATCH_UP_PERIODS);
        for _ in 0..missed {
            if sim.tick_count() + 1 >= max_ticks {
                break;
            }
            sim.tick_late();
        }
        let mut command = take_command(ports, sim);
        if let (Some(p), Some(c)) = (probe.as_deref_mut(), &command) {
            p.received(c, wire::monotonic_ns(), true, u64::MAX);
        }
        if command.is_none() {
            command = held.take();
        }
        held = None;
        let state = *sim.tick(command.as_ref());
        publish(ports, faults, sim.tick_count(), &state);
        if let Some(p) = probe.as_deref_mut() {
            p.published(&state);
            held = wait_for_answer(ports, sim, p, &state, period_ns);
            if let Err(e) = p.maybe_write(wire::monotonic_ns()) {
                eprintln!("ndap-sim: cannot write the latency probe: {e}");
            }
        }
        serve(ports, sim, faults);
    }
}

/// Busy-waits (up to a fraction of the period) for the command answering
/// `state`, so its receive time is exact; returns the newest command seen.
fn wait_for_answer(
    ports: &mut SimPorts,
    sim: &mut Simulator,
    probe: &mut LatencyProbe,
    state: &RobotState,
    period_ns: f64,
) -> Option<JointCommand> {
    let deadline = state.stamp_ns + (period_ns * probe.spin_fraction()) as u64;
    let mut newest = None;
    loop {
        let now = wire::monotonic_ns();
        if let Some(c) = take_command(ports, sim) {
            let answers = probe.received(&c, now, false, state.seq);
            newest = Some(c);
            if answers {
                return newest;
            }
        }
        if now >= deadline {
            return newest;
        }
        std::hint::spin_loop();
    }
}

fn run_lockstep(
    config: &Config,
    sim: &mut Simulator,
    ports: &mut SimPorts,
    faults: &mut FaultInjector,
    max_ticks: u64,
) {
    let timeout = Duration::from_millis(u64::from(config.sim.lockstep_timeout_ms));
    publish(ports, faults, sim.tick_count(), sim.state());
    while !signals::terminate_requested() && sim.tick_count() < max_ticks {
        // Wait for the command that answers the state just published.
        let waiting_for = sim.state().seq;
        let started = Instant::now();
        let mut answer = None;
        while answer.is_none() && started.elapsed() < timeout && !signals::terminate_requested() {
            if let Some(c) = take_command(ports, sim)
                && c.state_seq >= waiting_for
            {
                answer = Some(c);
                break;
            }
            let episode = sim.episode().index;
            serve(ports, sim, faults);
            if sim.state().seq != waiting_for || sim.episode().index != episode {
                // A reset produced a new state: publish it and wait for its answer.
                publish(ports, faults, sim.tick_count(), sim.state());
                break;
            }
            ports.wait_for_command_event(Duration::from_millis(1));
        }
        if sim.state().seq != waiting_for {
            continue;
        }
        let state = *sim.tick(answer.as_ref());
        publish(ports, faults, sim.tick_count(), &state);
        serve(ports, sim, faults);
        if sim.state().seq != state.seq {
            // A reset was served just now (its request came with the
            // command): publish its state, or the next wait would be for
            // the answer to a state nobody has seen.
            publish(ports, faults, sim.tick_count(), sim.state());
        }
    }
}

/// The refusal of an unknown fault kind (or a burst that is too long).
const FAULT_KINDS: &str = "fault: unknown kind (valid 0..=10) or burst over 256 states";

fn serve(ports: &SimPorts, sim: &mut Simulator, faults: &mut FaultInjector) {
    ports.serve(|req| handle_request(req, sim, faults));
}

fn handle_request(
    req: &SimRequest,
    sim: &mut Simulator,
    faults: &mut FaultInjector,
) -> SimResponse {
    if req.abi_version != wire::ABI_VERSION {
        return sim.response(
            req.seq,
            control_result::UNSUPPORTED,
            "abi_version mismatch: this simulator speaks 1",
        );
    }
    match req.op {
        sim_op::RESET => {
            let result = if req.use_pose != 0 {
                let [x, y, theta] = req.pose;
                sim.reset_to(Pose2::new(x, y, theta), req.pusher_xy)
            } else {
                sim.reset_seeded(req.seed)
            };
            match result {
                Ok(()) => sim.response(req.seq, control_result::OK, "reset"),
                Err(e) => sim.response(req.seq, control_result::INVALID_ARGUMENT, &e.to_string()),
            }
        }
        sim_op::QUERY => sim.response(req.seq, control_result::OK, ""),
        sim_op::INJECT_FAULT => {
            if faults.arm(req.fault, req.fault_count) {
                sim.response(req.seq, control_result::OK, "fault armed")
            } else {
                sim.response(req.seq, control_result::INVALID_ARGUMENT, FAULT_KINDS)
            }
        }
        sim_op::RECOVER => {
            sim.recover();
            sim.response(req.seq, control_result::OK, "recovered")
        }
        _ => sim.response(
            req.seq,
            control_result::UNSUPPORTED,
            "op: unknown, valid 1..=4",
        ),
    }
}

/// `--bench-ticks N`: joint 1 swings sinusoidally (a smooth joint-space
/// trajectory well inside every limit), so the pusher sweeps an arc through
/// the block and contact is made; only the simulator's tick and the publish
/// are timed.
fn bench(config: &Config, mut sim: Simulator, n: u64) -> Result<()> {
    let instance = format!("bench-{}", std::process::id());
    let ports = SimPorts::open(&instance)?;
    let kin = profile::kinematics_for(&config.robot);
    let start_xy = [0.200, 0.200];
    sim.reset_to(Pose2::new(0.4, 0.4, 0.0), start_xy)?;
    let q0 = sim.state().q;
    // Amplitude: 0.3 rad for the arm's base joint, 0.1 m for the gantry axis.
    let amplitude = if n_is_arm(config) { 0.3 } else { 0.1 };
    let mut q_block = q0;
    q_block[0] += amplitude;
    let block_xy = kin.ee_xy_table(&q_block);
    sim.reset_to(Pose2::new(block_xy[0], block_xy[1], 0.3), start_xy)?;
    let n_joints = config.robot.profile.n_joints();
    let mut hist = Histogram::new();
    let dt = sim.tick_dt();
    let omega = 2.0 * core::f64::consts::PI / 4.0;
    for k in 0..n {
        let t = k as f64 * dt;
        let mut c = JointCommand {
            n_joints: n_joints as u32,
            seq: k + 1,
            mode_flags: wire::mode::POSITION,
            ..JointCommand::zeroed()
        };
        c.q = q0;
        // 1 − cos starts at rest: no velocity step on the first command.
        c.q[0] += amplitude * (1.0 - (omega * t).cos());
        c.dq[0] = amplitude * omega * (omega * t).sin();
        let t0 = Instant::now();
        let state = *sim.tick(Some(&c));
        ports.publish(&state);
        hist.record(t0.elapsed().as_nanos() as u64);
    }
    let s = hist.summary();
    let st = sim.state();
    println!(
        "ndap-sim --bench-ticks {n} ({} at {} Hz, pusher sweeping through the block)",
        config.robot.profile.name(),
        config.sim.rate_hz
    );
    println!(
        "tick compute (physics + arm + publish): p50 {:.1} µs  p99 {:.1} µs  p99.9 {:.1} µs  max {:.1} µs",
        s.p50_ns as f64 / 1e3,
        s.p99_ns as f64 / 1e3,
        s.p999_ns as f64 / 1e3,
        s.max_ns as f64 / 1e3
    );
    let moved = ((st.object_pose[0] - block_xy[0]).powi(2)
        + (st.object_pose[1] - block_xy[1]).powi(2))
    .sqrt();
    println!(
        "arm: fault_code {} ({}), rejected {}; the block moved {:.1} mm",
        st.fault_code,
        wire::fault::name(st.fault_code),
        st.rejected_commands,
        moved * 1e3
    );
    if st.fault_code != 0 {
        bail!(
            "the scripted motion caused a reflex stop: the benchmark did not measure a healthy arm"
        );
    }
    if moved < 0.005 {
        bail!("the pusher never moved the block: the benchmark did not measure contact");
    }
    Ok(())
}

fn n_is_arm(config: &Config) -> bool {
    config.robot.profile == ndap_config::RobotProfile::Panda7
}
