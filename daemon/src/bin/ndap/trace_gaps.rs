//! `ndap trace-gaps TRACE`: the longest stretches during which a thread
//! (ndapd's servo thread by default) did not run, read from a scheduler
//! trace saved by `ndap soak --sched-trace`, and what its CPU did instead.
//!
//! For each gap between two consecutive runs of the thread it reports:
//! - when the thread was last woken before it ran again (the scheduling
//!   delay: runnable but held off its CPU);
//! - what ran on that CPU during the gap, by task, from the switch events;
//! - the longest stretch in the gap with no event at all on that CPU. A
//!   periodic thread's timer interrupt is itself an event, so a stretch
//!   much longer than the thread's period means nothing ran in the guest:
//!   the hypervisor had the vCPU, or interrupts were off.
//!
//! It reads the text format of tracefs's `trace` file (the events that
//! [`crate::sched_trace`] enables); other events are counted as activity.

use anyhow::{Context, Result, bail};
use clap::Args;
use std::collections::HashMap;
use std::io::BufRead;
use std::path::{Path, PathBuf};

#[derive(Args, Debug)]
pub struct TraceGapsArgs {
    /// A trace saved by `ndap soak --sched-trace DIR` (`DIR/fault-K.trace`).
    pub path: PathBuf,
    /// The thread to follow, by its name (comm).
    #[arg(long, default_value = "ndapd-servo")]
    pub thread: String,
    /// Report gaps at least this long, ms.
    #[arg(long, default_value_t = 5.0)]
    pub min_ms: f64,
    /// Report at most this many gaps, longest first.
    #[arg(long, default_value_t = 5)]
    pub top: usize,
}

pub fn run(args: TraceGapsArgs) -> Result<()> {
    let trace = Trace::read(&args.path)?;
    let report = trace.gaps(&args.thread, (args.min_ms * 1e6) as u64, args.top)?;
    println!(
        "{}: {} events on {} CPUs over {:.3} s; {} ran {} times",
        args.path.display(),
        trace.events.len(),
        trace.cpus(),
        trace.span_ns() as f64 / 1e9,
        args.thread,
        report.runs
    );
    if report.gaps.is_empty() {
        println!(
            "no gap of {} ms or more between its runs (longest {:.3} ms)",
            args.min_ms,
            report.longest_ns as f64 / 1e6
        );
    }
    for g in &report.gaps {
        println!("{}", g.describe(&args.thread));
    }
    Ok(())
}

/// The longest gap of each of `threads` in the trace at `path` (of at least
/// `min_ms`), one line each: what `ndap soak` prints under a saved trace.
pub fn summary(path: &Path, threads: &[&str], min_ms: f64) -> Result<Vec<String>> {
    let trace = Trace::read(path)?;
    let mut lines = Vec::new();
    for thread in threads {
        let report = trace.gaps(thread, (min_ms * 1e6) as u64, 1)?;
        lines.push(match report.gaps.first() {
            Some(g) => g.describe(thread),
            None => format!(
                "{thread}: no gap of {min_ms} ms or more (longest {:.3} ms)",
                report.longest_ns as f64 / 1e6
            ),
        });
    }
    Ok(lines)
}

/// One trace event, reduced to what the gap analysis needs.
#[derive(Debug, Clone, PartialEq)]
struct Event {
    cpu: u32,
    t_ns: u64,
    kind: Kind,
}

#[derive(Debug, Clone, PartialEq)]
enum Kind {
    /// `sched_switch`: `next` starts running on the event's CPU.
    Switch { next_comm: String, next_pid: u32 },
    /// `sched_wakeup` of `pid`.
    Wakeup { pid: u32 },
    /// Any other event (a timer, an interrupt): the CPU was alive.
    Other,
}

struct Trace {
    events: Vec<Event>,
}

/// One gap between consecutive runs of the followed thread.
#[derive(Debug, Clone, PartialEq)]
pub struct Gap {
    cpu: u32,
    from_ns: u64,
    to_ns: u64,
    /// From the last wake-up in the gap to the run that ended it.
    runnable_ns: Option<u64>,
    /// Time on the gap's CPU by task name, longest first.
    occupancy: Vec<(String, u64)>,
    /// The longest stretch in the gap with no event on its CPU.
    silent_ns: u64,
}

pub struct GapReport {
    runs: usize,
    longest_ns: u64,
    gaps: Vec<Gap>,
}

