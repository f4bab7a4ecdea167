//! The processes the tools start (the simulator, the daemon, cyclictest,
//! stress-ng): [`Proc`], found next to the `ndap` binary
//! ([`sibling_binary`]) and never left behind.
//!
//! Between fork and exec each child gets ([`ChildSetup`]) a signal when its
//! parent dies (PR_SET_PDEATHSIG, and an immediate exit if the parent died
//! before that was set), so no benchmark, demo, soak or end-to-end test
//! leaves a simulator or a daemon behind, even when killed; its own process group,
//! so a Ctrl-C on the terminal reaches only the tool, which then stops the
//! children in order (the daemon first, so it brakes the arm while the
//! simulator still answers); optional CPU pinning and optional SCHED_FIFO.
//! A [`Proc`] that is dropped stops its child: SIGTERM, then SIGKILL after
//! [`STOP_TIMEOUT`].

use anyhow::{Context, Result, bail};
use iceoryx2::prelude::*;
use ndap_rt::ipc::Ipc;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// How a child is set up before it execs.
#[derive(Debug, Clone, Default)]
pub struct ChildSetup {
    /// Sent to the child when the parent dies (PR_SET_PDEATHSIG).
    pub death_signal: libc::c_int,
    /// Pin the child (and its threads) to these CPUs.
    pub cpus: Option<Vec<u32>>,
    /// Run it under SCHED_FIFO at this priority.
    pub fifo: Option<u8>,
    /// Fail the spawn when SCHED_FIFO is refused (a benchmark's conditions
    /// must hold); otherwise the child runs at normal priority.
    pub fifo_required: bool,
}

impl ChildSetup {
    /// Installs the set-up on `cmd`, and puts the child in its own process
    /// group, so a Ctrl-C reaches only the tool, which stops its children
    /// in order.
    pub fn apply(self, cmd: &mut Command) {
        cmd.process_group(0);
        let parent = std::process::id() as libc::pid_t;
        // SAFETY: only async-signal-safe calls (prctl, sched_*; `pin_raw`
        // allocates nothing) run between fork and exec, on data moved into
        // the closure before the fork.
        unsafe {
            cmd.pre_exec(move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, self.death_signal) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                // The parent died between fork and prctl: nobody would
                // ever send the death signal.
                if libc::getppid() != parent {
                    libc::_exit(1);
                }
                if let Some(cpus) = &self.cpus {
                    ndap_rt::cpus::pin_raw(cpus)?;
                }
                if let Some(p) = self.fifo {
                    let param = libc::sched_param {
                        sched_priority: i32::from(p),
                    };
                    if libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) != 0
                        && self.fifo_required
                    {
                        return Err(std::io::Error::last_os_error());
                    }
                }
                Ok(())
            });
        }
    }
}

/// Whether process `pid` runs under SCHED_FIFO.
pub fn is_fifo(pid: u32) -> bool {
    // SAFETY: a plain syscall; a wrong pid only yields -1.
    unsafe { libc::sched_getscheduler(pid as i32) == libc::SCHED_FIFO }
}

/// How long a child may take to stop after SIGTERM before it is killed
/// (ndapd brakes first: a few hundred ms at the shipped limits).
pub const STOP_TIMEOUT: Duration = Duration::from_secs(5);

/// A child process; stops it on drop, so the tool never leaves processes
/// behind.
pub struct Proc {
    /// Names the child in messages.
    pub name: String,
    pub child: Child,
}

/// How a child ended when asked to stop.
#[derive(Debug, Clone, Copy)]
pub enum Stopped {
    /// It exited by itself within [`STOP_TIMEOUT`] of the signal (or earlier).
    Exited(ExitStatus),
    /// It had to be SIGKILLed.
    Killed,
}

impl Stopped {
    pub fn clean(&self) -> bool {
        matches!(self, Stopped::Exited(s) if s.success())
    }

    /// Its exit status, unless it had to be killed.
    pub fn status(&self) -> Option<ExitStatus> {
        match self {
            Stopped::Exited(s) => Some(*s),
            Stopped::Killed => None,
        }
    }
}

impl std::fmt::Display for Stopped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Stopped::Exited(s) => write!(f, "{s}"),
            Stopped::Killed => write!(
                f,
                "killed (no exit within {} s of SIGTERM)",
                STOP_TIMEOUT.as_secs()
            ),
        }
    }
}

impl Proc {
    /// Starts `cmd` (its program, arguments, environment and output as the
    /// caller set them, stdin null) with `setup`.
    pub fn start(name: impl Into<String>, mut cmd: Command, setup: ChildSetup) -> Result<Self> {
        let name = name.into();
        cmd.stdin(Stdio::null());
        setup.apply(&mut cmd);
        let child = cmd.spawn().with_context(|| {
            format!(
                "cannot start {name} ({})",
                cmd.get_program().to_string_lossy()
            )
        })?;
        Ok(Self { name, child })
    }

    /// Starts `program args…` with stdout/stderr inherited, in its own
    /// process group, with SIGTERM on the tool's death. `env` adds variables.
    pub fn spawn(
        name: &'static str,
        program: &Path,
        args: &[&str],
        env: &[(&str, String)],
    ) -> Result<Self> {
        Self::spawn_with_priority(name, program, args, env, None)
    }

