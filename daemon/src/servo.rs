//! The servo thread: the real-time loop around [`Controller`].
//!
//! After start-up it never allocates from the system allocator, never takes
//! a blocking lock, never logs and does no I/O other than its iceoryx2 ports.
//! It talks to the non-real-time thread only through the lock-free
//! hand-offs in [`crate::handoff`] and fixed-size queues.

use crate::controller::{Controller, Counters, Event};
use crate::handoff::{ChunkInbox, PlannerInput, QUEUE, Reply, ServoChannels, Shared, Tagged};
use crate::planner_task::PlannerEnd;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use ndap_config::{Config, Trigger};
use ndap_rt::clock::PeriodicClock;
use ndap_rt::ipc::{self, Ipc, NewestReader};
use ndap_rt::wire::{FixedText, JointCommand, RobotState, StatusSnapshot, monotonic_ns};
use std::sync::atomic::Ordering;
use std::time::Duration;

/// The servo thread's iceoryx2 ports.
pub struct ServoPorts {
    states: NewestReader<RobotState>,
    command_pub: Publisher<Ipc, JointCommand, ()>,
    state_listener: Listener<Ipc>,
    command_event: Notifier<Ipc>,
    _node: Node<Ipc>,
}

#[derive(Debug, thiserror::Error)]
pub enum PortError {
    #[error(transparent)]
    Open(#[from] ipc::OpenError),
    #[error(
        "another ndapd already commands instance '{0}' (the command service allows one publisher); stop it first, or use --instance"
    )]
    CommandTaken(String),
    #[error("cannot create the {port} port on instance '{instance}': {detail}")]
    Create {
        port: &'static str,
        instance: String,
        detail: String,
    },
}

impl ServoPorts {
    pub fn open(instance: &str) -> Result<Self, PortError> {
        let node = ipc::node("ndapd-servo")?;
        let command = ipc::command_service(&node, instance)?;
        // Take the one publisher slot first: if another daemon holds it, fail
        // before touching anything else.
        let command_pub = command.publisher_builder().create().map_err(|e| match e {
            iceoryx2::port::publisher::PublisherCreateError::ExceedsMaxSupportedPublishers => {
                PortError::CommandTaken(instance.to_string())
            }
            other => PortError::Create {
                port: "command publisher",
                instance: instance.into(),
                detail: format!("{other:?}"),
            },
        })?;
        let err = |port: &'static str, e: &dyn core::fmt::Debug| PortError::Create {
            port,
            instance: instance.into(),
            detail: format!("{e:?}"),
        };
        let state = ipc::state_service(&node, instance)?;
        let state_sub = state
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(|e| err("state subscriber", &e))?;
        let state_listener = ipc::state_event_service(&node, instance)?
            .listener_builder()
            .create()
            .map_err(|e| err("state-event listener", &e))?;
        let command_event = ipc::command_event_service(&node, instance)?
            .notifier_builder()
            .create()
            .map_err(|e| err("command-event notifier", &e))?;
        Ok(Self {
            states: NewestReader::new(state_sub),
            command_pub,
            state_listener,
            command_event,
            _node: node,
        })
    }

    /// The newest state since the last call, and whether its publisher is new.
    pub fn newest_state(&mut self) -> Option<(RobotState, bool)> {
        self.states.take().map(|n| (n.value, n.new_source))
    }

    pub fn wait_for_state(&self, timeout: Duration) {
        let _ = self.state_listener.timed_wait(|_| {}, timeout);
    }

    /// Publishes through a loaned sample (zero-copy). The loan's
    /// reference-counted cell is served by the real-time pool allocator
    /// (see `ndap_rt::rt_alloc`).
    pub fn publish(&self, command: &JointCommand) -> bool {
        let mut c = *command;
        c.stamp_ns = monotonic_ns();
        match self.command_pub.loan_uninit() {
            Ok(sample) => sample.write_payload(c).send().is_ok(),
            Err(_) => false,
        }
    }

    /// Wakes a lockstep simulator waiting for this cycle's command. An event
    /// notification is a system call, so only the lockstep trigger pays it.
    pub fn notify_command(&self) {
        let _ = self.command_event.notify();
    }
}