impl Trace {
    fn read(path: &Path) -> Result<Trace> {
        let file = std::fs::File::open(path)
            .with_context(|| format!("opening the trace {}", path.display()))?;
        let mut events = Vec::new();
        for (n, line) in std::io::BufReader::new(file).lines().enumerate() {
            let line = line.with_context(|| format!("{}: line {}", path.display(), n + 1))?;
            if let Some(e) = parse_line(&line) {
                events.push(e);
            }
        }
        if events.is_empty() {
            bail!(
                "{}: no trace events in it (expected tracefs's text format, as `ndap soak --sched-trace` saves it)",
                path.display()
            );
        }
        // Per-CPU buffers are merged by time in the file; keep it so.
        events.sort_by_key(|e| e.t_ns);
        Ok(Trace { events })
    }

    fn cpus(&self) -> usize {
        let mut cpus: Vec<u32> = self.events.iter().map(|e| e.cpu).collect();
        cpus.sort_unstable();
        cpus.dedup();
        cpus.len()
    }

    fn span_ns(&self) -> u64 {
        match (self.events.first(), self.events.last()) {
            (Some(a), Some(b)) => b.t_ns - a.t_ns,
            _ => 0,
        }
    }

    fn gaps(&self, thread: &str, min_ns: u64, top: usize) -> Result<GapReport> {
        let runs: Vec<(usize, &Event)> = self
            .events
            .iter()
            .enumerate()
            .filter(
                |(_, e)| matches!(&e.kind, Kind::Switch { next_comm, .. } if next_comm == thread),
            )
            .collect();
        if runs.is_empty() {
            bail!("thread {thread:?} never ran in this trace (is it the right name? see --thread)");
        }
        let mut candidates: Vec<(usize, usize)> = runs
            .windows(2)
            .map(|w| (w[0].0, w[1].0))
            .filter(|&(a, b)| self.events[b].t_ns - self.events[a].t_ns >= min_ns)
            .collect();
        let longest_ns = runs
            .windows(2)
            .map(|w| w[1].1.t_ns - w[0].1.t_ns)
            .max()
            .unwrap_or(0);
        candidates
            .sort_by_key(|&(a, b)| std::cmp::Reverse(self.events[b].t_ns - self.events[a].t_ns));
        candidates.truncate(top);
        let gaps = candidates
            .into_iter()
            .map(|(a, b)| self.describe_gap(a, b))
            .collect();
        Ok(GapReport {
            runs: runs.len(),
            longest_ns,
            gaps,
        })
    }

    /// The gap from the run at event `a` to the run at event `b`.
    fn describe_gap(&self, a: usize, b: usize) -> Gap {
        let end = &self.events[b];
        let (cpu, from_ns, to_ns) = (end.cpu, self.events[a].t_ns, end.t_ns);
        let pid = match &end.kind {
            Kind::Switch { next_pid, .. } => *next_pid,
            _ => unreachable!("a run is a switch event"),
        };
        let runnable_ns = self.events[a + 1..b]
            .iter()
            .rev()
            .find(|e| e.kind == Kind::Wakeup { pid })
            .map(|e| to_ns - e.t_ns);
        // What the CPU ran: the task switched in last before the gap, then
        // each switch within it.
        let mut current = self.events[..=a]
            .iter()
            .rev()
            .find_map(|e| match &e.kind {
                Kind::Switch { next_comm, .. } if e.cpu == cpu => Some(next_comm.clone()),
                _ => None,
            })
            .unwrap_or_else(|| "(unknown)".into());
        let mut since = from_ns;
        let mut busy: HashMap<String, u64> = HashMap::new();
        let mut last_event = from_ns;
        let mut silent_ns = 0;
        for e in self.events[a + 1..=b].iter().filter(|e| e.cpu == cpu) {
            silent_ns = silent_ns.max(e.t_ns - last_event);
            last_event = e.t_ns;
            if let Kind::Switch { next_comm, .. } = &e.kind {
                *busy.entry(std::mem::take(&mut current)).or_default() += e.t_ns - since;
                current = next_comm.clone();
                since = e.t_ns;
            }
        }
        let mut occupancy: Vec<(String, u64)> = busy.into_iter().filter(|(_, t)| *t > 0).collect();
        occupancy.sort_by(|x, y| y.1.cmp(&x.1).then_with(|| x.0.cmp(&y.0)));
        Gap {
            cpu,
            from_ns,
            to_ns,
            runnable_ns,
            occupancy,
            silent_ns,
        }
    }
}

