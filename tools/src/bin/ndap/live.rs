//! Live episodes: `ndap-sim --realtime` and `ndapd` as separate processes
//! over iceoryx2, driven the way an operator would drive them (`ndapctl
//! start/stop/reset` requests to the daemon, seeded resets to the
//! simulator). Used by `ndap demo` and `ndap soak`.
//!
//! An episode means what it means in `ndap eval` (the lockstep rig): the
//! simulator resets the block and the pusher from the task's reset
//! distribution with a seed (`ndap_sim::episode::sample_initial_state`),
//! and its `Episode` decides coverage and success (coverage >
//! `task.success_coverage`, sticky) and the length (`task.max_seconds` of
//! simulated time from the reset). This module only reads those back over
//! the sim service (`sim_op::QUERY`); it computes neither.

use anyhow::{Context, Result, bail};
use ndap_config::Config;
use ndap_daemon::client::ControlClient;
use ndap_daemon::control::state_name;
use ndap_daemon::status_text::mode_name;
use ndap_rt::rpc::SimClient;
use ndap_rt::supervisor::FaultReason;
use ndap_rt::wire::{
    ControlRequest, StatusSnapshot, control_op, control_result, fault, monotonic_ns,
};
use ndap_sim::episode::sample_initial_state;
use ndap_tools::child_process::{Proc, Stopped, remove_dead_nodes, sibling_binary};
use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Answer timeout of one control or sim request.
const CALL_TIMEOUT: Duration = Duration::from_secs(2);
/// How long the processes may take to come up (the daemon loads its models).
const STARTUP_TIMEOUT: Duration = Duration::from_secs(30);
/// How long braking to IDLE, or recovering from FAULT, may take.
const SETTLE_TIMEOUT: Duration = Duration::from_secs(10);
/// Poll period of an episode: coverage, mode and faults are read this
/// often, so a time to success is known to within this much.
pub const POLL: Duration = Duration::from_millis(50);
/// A reset has reached the daemon once its pusher reading is this close to
/// the reset's pusher position, m.
const RESET_SEEN_M: f64 = 0.002;

/// How an episode ended.
#[derive(Debug, Clone, PartialEq)]
pub enum EpisodeEnd {
    /// Coverage exceeded `task.success_coverage`.
    Success,
    /// `task.max_seconds` of simulated time passed without success.
    TimeUp,
    /// The daemon left RUN by itself (FAULT, or the arm stopped): never
    /// part of the task, so always unexpected.
    Fault(String),
    /// Ctrl-C (or SIGTERM) while it ran, or the soak's time ran out; not
    /// counted.
    Interrupted,
}

/// One finished live episode.
#[derive(Debug, Clone)]
pub struct LiveEpisode {
    pub seed: u64,
    /// Initial block (x mm, y mm, θ deg) and pusher (mm) of the reset.
    pub initial_block: [f64; 3],
    pub initial_pusher: [f64; 2],
    pub end: EpisodeEnd,
    pub max_coverage: f64,
    pub final_coverage: f64,
    /// Simulated seconds from START to the first poll that saw success.
    pub time_to_success_s: Option<f64>,
    /// Simulated seconds in RUN.
    pub seconds: f64,
    pub mode_switches: u64,
}

impl LiveEpisode {
    pub fn success(&self) -> bool {
        self.end == EpisodeEnd::Success
    }
}

/// A fault as the rig saw it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SeenFault {
    /// What the daemon said about it (its fault reason and the robot's).
    pub what: String,
    /// CLOCK_MONOTONIC when a status first showed it, ns: the clock of the
    /// soak's scheduler trace and of the flight recorder.
    pub seen_mono_ns: u64,
    /// The real-time threads whose stall would explain it (see
    /// [`suspects`]).
    pub suspects: &'static [&'static str],
}

