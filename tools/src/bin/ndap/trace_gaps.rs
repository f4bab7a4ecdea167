//! `ndap trace-gaps TRACE`: the longest stretches during which a thread
//! (ndapd's servo thread by default) did not run, read from a scheduler
//! trace saved by `ndap soak --sched-trace`, what its CPU did instead, and
//! why, as far as the trace can tell.
//!
//! For each gap from the thread leaving its CPU to its next run it reports:
//! - when the thread was last woken before it ran again (the scheduling
//!   delay: runnable but held off its CPU);
//! - what ran on that CPU during the gap, by task, from the switch events;
//! - the longest stretch in the gap with the CPU idle and no event at all
//!   on it. A periodic thread's timer interrupt is itself an event, so a
//!   stretch much longer than the thread's period means nothing ran in the
//!   guest: the hypervisor had the vCPU, or interrupts were off;
//! - a [`Cause`] drawn from those.
//!
//! Separately, it lists the stretches in which the thread was *on* its CPU
//! and the CPU recorded no event at all, not even the scheduler's tick.
//!
//! It reads the text format of tracefs's `trace` file (the events that
//! [`crate::sched_trace`] enables); other events are counted as activity.

mod attribute;
pub use attribute::{Attribution, Tally};

use anyhow::{Context, Result, bail};
use clap::Args;
use std::collections::{HashMap, HashSet};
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
    if report.all == 0 {
        println!(
            "no gap of {} ms or more off the CPU (longest {:.3} ms)",
            args.min_ms,
            report.longest_ns as f64 / 1e6
        );
    } else {
        let [silent, held, idle_runnable, late, stopped] = report.by_cause;
        let by: Vec<String> = report
            .held_by
            .iter()
            .take(4)
            .map(|(comm, n)| format!("{comm} {n}"))
            .collect();
        println!(
            "{} gaps of {} ms or more: {silent} with the CPU idle and silent (nothing ran in the guest), {held} held off by another task{}, {idle_runnable} runnable on an idle CPU, {late} with a late wake-up, {stopped} stopped",
            report.all,
            args.min_ms,
            if by.is_empty() {
                String::new()
            } else {
                format!(" (longest holder: {})", by.join(", "))
            }
        );
        if !report.gaps.is_empty() {
            println!("the {} longest:", report.gaps.len());
        }
    }
    for g in &report.gaps {
        println!("{}", g.describe(&args.thread));
    }
    println!(
        "{} stretches of {} ms or more with {} on its CPU and nothing recorded there{}",
        report.running_all,
        args.min_ms,
        args.thread,
        if report.running.is_empty() {
            ""
        } else {
            "; the longest:"
        }
    );
    for s in &report.running {
        println!("{}", s.describe(&args.thread));
    }
    Ok(())
}

