//! `ndap soak --sched-trace DIR`: the kernel's own record of who ran on
//! each CPU, kept in ftrace's ring buffer while the soak runs and saved
//! whenever a fault happens.
//!
//! A flight-recorder dump says *that* ndapd's servo thread woke late; only
//! the scheduler can say *why*: another task ran (and which), an interrupt
//! ran, RT throttling left the CPU to normal tasks, or nothing at all was
//! recorded on that CPU (the hypervisor had taken the vCPU away). The
//! buffer overwrites itself, so it costs a fixed amount of memory however
//! long the soak runs, and the events it keeps (scheduler switches and
//! wake-ups, timer expiries, interrupts) are cheap.
//!
//! The trace clock is set to `mono`, the clock of every timestamp in
//! ndapd's flight recorder, so a dump's cycle times and the trace line up.
//! Everything written to tracefs is put back as it was when the soak ends.

use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};

const TRACEFS: &str = "/sys/kernel/tracing";

/// The events kept: enough to attribute a late wake-up, few enough that
/// the buffer covers tens of seconds.
const EVENTS: &[&str] = &[
    "sched:sched_switch",
    "sched:sched_wakeup",
    "sched:sched_migrate_task",
    "timer:hrtimer_expire_entry",
    "irq:irq_handler_entry",
    "irq:softirq_entry",
];

/// The tracefs files this module changes, with what they held before.
const SAVED: &[&str] = &["buffer_size_kb", "trace_clock", "tracing_on"];

pub struct SchedTrace {
    root: PathBuf,
    out_dir: PathBuf,
    saved: Vec<(&'static str, String)>,
    saved_events: String,
    saved_count: usize,
}

impl SchedTrace {
    /// Arms the trace with `buffer_kib` per CPU, to be saved into `out_dir`.
    pub fn arm(out_dir: &Path, buffer_kib: u32) -> Result<Self> {
        let root = PathBuf::from(TRACEFS);
        if !root.join("trace").exists() {
            // Not mounted yet (a fresh VM): mounting needs root, as does
            // everything below.
            let status = std::process::Command::new("mount")
                .args(["-t", "tracefs", "nodev", TRACEFS])
                .status()
                .context("--sched-trace: running `mount -t tracefs`")?;
            if !status.success() || !root.join("trace").exists() {
                bail!(
                    "--sched-trace: tracefs is not available at {TRACEFS} (mounting it failed: {status}); \
                     it needs root and a kernel with CONFIG_FTRACE"
                );
            }
        }
        std::fs::create_dir_all(out_dir)
            .with_context(|| format!("--sched-trace: creating {}", out_dir.display()))?;
        let read = |f: &str| -> Result<String> {
            std::fs::read_to_string(root.join(f))
                .with_context(|| format!("--sched-trace: reading {TRACEFS}/{f} (root needed)"))
        };
        let mut saved = Vec::new();
        for &f in SAVED {
            saved.push((f, read(f)?));
        }
        let saved_events = read("set_event")?;
        let trace = SchedTrace {
            root,
            out_dir: out_dir.to_path_buf(),
            saved,
            saved_events,
            saved_count: 0,
        };
        trace.write("tracing_on", "0")?;
        trace.write("set_event", "")?;
        for e in EVENTS {
            trace.append("set_event", e)?;
        }
        trace.write("trace_clock", "mono")?;
        trace.write("buffer_size_kb", &buffer_kib.to_string())?;
        trace.write("trace", "")?;
        trace.write("tracing_on", "1")?;
        Ok(trace)
    }

    /// Stops the trace, saves what the buffer holds as `NAME.trace` in the
    /// output directory, then clears it and traces on.
    pub fn save(&mut self, name: &str) -> Result<PathBuf> {
        self.write("tracing_on", "0")?;
        let path = self.out_dir.join(format!("{name}.trace"));
        let copied = std::fs::copy(self.root.join("trace"), &path)
            .with_context(|| format!("--sched-trace: saving the trace to {}", path.display()));
        // Trace on again whatever happened to the copy.
        self.write("trace", "")?;
        self.write("tracing_on", "1")?;
        copied?;
        self.saved_count += 1;
        Ok(path)
    }

    pub fn saved_count(&self) -> usize {
        self.saved_count
    }

    fn write(&self, file: &str, value: &str) -> Result<()> {
        std::fs::write(self.root.join(file), value)
            .with_context(|| format!("--sched-trace: writing {value:?} to {TRACEFS}/{file}"))
    }

    fn append(&self, file: &str, value: &str) -> Result<()> {
        use std::io::Write;
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(self.root.join(file))
            .with_context(|| format!("--sched-trace: opening {TRACEFS}/{file}"))?;
        writeln!(f, "{value}")
            .with_context(|| format!("--sched-trace: adding {value:?} to {TRACEFS}/{file}"))
    }
}

impl Drop for SchedTrace {
    /// Puts tracefs back as the soak found it.
    fn drop(&mut self) {
        let _ = self.write("tracing_on", "0");
        let _ = self.write("set_event", "");
        for e in self.saved_events.lines().filter(|l| !l.trim().is_empty()) {
            let _ = self.append("set_event", e);
        }
        let _ = self.write("trace", "");
        for (file, value) in &self.saved {
            let value = match *file {
                // Reads as "[local] global …": the bracketed one is current.
                "trace_clock" => current_clock(value).unwrap_or("local").to_string(),
                "buffer_size_kb" => buffer_kib(value).to_string(),
                _ => value.trim().to_string(),
            };
            if !value.is_empty() {
                let _ = self.write(file, &value);
            }
        }
    }
}

/// The per-CPU size in tracefs's `buffer_size_kb`: "7 (expanded: 1408)"
/// before the buffer was first used, when 1408 is what it grows to.
fn buffer_kib(value: &str) -> &str {
    value
        .split_once("expanded:")
        .map_or(value, |(_, e)| {
            e.trim_end_matches(|c: char| c == ')' || c.is_whitespace())
        })
        .trim()
}

/// The selected clock in tracefs's `trace_clock` listing.
fn current_clock(listing: &str) -> Option<&str> {
    listing
        .split_whitespace()
        .find_map(|w| w.strip_prefix('[')?.strip_suffix(']'))
}

#[cfg(test)]
mod tests {
    use super::{buffer_kib, current_clock};

    #[test]
    fn an_unexpanded_buffer_is_restored_at_its_expanded_size() {
        assert_eq!(buffer_kib("7 (expanded: 1408)\n"), "1408");
        assert_eq!(buffer_kib("32768\n"), "32768");
    }

    #[test]
    fn the_bracketed_clock_is_the_current_one() {
        assert_eq!(
            current_clock("local global [mono] mono_raw x86-tsc\n"),
            Some("mono")
        );
        assert_eq!(current_clock("[local] global\n"), Some("local"));
        assert_eq!(current_clock("local global\n"), None);
    }
}