/// The real-time threads a fault points at: missing commands (the arm's
/// communication stop) are the servo thread's, a stale state stream is
/// the simulator's; anything else could be either.
pub fn suspects(s: &StatusSnapshot) -> &'static [&'static str] {
    if s.robot_fault_code == fault::COMMUNICATION_CONSTRAINTS {
        &["ndapd-servo"]
    } else if state_name(s.supervisor_state) == "FAULT"
        && s.last_fault == FaultReason::StaleState.code()
    {
        &["ndap-sim"]
    } else {
        &["ndapd-servo", "ndap-sim"]
    }
}

/// How the two processes ended.
pub struct Shutdown {
    pub daemon: Stopped,
    pub sim: Stopped,
    /// iceoryx2 nodes of dead processes whose resources were removed.
    pub removed_nodes: usize,
}

impl Shutdown {
    pub fn clean(&self) -> bool {
        self.daemon.clean() && self.sim.clean()
    }
}

/// The simulator and the daemon as running processes, with clients to both.
pub struct LiveRig {
    pub instance: String,
    pub config: Config,
    config_file: PathBuf,
    // Field order is drop order: clients, then the daemon (it brakes while
    // the simulator still answers), then the simulator.
    control: Option<ControlClient>,
    sim_client: Option<SimClient>,
    daemon: Option<Proc>,
    sim: Option<Proc>,
    progress: Progress,
    /// Every FAULT the daemon went into (and was recovered from), in order.
    faults: Vec<SeenFault>,
    /// The current FAULT is already in `faults`.
    fault_counted: bool,
}

impl LiveRig {
    /// Writes `config` (on a fresh instance) to a temp file, starts
    /// `ndap-sim --realtime` and `ndapd` on it, and waits for the daemon to
    /// be IDLE. Installs the Ctrl-C handler: from here on, SIGINT and
    /// SIGTERM end the run at the next poll.
    pub fn start(mut config: Config) -> Result<Self> {
        ndap_rt::signals::install_termination_handlers();
        let instance = format!("live-{}", std::process::id());
        config.ipc.instance = instance.clone();
        let config_file = std::env::temp_dir().join(format!("ndap-{instance}.toml"));
        std::fs::write(&config_file, config.to_toml_string())
            .with_context(|| format!("cannot write {}", config_file.display()))?;
        let sim_bin = sibling_binary("ndap-sim")?;
        let daemon_bin = sibling_binary("ndapd")?;
        let mut rig = LiveRig {
            instance,
            config,
            config_file,
            control: None,
            sim_client: None,
            daemon: None,
            sim: None,
            progress: Progress::new(),
            faults: Vec::new(),
            fault_counted: false,
        };
        let file = rig.config_file.display().to_string();
        // The simulated arm below the servo loop but above ndapd's planner
        // thread (servo − 10): at equal priority a 10–20 ms MPPI replan on
        // the simulator's CPU held its ticks back past safety.stale_cycles
        // (seen as stale FAULTs in a 30-minute soak).
        let sim_priority = rig.config.servo_loop.priority.saturating_sub(5).max(1);
        let sim = Proc::spawn_with_priority(
            "ndap-sim",
            &sim_bin,
            &["--config", &file, "--realtime"],
            &[],
            Some(sim_priority),
        )?;
        if !sim.is_fifo() {
            rig.progress.finish(&format!(
                "note: ndap-sim runs without real-time priority (SCHED_FIFO {sim_priority} refused); on a loaded machine its late ticks can fault episodes"
            ));
        }
        rig.sim = Some(sim);
        let deadline = Instant::now() + STARTUP_TIMEOUT;
        rig.sim_client = Some(rig.wait_for("ndap-sim to answer", deadline, |r| {
            let mut c = SimClient::connect("ndap-live", &r.instance).ok()?;
            c.query(Duration::from_millis(200)).ok()?;
            Some(c)
        })?);
        let log = std::env::var("NDAP_LOG").unwrap_or_else(|_| "warn".into());
        rig.daemon = Some(Proc::spawn(
            "ndapd",
            &daemon_bin,
            &["--config", &file],
            &[("NDAP_LOG", log)],
        )?);
        rig.control = Some(rig.wait_for("ndapd to serve ndapctl", deadline, |r| {
            ControlClient::connect(&r.instance).ok()
        })?);
        rig.wait_for("ndapd to reach IDLE", deadline, |r| {
            let s = r.status().ok()?;
            (state_name(s.supervisor_state) == "IDLE").then_some(())
        })?;
        let (daemon, sim) = rig.pids();
        rig.progress.finish(&format!(
            "started ndap-sim (pid {sim}) and ndapd (pid {daemon}) on instance '{}'",
            rig.instance
        ));
        Ok(rig)
    }

