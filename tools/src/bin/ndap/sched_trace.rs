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

/// The tracefs files this module changes besides `set_event` (which it
/// only takes when empty, and empties again).
const SAVED: &[&str] = &["buffer_size_kb", "trace_clock", "tracing_on"];

pub struct SchedTrace {
    root: PathBuf,
    out_dir: PathBuf,
    /// Each of [`SAVED`] with the value to write back, as tracefs takes it.
    saved: Vec<(&'static str, String)>,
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
            let value = read(f)?;
            let restore = match f {
                // Reads as "[local] global …": the bracketed one is current.
                "trace_clock" => current_clock(&value).unwrap_or("local"),
                "buffer_size_kb" => self::buffer_kib(&value),
                _ => value.trim(),
            };
            saved.push((f, restore.to_string()));
        }
        let saved_events = read("set_event")?;
        // Another tracer (a second soak, trace-cmd, perf) owns the events:
        // taking them over would spoil its trace, and ours would not be
        // what it seems.
        if !saved_events.trim().is_empty() {
            bail!(
                "--sched-trace: tracefs is in use ({TRACEFS}/set_event lists {}); stop the other tracer, or run without --sched-trace",
                saved_events
                    .split_whitespace()
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
        let trace = SchedTrace {
            root,
            out_dir: out_dir.to_path_buf(),
            saved,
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
        let _ = self.write("trace", "");
        for (file, value) in &self.saved {
            if !value.is_empty() {
                let _ = self.write(file, value);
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
    use super::{SchedTrace, TRACEFS, buffer_kib, current_clock};
    use std::path::Path;

    /// What [`SchedTrace`] changes, normalised as it restores it.
    fn tracefs_settings() -> Vec<String> {
        let read = |f: &str| std::fs::read_to_string(Path::new(TRACEFS).join(f)).unwrap();
        vec![
            read("tracing_on"),
            current_clock(&read("trace_clock")).unwrap().to_string(),
            buffer_kib(&read("buffer_size_kb")).to_string(),
            read("set_event"),
        ]
    }

    /// Arms the trace, sees this process's own switches in a saved file,
    /// and leaves tracefs as it found it. Needs root (tracefs); anywhere
    /// else it says so and checks nothing.
    #[test]
    fn arms_saves_and_puts_tracefs_back() {
        if unsafe { libc::geteuid() } != 0 {
            eprintln!("skipped: tracefs needs root");
            return;
        }
        let dir = std::env::temp_dir().join(format!("ndap-sched-trace-{}", std::process::id()));
        let trace = SchedTrace::arm(&dir, 1024);
        let mut trace = trace.expect("root on a kernel with ftrace can arm the trace");
        // What arming found (it may have mounted tracefs first).
        let saved = |name: &str| {
            let (_, value) = trace.saved.iter().find(|(f, _)| *f == name).unwrap();
            value.clone()
        };
        let before = [
            saved("tracing_on"),
            saved("trace_clock"),
            saved("buffer_size_kb"),
        ];
        let armed = tracefs_settings();
        assert_eq!(armed[0].trim(), "1", "tracing on");
        assert_eq!(armed[1], "mono");
        assert!(armed[3].contains("sched:sched_switch"), "{:?}", armed[3]);
        // Switches of our own: a thread that sleeps a few times.
        std::thread::Builder::new()
            .name("trace-probe".into())
            .spawn(|| (0..20).for_each(|_| std::thread::sleep(std::time::Duration::from_millis(1))))
            .unwrap()
            .join()
            .unwrap();
        let path = trace.save("probe").unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(
            text.contains("next_comm=trace-probe"),
            "{} has no switch to the probe",
            path.display()
        );
        assert_eq!(trace.saved_count(), 1);
        drop(trace);
        let after = tracefs_settings();
        assert_eq!(after[0].trim(), before[0]);
        assert_eq!(after[1], before[1]);
        // The kernel rounds a buffer size it is given (1408 KiB written
        // reads back as 1410 on one machine), so the restored size is
        // compared with what the kernel makes of the saved value: written
        // again here, after the restore was read. A restore that never
        // happened would still show the armed 1024 KiB.
        std::fs::write(Path::new(TRACEFS).join("buffer_size_kb"), &before[2]).unwrap();
        let restorable = buffer_kib(
            &std::fs::read_to_string(Path::new(TRACEFS).join("buffer_size_kb")).unwrap(),
        )
        .to_string();
        assert_eq!(after[2], restorable, "saved {}", before[2]);
        // Arming takes only an empty event list, and empties it again.
        assert_eq!(after[3].trim(), "");
        let _ = std::fs::remove_dir_all(&dir);
    }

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
