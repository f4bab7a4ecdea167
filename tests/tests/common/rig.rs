//! The end-to-end rig: a simulator, a daemon and their config on a fresh
//! iceoryx2 instance, driven through `ndapctl` as an operator would. The
//! daemon, fault-matrix and flight-recorder tests (`daemon.rs`, `faults.rs`,
//! `recorder.rs`) all run on it; each sets what it tests in the config edit
//! it passes, and keeps the helpers that only it needs in an `impl Rig`
//! block of its own.

use super::{
    Bus, CtlOutput, NDAP_SIM, NDAPCTL, NDAPD, Proc, SimClient, StateWatch, TempDir, WAIT, plain,
};
use ndap_config::{Config, RobotProfile, SHIPPED_NDAP_TOML};
use ndap_rt::profile::{hardware_limits, joint_bounds};
use ndap_rt::wire::JointBounds;
use serde_json::Value;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// `safety.stale_cycles` of a rig unless its edit sets another: 1 s at
/// 1 kHz. Tests run in parallel on a 2-core machine next to other builds,
/// and the simulator runs without real-time priority, so a scheduling
/// hiccup longer than the shipped 50 ms is possible; a spurious FAULT would
/// fail tests for a reason they do not test. Any stale event still fails
/// them where they assert `stale_events == 0`.
pub const TOLERANT_STALE_CYCLES: u32 = 1000;

/// How long a goto may take before the test gives up (a few seconds when
/// things work).
pub const MOTION_BOUND: Duration = Duration::from_secs(60);

/// A simulator and a daemon on a fresh instance, with a config derived from
/// the shipped one. Drops the daemon first (it brakes the arm and exits),
/// then the simulator.
pub struct Rig {
    pub instance: String,
    pub profile: RobotProfile,
    /// The config file both processes run with.
    pub config: PathBuf,
    pub daemon: Option<Proc>,
    pub sim: Option<Proc>,
    /// The test's own node on the instance.
    pub bus: Bus,
    /// Where the daemon writes its flight-recorder dumps.
    pub dump_dir: PathBuf,
    /// The scratch directory: the config, the dumps.
    pub dir: TempDir,
}

impl Rig {
    /// A config derived from the shipped one for `profile`, on a unique
    /// instance, with [`TOLERANT_STALE_CYCLES`] and the dumps in the
    /// scratch directory, then `edit`. Builds the binaries first, so no
    /// build counts against a wait.
    pub fn new(profile: RobotProfile, edit: impl FnOnce(&mut Config)) -> Rig {
        for bin in [NDAP_SIM, NDAPD, NDAPCTL] {
            super::bin_path(bin);
        }
        let instance = super::unique_instance();
        let dir = TempDir::new();
        let mut dump_dir = String::new();
        let config = super::write_config(&dir, "ndapd.toml", SHIPPED_NDAP_TOML, |c| {
            c.robot.profile = profile;
            c.ipc.instance = instance.clone();
            c.safety.stale_cycles = TOLERANT_STALE_CYCLES;
            edit(c);
            dump_dir.clone_from(&c.recorder.dump_dir);
        });
        Rig {
            bus: Bus::new(&instance),
            instance,
            profile,
            config,
            daemon: None,
            sim: None,
            dump_dir: PathBuf::from(dump_dir),
            dir,
        }
    }

    pub fn config_arg(&self) -> String {
        self.config.display().to_string()
    }

    /// Starts `ndap-sim --realtime` and waits until it answers; returns a
    /// client of its sim service.
    pub fn start_sim(&mut self) -> SimClient {
        self.start_sim_in("--realtime")
    }

    /// Starts `ndap-sim` in `mode` (`--realtime` or `--lockstep`).
    pub fn start_sim_in(&mut self, mode: &str) -> SimClient {
        assert!(self.sim.is_none(), "a simulator already runs");
        let config = self.config_arg();
        let sim = Proc::spawn(
            NDAP_SIM,
            &["--config", &config, "--instance", &self.instance, mode],
        );
        let client = self.bus.sim_answering(&sim);
        self.sim = Some(sim);
        client
    }

