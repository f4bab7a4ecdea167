//! Everything that crosses a thread in ndapd, and the lock-free hand-offs
//! that carry it.
//!
//! - [`SeqLock`]: a `Copy` value published by one writer and copied by any
//!   number of readers, who retry if they raced a write; the writer never
//!   waits. [`SeqLock::split`] hands out the one [`SeqWriter`] (not
//!   `Clone`, `write` takes `&mut self`) and a `Copy` [`SeqReader`], so the
//!   single-writer rule is the type system's, not a comment's.
//! - [`Shared`]: the readers of the servo thread's status and planner input
//!   and of the planner's chunk, the latency histograms and the flags and
//!   counters the threads share.
//! - [`PlannerInput`] (servo → planner) and [`ChunkMsg`] (planner → servo):
//!   what travels through the planner's two seqlocks; [`ChunkInbox`]: the
//!   servo side's check that a chunk is new and for the current RUN.
//! - Requests and their [`Reply`]s travel in bounded SPSC queues
//!   (`heapless::spsc`), one per direction; events travel in a third. A full
//!   queue drops and counts rather than blocks.
//! - [`leak_new`]: all of it, created once at start-up, with each end in the
//!   struct of the thread that holds it ([`ServoChannels`],
//!   [`ControlChannels`], [`Handoff::chunk`] for the planner).

use crate::controller::{ChunkRefused, Controller, Event};
use core::cell::UnsafeCell;
use core::marker::PhantomData;
use heapless::spsc::{Consumer, Producer, Queue};
use ndap_rt::plan::{ActionChunk, TaskState};
use ndap_rt::stats::SharedHistogram;
use ndap_rt::supervisor::{Refusal, Request, SupervisorState};
use ndap_rt::wire::StatusSnapshot;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering, fence};

/// Sequence lock for a `Copy` value: the storage. It has no `write` of its
/// own; [`SeqLock::split`] gives out the only writer.
pub struct SeqLock<T: Copy> {
    seq: AtomicU64,
    value: UnsafeCell<T>,
}

// SAFETY: `value` is written only through the one `SeqWriter` that
// `split` hands out (it borrows the lock mutably for as long as the writer
// and its readers live, and `write` takes `&mut SeqWriter`), so there is
// one writer at a time, whichever thread holds it; readers copy the value
// out and discard torn copies by checking the sequence.
unsafe impl<T: Copy + Send> Sync for SeqLock<T> {}

impl<T: Copy> SeqLock<T> {
    pub fn new(value: T) -> Self {
        Self {
            seq: AtomicU64::new(0),
            value: UnsafeCell::new(value),
        }
    }

    /// The one writer and a reader (copy it for more). The lock stays
    /// borrowed while either lives, so no second writer can exist.
    ///
    /// ```compile_fail
    /// # use ndap_daemon::handoff::SeqLock;
    /// let mut lock = SeqLock::new(0u64);
    /// let (writer, _reader) = lock.split();
    /// let second = writer.clone(); // a writer is not Clone
    /// ```
    ///
    /// ```compile_fail
    /// # use ndap_daemon::handoff::SeqLock;
    /// let mut lock = SeqLock::new(0u64);
    /// let (mut writer, _reader) = lock.split();
    /// let (_another, _) = lock.split(); // the first split still borrows it
    /// writer.write(&1);
    /// ```
    pub fn split(&mut self) -> (SeqWriter<'_, T>, SeqReader<'_, T>) {
        let lock = &*self;
        (
            SeqWriter {
                lock,
                _not_sync: PhantomData,
            },
            SeqReader { lock },
        )
    }

    /// A lock that lives as long as the process, split: the ends can be
    /// handed to threads that outlive the caller's stack.
    pub fn leak_split(value: T) -> (SeqWriter<'static, T>, SeqReader<'static, T>) {
        Box::leak(Box::new(Self::new(value))).split()
    }
}

