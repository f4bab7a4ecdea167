//! Child processes the tool starts: found next to the ndap binary, and
//! never left behind.
//!
//! Each child runs in its own process group, so a Ctrl-C on the terminal
//! reaches only `ndap`, which then stops the children in order (the daemon
//! first, so it brakes the arm while the simulator still answers). Each child
//! also gets SIGTERM from the kernel if `ndap` itself dies (PR_SET_PDEATHSIG),
//! so not even a SIGKILL of the tool leaves them running.

use anyhow::{Context, Result, bail};
use iceoryx2::prelude::*;
use ndap_rt::ipc::Ipc;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// How long a child may take to stop after SIGTERM before it is killed
/// (ndapd brakes first: a few hundred ms at the shipped limits).
pub const STOP_TIMEOUT: Duration = Duration::from_secs(5);

/// Kills the child on drop, so the tool never leaves processes behind.
pub struct Proc {
    pub name: &'static str,
    pub child: Child,
}

/// How a child ended when asked to stop.
#[derive(Debug, Clone, Copy)]
pub enum Stopped {
    /// It exited by itself within [`STOP_TIMEOUT`] of SIGTERM (or earlier).
    Exited(ExitStatus),
    /// It had to be SIGKILLed.
    Killed,
}

impl Stopped {
    pub fn clean(&self) -> bool {
        matches!(self, Stopped::Exited(s) if s.success())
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
        cmd.args(args).stdin(Stdio::null());
        for (k, v) in env {
            cmd.env(k, v);
        }
        // SCHED_FIFO refused (no CAP_SYS_NICE): the child runs normally,
        // which `is_fifo` reports.
        ndap_tools::child_process::ChildSetup {
            death_signal: libc::SIGTERM,
            cpus: None,
            fifo,
            fifo_required: false,
        }
        .apply(&mut cmd);
        let child = cmd
            .spawn()
            .with_context(|| format!("cannot start {name} ({})", program.display()))?;
        Ok(Self { name, child })
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Whether the child runs under SCHED_FIFO.
    pub fn is_fifo(&self) -> bool {
        ndap_tools::child_process::is_fifo(self.child.id())
    }

    /// Its exit status, if it has exited.
    pub fn exited(&mut self) -> Option<ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// SIGTERM, wait up to [`STOP_TIMEOUT`], then SIGKILL.
    pub fn terminate(&mut self) -> Stopped {
        if let Some(status) = self.exited() {
            return Stopped::Exited(status);
        }
        // SAFETY: plain syscall on our own child's pid (not yet reaped).
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let deadline = Instant::now() + STOP_TIMEOUT;
        while Instant::now() < deadline {
            if let Some(status) = self.exited() {
                return Stopped::Exited(status);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        Stopped::Killed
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

/// `VmRSS` of a process, KiB.
pub fn rss_kib(pid: u32) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    text.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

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