impl Gap {
    pub fn describe(&self, thread: &str) -> String {
        let ms = |ns: u64| ns as f64 / 1e6;
        let gap = self.to_ns - self.from_ns;
        let ran: Vec<String> = self
            .occupancy
            .iter()
            .take(4)
            .map(|(comm, t)| format!("{comm} {:.2} ms", ms(*t)))
            .collect();
        let woken = self.runnable_ns.map_or_else(
            || "not woken in the gap (it ran again without a wake-up)".to_string(),
            |r| format!("runnable for {:.3} ms before it ran", ms(r)),
        );
        let verdict = if self.silent_ns * 2 > gap {
            "most of the gap has no event at all on the CPU: nothing ran in the guest (the vCPU was taken away, or interrupts were off)"
        } else if self.runnable_ns.is_some_and(|r| r * 2 > gap) {
            "it was runnable for most of the gap: held off by what ran instead"
        } else {
            "it was not runnable for most of the gap: its wake-up came late"
        };
        format!(
            "{thread} did not run for {:.3} ms (mono {:.6}..{:.6} s), CPU {}: {woken}; CPU {} ran {}; longest stretch without any event {:.3} ms. {verdict}",
            ms(gap),
            self.from_ns as f64 / 1e9,
            self.to_ns as f64 / 1e9,
            self.cpu,
            self.cpu,
            if ran.is_empty() {
                "nothing recorded".to_string()
            } else {
                ran.join(", ")
            },
            ms(self.silent_ns)
        )
    }
}

/// One line of tracefs's text output, e.g.
/// `  ndapd-servo-1234  [001] d..2.  4711.000123: sched_switch: prev_comm=…`.
/// Header and comment lines give `None`.
fn parse_line(line: &str) -> Option<Event> {
    if line.trim_start().starts_with('#') {
        return None;
    }
    // The CPU field is the first "[ddd]"; the task name before it may hold
    // anything, including brackets and spaces.
    let (cpu, after) = line.match_indices(" [").find_map(|(at, _)| {
        let rest = &line[at + 2..];
        let close = rest.find(']')?;
        let digits = &rest[..close];
        (!digits.is_empty() && digits.bytes().all(|b| b.is_ascii_digit()))
            .then(|| Some((digits.parse::<u32>().ok()?, &rest[close + 1..])))?
    })?;
    let mut fields = after.split_whitespace();
    let _flags = fields.next()?;
    let stamp = fields.next()?.strip_suffix(':')?;
    let name = fields.next()?.strip_suffix(':')?;
    let t_ns = parse_stamp(stamp)?;
    let body_start = line.find(&format!(" {name}: "))? + name.len() + 3;
    let body = &line[body_start..];
    let kind = match name {
        "sched_switch" => Kind::Switch {
            next_comm: between(body, "next_comm=", " next_pid=")?.to_string(),
            next_pid: between(body, "next_pid=", " ")?.parse().ok()?,
        },
        "sched_wakeup" => Kind::Wakeup {
            pid: between(body, "pid=", " ")?.parse().ok()?,
        },
        _ => Kind::Other,
    };
    Some(Event { cpu, t_ns, kind })
}

/// Seconds with a fraction (`4711.000123`) to nanoseconds.
fn parse_stamp(s: &str) -> Option<u64> {
    let (sec, frac) = s.split_once('.')?;
    let sec: u64 = sec.parse().ok()?;
    if frac.is_empty() || frac.len() > 9 || !frac.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let frac_ns: u64 = frac.parse::<u64>().ok()? * 10u64.pow(9 - frac.len() as u32);
    Some(sec * 1_000_000_000 + frac_ns)
}