/// The writer of a [`SeqLock`]: exactly one exists per lock. It can be
/// moved to another thread, but not shared or cloned.
pub struct SeqWriter<'a, T: Copy> {
    lock: &'a SeqLock<T>,
    /// `Send` but not `Sync`: a `&SeqWriter` cannot reach another thread
    /// (and could not write if it did: `write` takes `&mut self`).
    _not_sync: PhantomData<core::cell::Cell<()>>,
}

impl<T: Copy> SeqWriter<'_, T> {
    pub fn write(&mut self, value: &T) {
        let lock = self.lock;
        let s = lock.seq.load(Ordering::Relaxed);
        lock.seq.store(s + 1, Ordering::Relaxed);
        fence(Ordering::Release);
        // SAFETY: this is the lock's only writer (see `SeqLock::split`);
        // readers see the odd sequence, or its change, and retry.
        unsafe { core::ptr::write_volatile(lock.value.get(), *value) };
        lock.seq.store(s + 2, Ordering::Release);
    }
}

/// A reader of a [`SeqLock`]; any number, on any thread.
pub struct SeqReader<'a, T: Copy> {
    lock: &'a SeqLock<T>,
}

impl<T: Copy> Clone for SeqReader<'_, T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T: Copy> Copy for SeqReader<'_, T> {}

impl<T: Copy> SeqReader<'_, T> {
    /// A consistent copy of the newest value.
    pub fn read(&self) -> T {
        let lock = self.lock;
        loop {
            let before = lock.seq.load(Ordering::Acquire);
            if before % 2 == 1 {
                std::hint::spin_loop();
                continue;
            }
            // SAFETY: may race the writer; the copy is discarded if it did.
            let v = unsafe { core::ptr::read_volatile(lock.value.get()) };
            fence(Ordering::Acquire);
            if lock.seq.load(Ordering::Relaxed) == before {
                return v;
            }
        }
    }
}

/// Capacity of the request and reply queues.
pub const QUEUE: usize = 64;
/// Capacity of the event queue.
pub const EVENT_QUEUE: usize = 256;

/// A request from the non-real-time thread, tagged so its reply can be matched.
#[derive(Debug, Clone, Copy)]
pub struct Tagged<T> {
    pub id: u64,
    pub value: T,
}

/// The servo thread's answer to a request.
pub type Reply = Result<(), Refusal>;

/// What the servo loop offers the planner, every cycle.
#[derive(Debug, Clone, Copy, Default)]
pub struct PlannerInput {
    /// The supervisor is in RUN.
    pub running: bool,
    /// Counts entries into RUN: a new value means "start from scratch".
    pub run_id: u64,
    pub state: Option<TaskState>,
    /// The controller's period clock when `state` was read
    /// ([`Controller::period`]): a chunk planned from it carries it back,
    /// so the servo loop knows how late the chunk is.
    pub period: u64,
}

impl PlannerInput {
    /// The controller's view now: RUN or not, which RUN, the task state.
    pub fn of(controller: &Controller) -> Self {
        Self {
            running: controller.supervisor().state() == SupervisorState::Run,
            run_id: controller.run_id(),
            state: controller.task_state(),
            period: controller.period(),
        }
    }
}

/// A chunk for RUN number `run_id`; `seq` increases with every chunk.
#[derive(Debug, Clone, Copy, Default)]
pub struct ChunkMsg {
    pub seq: u64,
    pub run_id: u64,
    /// [`PlannerInput::period`] of the input it was planned from.
    pub planned_period: u64,
    pub chunk: ActionChunk,
}

/// The servo side of the chunk hand-off: takes each chunk once, and only
/// for the RUN it was planned for (a chunk planned in an earlier RUN, or
/// one already taken, is passed over).
#[derive(Debug, Default)]
pub struct ChunkInbox {
    last_seq: u64,
}

