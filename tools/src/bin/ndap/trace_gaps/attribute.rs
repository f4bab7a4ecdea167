//! Which thread or task caused a soak's fault, read from the scheduler
//! trace saved at it (`ndap soak --sched-trace`).
//!
//! A fault the soak sees is a stall of a real-time thread at heart: the
//! arm's communication stop is ndapd's servo thread not publishing for
//! `sim.missed_command_limit` periods, a stale FAULT is ndap-sim not
//! publishing for `safety.stale_cycles` cycles. So the cause of a fault is
//! the cause of the longest stall of the thread it points at (see
//! `live::suspects`) in the time before the soak saw it, as
//! [`super::Gap::cause`] tells it:
//! - held off by a task (or, not woken, while a task held the CPU): that
//!   task. It is *ours* when its thread id belongs to ndapd, ndap-sim or
//!   the `ndap` process driving them; any other task, a kernel thread
//!   (`kdamond.0`, `kworker/…`) or another process (even another `ndap`),
//!   is *the kernel's*;
//! - the CPU idle with no event at all, or idle while the thread was
//!   runnable or its timer due, or the thread on its CPU with no event
//!   there (not even the scheduler's tick): *the VM*, which had the vCPU;
//! - stopped by a signal or a debugger;
//! - no stall long enough in the window: *no cause in the trace*, which
//!   the verdict counts as ndap's (a fault without a stall, a reflex stop
//!   from a bad command say, is ours until shown otherwise).

use super::{Cause, Gap, Trace};
use serde::Serialize;
use std::collections::{BTreeMap, HashSet};

/// Shorter stalls cannot cause a fault: the arm's missed-command limit is
/// 20 ms at the shipped rates, the stale window 50 ms.
pub const MIN_STALL_MS: f64 = 10.0;
/// How long before the poll that saw a fault its cause may lie: the soak
/// polls every 50 ms, and a stale FAULT brakes for a few hundred ms first.
pub const LOOKBACK_MS: f64 = 2000.0;

/// Who caused a fault.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(tag = "by", content = "task", rename_all = "snake_case")]
pub enum Culprit {
    /// One of ndap's own threads, by name.
    Ours(String),
    /// A task that is not ndap's: a kernel thread or another process.
    Kernel(String),
    /// The hypervisor: the CPU did not run.
    Vm,
    /// The thread was stopped (SIGSTOP, a debugger).
    Stopped,
    /// The trace shows no stall that explains it.
    Unexplained,
}

impl Culprit {
    /// Whether the soak's verdict counts it: ndap's own threads, and what
    /// the trace cannot pin on anything else.
    pub fn counts(&self) -> bool {
        matches!(self, Culprit::Ours(_) | Culprit::Unexplained)
    }

    pub fn label(&self) -> String {
        match self {
            Culprit::Ours(t) => format!("ours ({t})"),
            Culprit::Kernel(t) => format!("the kernel or another process ({t})"),
            Culprit::Vm => "the VM (no event at all)".into(),
            Culprit::Stopped => "stopped (SIGSTOP or a debugger)".into(),
            Culprit::Unexplained => "no cause in the trace".into(),
        }
    }
}

/// A fault's culprit and the stall that shows it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Attribution {
    pub culprit: Culprit,
    /// The stall, as `ndap trace-gaps` describes it, or why none was found.
    pub evidence: String,
}

/// The longest stall of a suspect in the window: off its CPU, or on it
/// with the CPU silent.
enum Stall<'a> {
    Off(&'a str, Gap),
    Silent(&'a str, super::Silence),
}

impl Stall<'_> {
    fn ns(&self) -> u64 {
        match self {
            Stall::Off(_, g) => g.to_ns - g.from_ns,
            Stall::Silent(_, s) => s.to_ns - s.from_ns,
        }
    }
}

