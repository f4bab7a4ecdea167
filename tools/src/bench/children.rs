//! The processes a benchmark starts (simulator, daemon, cyclictest,
//! stress-ng): each in its own process group, killed by the kernel if the
//! benchmark itself dies (PR_SET_PDEATHSIG), and stopped on drop, so no run
//! leaves anything behind — not on an error, a Ctrl-C, or a panic.

use anyhow::{Context, Result};
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// How long a child may take to exit after SIGTERM before it is killed.
pub const STOP_TIMEOUT: Duration = Duration::from_secs(5);

pub struct BenchChild {
    pub name: &'static str,
    child: Child,
}

/// What a child's stdout and stderr go to: a file (kept for the report when
/// something fails) or nowhere.
pub fn output_to(path: Option<&Path>) -> Result<(Stdio, Stdio)> {
    match path {
        Some(p) => {
            let f = std::fs::File::create(p)
                .with_context(|| format!("cannot create {}", p.display()))?;
            Ok((f.try_clone()?.into(), f.into()))
        }
        None => Ok((Stdio::null(), Stdio::null())),
    }
}

impl BenchChild {
    /// Starts `program args…`; `cpus` pins it (and its threads) to those CPUs.
    pub fn spawn(
        name: &'static str,
        program: &Path,
        args: &[String],
        output: (Stdio, Stdio),
        cpus: Option<Vec<u32>>,
    ) -> Result<Self> {
        Self::spawn_with(name, program, args, output, cpus, None)
    }

    /// [`Self::spawn`], and `fifo` runs it (and its threads) under
    /// SCHED_FIFO at that priority.
    pub fn spawn_with(
        name: &'static str,
        program: &Path,
        args: &[String],
        output: (Stdio, Stdio),
        cpus: Option<Vec<u32>>,
        fifo: Option<u8>,
    ) -> Result<Self> {
        let mut cmd = Command::new(program);
        cmd.args(args)
            .stdin(Stdio::null())
            .stdout(output.0)
            .stderr(output.1);
        crate::child_process::ChildSetup {
            death_signal: libc::SIGKILL,
            cpus,
            fifo,
            fifo_required: true,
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

    /// `signal`, then up to [`STOP_TIMEOUT`] for an exit, then SIGKILL.
    /// Returns the exit status, or None when it had to be killed.
    pub fn stop_with(&mut self, signal: i32) -> Option<ExitStatus> {
        if let Some(s) = self.exited() {
            return Some(s);
        }
        // SAFETY: plain syscall on our own, not yet reaped, child.
        unsafe { libc::kill(self.child.id() as i32, signal) };
        if let Some(s) = self.wait_for_exit(STOP_TIMEOUT) {
            return Some(s);
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        None
    }

    pub fn stop(&mut self) -> Option<ExitStatus> {
        self.stop_with(libc::SIGTERM)
    }
}

impl Drop for BenchChild {
    fn drop(&mut self) {
        let _ = self.stop();
    }
}

/// Whether `program` can be started at all (it is installed and on PATH).
pub fn installed(program: &str) -> bool {
    Command::new(program)
        .arg("--version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok()
}