impl ChunkInbox {
    /// Offers `msg` to the controller if it is new and for its current RUN;
    /// the controller's verdict then, `None` if it was not offered.
    pub fn take(
        &mut self,
        msg: &ChunkMsg,
        controller: &mut Controller,
    ) -> Option<Result<(), ChunkRefused>> {
        if msg.seq == self.last_seq {
            return None;
        }
        self.last_seq = msg.seq;
        let age = controller.period().saturating_sub(msg.planned_period);
        (msg.run_id == controller.run_id()).then(|| controller.set_chunk(&msg.chunk, age))
    }
}

/// What the threads share, besides the queues. Created once at start-up
/// and leaked (it lives as long as the process), so every thread can hold
/// `'static` references without locks.
pub struct Shared {
    /// The servo loop's status (percentiles are filled in by the reader from
    /// the histograms below, off the real-time path). Written by the servo
    /// thread ([`ServoChannels::status`]).
    pub status: SeqReader<'static, StatusSnapshot>,
    /// Wake-up latency and cycle time, recorded by the servo thread every
    /// cycle, read by the control thread: no copy, no lock.
    pub wakeup: SharedHistogram,
    pub cycle: SharedHistogram,
    /// The cycle time of the cycles in which ruckig computed a new
    /// trajectory in the cycle (a subset of `cycle`): a cycle's tail is
    /// mostly these (docs/performance.md, "Which cycles are the tail").
    /// A cycle that used a trajectory staged after the previous cycle is
    /// in `cycle_staged` instead.
    pub cycle_recalculating: SharedHistogram,
    /// The cycle time of the cycles that used a trajectory computed ahead,
    /// after the previous cycle's publish (`loop.stage_trajectories`).
    pub cycle_staged: SharedHistogram,
    /// The servo thread's work after a cycle's compute time ends (its
    /// command published, its requests applied): the status hand-off and
    /// the staging of the next cycle's trajectory. Not on the receive →
    /// publish path, but part of every period's work all the same.
    pub after_publish: SharedHistogram,
    /// A cycle and its after-publish work together: all the servo thread
    /// does in one period.
    pub period_work: SharedHistogram,
    pub exit: AtomicBool,
    /// Set once the first cycle with an accepted state has run.
    pub first_good_cycle: AtomicBool,
    /// Events dropped because the ring was full.
    pub events_dropped: AtomicU64,
    /// CLOCK_MONOTONIC of the cycle that received the newest *fresh* state
    /// (a new sequence number that passed validation; a repeated sample
    /// does not count), the supervisor's own notion of fresh.
    pub last_state_ns: AtomicU64,
    /// Servo → planner: the newest task state and whether RUN is on.
    /// Written by the servo thread ([`ServoChannels::planner_input`]).
    pub planner_input: SeqReader<'static, PlannerInput>,
    /// Planner → servo: the newest action chunk. Written by whichever
    /// thread steps the planner ([`Handoff::chunk`]): the planner thread,
    /// or the servo thread itself in lockstep.
    pub chunk: SeqReader<'static, ChunkMsg>,
    /// Time per planner step (all network evaluations, or one MPPI replan).
    pub planner_latency: SharedHistogram,
    /// The stepping thread's CPU time in the same steps: latency minus
    /// this is time the planner spent preempted or waiting for a CPU.
    pub planner_cpu: SharedHistogram,
    pub planner_mode: AtomicU32,
    pub planner_switches: AtomicU64,
    pub planner_handoffs: AtomicU64,
    pub planner_fallbacks: AtomicU64,
    pub planner_errors: AtomicU64,
    /// The servo thread's allocation counters and page-fault baseline.
    pub servo_memory: ServoMemory,
    /// Timing-statistics resets asked for (`ndapctl stats --reset`): each
    /// histogram's writer starts it over when this moves past the resets
    /// it has done (a histogram has one writer).
    pub stats_reset_requests: AtomicU64,
}