impl Trace {
    /// The cause of a fault first seen at `seen_ns` (CLOCK_MONOTONIC, the
    /// trace's `mono` clock), pointing at the real-time threads `suspects`
    /// (by name); `ours` holds the thread ids of ndap's processes.
    pub fn attribute(&self, seen_ns: u64, suspects: &[&str], ours: &HashSet<u32>) -> Attribution {
        let lookback = (LOOKBACK_MS * 1e6) as u64;
        let (from, to) = (seen_ns.saturating_sub(lookback), seen_ns);
        let (first, last) = match (self.events.first(), self.events.last()) {
            (Some(a), Some(b)) => (a.t_ns, b.t_ns),
            _ => (0, 0),
        };
        // A trace saved at the fault ends after it; one whose (per-CPU,
        // overwriting) ring starts inside the window is read for what it
        // holds.
        if first > to || last < to {
            return Attribution {
                culprit: Culprit::Unexplained,
                evidence: format!(
                    "the trace (mono {:.3}..{:.3} s) does not reach the fault (seen at {:.3} s)",
                    first as f64 / 1e9,
                    last as f64 / 1e9,
                    seen_ns as f64 / 1e9
                ),
            };
        }
        let within = |a: u64, b: u64| b >= from && a <= to;
        let mut longest: Option<Stall> = None;
        for &thread in suspects {
            // A suspect that never ran in the trace has no stall to show.
            let Ok(report) = self.gaps(thread, (MIN_STALL_MS * 1e6) as u64, usize::MAX) else {
                continue;
            };
            // Only the soak's own thread of that name: another session's
            // ndap-sim may be in the same trace.
            let stalls = report
                .gaps
                .into_iter()
                .filter(|g| ours.contains(&g.pid) && within(g.from_ns, g.to_ns))
                .map(|g| Stall::Off(thread, g))
                .chain(
                    report
                        .running
                        .into_iter()
                        .filter(|s| ours.contains(&s.pid) && within(s.from_ns, s.to_ns))
                        .map(|s| Stall::Silent(thread, s)),
                );
            for s in stalls {
                if longest.as_ref().is_none_or(|l| s.ns() > l.ns()) {
                    longest = Some(s);
                }
            }
        }
        match longest {
            None => Attribution {
                culprit: Culprit::Unexplained,
                evidence: format!(
                    "no stall of {MIN_STALL_MS} ms or more of {} in the {LOOKBACK_MS} ms before it",
                    suspects.join(" or ")
                ),
            },
            Some(Stall::Silent(thread, s)) => Attribution {
                culprit: Culprit::Vm,
                evidence: s.describe(thread),
            },
            Some(Stall::Off(thread, g)) => Attribution {
                culprit: culprit_of(&g, ours),
                evidence: g.describe(thread),
            },
        }
    }
}

/// Who caused the gap `g`: see the module's comment.
fn culprit_of(g: &Gap, ours: &HashSet<u32>) -> Culprit {
    let len = g.to_ns - g.from_ns;
    let holder = || match &g.holder {
        Some((comm, pid)) if ours.contains(pid) => Culprit::Ours(comm.clone()),
        Some((comm, _)) => Culprit::Kernel(comm.clone()),
        None => Culprit::Unexplained,
    };
    match g.cause() {
        Cause::Stopped => Culprit::Stopped,
        Cause::Silent | Cause::IdleWhileRunnable => Culprit::Vm,
        Cause::LateWake if g.idle_ns() * 2 > len => Culprit::Vm,
        Cause::HeldOff | Cause::LateWake => holder(),
    }
}

/// The faults of a run by culprit.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Tally {
    /// By the name of ndap's thread.
    pub ours: BTreeMap<String, usize>,
    /// By the task's name.
    pub kernel: BTreeMap<String, usize>,
    pub vm: usize,
    pub stopped: usize,
    pub unexplained: usize,
    /// Faults without a trace to read (no `--sched-trace`, or it failed).
    pub untraced: usize,
}

