//! The processes a benchmark starts (simulator, daemon, cyclictest,
//! stress-ng), as [`Proc`]s: each in its own process group, killed by the
//! kernel if the benchmark itself dies (PR_SET_PDEATHSIG: SIGKILL), pinned
//! where asked and under SCHED_FIFO where asked (refused: the spawn fails,
//! a benchmark's conditions must hold), and stopped on drop, so no run
//! leaves anything behind — not on an error, a Ctrl-C, or a panic.

use crate::child_process::{ChildSetup, Proc};
use anyhow::{Context, Result};
use std::path::Path;
use std::process::{Command, Stdio};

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

/// Starts `program args…`; `cpus` pins it (and its threads) to those CPUs.
pub fn spawn(
    name: &'static str,
    program: &Path,
    args: &[String],
    output: (Stdio, Stdio),
    cpus: Option<Vec<u32>>,
) -> Result<Proc> {
    spawn_with(name, program, args, output, cpus, None)
}

/// [`spawn`], and `fifo` runs it (and its threads) under SCHED_FIFO at that
/// priority.
pub fn spawn_with(
    name: &'static str,
    program: &Path,
    args: &[String],
    output: (Stdio, Stdio),
    cpus: Option<Vec<u32>>,
    fifo: Option<u8>,
) -> Result<Proc> {
    let mut cmd = Command::new(program);
    cmd.args(args).stdout(output.0).stderr(output.1);
    let setup = ChildSetup {
        death_signal: libc::SIGKILL,
        cpus,
        fifo,
        fifo_required: true,
    };
    Proc::start(name, cmd, setup)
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