/// What the servo thread tells about its own memory, in fixed-size
/// atomics: it stores its allocation counts every cycle (thread-local
/// reads, no system call), and its thread id and page-fault counts once
/// when its loop starts. The control thread reads the page faults since
/// then from /proc, so the servo loop makes no system call for them.
#[derive(Default)]
pub struct ServoMemory {
    /// The servo thread's kernel thread id (0: no loop has started).
    pub tid: AtomicU32,
    /// Minor and major page faults of the thread when its loop started.
    pub minor_faults_at_start: AtomicU64,
    pub major_faults_at_start: AtomicU64,
    /// Allocations since the loop started: system allocator, real-time pool.
    pub system_allocations: AtomicU64,
    pub pool_allocations: AtomicU64,
}

impl ServoMemory {
    /// The fields of a status snapshot this fills: allocations, and page
    /// faults read from `/proc/self/task/TID/stat` (not on the servo
    /// thread: this reads a file).
    pub fn fill_status(&self, s: &mut StatusSnapshot) {
        s.servo_system_allocations = self.system_allocations.load(Ordering::Relaxed);
        s.servo_pool_allocations = self.pool_allocations.load(Ordering::Relaxed);
        let tid = self.tid.load(Ordering::Acquire);
        let now = (tid != 0)
            .then(|| crate::rt_setup::thread_page_faults_of(std::process::id(), tid))
            .flatten();
        (s.servo_minor_faults, s.servo_major_faults) = match now {
            Some((minor, major)) => (
                minor.saturating_sub(self.minor_faults_at_start.load(Ordering::Relaxed)),
                major.saturating_sub(self.major_faults_at_start.load(Ordering::Relaxed)),
            ),
            None => (u64::MAX, u64::MAX),
        };
    }

    /// Servo thread, before its loop: the baseline of every counter.
    pub(crate) fn start(&self) -> (u64, u64) {
        let (minor, major) = crate::rt_setup::thread_page_faults();
        self.minor_faults_at_start.store(minor, Ordering::Relaxed);
        self.major_faults_at_start.store(major, Ordering::Relaxed);
        self.tid
            .store(crate::rt_setup::thread_id(), Ordering::Release);
        (
            ndap_rt::rt_alloc::thread_system_allocations(),
            ndap_rt::rt_alloc::thread_pool_allocations(),
        )
    }

    /// Servo thread, every cycle: the allocations since `base` (from
    /// [`Self::start`]).
    #[inline]
    pub(crate) fn record(&self, base: (u64, u64)) {
        let system = ndap_rt::rt_alloc::thread_system_allocations();
        let pool = ndap_rt::rt_alloc::thread_pool_allocations();
        self.system_allocations
            .store(system.wrapping_sub(base.0), Ordering::Relaxed);
        self.pool_allocations
            .store(pool.wrapping_sub(base.1), Ordering::Relaxed);
    }
}

impl Shared {
    /// The latest status with its latency percentiles (reader side).
    pub fn status_now(&self) -> StatusSnapshot {
        let mut s = self.status.read();
        // The snapshot is at most a cycle old; the histograms are read now,
        // so their counts may run a cycle or two ahead of `cycles`.
        s.wakeup_latency = self.wakeup.snapshot().summary();
        s.cycle_time = self.cycle.snapshot().summary();
        s.after_publish_time = self.after_publish.snapshot().summary();
        s.planner_latency = self.planner_latency.snapshot().summary();
        s.planner_cpu_time = self.planner_cpu.snapshot().summary();
        s.mode = self.planner_mode.load(Ordering::Relaxed);
        s.mode_switches = self.planner_switches.load(Ordering::Relaxed);
        s.handoffs = self.planner_handoffs.load(Ordering::Relaxed);
        s.fallbacks = self.planner_fallbacks.load(Ordering::Relaxed);
        s
    }
}

