//! What every process the tools start gets between fork and exec: a signal
//! when its parent dies (so no benchmark, demo or soak leaves a simulator
//! or a daemon behind, even when killed), optional CPU pinning and optional
//! SCHED_FIFO.

use std::os::unix::process::CommandExt;
use std::process::Command;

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
        // SAFETY: only async-signal-safe calls (prctl, sched_*) run between
        // fork and exec, on data moved into the closure before the fork.
        unsafe {
            cmd.pre_exec(move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, self.death_signal) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                if let Some(cpus) = &self.cpus {
                    let mut set: libc::cpu_set_t = core::mem::zeroed();
                    for &c in cpus {
                        libc::CPU_SET(c as usize, &mut set);
                    }
                    if libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set)
                        != 0
                    {
                        return Err(std::io::Error::last_os_error());
                    }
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
