//! Fault injection on the simulator's outgoing state stream, for tests of
//! the daemon's safety behaviour.

use ndap_rt::wire::{RobotState, sim_fault};

/// What to do with one outgoing state. (The large variant is deliberate: a
/// state is published by value every tick; boxing it would allocate.)
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Outgoing {
    /// Publish this state (possibly corrupted, or a frozen copy).
    Publish(RobotState),
    /// Publish nothing this tick.
    Drop,
    /// Publish every state of [`FaultInjector::released_burst`], oldest
    /// first, back to back (this tick's state is the last of them).
    Burst,
    /// Kill the process now, like a crash.
    Crash,
}

#[derive(Debug, Clone, Default)]
pub struct FaultInjector {
    drop: u64,
    freeze: u64,
    frozen: Option<RobotState>,
    nan: u64,
    inf: u64,
    out_of_range: u64,
    bad_abi: u64,
    delay_us: u64,
    delay_ticks: u64,
    /// States still to hold back before the burst is released.
    burst_left: u64,
    /// The held-back states (capacity reserved when the burst is armed).
    burst: Vec<RobotState>,
    /// Normal ticks left before the replay starts, and the replays left.
    replay_warmup: u64,
    replay: u64,
    replayed: Option<RobotState>,
    crash: bool,
    /// Faults take effect from this tick on (for CLI flags).
    start_tick: u64,
    /// The tick of the previous [`FaultInjector::apply`], to count the
    /// ticks the simulator ticked late (without publishing) in between.
    last_tick: Option<u64>,
}

/// Ticks a `DELAY` fault lasts.
pub const DELAY_TICKS: u64 = 1000;

impl FaultInjector {
    pub fn new() -> Self {
        Self::default()
    }

    /// Faults armed from the command line start at `tick`.
    pub fn start_at(&mut self, tick: u64) {
        self.start_tick = tick;
    }

    /// Arms a fault (`ndap_rt::wire::sim_fault` kind, count or µs). Returns
    /// false for an unknown kind, or a burst longer than
    /// [`sim_fault::MAX_BURST`].
    pub fn arm(&mut self, kind: u32, count: u64) -> bool {
        match kind {
            sim_fault::NONE => *self = Self::default(),
            sim_fault::DROP => self.drop = count,
            sim_fault::FREEZE => {
                self.freeze = count;
                self.frozen = None;
            }
            sim_fault::DELAY => {
                self.delay_us = count;
                self.delay_ticks = DELAY_TICKS;
            }
            sim_fault::NAN => self.nan = count,
            sim_fault::INF => self.inf = count,
            sim_fault::OUT_OF_RANGE => self.out_of_range = count,
            sim_fault::CRASH => self.crash = true,
            sim_fault::BAD_ABI => self.bad_abi = count,
            sim_fault::BURST => {
                if count > sim_fault::MAX_BURST {
                    return false;
                }
                self.burst_left = count;
                self.burst.clear();
                self.burst.reserve(count as usize);
            }
            sim_fault::REPLAY => {
                self.replay = count;
                self.replay_warmup = sim_fault::REPLAY_WARMUP;
                self.replayed = None;
            }
            _ => return false,
        }
        true
    }

    /// Microseconds to wait before publishing this tick's state.
    pub fn delay_us(&mut self, tick: u64) -> u64 {
        if tick < self.start_tick || self.delay_ticks == 0 {
            return 0;
        }
        self.delay_ticks -= 1;
        self.delay_us
    }

    /// The states an [`Outgoing::Burst`] publishes, oldest first.
    pub fn released_burst(&self) -> &[RobotState] {
        &self.burst
    }