impl Tally {
    /// Tallies `culprits`, `None` for a fault without a trace.
    pub fn of<'a>(culprits: impl IntoIterator<Item = Option<&'a Culprit>>) -> Tally {
        let mut t = Tally::default();
        for c in culprits {
            match c {
                None => t.untraced += 1,
                Some(Culprit::Ours(n)) => *t.ours.entry(n.clone()).or_default() += 1,
                Some(Culprit::Kernel(n)) => *t.kernel.entry(n.clone()).or_default() += 1,
                Some(Culprit::Vm) => t.vm += 1,
                Some(Culprit::Stopped) => t.stopped += 1,
                Some(Culprit::Unexplained) => t.unexplained += 1,
            }
        }
        t
    }

    /// The faults the verdict counts: ndap's own, and every fault the
    /// trace does not put on the kernel, the VM or a stop.
    pub fn counted(&self) -> usize {
        self.ours.values().sum::<usize>() + self.unexplained + self.untraced
    }

    /// The faults reported beside the verdict.
    pub fn beside(&self) -> usize {
        self.kernel.values().sum::<usize>() + self.vm + self.stopped
    }

    /// "counted 1 (ours 1: ndapd-planner 1; no cause in the trace 0; not
    /// traced 0); beside it 3 (the VM 2; the kernel 1: kdamond.0 1; stopped 0)".
    pub fn line(&self) -> String {
        let named = |m: &BTreeMap<String, usize>| {
            let n: usize = m.values().sum();
            if n == 0 {
                "0".to_string()
            } else {
                let each: Vec<String> = m.iter().map(|(k, v)| format!("{k} {v}")).collect();
                format!("{n}: {}", each.join(", "))
            }
        };
        format!(
            "counted {} (ours {}; no cause in the trace {}; not traced {}); beside it {} (the VM {}; the kernel {}; stopped {})",
            self.counted(),
            named(&self.ours),
            self.unexplained,
            self.untraced,
            self.beside(),
            self.vm,
            named(&self.kernel),
            self.stopped
        )
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::{SERVO, switch, timer, trace, wakeup};
    use super::*;

    const SIM: u32 = 12;
    const PLANNER: u32 = 11;
    const CONTROL: u32 = 13;

    fn ours() -> HashSet<u32> {
        [SERVO, SIM, PLANNER, CONTROL].into_iter().collect()
    }

    /// The servo on CPU 1 every ms up to `until_us`, except where `skip`
    /// says (a half-open range of µs): the background a stall sits in.
    fn servo_every_ms(cpu: u32, until_us: u64, skip: std::ops::Range<u64>) -> Vec<String> {
        let mut lines = Vec::new();
        for t in (1_000..until_us).step_by(1_000) {
            if skip.contains(&t) {
                continue;
            }
            lines.push(wakeup(cpu, t, "ndapd-servo", SERVO));
            lines.push(switch(cpu, t + 1, (0, 'R'), ("ndapd-servo", SERVO)));
            lines.push(switch(cpu, t + 20, (SERVO, 'S'), ("swapper/1", 0)));
        }
        lines
    }

    /// The servo held off from 100 ms to 160 ms by `holder` (pid `pid`):
    /// woken on time, then runnable while the holder keeps the CPU, the
    /// CPU's timer ticking all along (so it is no silence). The trace runs
    /// to `until_us`.
    fn held_off_by(holder: &str, pid: u32, until_us: u64) -> Trace {
        let mut lines = servo_every_ms(1, until_us, 100_000..161_000);
        lines.push(switch(1, 99_500, (0, 'R'), (holder, pid)));
        lines.push(wakeup(1, 100_000, "ndapd-servo", SERVO));
        for t in (101_000..160_000).step_by(1_000) {
            lines.push(timer(1, t));
        }
        lines.push(switch(1, 160_000, (pid, 'R'), ("ndapd-servo", SERVO)));
        lines.push(switch(1, 160_020, (SERVO, 'S'), ("swapper/1", 0)));
        trace(&lines)
    }

    #[test]
    fn a_stall_behind_one_of_our_threads_is_ours_and_counted() {
        let t = held_off_by("ndapd-planner", PLANNER, 300_000);
        let a = t.attribute(200_000_000, &["ndapd-servo"], &ours());
        assert_eq!(a.culprit, Culprit::Ours("ndapd-planner".into()));
        assert!(a.culprit.counts());
        assert!(
            a.evidence.contains("did not run for 60.980 ms"),
            "{}",
            a.evidence
        );
    }

    #[test]
    fn a_task_of_another_process_is_not_ours_even_by_the_same_name() {
        // Another `ndap` process (a training run beside the soak) is not
        // one of the soak's: its pid decides, not its name.
        let t = held_off_by("ndap", 4242, 300_000);
        let a = t.attribute(200_000_000, &["ndapd-servo"], &ours());
        assert_eq!(a.culprit, Culprit::Kernel("ndap".into()));
        assert!(!a.culprit.counts());
        let t = held_off_by("kdamond.0", 77, 300_000);
        let a = t.attribute(200_000_000, &["ndapd-servo"], &ours());
        assert_eq!(a.culprit, Culprit::Kernel("kdamond.0".into()));
    }

    #[test]
    fn a_silence_with_no_event_is_the_vm() {
        // CPU 1 idle and silent from 100 ms to 170 ms, then the late timer.
        let mut lines = servo_every_ms(1, 300_000, 101_000..171_000);
        lines.push(timer(1, 170_500));
        let t = trace(&lines);
        let a = t.attribute(250_000_000, &["ndapd-servo"], &ours());
        assert_eq!(a.culprit, Culprit::Vm);
        assert!(!a.culprit.counts());
        assert!(
            a.evidence.contains("nothing ran in the guest"),
            "{}",
            a.evidence
        );
    }

    #[test]
    fn the_servo_on_a_cpu_that_records_nothing_is_the_vm() {
        // The servo switched in at 100 ms and the next event on CPU 1 is
        // 80 ms later: it was current all along, without a tick.
        let mut lines = servo_every_ms(1, 300_000, 100_000..181_000);
        lines.push(wakeup(1, 100_000, "ndapd-servo", SERVO));
        lines.push(switch(1, 100_001, (0, 'R'), ("ndapd-servo", SERVO)));
        lines.push(switch(1, 180_000, (SERVO, 'S'), ("swapper/1", 0)));
        let t = trace(&lines);
        let a = t.attribute(250_000_000, &["ndapd-servo"], &ours());
        assert_eq!(a.culprit, Culprit::Vm);
        assert!(
            a.evidence.contains("not even the scheduler's tick"),
            "{}",
            a.evidence
        );
    }

    #[test]
    fn only_the_suspects_stalls_in_the_window_before_the_fault_count() {
        // Seen more than the look-back after the stall: it is not the cause.
        let t = held_off_by("ndapd-planner", PLANNER, 3_000_000);
        assert_eq!(
            t.attribute(200_000_000, &["ndapd-servo"], &ours()).culprit,
            Culprit::Ours("ndapd-planner".into())
        );
        let a = t.attribute(2_500_000_000, &["ndapd-servo"], &ours());
        assert_eq!(a.culprit, Culprit::Unexplained);
        assert!(a.culprit.counts(), "what the trace cannot explain is ours");
        assert!(a.evidence.contains("no stall of 10 ms"), "{}", a.evidence);
        // Seen after the trace ends: it cannot tell.
        let a = t.attribute(3_500_000_000, &["ndapd-servo"], &ours());
        assert_eq!(a.culprit, Culprit::Unexplained);
        assert!(
            a.evidence.contains("does not reach the fault"),
            "{}",
            a.evidence
        );
        let t = held_off_by("ndapd-planner", PLANNER, 300_000);
        // A fault that points at the simulator, which this trace never
        // shows running: the servo's stall is not its cause.
        let a = t.attribute(200_000_000, &["ndap-sim"], &ours());
        assert_eq!(a.culprit, Culprit::Unexplained);
        assert!(a.evidence.contains("no stall"), "{}", a.evidence);
    }

    #[test]
    fn the_longest_stall_of_the_suspects_decides() {
        // The servo is held off 60 ms by the planner (CPU 1); the
        // simulator, on CPU 0, 80 ms by kdamond: with both suspected, the
        // simulator's longer stall is the cause.
        let mut lines = servo_every_ms(1, 300_000, 100_000..161_000);
        lines.push(switch(1, 99_500, (0, 'R'), ("ndapd-planner", PLANNER)));
        lines.push(wakeup(1, 100_000, "ndapd-servo", SERVO));
        lines.push(switch(1, 160_000, (PLANNER, 'R'), ("ndapd-servo", SERVO)));
        lines.push(switch(1, 160_020, (SERVO, 'S'), ("swapper/1", 0)));
        for t in (1_000..300_000).step_by(1_000) {
            if !(90_000..171_000).contains(&t) {
                lines.push(switch(0, t + 500, (0, 'R'), ("ndap-sim", SIM)));
                lines.push(switch(0, t + 510, (SIM, 'S'), ("swapper/0", 0)));
            }
        }
        lines.push(switch(0, 89_600, (0, 'R'), ("kdamond.0", 77)));
        lines.push(wakeup(0, 90_000, "ndap-sim", SIM));
        for t in (91_000..171_000).step_by(1_000) {
            lines.push(timer(0, t));
        }
        lines.push(switch(0, 171_000, (77, 'R'), ("ndap-sim", SIM)));
        let t = trace(&lines);
        let both = t.attribute(200_000_000, &["ndapd-servo", "ndap-sim"], &ours());
        assert_eq!(both.culprit, Culprit::Kernel("kdamond.0".into()));
        let servo = t.attribute(200_000_000, &["ndapd-servo"], &ours());
        assert_eq!(servo.culprit, Culprit::Ours("ndapd-planner".into()));
    }

    #[test]
    fn a_stall_of_another_process_of_the_same_name_is_not_the_faults_cause() {
        // Another session's ndap-sim (pid 99, not ours) held off 60 ms by
        // kdamond on CPU 0; the soak's own simulator never stalled.
        let mut lines = Vec::new();
        for t in (1_000..300_000).step_by(1_000) {
            lines.push(switch(1, t, (0, 'R'), ("ndap-sim", SIM)));
            lines.push(switch(1, t + 10, (SIM, 'S'), ("swapper/1", 0)));
            if !(100_000..161_000).contains(&t) {
                lines.push(switch(0, t + 500, (0, 'R'), ("ndap-sim", 99)));
                lines.push(switch(0, t + 510, (99, 'S'), ("swapper/0", 0)));
            }
        }
        lines.push(switch(0, 99_600, (0, 'R'), ("kdamond.0", 77)));
        lines.push(wakeup(0, 100_000, "ndap-sim", 99));
        lines.push(switch(0, 160_000, (77, 'R'), ("ndap-sim", 99)));
        let t = trace(&lines);
        let a = t.attribute(200_000_000, &["ndap-sim"], &ours());
        assert_eq!(a.culprit, Culprit::Unexplained, "{}", a.evidence);
        // Were pid 99 the soak's, kdamond would be the cause.
        let mut with_99 = ours();
        with_99.insert(99);
        let a = t.attribute(200_000_000, &["ndap-sim"], &with_99);
        assert_eq!(a.culprit, Culprit::Kernel("kdamond.0".into()));
    }

    #[test]
    fn the_tally_counts_ours_and_the_unexplained_and_sets_the_rest_beside() {
        let culprits = [
            Culprit::Ours("ndapd".into()),
            Culprit::Vm,
            Culprit::Kernel("kdamond.0".into()),
            Culprit::Vm,
            Culprit::Unexplained,
            Culprit::Stopped,
        ];
        let t = Tally::of(culprits.iter().map(Some).chain([None]));
        assert_eq!((t.counted(), t.beside()), (3, 4));
        assert_eq!(t.ours, BTreeMap::from([("ndapd".to_string(), 1)]));
        assert_eq!((t.vm, t.stopped, t.unexplained, t.untraced), (2, 1, 1, 1));
        assert_eq!(
            t.line(),
            "counted 3 (ours 1: ndapd 1; no cause in the trace 1; not traced 1); beside it 4 (the VM 2; the kernel 1: kdamond.0 1; stopped 1)"
        );
        let none = Tally::of([Some(&Culprit::Vm)]);
        assert_eq!((none.counted(), none.beside()), (0, 1));
    }
}