    /// Polls `f` until it gives a value; fails at `deadline`, on Ctrl-C,
    /// or as soon as a child has exited (its stderr shows why).
    fn wait_for<T>(
        &mut self,
        what: &str,
        deadline: Instant,
        mut f: impl FnMut(&mut Self) -> Option<T>,
    ) -> Result<T> {
        loop {
            self.check_children()?;
            if let Some(v) = f(self) {
                return Ok(v);
            }
            if ndap_rt::signals::terminate_requested() {
                bail!("interrupted while waiting for {what}");
            }
            if Instant::now() > deadline {
                bail!("timed out waiting for {what}");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn check_children(&mut self) -> Result<()> {
        for p in [self.daemon.as_mut(), self.sim.as_mut()]
            .into_iter()
            .flatten()
        {
            if let Some(status) = p.exited() {
                bail!("{} exited ({status}); its error is printed above", p.name);
            }
        }
        Ok(())
    }

    /// Pids of the daemon and the simulator.
    pub fn pids(&self) -> (u32, u32) {
        (
            self.daemon.as_ref().map_or(0, Proc::pid),
            self.sim.as_ref().map_or(0, Proc::pid),
        )
    }

    /// Resident set sizes of the daemon and the simulator, KiB.
    pub fn rss_kib(&self) -> (Option<u64>, Option<u64>) {
        (
            self.daemon.as_ref().and_then(Proc::rss_kib),
            self.sim.as_ref().and_then(Proc::rss_kib),
        )
    }

    fn control(&mut self, op: u32) -> Result<ndap_rt::wire::ControlResponse> {
        let client = self.control.as_mut().context("ndapd is not connected")?;
        Ok(client.call(&ControlRequest::new(op), CALL_TIMEOUT)?)
    }

    /// `ndapctl status`.
    pub fn status(&mut self) -> Result<StatusSnapshot> {
        Ok(self.control(control_op::STATUS)?.status)
    }

    fn sim(&mut self) -> Result<&mut SimClient> {
        self.sim_client
            .as_mut()
            .context("ndap-sim is not connected")
    }

    /// Brings the daemon to IDLE: stops a RUN (braking), or recovers from
    /// FAULT (`sim RECOVER` clears an arm stop, then `ndapctl reset`),
    /// recording the fault in [`Self::faults`].
    pub fn settle_to_idle(&mut self) -> Result<()> {
        let deadline = Instant::now() + SETTLE_TIMEOUT;
        loop {
            self.check_children()?;
            let s = self.status()?;
            match state_name(s.supervisor_state) {
                "IDLE" => {
                    self.fault_counted = false;
                    return Ok(());
                }
                "RUN" | "GOTO" | "HOLD" => {
                    self.control(control_op::STOP)?;
                }
                "FAULT" => {
                    self.record_fault(&s, monotonic_ns());
                    self.sim()?.recover(CALL_TIMEOUT)?;
                    // Refused while the state stream is not yet healthy;
                    // tried again at the next poll.
                    let _ = self.control(control_op::RESET)?;
                }
                _ => {} // INIT, BRAKING: wait.
            }
            if Instant::now() > deadline {
                bail!(
                    "ndapd did not come to IDLE within {} s (state {})",
                    SETTLE_TIMEOUT.as_secs(),
                    state_name(s.supervisor_state)
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Runs one episode from `seed`: IDLE, seeded simulator reset, `start
    /// TASK`, then polls until success, time-up, a fault or Ctrl-C, and
    /// stops the run. `label` leads the progress line ("episode 2/5");
    /// `on_poll` runs at every poll (the soak samples memory there); when
    /// it returns false the episode ends as [`EpisodeEnd::Interrupted`] (the
    /// soak's time is up).
    pub fn run_episode(
        &mut self,
        label: &str,
        seed: u64,
        on_poll: &mut dyn FnMut(&mut LiveRig) -> bool,
    ) -> Result<LiveEpisode> {
        let task = self.config.task.clone();
        self.settle_to_idle()?;
        let init = sample_initial_state(&task, seed);
        let mut result = LiveEpisode {
            seed,
            initial_block: [
                init.block.x * 1e3,
                init.block.y * 1e3,
                init.block.theta.to_degrees(),
            ],
            initial_pusher: [init.pusher_xy[0] * 1e3, init.pusher_xy[1] * 1e3],
            end: EpisodeEnd::Interrupted,
            max_coverage: 0.0,
            final_coverage: 0.0,
            time_to_success_s: None,
            seconds: 0.0,
            mode_switches: 0,
        };
        let reset = self.sim()?.reset_seeded(seed, CALL_TIMEOUT)?;
        let episode = reset.episode;
        // The daemon follows the reset once it has taken a state from the
        // new episode (it re-syncs its smoother to the teleported arm).
        let deadline = Instant::now() + SETTLE_TIMEOUT;
        self.wait_for("ndapd to see the reset", deadline, |r| {
            let s = r.status().ok()?;
            let d = (s.ee_xy[0] - init.pusher_xy[0]).hypot(s.ee_xy[1] - init.pusher_xy[1]);
            (d < RESET_SEEN_M).then_some(())
        })?;
        let before = self.status()?;
        let mut start = ControlRequest::new(control_op::START);
        start.text.set(task.name.name());
        let client = self.control.as_mut().context("ndapd is not connected")?;
        let r = client.call(&start, CALL_TIMEOUT)?;
        if state_name(r.status.supervisor_state) == "FAULT" {
            // It faulted between the reset and the start: a fault like any
            // other (the next settle recovers from it), not a refusal.
            let what = fault_text(&r.status);
            self.record_fault(&r.status, monotonic_ns());
            result.end = EpisodeEnd::Fault(what.clone());
            self.progress.finish(&format!(
                "{label}  seed {seed}  FAULT before the start: {what}"
            ));
            return Ok(result);
        }
        if r.result != control_result::OK {
            bail!(
                "`ndapctl start {}` refused: {}",
                task.name.name(),
                r.message.as_str()
            );
        }
        let started = self.sim()?.query(CALL_TIMEOUT)?;
        let t0 = started.sim_time_ns as f64 / 1e9;
        let wall0 = Instant::now();
        let dt = 1.0 / f64::from(self.config.sim.rate_hz);
        // Simulated time stalls only if the simulator does; the wall-clock
        // bound catches that.
        let wall_bound = Duration::from_secs_f64(task.max_seconds * 3.0 + 10.0);
        loop {
            std::thread::sleep(POLL);
            if ndap_rt::signals::terminate_requested() {
                break;
            }
            self.check_children()?;
            let q = self.sim()?.query(CALL_TIMEOUT)?;
            if q.episode != episode {
                bail!(
                    "the simulator's episode changed from {episode} to {} during the run: \
                     is another client resetting instance '{}'?",
                    q.episode,
                    self.instance
                );
            }
            let s = self.status()?;
            let seen_ns = monotonic_ns();
            let sim_s = q.sim_time_ns as f64 / 1e9;
            result.seconds = sim_s - t0;
            result.max_coverage = q.max_coverage;
            result.final_coverage = q.coverage;
            result.mode_switches = s.mode_switches.saturating_sub(before.mode_switches);
            let state = state_name(s.supervisor_state);
            self.progress.update(&format!(
                "{label}  seed {seed}  {state} {:<6}  coverage {:.3} (max {:.3})  {:>5.1} s",
                mode_name(s.mode),
                q.coverage,
                q.max_coverage,
                result.seconds
            ));
            if !on_poll(self) {
                break;
            }
            if q.success != 0 {
                result.time_to_success_s = Some(result.seconds);
                result.end = EpisodeEnd::Success;
                break;
            }
            if state != "RUN" || s.robot_fault_code != 0 {
                // Braking by itself ends in FAULT, which says why: wait for it.
                let s = self.after_braking(s)?;
                let what = self.record_fault(&s, seen_ns);
                result.end = EpisodeEnd::Fault(what);
                break;
            }
            if sim_s + 0.5 * dt >= task.max_seconds {
                result.end = EpisodeEnd::TimeUp;
                break;
            }
            if wall0.elapsed() > wall_bound {
                bail!(
                    "simulated time advanced only {:.1} s in {:.0} s of wall-clock time: the simulator stalls",
                    result.seconds,
                    wall0.elapsed().as_secs_f64()
                );
            }
        }
        if result.end != EpisodeEnd::Interrupted {
            // Brake now, not at the next episode: the block stays where it
            // ended, and a fault is recovered from by the next settle.
            let s = self.status()?;
            if state_name(s.supervisor_state) == "RUN" {
                self.control(control_op::STOP)?;
            }
        }
        let outcome = match &result.end {
            EpisodeEnd::Success => format!(
                "success at {:.2} s",
                result.time_to_success_s.unwrap_or(f64::NAN)
            ),
            EpisodeEnd::TimeUp => format!("no success in {:.0} s", task.max_seconds),
            EpisodeEnd::Fault(f) => format!("FAULT: {f}"),
            EpisodeEnd::Interrupted => "interrupted".into(),
        };
        self.progress.finish(&format!(
            "{label}  seed {seed}  {outcome}  max coverage {:.3}  final {:.3}  {} mode switches",
            result.max_coverage, result.final_coverage, result.mode_switches
        ));
        Ok(result)
    }

    /// The first status after `s` that is not BRAKING (at most
    /// [`SETTLE_TIMEOUT`] later).
    fn after_braking(&mut self, mut s: StatusSnapshot) -> Result<StatusSnapshot> {
        let deadline = Instant::now() + SETTLE_TIMEOUT;
        while state_name(s.supervisor_state) == "BRAKING" && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(10));
            s = self.status()?;
        }
        Ok(s)
    }

    /// Every fault seen so far (in an episode or between episodes).
    pub fn faults(&self) -> &[SeenFault] {
        &self.faults
    }

    /// Records the fault `s` shows, first seen at `seen_ns` (once per
    /// FAULT); returns what it was.
    fn record_fault(&mut self, s: &StatusSnapshot, seen_ns: u64) -> String {
        let what = fault_text(s);
        if !self.fault_counted {
            self.faults.push(SeenFault {
                what: what.clone(),
                seen_mono_ns: seen_ns,
                suspects: suspects(s),
            });
            self.fault_counted = true;
        }
        what
    }

    /// Stops the daemon (SIGTERM: it brakes, then exits), then the
    /// simulator; removes the temp config and any stale iceoryx2 node.
    pub fn shutdown(mut self) -> Shutdown {
        self.control = None;
        self.sim_client = None;
        let daemon = self
            .daemon
            .take()
            .map_or(Stopped::Killed, |mut p| p.terminate());
        let sim = self
            .sim
            .take()
            .map_or(Stopped::Killed, |mut p| p.terminate());
        let _ = std::fs::remove_file(&self.config_file);
        Shutdown {
            daemon,
            sim,
            removed_nodes: remove_dead_nodes(),
        }
    }
}

impl Drop for LiveRig {
    fn drop(&mut self) {
        // An error path: the procs' own Drop stops them, in field order.
        let _ = std::fs::remove_file(&self.config_file);
    }
}

/// What a status says about the fault it shows: the daemon's reason in
/// FAULT, or how it left RUN by itself (the arm stopped while it ran).
fn fault_text(s: &StatusSnapshot) -> String {
    let state = state_name(s.supervisor_state);
    if state == "FAULT" {
        format!(
            "{} (robot: {})",
            s.last_fault_reason.as_str(),
            fault::name(s.robot_fault_code)
        )
    } else {
        format!(
            "left RUN by itself (state {state}, robot {})",
            fault::name(s.robot_fault_code)
        )
    }
}

/// A progress line: rewritten in place on a terminal; on a pipe or file,
/// one plain line every few seconds, so logs stay readable.
pub struct Progress {
    tty: bool,
    last_plain: Option<Instant>,
    shown: bool,
}

const PLAIN_EVERY: Duration = Duration::from_secs(5);

impl Progress {
    pub fn new() -> Self {
        Self {
            tty: std::io::stdout().is_terminal(),
            last_plain: None,
            shown: false,
        }
    }

    pub fn update(&mut self, line: &str) {
        let mut out = std::io::stdout().lock();
        if self.tty {
            let _ = write!(out, "\r\x1b[2K{line}");
            self.shown = true;
        } else if self.last_plain.is_none_or(|t| t.elapsed() >= PLAIN_EVERY) {
            let _ = writeln!(out, "  {line}");
            self.last_plain = Some(Instant::now());
        }
        let _ = out.flush();
    }

    /// Replaces the progress line with `line`, kept.
    pub fn finish(&mut self, line: &str) {
        let mut out = std::io::stdout().lock();
        if self.tty && self.shown {
            let _ = write!(out, "\r\x1b[2K");
        }
        let _ = writeln!(out, "{line}");
        let _ = out.flush();
        self.shown = false;
        self.last_plain = None;
    }
}

/// What a run of episodes came to (interrupted episodes left out).
#[derive(Debug, Clone, serde::Serialize)]
pub struct EpisodeStats {
    pub episodes: usize,
    pub successes: usize,
    pub success_rate: f64,
    /// Episodes that ended in a fault.
    pub faulted: usize,
    /// Simulated seconds to success over the successful episodes.
    pub time_to_success_median_s: Option<f64>,
    pub time_to_success_min_s: Option<f64>,
    pub time_to_success_max_s: Option<f64>,
    pub mean_max_coverage: f64,
}

impl EpisodeStats {
    pub fn of(episodes: &[LiveEpisode]) -> Self {
        let done: Vec<&LiveEpisode> = episodes
            .iter()
            .filter(|e| e.end != EpisodeEnd::Interrupted)
            .collect();
        let n = done.len();
        let successes = done.iter().filter(|e| e.success()).count();
        let mut tts: Vec<f64> = done.iter().filter_map(|e| e.time_to_success_s).collect();
        tts.sort_by(f64::total_cmp);
        let median = (!tts.is_empty()).then(|| {
            let m = tts.len() / 2;
            if tts.len() % 2 == 1 {
                tts[m]
            } else {
                0.5 * (tts[m - 1] + tts[m])
            }
        });
        Self {
            episodes: n,
            successes,
            success_rate: if n == 0 {
                0.0
            } else {
                successes as f64 / n as f64
            },
            faulted: done
                .iter()
                .filter(|e| matches!(e.end, EpisodeEnd::Fault(_)))
                .count(),
            time_to_success_median_s: median,
            time_to_success_min_s: tts.first().copied(),
            time_to_success_max_s: tts.last().copied(),
            mean_max_coverage: if n == 0 {
                0.0
            } else {
                done.iter().map(|e| e.max_coverage).sum::<f64>() / n as f64
            },
        }
    }

    /// "success 2/5 (0.40); time to success median 8.1 s (6.0..12.3 s)".
    pub fn line(&self) -> String {
        let tts = match (
            self.time_to_success_median_s,
            self.time_to_success_min_s,
            self.time_to_success_max_s,
        ) {
            (Some(m), Some(lo), Some(hi)) => {
                format!("median {m:.2} s (min {lo:.2}, max {hi:.2} s, simulated)")
            }
            _ => "none (no episode succeeded)".into(),
        };
        format!(
            "success {}/{} ({:.2}); time to success {tts}; mean max coverage {:.3}",
            self.successes, self.episodes, self.success_rate, self.mean_max_coverage
        )
    }
}

impl serde::Serialize for LiveEpisode {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        let (end, fault) = match &self.end {
            EpisodeEnd::Success => ("success", None),
            EpisodeEnd::TimeUp => ("time_up", None),
            EpisodeEnd::Fault(f) => ("fault", Some(f.as_str())),
            EpisodeEnd::Interrupted => ("interrupted", None),
        };
        let mut st = s.serialize_struct("LiveEpisode", 10)?;
        st.serialize_field("seed", &self.seed)?;
        st.serialize_field("initial_block", &self.initial_block)?;
        st.serialize_field("initial_pusher", &self.initial_pusher)?;
        st.serialize_field("end", end)?;
        st.serialize_field("fault", &fault)?;
        st.serialize_field("max_coverage", &self.max_coverage)?;
        st.serialize_field("final_coverage", &self.final_coverage)?;
        st.serialize_field("time_to_success_s", &self.time_to_success_s)?;
        st.serialize_field("seconds", &self.seconds)?;
        st.serialize_field("mode_switches", &self.mode_switches)?;
        st.end()
    }
}

/// Applies the method/task/weights choices of `ndap demo` and `ndap soak`
/// to `config`, and loads the planner once here, so a bad choice is refused
/// with the loader's message (it names the config field, the file, and the
/// `ndap train …` command that makes a good one) before any process starts.
pub fn configure(config: &mut Config, choice: &PlannerChoice) -> Result<()> {
    config.planner.method = crate::parse_method(&choice.method)?;
    crate::collect::select_task(&choice.task, config)?;
    if let Some(p) = &choice.policy {
        config.planner.policy_weights = ndap_config::cli_path(p);
    }
    if let Some(d) = &choice.dynamics {
        config.planner.dynamics_weights = ndap_config::cli_path(d);
    }
    if let Some(s) = choice.seconds {
        config.task.max_seconds = s;
    }
    // The daemon reads this config from a file in another directory.
    config.pin_weights_paths();
    config
        .validate()
        .map_err(|problems| ndap_config::ConfigError::Invalid {
            file: "command-line options (--seconds, --policy, --dynamics)".into(),
            problems,
        })?;
    ndap_daemon::planning::load_planner(config).with_context(|| {
        format!(
            "--method {} --task {}: the planner cannot be loaded",
            choice.method, choice.task
        )
    })?;
    Ok(())
}

/// Command-line choices shared by `ndap demo` and `ndap soak`.
#[derive(clap::Args, Debug, Clone)]
pub struct PlannerChoice {
    /// Planner the daemon runs: dp, mppi or ndap.
    #[arg(long, default_value = "ndap")]
    pub method: String,
    #[arg(long, default_value = "push-t")]
    pub task: String,
    /// Diffusion-policy weights (default: planner.policy_weights).
    #[arg(long)]
    pub policy: Option<String>,
    /// Dynamics weights (default: planner.dynamics_weights).
    #[arg(long)]
    pub dynamics: Option<String>,
    /// Episode length, simulated s (default: task.max_seconds).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Config file; default: the shipped config/ndap.toml (panda7, 1 kHz).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// A seed for a run that was not given one: different every run, printed
/// so the run can be repeated with `--seed`.
pub fn fresh_seed() -> u64 {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    (t.as_secs() % 100_000) * 10 + u64::from(t.subsec_millis() % 10)
}
