//! Periodic wake-ups on CLOCK_MONOTONIC with absolute deadlines.
//!
//! Sleeping to an absolute deadline (`clock_nanosleep` with TIMER_ABSTIME)
//! keeps the period from drifting by the loop's own compute time. When a
//! cycle overruns past one or more deadlines, the clock skips ahead to the
//! next deadline in the future and reports how many were missed, as
//! ros2_control does: late cycles are never run back to back to "catch up",
//! because a burst of stale cycles is worse for a robot than a gap. Each
//! wake-up also says how many periods passed since the previous one
//! ([`Wakeup::periods`]), so the controller can advance its trajectory by
//! the time that really passed, within the one cycle it runs.

use crate::wire::monotonic_ns;

/// Most periods a late process catches up on in one go (100 ms at 1 kHz):
/// the controller's trajectory, and the simulator's ticks. Both use the
/// same bound, so that when the whole machine stalls (both are held up
/// together) the arm and the controller still agree on the time. A longer
/// stall falls behind on both sides; an arm has stopped itself long before
/// (the emulated one after 20 missed commands of a live controller).
pub const MAX_CATCH_UP_PERIODS: u64 = 100;

/// What one wait observed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Wakeup {
    /// The deadline this wake-up was for, ns on CLOCK_MONOTONIC.
    pub deadline_ns: u64,
    /// Time actually woken, ns.
    pub now_ns: u64,
    /// `now - deadline` (the wake-up latency), ns.
    pub latency_ns: u64,
    /// Deadlines skipped because the previous cycle overran them.
    pub missed: u64,
    /// Control periods since the previous wake-up (1 on time; 1 for the
    /// first). Each wake-up counts as the last deadline at or before the
    /// time it woke, so a wake-up 30 ms late counts those periods at once,
    /// not only in the next cycle's `missed`. The controller advances its
    /// trajectory and command numbering by this much, so that a stall of
    /// the loop does not slow the commanded motion down behind the arm.
    pub periods: u64,
}

/// A fixed-rate absolute-deadline clock.
#[derive(Debug, Clone)]
pub struct PeriodicClock {
    period_ns: u64,
    next_ns: u64,
    /// The deadline the previous wake-up counted as (see [`Wakeup::periods`]).
    last_slot_ns: Option<u64>,
}

impl PeriodicClock {
    /// Starts with the first deadline one period from now.
    pub fn new(period_ns: u64) -> Self {
        assert!(period_ns > 0, "period must be positive");
        Self {
            period_ns,
            next_ns: monotonic_ns() + period_ns,
            last_slot_ns: None,
        }
    }

    pub fn from_rate_hz(rate_hz: u32) -> Self {
        Self::new(1_000_000_000 / u64::from(rate_hz.max(1)))
    }

    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The deadline the next `wait` sleeps to.
    pub fn next_deadline_ns(&self) -> u64 {
        self.next_ns
    }

    /// Re-anchors the schedule one period from now (after a pause).
    pub fn restart(&mut self) {
        self.next_ns = monotonic_ns() + self.period_ns;
        self.last_slot_ns = None;
    }

    /// Skip-ahead bookkeeping, separated from the sleep so it can be tested
    /// deterministically: given the time a cycle finished, returns how many
    /// deadlines were missed and moves `next` past `now`.
    pub fn skip_ahead(&mut self, now_ns: u64) -> u64 {
        if now_ns <= self.next_ns {
            return 0;
        }
        // The deadline `next` itself has passed; every whole period after it
        // that is also in the past was missed too.
        let late = now_ns - self.next_ns;
        let missed = late / self.period_ns + 1;
        self.next_ns += missed * self.period_ns;
        missed
    }

    /// Sleeps until the next deadline (skipping ahead over any that already
    /// passed), then advances the schedule by one period.
    pub fn wait(&mut self) -> Wakeup {
        let missed = self.skip_ahead(monotonic_ns());
        let deadline = self.next_ns;
        sleep_until(deadline);
        let now = monotonic_ns();
        self.next_ns += self.period_ns;
        Wakeup {
            deadline_ns: deadline,
            now_ns: now,
            latency_ns: now.saturating_sub(deadline),
            missed,
            periods: self.count_periods(deadline, now),
        }
    }

    /// [`Wakeup::periods`] of a wake-up for `deadline_ns` at `now_ns`
    /// (separated from the sleep so it can be tested deterministically).
    pub fn count_periods(&mut self, deadline_ns: u64, now_ns: u64) -> u64 {
        let late = now_ns.saturating_sub(deadline_ns);
        let slot = deadline_ns + late / self.period_ns * self.period_ns;
        let periods = match self.last_slot_ns {
            Some(last) if slot > last => (slot - last) / self.period_ns,
            _ => 1,
        };
        self.last_slot_ns = Some(slot);
        periods
    }
}

/// `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`, retried on EINTR.
pub fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remainder pointer may be null
        // with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                core::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            break;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn skip_ahead_counts_missed_deadlines() {
        let mut c = PeriodicClock {
            period_ns: 1000,
            next_ns: 10_000,
            last_slot_ns: None,
        };
        assert_eq!(c.skip_ahead(9_999), 0);
        assert_eq!(c.next_ns, 10_000);
        // Finished 2.5 periods after the deadline: that deadline and the two
        // after it are gone; the next one is in the future.
        assert_eq!(c.skip_ahead(12_500), 3);
        assert_eq!(c.next_ns, 13_000);
        assert_eq!(c.skip_ahead(13_001), 1);
        assert_eq!(c.next_ns, 14_000);
    }

    #[test]
    fn a_late_wake_up_counts_the_periods_it_slept_through_once() {
        let mut c = PeriodicClock {
            period_ns: 1000,
            next_ns: 10_000,
            last_slot_ns: None,
        };
        assert_eq!(c.count_periods(10_000, 10_050), 1);
        assert_eq!(c.count_periods(11_000, 11_020), 1);
        // Woken 3.4 periods late: it counts as the deadline at 15 000.
        assert_eq!(c.count_periods(12_000, 15_400), 4);
        // `wait` moved the schedule to 13 000; the next wait skips ahead
        // to 16 000, and that wake-up is one period after 15 000.
        c.next_ns = 13_000;
        assert_eq!(c.skip_ahead(15_450), 3);
        assert_eq!(c.next_ns, 16_000);
        assert_eq!(c.count_periods(16_000, 16_010), 1);
        // An overrun seen before the sleep: the skipped deadlines count.
        c.next_ns = 17_000;
        assert_eq!(c.skip_ahead(18_500), 2);
        assert_eq!(c.count_periods(c.next_ns, 19_001), 3);
    }

    #[test]
    fn wait_returns_after_the_deadline() {
        let mut c = PeriodicClock::new(200_000);
        for _ in 0..5 {
            let w = c.wait();
            assert!(w.periods >= 1);
            assert!(w.now_ns >= w.deadline_ns);
            assert_eq!(w.latency_ns, w.now_ns - w.deadline_ns);
        }
    }
}