    /// [`Self::spawn`], under SCHED_FIFO at `fifo` where the machine allows
    /// it (see [`Self::is_fifo`]): a simulated robot must keep its 1 kHz on
    /// a loaded machine as a real arm would, or its late ticks jump the arm
    /// and the daemon rightly rejects the states that follow.
    pub fn spawn_with_priority(
        name: &'static str,
        program: &Path,
        args: &[&str],
        env: &[(&str, String)],
        fifo: Option<u8>,
    ) -> Result<Self> {
        let mut cmd = Command::new(program);
        cmd.args(args);
        for (k, v) in env {
            cmd.env(k, v);
        }
        // SCHED_FIFO refused (no CAP_SYS_NICE): the child runs normally,
        // which `is_fifo` reports.
        let setup = ChildSetup {
            death_signal: libc::SIGTERM,
            cpus: None,
            fifo,
            fifo_required: false,
        };
        Self::start(name, cmd, setup)
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Whether the child runs under SCHED_FIFO.
    pub fn is_fifo(&self) -> bool {
        is_fifo(self.child.id())
    }

    /// Its exit status, if it has exited.
    pub fn exited(&mut self) -> Option<ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// Waits up to `timeout` for the child to exit by itself.
    pub fn wait_for_exit(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(s) = self.exited() {
                return Some(s);
            }
            if Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Sends `signal` (e.g. `libc::SIGTERM`) unless the child has exited.
    pub fn signal(&mut self, signal: libc::c_int) {
        if self.exited().is_none() {
            // SAFETY: plain syscall on our own child, which is not yet
            // reaped, so its pid cannot have been reused.
            unsafe { libc::kill(self.child.id() as libc::pid_t, signal) };
        }
    }

    /// `signal`, then up to `grace` for an exit, then SIGKILL. After a
    /// kill the child is reaped, so [`Self::exited`] reports how it died.
    pub fn stop_within(&mut self, signal: libc::c_int, grace: Duration) -> Stopped {
        if let Some(status) = self.exited() {
            return Stopped::Exited(status);
        }
        self.signal(signal);
        if let Some(status) = self.wait_for_exit(grace) {
            return Stopped::Exited(status);
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        Stopped::Killed
    }

    /// `signal`, then up to [`STOP_TIMEOUT`] for an exit, then SIGKILL.
    pub fn stop_with(&mut self, signal: libc::c_int) -> Stopped {
        self.stop_within(signal, STOP_TIMEOUT)
    }

    /// SIGTERM, wait up to [`STOP_TIMEOUT`], then SIGKILL.
    pub fn terminate(&mut self) -> Stopped {
        self.stop_with(libc::SIGTERM)
    }

    /// Resident set size, KiB (`VmRSS` of /proc/<pid>/status).
    pub fn rss_kib(&self) -> Option<u64> {
        rss_kib(self.pid())
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.exited().is_none() {
            let _ = self.terminate();
        }
    }
}

/// Resident set size of a process, KiB (`VmRSS` in /proc/<pid>/status).
pub use ndap_rt::heap::rss_kib;

/// Removes the iceoryx2 resources of dead nodes (a child that had to be
/// SIGKILLed cannot clean up after itself); returns how many were removed.
pub fn remove_dead_nodes() -> usize {
    let mut removed = 0;
    let _ = Node::<Ipc>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state
            && view.try_remove_stale_resources().is_ok()
        {
            removed += 1;
        }
        CallbackProgression::Continue
    });
    removed
}

/// The workspace binary `name` next to the running `ndap` binary.
pub fn sibling_binary(name: &str) -> Result<PathBuf> {
    let exe = std::env::current_exe()?;
    let dir = exe.parent().context("the ndap binary has no directory")?;
    // Under `cargo run --bin ndap`, make sure the sibling binaries are built
    // and current. (Only then: a test that runs the built binary inherits
    // CARGO from `cargo test`, and must not take cargo's build lock.)
    let under_cargo_run = std::env::var("CARGO_PKG_NAME").is_ok_and(|p| p == "ndap-tools");
    if let (true, Ok(cargo)) = (under_cargo_run, std::env::var("CARGO")) {
        let profile = if dir.ends_with("release") {
            vec!["--release"]
        } else {
            vec![]
        };
        let status = Command::new(cargo)
            .args([
                "build",
                "--quiet",
                "-p",
                "ndap-sim",
                "-p",
                "ndap-daemon",
                // With ndap's own package, so features resolve as for the
                // `cargo run` that started us and nothing is rebuilt.
                "-p",
                "ndap-tools",
                "--bins",
            ])
            .args(profile)
            .status()
            .context("cannot run cargo to build ndap-sim and ndapd")?;
        if !status.success() {
            bail!("building ndap-sim and ndapd failed");
        }
    }
    let path = dir.join(name);
    if !path.exists() {
        bail!(
            "{} not found next to ndap; build it with `cargo build --release --workspace`",
            path.display()
        );
    }
    Ok(path)
}