    /// Applies the armed faults to this tick's state.
    ///
    /// The faults documented "for N ticks" (freeze, NaN, Inf, out of range,
    /// bad ABI, replay) last N simulator ticks, not N publications: ticks
    /// the simulator caught up on late (it publishes only the newest) use
    /// them up too. Otherwise a starved simulator stretched a freeze past
    /// the tick a test waited for, and the test read a still-frozen stream
    /// as a thawed one.
    pub fn apply(&mut self, tick: u64, state: &RobotState) -> Outgoing {
        // Ticks skipped since the last call, from the faults' start tick on.
        let late = self.last_tick.map_or(0, |last| {
            tick.saturating_sub((last + 1).max(self.start_tick))
        });
        self.last_tick = Some(tick);
        if late > 0 {
            self.spend_late_ticks(late);
        }
        if tick < self.start_tick {
            return Outgoing::Publish(*state);
        }
        if self.crash {
            return Outgoing::Crash;
        }
        if self.drop > 0 {
            self.drop -= 1;
            return Outgoing::Drop;
        }
        if self.freeze > 0 {
            self.freeze -= 1;
            let frozen = *self.frozen.get_or_insert(*state);
            return Outgoing::Publish(frozen);
        }
        if self.burst_left > 0 {
            self.burst_left -= 1;
            self.burst.push(*state);
            return if self.burst_left == 0 {
                Outgoing::Burst
            } else {
                Outgoing::Drop
            };
        }
        if self.replay > 0 {
            let old = *self.replayed.get_or_insert(*state);
            if self.replay_warmup > 0 {
                self.replay_warmup -= 1;
                return Outgoing::Publish(*state);
            }
            self.replay -= 1;
            return Outgoing::Publish(old);
        }
        let mut s = *state;
        if self.nan > 0 {
            self.nan -= 1;
            s.q[0] = f64::NAN;
        } else if self.inf > 0 {
            self.inf -= 1;
            s.q[0] = f64::INFINITY;
        } else if self.out_of_range > 0 {
            self.out_of_range -= 1;
            s.q[0] = 1e9;
        } else if self.bad_abi > 0 {
            self.bad_abi -= 1;
            s.abi_version = s.abi_version.wrapping_add(1000);
        }
        Outgoing::Publish(s)
    }