/// Timing statistics of the loop.
/// The loop's own counters; the latency histograms live in [`Shared`].
pub struct LoopStats {
    pub overruns: u64,
    pub missed_cycles: u64,
    /// Resets of the timing statistics done, and when the last one was
    /// (the start-up until then).
    pub resets: u64,
    window_ns: u64,
    started_ns: u64,
    window_start_ns: u64,
    window_cycles: u64,
    achieved_rate_hz: f64,
}

impl LoopStats {
    pub fn new() -> Self {
        let now = monotonic_ns();
        Self {
            overruns: 0,
            missed_cycles: 0,
            resets: 0,
            window_ns: now,
            started_ns: now,
            window_start_ns: now,
            window_cycles: 0,
            achieved_rate_hz: 0.0,
        }
    }

    /// Starts the timing statistics over at `now` (the servo thread,
    /// which writes them; the caller resets the histograms it writes).
    fn reset(&mut self, resets: u64, now: u64) {
        self.overruns = 0;
        self.missed_cycles = 0;
        self.resets = resets;
        self.window_ns = now;
    }

    fn tick_rate(&mut self, now: u64) {
        self.window_cycles += 1;
        let span = now.saturating_sub(self.window_start_ns);
        if self.achieved_rate_hz == 0.0 && span >= 100_000_000 {
            // Before the first full window, report the partial one.
            self.achieved_rate_hz = self.window_cycles as f64 * 1e9 / span as f64;
        }
        if span >= 1_000_000_000 {
            self.achieved_rate_hz = self.window_cycles as f64 * 1e9 / span as f64;
            self.window_start_ns = now;
            self.window_cycles = 0;
        }
    }
}

impl Default for LoopStats {
    fn default() -> Self {
        Self::new()
    }
}

/// Fills a status snapshot from the controller and the loop statistics.
pub fn snapshot(
    controller: &Controller,
    stats: &LoopStats,
    configured_rate_hz: f64,
    last_state_ns: u64,
    now_ns: u64,
) -> StatusSnapshot {
    let c: &Counters = controller.counters();
    let mut s = StatusSnapshot {
        mode: 0,
        uptime_ns: now_ns.saturating_sub(stats.started_ns),
        cycles: c.cycles,
        achieved_rate_hz: stats.achieved_rate_hz,
        configured_rate_hz,
        planner_latency: Default::default(),
        overruns: stats.overruns,
        missed_cycles: stats.missed_cycles,
        state_age_ns: if last_state_ns == 0 {
            u64::MAX
        } else {
            now_ns.saturating_sub(last_state_ns)
        },
        commands_published: c.commands_published,
        ee_xy: controller.ee_xy(),
        target_xy: controller.target_xy(),
        mode_switches: 0,
        handoffs: 0,
        fallbacks: 0,
        last_fault_reason: FixedText::EMPTY,
        ..StatusSnapshot::default()
    };
    // Latency percentiles are filled in by the reader (`Shared::status_now`).
    // State, fault and rejection fields come from the supervisor.
    controller.supervisor().fill_status(&mut s);
    if let Some(robot) = controller.last_state() {
        s.robot_fault_code = robot.fault_code;
    }
    s.run_blockers = controller.run_blockers();
    (s.episode, s.object_valid) = controller.episode_and_object_valid();
    let stream = controller.stream_counters();
    s.object_invalid_states = stream.object_invalid_states;
    s.episode_changes = stream.episode_changes;
    s.rejected_by_reason = stream.rejected_by_reason;
    s.ruckig_recalculations = controller.smoother_counters().recalculations;
    let staging = controller.staging_counters();
    s.staged_trajectories = staging.staged;
    s.staged_hits = staging.hits;
    s.staged_misses = staging.misses;
    s.stats_resets = stats.resets;
    s.stats_window_ns = now_ns.saturating_sub(stats.window_ns);
    // Filled in by the reader (`ServoMemory::fill_status`).
    s.servo_minor_faults = u64::MAX;
    s.servo_major_faults = u64::MAX;
    s
}