    /// Starts `ndapd --config … --instance …` (does not wait).
    pub fn spawn_daemon(&self) -> Proc {
        self.spawn_daemon_env(&[])
    }

    /// [`Rig::spawn_daemon`] with extra environment variables.
    pub fn spawn_daemon_env(&self, env: &[(&str, &str)]) -> Proc {
        let config = self.config_arg();
        Proc::spawn_env(
            NDAPD,
            &["--config", &config, "--instance", &self.instance],
            env,
        )
    }

    /// Starts the daemon and waits until it has left INIT; returns that status.
    pub fn start_daemon(&mut self) -> Value {
        assert!(self.daemon.is_none(), "a daemon already runs");
        self.daemon = Some(self.spawn_daemon());
        self.wait_status("ndapd to leave INIT", |s| s["state"] != "INIT")
    }

    /// [`Rig::start_daemon`], which must leave INIT for IDLE.
    pub fn start_daemon_idle(&mut self) {
        let s = self.start_daemon();
        assert_eq!(s["state"], "IDLE", "{s}{}", self.logs());
    }

    pub fn daemon(&mut self) -> &mut Proc {
        self.daemon.as_mut().expect("the daemon was started")
    }

    pub fn sim(&mut self) -> &mut Proc {
        self.sim.as_mut().expect("the simulator was started")
    }

    pub fn sim_pid(&self) -> u32 {
        self.sim.as_ref().expect("the simulator was started").pid()
    }

    /// The daemon's log so far, without colours.
    pub fn daemon_log(&self) -> String {
        plain(&self.daemon.as_ref().map(|d| d.stderr()).unwrap_or_default())
    }

    /// Occurrences of `needle` in the daemon's log.
    pub fn log_count(&self, needle: &str) -> usize {
        self.daemon_log().matches(needle).count()
    }

    /// Both processes' stderr, for failure messages.
    pub fn logs(&self) -> String {
        let mut text = String::new();
        for (what, p) in [("ndapd", &self.daemon), ("ndap-sim", &self.sim)] {
            if let Some(p) = p {
                text += &format!("\n--- {what} stderr:\n{}", plain(&p.stderr()));
            }
        }
        text
    }

    /// Panics (with the logs) unless the daemon still runs.
    pub fn check_daemon_alive(&mut self) {
        let alive = self.daemon().is_running();
        assert!(alive, "ndapd exited unexpectedly{}", self.logs());
    }

    /// `ndapctl status --json` of the running daemon.
    pub fn status(&mut self) -> Value {
        self.check_daemon_alive();
        match super::ndapctl_status(&self.instance) {
            Some(s) => s,
            None => panic!("ndapd does not answer `ndapctl status`{}", self.logs()),
        }
    }

    /// Polls `ndapctl status --json` (bounded by [`WAIT`]) until `accept`.
    pub fn wait_status(&mut self, what: &str, accept: impl FnMut(&Value) -> bool) -> Value {
        self.wait_status_within(WAIT, what, accept)
    }

    /// Polls status until `accept`, at most `timeout`.
    pub fn wait_status_within(
        &mut self,
        timeout: Duration,
        what: &str,
        mut accept: impl FnMut(&Value) -> bool,
    ) -> Value {
        self.wait_status_for(timeout, what, |s| accept(s).then_some(()))
            .0
    }