    /// Counts `late` unpublished ticks against the tick-long faults.
    fn spend_late_ticks(&mut self, late: u64) {
        for n in [
            &mut self.freeze,
            &mut self.nan,
            &mut self.inf,
            &mut self.out_of_range,
            &mut self.bad_abi,
        ] {
            *n = n.saturating_sub(late);
        }
        let warm = self.replay_warmup.min(late);
        self.replay_warmup -= warm;
        self.replay = self.replay.saturating_sub(late - warm);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn st(seq: u64) -> RobotState {
        RobotState {
            seq,
            n_joints: 2,
            ..RobotState::zeroed()
        }
    }

    #[test]
    fn each_fault_does_what_it_says_then_ends() {
        let mut f = FaultInjector::new();
        f.arm(sim_fault::DROP, 2);
        assert_eq!(f.apply(0, &st(0)), Outgoing::Drop);
        assert_eq!(f.apply(1, &st(1)), Outgoing::Drop);
        assert_eq!(f.apply(2, &st(2)), Outgoing::Publish(st(2)));

        f.arm(sim_fault::FREEZE, 3);
        for k in 3..6 {
            assert_eq!(f.apply(k, &st(k)), Outgoing::Publish(st(3)));
        }
        assert_eq!(f.apply(6, &st(6)), Outgoing::Publish(st(6)));

        f.arm(sim_fault::NAN, 1);
        let Outgoing::Publish(s) = f.apply(7, &st(7)) else {
            panic!()
        };
        assert!(s.q[0].is_nan());

        f.arm(sim_fault::BAD_ABI, 1);
        let Outgoing::Publish(s) = f.apply(8, &st(8)) else {
            panic!()
        };
        assert_ne!(s.abi_version, ndap_rt::wire::ABI_VERSION);

        f.arm(sim_fault::INF, 1);
        let Outgoing::Publish(s) = f.apply(9, &st(9)) else {
            panic!()
        };
        assert_eq!(s.q[0], f64::INFINITY);
        assert_eq!(f.apply(10, &st(10)), Outgoing::Publish(st(10)));

        f.arm(sim_fault::CRASH, 0);
        assert_eq!(f.apply(11, &st(11)), Outgoing::Crash);
        assert!(!f.arm(99, 0));
        assert!(!f.arm(sim_fault::LAST + 1, 0));
    }

    /// A starved simulator ticks late without publishing; a freeze of N
    /// ticks still ends N ticks after it began, as do the other tick-long
    /// faults, and a replay's warm-up is used up before its replays.
    #[test]
    fn tick_long_faults_end_on_time_when_ticks_are_skipped() {
        let mut f = FaultInjector::new();
        f.arm(sim_fault::FREEZE, 10);
        assert_eq!(f.apply(0, &st(0)), Outgoing::Publish(st(0)));
        assert_eq!(f.apply(1, &st(1)), Outgoing::Publish(st(0)));
        // Ticks 2..=8 ticked late: tick 9 is the freeze's last.
        assert_eq!(f.apply(9, &st(9)), Outgoing::Publish(st(0)));
        assert_eq!(f.apply(10, &st(10)), Outgoing::Publish(st(10)));

        f.arm(sim_fault::NAN, 5);
        let Outgoing::Publish(s) = f.apply(11, &st(11)) else {
            panic!()
        };
        assert!(s.q[0].is_nan());
        assert_eq!(f.apply(20, &st(20)), Outgoing::Publish(st(20)));

        f.arm(sim_fault::REPLAY, 3);
        let warmup = sim_fault::REPLAY_WARMUP;
        assert_eq!(f.apply(21, &st(21)), Outgoing::Publish(st(21)));
        // The warm-up ends late, and one of the 3 replays was skipped.
        let t = 22 + warmup;
        assert_eq!(f.apply(t, &st(t)), Outgoing::Publish(st(21)));
        assert_eq!(f.apply(t + 1, &st(t + 1)), Outgoing::Publish(st(21)));
        assert_eq!(f.apply(t + 2, &st(t + 2)), Outgoing::Publish(st(t + 2)));
    }

    #[test]
    fn a_burst_holds_states_back_then_releases_them_in_order() {
        let mut f = FaultInjector::new();
        assert!(f.arm(sim_fault::BURST, 3));
        assert_eq!(f.apply(0, &st(0)), Outgoing::Drop);
        assert_eq!(f.apply(1, &st(1)), Outgoing::Drop);
        assert_eq!(f.apply(2, &st(2)), Outgoing::Burst);
        assert_eq!(f.released_burst(), &[st(0), st(1), st(2)]);
        assert_eq!(f.apply(3, &st(3)), Outgoing::Publish(st(3)));
        assert!(!f.arm(sim_fault::BURST, sim_fault::MAX_BURST + 1));
    }

    #[test]
    fn a_replay_republishes_an_older_state_after_the_warmup() {
        let mut f = FaultInjector::new();
        f.arm(sim_fault::REPLAY, 2);
        let warmup = sim_fault::REPLAY_WARMUP;
        for k in 0..warmup {
            assert_eq!(f.apply(k, &st(k)), Outgoing::Publish(st(k)));
        }
        assert_eq!(f.apply(warmup, &st(warmup)), Outgoing::Publish(st(0)));
        assert_eq!(
            f.apply(warmup + 1, &st(warmup + 1)),
            Outgoing::Publish(st(0))
        );
        let next = warmup + 2;
        assert_eq!(f.apply(next, &st(next)), Outgoing::Publish(st(next)));
    }

    #[test]
    fn faults_wait_for_their_start_tick() {
        let mut f = FaultInjector::new();
        f.start_at(10);
        f.arm(sim_fault::DROP, 1);
        assert_eq!(f.apply(9, &st(9)), Outgoing::Publish(st(9)));
        assert_eq!(f.apply(10, &st(10)), Outgoing::Drop);
    }
}