/// The planner hand-off of one servo cycle, before the controller's cycle:
/// with an inline planner (lockstep), step it if its period is due; then
/// offer the planner's newest chunk, if it is new and for this RUN. Its
/// verdict, if one was offered (a refusal only outside RUN or for an
/// invalid chunk; the controller holds its current target then).
pub fn hand_over_chunk(
    controller: &mut Controller,
    shared: &Shared,
    inbox: &mut ChunkInbox,
    inline_planner: Option<&mut PlannerEnd>,
) -> Option<Result<(), crate::controller::ChunkRefused>> {
    if let Some(end) = inline_planner {
        let input = PlannerInput::of(controller);
        if end.clock.due(&input) {
            end.period(&input, shared);
        }
    }
    inbox.take(&shared.chunk.read(), controller)
}

/// Cycles the rest position is still published after an exit-braking stop.
pub const EXIT_HOLD_CYCLES: u32 = 20;

// The loop's parts are owned separately by the thread that runs it (and by
// the benchmarks and tests that drive it), so they come in one by one.
#[allow(clippy::too_many_arguments)]
/// Runs the loop until the controller has braked to a stop after an exit
/// request. `cycle_hook` sees every cycle's timing (benchmarks).
pub fn run(
    config: &Config,
    ports: &mut ServoPorts,
    controller: &mut Controller,
    shared: &Shared,
    channels: &mut ServoChannels,
    stats: &mut LoopStats,
    max_cycles: Option<u64>,
    mut inline_planner: Option<&mut PlannerEnd>,
) {
    let rate = config.servo_loop.rate_hz;
    let mut inbox = ChunkInbox::default();
    let period = Duration::from_nanos(1_000_000_000 / u64::from(rate));
    let mut clock = PeriodicClock::from_rate_hz(rate);
    let mut exit_requested = false;
    let mut exit_hold = 0u32;
    let mut cycles = 0u64;
    // The previous cycle's compute time, for the flight recorder.
    let mut prev_compute = 0u64;
    let alloc_base = shared.servo_memory.start();
    loop {
        // Wake up.
        // Periods since the last cycle: more than 1 only on the clock, when
        // the loop was held up (a state or lockstep trigger runs one cycle
        // per state, whenever it comes).
        let (wake_ns, latency_ns, periods) = match config.servo_loop.trigger {
            Trigger::Clock => {
                let w = clock.wait();
                if w.missed > 0 {
                    stats.overruns += 1;
                    stats.missed_cycles += w.missed;
                }
                (w.now_ns, w.latency_ns, w.periods)
            }
            Trigger::State => {
                // ros2_control's blocking read: wake on the state event, or
                // after one period without one (so staleness is still seen).
                ports.wait_for_state(period);
                (monotonic_ns(), 0, 1)
            }
            Trigger::Lockstep => {
                // One cycle per simulator tick. Cycles without a state only
                // happen when the simulator has gone quiet for 100 ms, so a
                // dead simulator still goes stale, but a slow one does not.
                ports.wait_for_state(Duration::from_millis(100));
                (monotonic_ns(), 0, 1)
            }
        };
        // Read.
        let received = ports.newest_state();
        let mut event = |e: Event| {
            if channels.events.enqueue(e).is_err() {
                shared.events_dropped.fetch_add(1, Ordering::Relaxed);
            }
        };
        let mut latency = latency_ns;
        if let Some((s, changed)) = &received {
            if *changed {
                controller.state_source_changed(&mut event);
            }
            if config.servo_loop.trigger != Trigger::Clock {
                // For a state trigger, the wake-up latency is from the
                // state's publication to this cycle's start.
                latency = wake_ns.saturating_sub(s.stamp_ns);
            }
        }
        if shared.exit.load(Ordering::Relaxed) && !exit_requested {
            exit_requested = true;
            controller.request_exit();
        }
        // The planner's newest chunk, if it is for this RUN (in lockstep the
        // planner steps right here first).
        hand_over_chunk(
            controller,
            shared,
            &mut inbox,
            inline_planner.as_deref_mut(),
        );
        // Update and write.
        controller.note_timing(wake_ns, latency, prev_compute);
        controller.note_periods(periods);
        let before_recalculations = controller.smoother_counters().recalculations;
        let before_staged_hits = controller.staging_counters().hits;
        let command = controller
            .cycle(received.as_ref().map(|(s, _)| s), &mut event)
            .copied();
        // The status's state age is the supervisor's freshness: a new
        // sequence number that passed validation. A repeated sample (a
        // frozen publisher) does not make the state younger, so `ndapctl
        // status` and RESET's stale check judge by the same fact.
        if received.is_some() && controller.supervisor().cycles_since_fresh() == 0 {
            shared.last_state_ns.store(wake_ns, Ordering::Relaxed);
        }
        if let Some(c) = command {
            ports.publish(&c);
            if config.servo_loop.trigger == Trigger::Lockstep {
                ports.notify_command();
            }
            if received.is_some() {
                shared.first_good_cycle.store(true, Ordering::Relaxed);
            }
        }
        // Requests, after the supervisor's step (they take effect next cycle).
        // Their replies wait until this cycle's status snapshot is written:
        // the control thread answers with that snapshot, and a reply that
        // overtook it would report the state from before the request.
        let mut replies: heapless::Vec<Tagged<Reply>, QUEUE> = heapless::Vec::new();
        while !replies.is_full()
            && let Some(r) = channels.requests.dequeue()
        {
            let reply = controller.request(r.value, &mut event);
            let _ = replies.push(Tagged {
                id: r.id,
                value: reply,
            });
        }
        let done_ns = monotonic_ns();
        let compute = done_ns.saturating_sub(wake_ns);
        // ruckig computed a trajectory in this cycle, beyond any it took
        // ready-made from the staging after the previous cycle.
        let recalculations = controller.smoother_counters().recalculations - before_recalculations;
        let staged_hits = controller.staging_counters().hits - before_staged_hits;
        let recalculated = recalculations > staged_hits;
        prev_compute = compute;
        let resets = shared.stats_reset_requests.load(Ordering::Relaxed);
        if resets != stats.resets {
            // This thread writes these histograms (and, in lockstep, the
            // planner's): it starts them over, between two records.
            shared.wakeup.reset();
            shared.cycle.reset();
            shared.cycle_recalculating.reset();
            shared.cycle_staged.reset();
            shared.after_publish.reset();
            shared.period_work.reset();
            if inline_planner.is_some() {
                shared.planner_latency.reset();
                shared.planner_cpu.reset();
            }
            stats.reset(resets, done_ns);
        }
        shared.wakeup.record(latency);
        shared.cycle.record(compute);
        if recalculated {
            shared.cycle_recalculating.record(compute);
        }
        if staged_hits > 0 {
            shared.cycle_staged.record(compute);
        }
        shared.servo_memory.record(alloc_base);
        stats.tick_rate(done_ns);
        cycles += 1;
        // The snapshot (counters only, ~320 bytes; the percentiles are the
        // reader's job) is handed over every cycle, so `ndapctl` is never
        // more than a cycle behind.
        channels.planner_input.write(&PlannerInput::of(controller));
        let last = shared.last_state_ns.load(Ordering::Relaxed);
        channels
            .status
            .write(&snapshot(controller, stats, f64::from(rate), last, done_ns));
        for reply in replies {
            let _ = channels.replies.enqueue(reply);
        }
        // The next cycle's ruckig trajectory, if that cycle's input is
        // known by now and needs a new one: computed here, after the
        // publish, instead of on the next cycle's receive → publish path.
        // Still this thread's work in this period, so it is timed too.
        controller.stage_next_cycle();
        let end_ns = monotonic_ns();
        shared.after_publish.record(end_ns.saturating_sub(done_ns));
        shared.period_work.record(end_ns.saturating_sub(wake_ns));
        // After braking to rest for an exit, keep publishing the rest
        // position for a few more cycles, so the robot (and any logger) has
        // surely received an at-rest command before the publisher goes away.
        if controller.wants_exit() {
            exit_hold += 1;
        }
        if exit_hold > EXIT_HOLD_CYCLES || max_cycles.is_some_and(|m| cycles >= m) {
            break;
        }
    }
}