/// The text after `start` up to `end` (or to the end of `s`).
fn between<'a>(s: &'a str, start: &str, end: &str) -> Option<&'a str> {
    let from = s.find(start)? + start.len();
    let tail = &s[from..];
    Some(tail.find(end).map_or(tail, |to| &tail[..to]))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn switch(cpu: u32, t_us: u64, comm: &str, pid: u32) -> String {
        format!(
            "  prev-1 [{cpu:03}] d..2.  {}.{:06}: sched_switch: prev_comm=prev prev_pid=1 prev_prio=120 prev_state=S ==> next_comm={comm} next_pid={pid} next_prio=19",
            t_us / 1_000_000,
            t_us % 1_000_000
        )
    }

    fn wakeup(cpu: u32, t_us: u64, comm: &str, pid: u32) -> String {
        format!(
            "  <idle>-0 [{cpu:03}] dNh2.  {}.{:06}: sched_wakeup: comm={comm} pid={pid} prio=19 target_cpu={cpu:03}",
            t_us / 1_000_000,
            t_us % 1_000_000
        )
    }

    fn timer(cpu: u32, t_us: u64) -> String {
        format!(
            "  <idle>-0 [{cpu:03}] d.h1.  {}.{:06}: hrtimer_expire_entry: hrtimer=00000000a1b2c3d4 function=hrtimer_wakeup now={}",
            t_us / 1_000_000,
            t_us % 1_000_000,
            t_us * 1000
        )
    }

    fn trace(lines: &[String]) -> Trace {
        let mut events: Vec<Event> = lines.iter().filter_map(|l| parse_line(l)).collect();
        assert_eq!(events.len(), lines.len(), "every test line parses");
        events.sort_by_key(|e| e.t_ns);
        Trace { events }
    }

    #[test]
    fn parses_the_tracefs_text_format() {
        let e = parse_line(&switch(1, 4_711_000_123, "ndapd-servo", 1234)).unwrap();
        assert_eq!(e.cpu, 1);
        assert_eq!(e.t_ns, 4_711_000_123_000);
        assert_eq!(
            e.kind,
            Kind::Switch {
                next_comm: "ndapd-servo".into(),
                next_pid: 1234
            }
        );
        // A task name with spaces and brackets before the CPU field.
        let odd = "   Web [x] Content-99   [000] d..3.   12.500000: sched_wakeup: comm=a b pid=7 prio=120 target_cpu=000";
        let e = parse_line(odd).unwrap();
        assert_eq!(
            (e.cpu, e.t_ns, e.kind),
            (0, 12_500_000_000, Kind::Wakeup { pid: 7 })
        );
        assert_eq!(parse_line("# tracer: nop"), None);
        assert_eq!(parse_line("garbage"), None);
        assert_eq!(parse_stamp("1.5"), Some(1_500_000_000));
        assert_eq!(parse_stamp("1.x"), None);
    }

    #[test]
    fn a_gap_held_by_another_task_is_attributed_to_it() {
        // The servo runs every ms on CPU 1, then is woken at 3.0 ms but the
        // planner keeps the CPU until 20 ms.
        let mut lines = vec![
            switch(1, 1_000, "ndapd-servo", 10),
            switch(1, 1_010, "swapper/1", 0),
            switch(1, 2_000, "ndapd-servo", 10),
            switch(1, 2_010, "ndapd-planner", 11),
            wakeup(1, 3_000, "ndapd-servo", 10),
        ];
        for t in (4_000..20_000).step_by(1_000) {
            lines.push(timer(1, t));
        }
        lines.push(switch(1, 20_000, "ndapd-servo", 10));
        // CPU 0 is busy meanwhile, which must not count.
        lines.push(switch(0, 5_000, "ndap-sim", 12));
        let report = trace(&lines).gaps("ndapd-servo", 5_000_000, 5).unwrap();
        assert_eq!(report.runs, 3);
        assert_eq!(report.longest_ns, 18_000_000);
        let [gap] = report.gaps.as_slice() else {
            panic!("one gap: {:?}", report.gaps)
        };
        assert_eq!(gap.cpu, 1);
        assert_eq!(gap.runnable_ns, Some(17_000_000));
        assert_eq!(
            gap.occupancy,
            vec![
                ("ndapd-planner".to_string(), 17_990_000),
                ("ndapd-servo".to_string(), 10_000)
            ]
        );
        assert_eq!(gap.silent_ns, 1_000_000);
        assert!(
            gap.describe("ndapd-servo")
                .contains("held off by what ran instead")
        );
    }

    #[test]
    fn a_silent_cpu_is_reported_as_such() {
        let lines = vec![
            switch(1, 1_000, "ndapd-servo", 10),
            switch(1, 1_010, "swapper/1", 0),
            // No event at all for 45 ms, then the late timer and the wake-up.
            timer(1, 46_000),
            wakeup(1, 46_001, "ndapd-servo", 10),
            switch(1, 46_002, "ndapd-servo", 10),
        ];
        let report = trace(&lines).gaps("ndapd-servo", 5_000_000, 5).unwrap();
        let gap = &report.gaps[0];
        assert_eq!(gap.silent_ns, 44_990_000);
        assert_eq!(gap.runnable_ns, Some(1_000));
        assert!(
            gap.describe("ndapd-servo")
                .contains("nothing ran in the guest")
        );
        // Below the threshold: no gap reported, but the longest is given.
        let report = trace(&lines).gaps("ndapd-servo", 50_000_000, 5).unwrap();
        assert!(report.gaps.is_empty());
        assert_eq!(report.longest_ns, 45_002_000);
    }

    #[test]
    fn an_unknown_thread_is_a_clear_error() {
        let t = trace(&[switch(0, 1, "ndap-sim", 3)]);
        let err = t.gaps("ndapd-servo", 1, 5).err().unwrap().to_string();
        assert!(err.contains("\"ndapd-servo\" never ran"), "{err}");
    }
}