/// The longest gap of each of `threads` in `trace` (of at least `min_ms`),
/// one line each: what `ndap soak` prints under a saved trace.
pub fn summary(trace: &Trace, threads: &[&str], min_ms: f64) -> Result<Vec<String>> {
    let mut lines = Vec::new();
    for thread in threads {
        let report = trace.gaps(thread, (min_ms * 1e6) as u64, 1)?;
        if let Some(s) = report.running.first() {
            lines.push(s.describe(thread));
        }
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
    /// The task current on `cpu` when the event happened (the line's
    /// `comm-pid` prefix).
    task_pid: u32,
    kind: Kind,
}

impl Event {
    /// The task current on the event's CPU right after it.
    fn current_after(&self) -> u32 {
        match &self.kind {
            Kind::Switch { next_pid, .. } => *next_pid,
            _ => self.task_pid,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
enum Kind {
    /// `sched_switch`: `prev` stops running on the event's CPU (still
    /// runnable if it was preempted) and `next` starts.
    Switch {
        prev_pid: u32,
        /// `prev_state`'s first letter: R preempted, S/D asleep, T stopped.
        prev_state: char,
        next_comm: String,
        next_pid: u32,
    },
    /// `sched_wakeup` of `pid`.
    Wakeup { pid: u32 },
    /// Any other event (a timer, an interrupt): the CPU was alive.
    Other,
}

pub struct Trace {
    events: Vec<Event>,
}

/// One stretch from the followed thread leaving its CPU to its next run.
#[derive(Debug, Clone, PartialEq)]
pub struct Gap {
    /// The followed thread's id (threads of one name may be several).
    pid: u32,
    /// It left the CPU stopped (SIGSTOP, a debugger), not asleep.
    stopped: bool,
    cpu: u32,
    from_ns: u64,
    to_ns: u64,
    /// From the last wake-up in the gap to the run that ended it.
    runnable_ns: Option<u64>,
    /// Time on the gap's CPU by task name, longest first.
    occupancy: Vec<(String, u64)>,
    /// The task (name, pid) other than the thread itself and the idle task
    /// that held the gap's CPU longest, if any ran.
    holder: Option<(String, u32)>,
    /// The longest stretch in the gap with its CPU idle and no event on
    /// it. (A busy CPU without events is a task running, as far as the
    /// guest can tell.)
    silent_ns: u64,
}

pub struct GapReport {
    runs: usize,
    longest_ns: u64,
    /// Every gap of at least the threshold, and how many of each cause.
    all: usize,
    by_cause: [usize; 5],
    /// For the held-off gaps: the task (other than idle) that held the CPU
    /// longest, and in how many gaps.
    held_by: Vec<(String, usize)>,
    /// The longest gaps, longest first.
    gaps: Vec<Gap>,
    /// Stretches while the thread was *on* its CPU with no event at all
    /// there: how many, and the longest.
    running_all: usize,
    running: Vec<Silence>,
}

/// A stretch with no event on `cpu` while the followed thread was current.
#[derive(Debug, Clone, PartialEq)]
pub struct Silence {
    /// The thread that was current.
    pid: u32,
    cpu: u32,
    from_ns: u64,
    to_ns: u64,
}

impl Silence {
    fn describe(&self, thread: &str) -> String {
        format!(
            "{thread} was on CPU {} with no event at all there for {:.3} ms (mono {:.6}..{:.6} s), not even the scheduler's tick: the CPU did not run (in a VM: the hypervisor had the vCPU)",
            self.cpu,
            (self.to_ns - self.from_ns) as f64 / 1e6,
            self.from_ns as f64 / 1e9,
            self.to_ns as f64 / 1e9
        )
    }
}

/// Why a thread did not run, as far as the trace can tell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Cause {
    /// Most of the gap has no event at all on the CPU.
    Silent = 0,
    /// Runnable for most of the gap while something else ran.
    HeldOff = 1,
    /// Runnable for most of the gap while its CPU idled: the CPU was not
    /// told, or not let run (a wake-up interrupt delivered late).
    IdleWhileRunnable = 2,
    /// Not runnable for most of the gap: the wake-up itself came late.
    LateWake = 3,
    /// Stopped by a signal or a debugger.
    Stopped = 4,
}

impl Trace {
    pub fn read(path: &Path) -> Result<Trace> {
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

    /// Stretches of at least `min_ns` with no event at all on a CPU while
    /// one of `pids` was current there, longest first. A running thread
    /// still gets the scheduler's tick (every few ms), so on a CPU without
    /// nohz_full such a stretch means the CPU itself did not run: in a VM,
    /// the hypervisor had taken the vCPU away.
    fn running_silences(&self, pids: &HashSet<u32>, min_ns: u64) -> Vec<Silence> {
        let mut last: HashMap<u32, &Event> = HashMap::new();
        let mut out = Vec::new();
        for e in &self.events {
            if let Some(prev) = last.insert(e.cpu, e) {
                let quiet = e.t_ns - prev.t_ns;
                if quiet >= min_ns && pids.contains(&prev.current_after()) {
                    out.push(Silence {
                        pid: prev.current_after(),
                        cpu: e.cpu,
                        from_ns: prev.t_ns,
                        to_ns: e.t_ns,
                    });
                }
            }
        }
        out.sort_by_key(|s| std::cmp::Reverse(s.to_ns - s.from_ns));
        out
    }

    fn gaps(&self, thread: &str, min_ns: u64, top: usize) -> Result<GapReport> {
        // Each time a thread of that name starts running, the gap since it
        // last stopped (per pid: a restarted daemon is a new thread).
        let mut last_out: HashMap<u32, usize> = HashMap::new();
        // The pids of that name (from the switches that started them).
        let mut ours: HashSet<u32> = HashSet::new();
        let mut runs = 0;
        let mut longest_ns = 0;
        let mut candidates: Vec<(usize, usize)> = Vec::new();
        for (i, e) in self.events.iter().enumerate() {
            let Kind::Switch {
                prev_pid,
                next_comm,
                next_pid,
                ..
            } = &e.kind
            else {
                continue;
            };
            if ours.contains(prev_pid) {
                last_out.insert(*prev_pid, i);
            }
            if next_comm == thread {
                runs += 1;
                ours.insert(*next_pid);
                if let Some(out) = last_out.remove(next_pid) {
                    let gap = e.t_ns - self.events[out].t_ns;
                    longest_ns = longest_ns.max(gap);
                    if gap >= min_ns {
                        candidates.push((out, i));
                    }
                }
            }
        }
        if runs == 0 {
            bail!("thread {thread:?} never ran in this trace (is it the right name? see --thread)");
        }
        candidates
            .sort_by_key(|&(a, b)| std::cmp::Reverse(self.events[b].t_ns - self.events[a].t_ns));
        let mut gaps: Vec<Gap> = candidates
            .into_iter()
            .map(|(a, b)| self.describe_gap(a, b))
            .collect();
        let mut by_cause = [0; 5];
        let mut held_by: HashMap<String, usize> = HashMap::new();
        for g in &gaps {
            let cause = g.cause();
            by_cause[cause as usize] += 1;
            if cause == Cause::HeldOff
                && let Some((comm, _)) =
                    g.occupancy.iter().find(|(c, _)| c != thread && !is_idle(c))
            {
                *held_by.entry(comm.clone()).or_default() += 1;
            }
        }
        let mut held_by: Vec<(String, usize)> = held_by.into_iter().collect();
        held_by.sort_by(|x, y| y.1.cmp(&x.1).then_with(|| x.0.cmp(&y.0)));
        let all = gaps.len();
        gaps.truncate(top);
        let mut running = self.running_silences(&ours, min_ns);
        let running_all = running.len();
        running.truncate(top);
        Ok(GapReport {
            runs,
            longest_ns,
            all,
            by_cause,
            held_by,
            gaps,
            running_all,
            running,
        })
    }

    /// The gap from the thread's switch-out at event `a` to its next
    /// switch-in at event `b`, on the CPU it came back on.
    fn describe_gap(&self, a: usize, b: usize) -> Gap {
        let (out, end) = (&self.events[a], &self.events[b]);
        let (cpu, from_ns, to_ns) = (end.cpu, out.t_ns, end.t_ns);
        let Kind::Switch {
            prev_state,
            next_comm: ran_after,
            ..
        } = &out.kind
        else {
            unreachable!("a gap starts at a switch event")
        };
        let Kind::Switch { next_pid: pid, .. } = end.kind else {
            unreachable!("a gap ends at a switch event")
        };
        // Preempted: runnable all along. Asleep: from its last wake-up.
        // ("R" or "R+": preempted, not asleep.)
        let runnable_ns = if *prev_state == 'R' {
            Some(to_ns - from_ns)
        } else {
            self.events[a + 1..b]
                .iter()
                .rev()
                .find(|e| e.kind == Kind::Wakeup { pid })
                .map(|e| to_ns - e.t_ns)
        };
        // What the CPU ran: from the switch-out on (or, if the thread came
        // back on another CPU, whatever that CPU ran last), then each
        // switch within the gap.
        let mut current: (String, u32) = if out.cpu == cpu {
            let Kind::Switch { next_pid, .. } = out.kind else {
                unreachable!("a gap starts at a switch event")
            };
            (ran_after.clone(), next_pid)
        } else {
            self.events[..a]
                .iter()
                .rev()
                .find_map(|e| match &e.kind {
                    Kind::Switch {
                        next_comm,
                        next_pid,
                        ..
                    } if e.cpu == cpu => Some((next_comm.clone(), *next_pid)),
                    _ => None,
                })
                .unwrap_or_else(|| ("(unknown)".into(), u32::MAX))
        };
        let mut since = from_ns;
        // By (name, pid): two processes of one name are two tasks.
        let mut busy: HashMap<(String, u32), u64> = HashMap::new();
        let mut last_event = from_ns;
        let mut silent_ns = 0;
        for e in self.events[a + 1..=b].iter().filter(|e| e.cpu == cpu) {
            if is_idle(&current.0) {
                silent_ns = silent_ns.max(e.t_ns - last_event);
            }
            last_event = e.t_ns;
            if let Kind::Switch {
                next_comm,
                next_pid,
                ..
            } = &e.kind
            {
                let next = (next_comm.clone(), *next_pid);
                *busy
                    .entry(std::mem::replace(&mut current, next))
                    .or_default() += e.t_ns - since;
                since = e.t_ns;
            }
        }
        let holder = busy
            .iter()
            .filter(|((comm, p), t)| **t > 0 && *p != pid && !is_idle(comm))
            .max_by(|x, y| x.1.cmp(y.1).then_with(|| y.0.cmp(x.0)))
            .map(|(task, _)| task.clone());
        let mut by_name: HashMap<String, u64> = HashMap::new();
        for ((comm, _), t) in busy {
            *by_name.entry(comm).or_default() += t;
        }
        let mut occupancy: Vec<(String, u64)> =
            by_name.into_iter().filter(|(_, t)| *t > 0).collect();
        occupancy.sort_by(|x, y| y.1.cmp(&x.1).then_with(|| x.0.cmp(&y.0)));
        Gap {
            pid,
            stopped: matches!(prev_state, 'T' | 't'),
            cpu,
            from_ns,
            to_ns,
            runnable_ns,
            occupancy,
            holder,
            silent_ns,
        }
    }
}

impl Gap {
    /// Time the gap's CPU spent in its idle task.
    fn idle_ns(&self) -> u64 {
        self.occupancy
            .iter()
            .filter(|(comm, _)| is_idle(comm))
            .map(|(_, t)| t)
            .sum()
    }

    fn cause(&self) -> Cause {
        let gap = self.to_ns - self.from_ns;
        if self.stopped {
            Cause::Stopped
        } else if self.silent_ns * 2 > gap {
            Cause::Silent
        } else if self.runnable_ns.is_some_and(|r| r * 2 > gap) {
            if self.idle_ns() * 2 > gap {
                Cause::IdleWhileRunnable
            } else {
                Cause::HeldOff
            }
        } else {
            Cause::LateWake
        }
    }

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
        let verdict = match self.cause() {
            Cause::Silent => {
                "for most of the gap its CPU sat idle with no event at all, not even its timer: nothing ran in the guest (the vCPU was taken away, or interrupts were off)"
            }
            Cause::HeldOff => "it was runnable for most of the gap: held off by what ran instead",
            Cause::IdleWhileRunnable => {
                "it was runnable for most of the gap while its CPU idled: the CPU was not let run it (in a VM: a wake-up interrupt the hypervisor delivered late)"
            }
            Cause::LateWake if self.idle_ns() * 2 > gap => {
                "it was not runnable for most of the gap, while its CPU idled: its timer interrupt came late (in a VM: the hypervisor)"
            }
            Cause::LateWake => "it was not runnable for most of the gap: its wake-up came late",
            Cause::Stopped => "it was stopped (SIGSTOP or a debugger)",
        };
        format!(
            "{thread} did not run for {:.3} ms (mono {:.6}..{:.6} s), CPU {}: {woken}; CPU {} ran {}; longest idle stretch without any event {:.3} ms. {verdict}",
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

/// A CPU's idle task (`swapper/N`; tracefs shows its events as `<idle>-0`).
fn is_idle(comm: &str) -> bool {
    comm.starts_with("swapper")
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
    let (task, cpu, after) = line.match_indices(" [").find_map(|(at, _)| {
        let rest = &line[at + 2..];
        let close = rest.find(']')?;
        let digits = &rest[..close];
        (!digits.is_empty() && digits.bytes().all(|b| b.is_ascii_digit()))
            .then(|| Some((&line[..at], digits.parse::<u32>().ok()?, &rest[close + 1..])))?
    })?;
    let task_pid: u32 = task.trim().rsplit_once('-')?.1.parse().ok()?;
    let mut fields = after.split_whitespace();
    let _flags = fields.next()?;
    let stamp = fields.next()?.strip_suffix(':')?;
    let name = fields.next()?.strip_suffix(':')?;
    let t_ns = parse_stamp(stamp)?;
    let body_start = line.find(&format!(" {name}: "))? + name.len() + 3;
    let body = &line[body_start..];
    let kind = match name {
        "sched_switch" => Kind::Switch {
            prev_pid: between(body, "prev_pid=", " ")?.parse().ok()?,
            prev_state: between(body, "prev_state=", " ")?.chars().next()?,
            next_comm: between(body, "next_comm=", " next_pid=")?.to_string(),
            next_pid: between(body, "next_pid=", " ")?.parse().ok()?,
        },
        "sched_wakeup" => Kind::Wakeup {
            pid: between(body, "pid=", " ")?.parse().ok()?,
        },
        _ => Kind::Other,
    };
    Some(Event {
        cpu,
        t_ns,
        task_pid,
        kind,
    })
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

    pub(super) const SERVO: u32 = 10;
    const PLANNER: u32 = 11;

    /// `prev` (pid, 'S' asleep or 'R' preempted) → `next` on `cpu` at `t_us`.
    pub(super) fn switch(cpu: u32, t_us: u64, prev: (u32, char), next: (&str, u32)) -> String {
        format!(
            "  prev-{pid} [{cpu:03}] d..2.  {}.{:06}: sched_switch: prev_comm=p{pid} prev_pid={pid} prev_prio=19 prev_state={state} ==> next_comm={comm} next_pid={next_pid} next_prio=19",
            t_us / 1_000_000,
            t_us % 1_000_000,
            pid = prev.0,
            state = prev.1,
            comm = next.0,
            next_pid = next.1,
        )
    }

    pub(super) fn wakeup(cpu: u32, t_us: u64, comm: &str, pid: u32) -> String {
        format!(
            "  <idle>-0 [{cpu:03}] dNh2.  {}.{:06}: sched_wakeup: comm={comm} pid={pid} prio=19 target_cpu={cpu:03}",
            t_us / 1_000_000,
            t_us % 1_000_000
        )
    }

    pub(super) fn timer(cpu: u32, t_us: u64) -> String {
        format!(
            "  <idle>-0 [{cpu:03}] d.h1.  {}.{:06}: hrtimer_expire_entry: hrtimer=00000000a1b2c3d4 function=hrtimer_wakeup now={}",
            t_us / 1_000_000,
            t_us % 1_000_000,
            t_us * 1000
        )
    }

    pub(super) fn trace(lines: &[String]) -> Trace {
        let mut events: Vec<Event> = lines.iter().filter_map(|l| parse_line(l)).collect();
        assert_eq!(events.len(), lines.len(), "every test line parses");
        events.sort_by_key(|e| e.t_ns);
        Trace { events }
    }

    #[test]
    fn parses_the_tracefs_text_format() {
        let line = switch(1, 4_711_000_123, (0, 'R'), ("ndapd-servo", 1234));
        let e = parse_line(&line).unwrap();
        assert_eq!(e.cpu, 1);
        assert_eq!(e.t_ns, 4_711_000_123_000);
        assert_eq!(
            e.kind,
            Kind::Switch {
                prev_pid: 0,
                prev_state: 'R',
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
        // The servo runs every ms on CPU 1, sleeps at 2.01 ms, is woken at
        // 3.0 ms, but the planner keeps the CPU until 20 ms.
        let mut lines = vec![
            switch(1, 1_000, (0, 'R'), ("ndapd-servo", SERVO)),
            switch(1, 1_010, (SERVO, 'S'), ("swapper/1", 0)),
            switch(1, 2_000, (0, 'R'), ("ndapd-servo", SERVO)),
            switch(1, 2_010, (SERVO, 'S'), ("ndapd-planner", PLANNER)),
            wakeup(1, 3_000, "ndapd-servo", SERVO),
        ];
        for t in (4_000..20_000).step_by(1_000) {
            lines.push(timer(1, t));
        }
        lines.push(switch(1, 20_000, (PLANNER, 'R'), ("ndapd-servo", SERVO)));
        // CPU 0 is busy meanwhile, which must not count.
        lines.push(switch(0, 5_000, (0, 'R'), ("ndap-sim", 12)));
        let report = trace(&lines).gaps("ndapd-servo", 5_000_000, 5).unwrap();
        assert_eq!(report.runs, 3);
        assert_eq!(report.longest_ns, 17_990_000);
        let [gap] = report.gaps.as_slice() else {
            panic!("one gap: {:?}", report.gaps)
        };
        assert_eq!(
            (gap.cpu, gap.from_ns, gap.to_ns),
            (1, 2_010_000, 20_000_000)
        );
        assert_eq!(gap.runnable_ns, Some(17_000_000));
        assert_eq!(
            gap.occupancy,
            vec![("ndapd-planner".to_string(), 17_990_000)]
        );
        // The planner ran without events, which is not silence.
        assert_eq!(gap.silent_ns, 0);
        assert_eq!((report.all, report.by_cause), (1, [0, 1, 0, 0, 0]));
        assert_eq!(report.held_by, vec![("ndapd-planner".to_string(), 1)]);
        assert!(
            gap.describe("ndapd-servo")
                .contains("held off by what ran instead")
        );
    }

    #[test]
    fn a_preempted_thread_is_runnable_for_the_whole_gap() {
        let lines = vec![
            switch(0, 1_000, (0, 'R'), ("ndapd-servo", SERVO)),
            // Preempted (no wake-up follows) and back 8 ms later.
            switch(0, 1_500, (SERVO, 'R'), ("ksoftirqd/0", 15)),
            switch(0, 9_500, (15, 'S'), ("ndapd-servo", SERVO)),
        ];
        let report = trace(&lines).gaps("ndapd-servo", 5_000_000, 5).unwrap();
        let gap = &report.gaps[0];
        assert_eq!(gap.runnable_ns, Some(8_000_000));
        assert_eq!(report.held_by, vec![("ksoftirqd/0".to_string(), 1)]);
    }

    #[test]
    fn runnable_on_an_idle_cpu_is_its_own_cause() {
        // Woken at 2 ms, with the CPU's timer ticking, yet idle until 30 ms.
        let mut lines = vec![
            switch(1, 1_000, (0, 'R'), ("ndapd-servo", SERVO)),
            switch(1, 1_010, (SERVO, 'S'), ("swapper/1", 0)),
            wakeup(1, 2_000, "ndapd-servo", SERVO),
        ];
        for t in (3_000..30_000).step_by(1_000) {
            lines.push(timer(1, t));
        }
        lines.push(switch(1, 30_000, (0, 'R'), ("ndapd-servo", SERVO)));
        let report = trace(&lines).gaps("ndapd-servo", 5_000_000, 5).unwrap();
        assert_eq!((report.all, report.by_cause), (1, [0, 0, 1, 0, 0]));
        assert!(report.held_by.is_empty());
        assert!(
            report.gaps[0]
                .describe("ndapd-servo")
                .contains("while its CPU idled")
        );
    }

    #[test]
    fn a_stopped_thread_is_not_blamed_on_the_machine() {
        let lines = vec![
            switch(0, 1_000, (0, 'R'), ("ndapd-servo", SERVO)),
            switch(0, 1_010, (SERVO, 'T'), ("swapper/0", 0)),
            wakeup(0, 81_000, "ndapd-servo", SERVO),
            switch(0, 81_001, (0, 'R'), ("ndapd-servo", SERVO)),
        ];
        let report = trace(&lines).gaps("ndapd-servo", 5_000_000, 5).unwrap();
        assert_eq!((report.all, report.by_cause), (1, [0, 0, 0, 0, 1]));
        assert!(report.gaps[0].describe("ndapd-servo").contains("stopped"));
    }

    #[test]
    fn a_silence_while_the_thread_runs_is_the_vcpu_gone() {
        let on_servo = |t_us: u64| {
            format!(
                "  ndapd-servo-{SERVO} [001] d.h1.  0.{t_us:06}: hrtimer_expire_entry: hrtimer=00000000a1b2c3d4 function=tick_nohz_handler now={}",
                t_us * 1000
            )
        };
        let lines = vec![
            switch(1, 1_000, (0, 'R'), ("ndapd-servo", SERVO)),
            on_servo(1_500),
            // 68 ms with the servo current and no tick: the vCPU was gone.
            on_servo(69_500),
            switch(1, 69_600, (SERVO, 'S'), ("swapper/1", 0)),
        ];
        let report = trace(&lines).gaps("ndapd-servo", 5_000_000, 5).unwrap();
        assert_eq!(report.all, 0, "it never left the CPU for long");
        assert_eq!(report.running_all, 1);
        assert_eq!(
            report.running[0],
            Silence {
                pid: SERVO,
                cpu: 1,
                from_ns: 1_500_000,
                to_ns: 69_500_000
            }
        );
        assert!(
            report.running[0]
                .describe("ndapd-servo")
                .contains("not even the scheduler's tick")
        );
    }

    #[test]
    fn a_silent_cpu_is_reported_as_such() {
        let lines = vec![
            switch(1, 1_000, (0, 'R'), ("ndapd-servo", SERVO)),
            switch(1, 1_010, (SERVO, 'S'), ("swapper/1", 0)),
            // No event at all for 45 ms, then the late timer and the wake-up.
            timer(1, 46_000),
            wakeup(1, 46_001, "ndapd-servo", SERVO),
            switch(1, 46_002, (0, 'R'), ("ndapd-servo", SERVO)),
        ];
        let report = trace(&lines).gaps("ndapd-servo", 5_000_000, 5).unwrap();
        let gap = &report.gaps[0];
        assert_eq!(gap.silent_ns, 44_990_000);
        assert_eq!(gap.runnable_ns, Some(1_000));
        assert_eq!((report.all, report.by_cause), (1, [1, 0, 0, 0, 0]));
        // Silent while idle, not while running.
        assert_eq!(report.running_all, 0);
        assert!(
            gap.describe("ndapd-servo")
                .contains("nothing ran in the guest")
        );
        // Below the threshold: no gap reported, but the longest is given.
        let report = trace(&lines).gaps("ndapd-servo", 50_000_000, 5).unwrap();
        assert_eq!(report.all, 0);
        assert_eq!(report.longest_ns, 44_992_000);
    }

    #[test]
    fn a_gap_ending_on_another_cpu_counts_what_that_cpu_ran() {
        let lines = vec![
            switch(0, 1_000, (0, 'R'), ("ndapd-servo", SERVO)),
            switch(0, 1_010, (SERVO, 'S'), ("swapper/0", 0)),
            switch(1, 500, (0, 'R'), ("ndapd-planner", PLANNER)),
            wakeup(1, 2_000, "ndapd-servo", SERVO),
            switch(1, 9_010, (PLANNER, 'R'), ("ndapd-servo", SERVO)),
        ];
        let report = trace(&lines).gaps("ndapd-servo", 5_000_000, 5).unwrap();
        let gap = &report.gaps[0];
        assert_eq!(gap.cpu, 1);
        assert_eq!(
            gap.occupancy,
            vec![("ndapd-planner".to_string(), 8_000_000)]
        );
        assert_eq!(gap.runnable_ns, Some(7_010_000));
    }

    #[test]
    fn an_unknown_thread_is_a_clear_error() {
        let t = trace(&[switch(0, 1, (0, 'R'), ("ndap-sim", 3))]);
        let err = t.gaps("ndapd-servo", 1, 5).err().unwrap().to_string();
        assert!(err.contains("\"ndapd-servo\" never ran"), "{err}");
    }
}