    /// Polls status until `check` returns `Some`, at most `timeout`.
    pub fn wait_status_for<T>(
        &mut self,
        timeout: Duration,
        what: &str,
        mut check: impl FnMut(&Value) -> Option<T>,
    ) -> (Value, T) {
        let deadline = Instant::now() + timeout;
        let mut last = None;
        loop {
            self.check_daemon_alive();
            if let Some(s) = super::ndapctl_status(&self.instance) {
                if let Some(t) = check(&s) {
                    return (s, t);
                }
                last = Some(s);
            }
            if Instant::now() >= deadline {
                panic!(
                    "timed out after {timeout:?} waiting for {what}; last status: {last:?}{}",
                    self.logs()
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    pub fn ctl(&self, args: &[&str]) -> CtlOutput {
        super::ndapctl(&self.instance, args)
    }

    /// `ndapctl ARGS…`, which must exit 0.
    pub fn ctl_ok(&self, args: &[&str]) -> CtlOutput {
        let out = self.ctl(args);
        assert_eq!(
            out.code,
            0,
            "ndapctl {}:\n{}{}",
            args.join(" "),
            out.text(),
            self.logs()
        );
        out
    }

    /// `ndapctl goto X Y`, which must succeed and put the daemon in GOTO.
    pub fn goto(&mut self, target_mm: [f64; 2]) {
        let (x, y) = (target_mm[0].to_string(), target_mm[1].to_string());
        let out = self.ctl(&["goto", &x, &y]);
        assert_eq!(
            out.code,
            0,
            "ndapctl goto {x} {y} failed:\n{}{}",
            out.text(),
            self.logs()
        );
        assert!(out.stdout.contains("GOTO"), "{}", out.text());
    }

    /// `ndapctl goto X Y`, then waits for HOLD within 2 mm of it.
    pub fn goto_and_hold(&mut self, target: [f64; 2]) -> Value {
        self.ctl_ok(&["goto", &target[0].to_string(), &target[1].to_string()]);
        self.wait_status_within(MOTION_BOUND, &format!("HOLD at {target:?}"), |s| {
            s["state"] == "HOLD"
                && s["ee_mm"][0]
                    .as_f64()
                    .zip(s["ee_mm"][1].as_f64())
                    .is_some_and(|(x, y)| super::distance_mm([x, y], target) < 2.0)
        })
    }

    /// `ndapctl reset`, which must succeed and leave the daemon IDLE. RESET
    /// needs fresh state (by design), so it is sent once the daemon has seen
    /// a state within the last 20 ms: on a loaded machine the simulator may
    /// just have been off its CPU, and a refusal then would test the
    /// machine, not the daemon.
    pub fn reset(&mut self) {
        self.wait_status("fresh state before RESET", |s| {
            s["state_age_ms"].as_f64().is_some_and(|a| a < 20.0)
        });
        let out = self.ctl_ok(&["reset"]);
        assert!(out.stdout.contains("IDLE"), "{}", out.text());
    }

    /// The hardware bounds the simulator's arm checks commands against.
    pub fn bounds(&self) -> JointBounds {
        joint_bounds(hardware_limits(self.profile), 1.0)
    }

    /// The flight-recorder dumps in [`Rig::dump_dir`] whose name ends in
    /// `suffix`, sorted by name (so by time).
    pub fn dumps(&self, suffix: &str) -> Vec<PathBuf> {
        let Ok(entries) = std::fs::read_dir(&self.dump_dir) else {
            return Vec::new();
        };
        let mut v: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.to_string_lossy().ends_with(suffix))
            .collect();
        v.sort();
        v
    }

    /// The arm never stopped: no reflex and no fault of any kind in
    /// everything the watcher saw.
    pub fn assert_no_arm_stop(&self, states: &StateWatch) {
        let log = states.log();
        assert!(
            log.first_reflex.is_none() && log.first_fault.is_none(),
            "the emulated arm stopped: first reflex {:?}, first fault {:?}{}",
            log.first_reflex,
            log.first_fault,
            self.logs()
        );
    }

    /// The arm never stopped for a reflex, and never rejected a command.
    pub fn assert_no_reflex(&self, states: &StateWatch) {
        let log = states.log();
        assert!(
            log.first_reflex.is_none(),
            "the emulated arm made a reflex stop: {:?}{}",
            log.first_reflex,
            self.logs()
        );
        if let Some(s) = log.last {
            assert_eq!(s.rejected_commands, 0, "the arm rejected commands: {s:?}");
        }
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        // The daemon first: it brakes the arm and exits; then the simulator.
        self.daemon = None;
        self.sim = None;
    }
}