/// The servo thread's ends: the request queue's consumer, the reply and
/// event queues' producers, and the writers of its two seqlocks.
pub struct ServoChannels {
    pub requests: Consumer<'static, Tagged<Request>>,
    pub replies: Producer<'static, Tagged<Reply>>,
    pub events: Producer<'static, Event>,
    pub status: SeqWriter<'static, StatusSnapshot>,
    pub planner_input: SeqWriter<'static, PlannerInput>,
}

/// The control thread's ends of the three queues.
pub struct ControlChannels {
    pub requests: Producer<'static, Tagged<Request>>,
    pub replies: Consumer<'static, Tagged<Reply>>,
    pub events: Consumer<'static, Event>,
}

/// Every hand-off of one daemon, each end ready to be moved to its thread.
pub struct Handoff {
    pub shared: &'static Shared,
    pub servo: ServoChannels,
    pub control: ControlChannels,
    /// The writer of [`Shared::chunk`], for the thread that steps the
    /// planner.
    pub chunk: SeqWriter<'static, ChunkMsg>,
}

/// A fresh set of hand-offs, leaked: they live as long as the process,
/// which is what lets the threads hold `'static` ends without locks.
pub fn leak_new() -> Handoff {
    let (status_w, status) = SeqLock::leak_split(StatusSnapshot::default());
    let (input_w, planner_input) = SeqLock::leak_split(PlannerInput::default());
    let (chunk_w, chunk) = SeqLock::leak_split(ChunkMsg::default());
    let shared: &'static Shared = Box::leak(Box::new(Shared {
        status,
        wakeup: SharedHistogram::new(),
        cycle: SharedHistogram::new(),
        cycle_recalculating: SharedHistogram::new(),
        cycle_staged: SharedHistogram::new(),
        after_publish: SharedHistogram::new(),
        period_work: SharedHistogram::new(),
        exit: AtomicBool::new(false),
        first_good_cycle: AtomicBool::new(false),
        events_dropped: AtomicU64::new(0),
        last_state_ns: AtomicU64::new(0),
        planner_input,
        chunk,
        planner_latency: SharedHistogram::new(),
        planner_cpu: SharedHistogram::new(),
        planner_mode: AtomicU32::new(0),
        planner_switches: AtomicU64::new(0),
        planner_handoffs: AtomicU64::new(0),
        planner_fallbacks: AtomicU64::new(0),
        planner_errors: AtomicU64::new(0),
        servo_memory: ServoMemory::default(),
        stats_reset_requests: AtomicU64::new(0),
    }));
    let req: &'static mut Queue<Tagged<Request>, QUEUE> = Box::leak(Box::new(Queue::new()));
    let rep: &'static mut Queue<Tagged<Reply>, QUEUE> = Box::leak(Box::new(Queue::new()));
    let ev: &'static mut Queue<Event, EVENT_QUEUE> = Box::leak(Box::new(Queue::new()));
    let (req_p, req_c) = req.split();
    let (rep_p, rep_c) = rep.split();
    let (ev_p, ev_c) = ev.split();
    Handoff {
        shared,
        servo: ServoChannels {
            requests: req_c,
            replies: rep_p,
            events: ev_p,
            status: status_w,
            planner_input: input_w,
        },
        control: ControlChannels {
            requests: req_p,
            replies: rep_c,
            events: ev_c,
        },
        chunk: chunk_w,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn readers_never_see_a_torn_value() {
        let mut lock = SeqLock::new([0u64; 16]);
        let (mut writer, reader) = lock.split();
        std::thread::scope(|s| {
            s.spawn(move || {
                for i in 0..200_000u64 {
                    writer.write(&[i; 16]);
                }
            });
            for _ in 0..200_000 {
                let v = reader.read();
                assert!(v.iter().all(|&x| x == v[0]), "torn read: {v:?}");
            }
        });
        assert_eq!(reader.read(), [199_999; 16]);
    }
}
