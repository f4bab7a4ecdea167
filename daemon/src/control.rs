//! The non-real-time thread: serves ndapctl's control service, turns the
//! servo thread's events into `tracing` output, talks to systemd, and
//! handles SIGTERM and SIGHUP.

use crate::controller::Event;
use crate::handoff::{ControlChannels, Shared, Tagged};
use crate::notify::Notifier;
use crate::recording::Dumper;
use iceoryx2::port::server::Server;
use ndap_config::Config;
use ndap_rt::ipc::{self, Ipc};
use ndap_rt::supervisor::{Request, SupervisorState};
use ndap_rt::wire::{
    CONTROL_ABI_VERSION, ControlRequest, ControlResponse, StatusSnapshot, control_op,
    control_result, monotonic_ns,
};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

pub struct ControlThread {
    server: Server<Ipc, ControlRequest, (), ControlResponse, ()>,
    _node: iceoryx2::prelude::Node<Ipc>,
    channels: ControlChannels,
    notifier: Notifier,
    config_path: Option<PathBuf>,
    next_id: u64,
    /// The task this daemon's planner runs (`ndapctl start TASK` must name it).
    task: String,
    /// The flight recorder's dumper (None: `recorder.seconds = 0`), and
    /// the thread that dumps it on FAULT (None: `dump_on_fault = false`).
    dumper: Option<Arc<Dumper>>,
    fault_dumps: Option<FaultDumpThread>,
    /// The supervisor state and the arm's fault code seen last, to catch
    /// the entry into FAULT and the arm stopping by itself.
    last_state: u32,
    last_robot_fault: u32,
}

impl ControlThread {
    pub fn open(
        instance: &str,
        task: &str,
        channels: ControlChannels,
        config_path: Option<PathBuf>,
    ) -> anyhow::Result<Self> {
        let node = ipc::node("ndapd-control")?;
        let server = ipc::control_service(&node, instance)?
            .server_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("cannot serve ndap/{instance}/control: {e:?}"))?;
        Ok(Self {
            server,
            _node: node,
            channels,
            notifier: Notifier::from_env(),
            config_path,
            next_id: 1,
            task: task.to_string(),
            dumper: None,
            fault_dumps: None,
            last_state: 0,
            last_robot_fault: 0,
        })
    }

    /// Serves `ndapctl dump` from `dumper`, and dumps on every entry into
    /// FAULT if `dump_on_fault`.
    pub fn with_recorder(mut self, dumper: Dumper, dump_on_fault: bool) -> Self {
        let dumper = Arc::new(dumper);
        self.fault_dumps = if dump_on_fault {
            match FaultDumpThread::start(dumper.clone()) {
                Ok(t) => Some(t),
                Err(e) => {
                    tracing::error!(
                        "cannot start the FAULT-dump thread ({e}): FAULTs will not be dumped; `ndapctl dump` still works"
                    );
                    None
                }
            }
        } else {
            None
        };
        self.dumper = Some(dumper);
        self
    }

    /// Dumps the flight recorder once per entry into FAULT, within a
    /// millisecond or so of it (so the window ends just after the fault),
    /// on the FAULT-dump thread: writing and syncing megabytes must not
    /// hold up ndapctl's requests or the watchdog.
    ///
    /// The same when the arm stops by itself (a reflex, or a communication
    /// stop after missed commands) and the daemon does not fault for it: a
    /// communication stop in RUN leaves the supervisor in RUN, and the
    /// cycles before it (wake-up latencies, commands published) are what
    /// says whether the daemon or the link fell behind.
    fn watch_for_fault(&mut self, shared: &Shared) {
        let status = shared.status.read();
        let (state, robot_fault) = (status.supervisor_state, status.robot_fault_code);
        let fault = SupervisorState::Fault.code();
        let entered = state == fault && self.last_state != fault;
        // Not in FAULT: a faulted daemon publishes nothing, so the arm's
        // communication stop that follows is expected (and the FAULT's
        // own dump already holds those cycles).
        let arm_stopped = robot_fault != 0 && self.last_robot_fault == 0 && state != fault;
        self.last_state = state;
        self.last_robot_fault = robot_fault;
        if let Some(t) = &self.fault_dumps {
            if entered {
                t.request(ndap_rt::recorder::reason::FAULT);
            } else if arm_stopped {
                t.request(ndap_rt::recorder::reason::ROBOT_STOP);
            }
        }
    }

    fn dump_reply(&self) -> (u32, String) {
        let Some(d) = &self.dumper else {
            return (
                control_result::REFUSED,
                "dump: the flight recorder is off (recorder.seconds = 0)".into(),
            );
        };
        match d.dump(ndap_rt::recorder::reason::MANUAL) {
            Ok(s) => {
                tracing::info!("flight recorder dumped to {}", s.describe());
                // The reply's message holds 127 bytes: drop the directory,
                // then the window summary, rather than cut the path.
                let fits = |t: &String| t.len() < 128;
                let path = s.path.display().to_string();
                let name = s.path.file_name().map_or(String::new(), |n| {
                    format!("{} in recorder.dump_dir", n.to_string_lossy())
                });
                let message = [s.describe(), s.describe_as(&name), path, name]
                    .into_iter()
                    .find(fits)
                    .unwrap_or_else(|| "written to recorder.dump_dir".into());
                (control_result::OK, message)
            }
            Err(e) => (control_result::REFUSED, format!("dump failed: {e}")),
        }
    }

    /// Runs until the servo thread has finished (`servo_done` returns true).
    pub fn run(&mut self, shared: &Shared, servo_done: impl Fn() -> bool) {
        let mut ready_sent = false;
        let mut last_watchdog = Instant::now();
        let watchdog = self.notifier.watchdog_interval();
        let mut terminating = false;
        let mut watchdog_cycles = u64::MAX;
        while !servo_done() {
            if ndap_rt::signals::terminate_requested() && !terminating {
                terminating = true;
                tracing::info!("termination requested: braking to a stop, then exiting");
                let _ = self.notifier.notify("STOPPING=1");
                shared.exit.store(true, Ordering::SeqCst);
            }
            if ndap_rt::signals::take_reload_request() {
                self.reload();
            }
            if !ready_sent && shared.first_good_cycle.load(Ordering::Relaxed) {
                ready_sent = true;
                tracing::info!("first good cycle: ready");
                let _ = self.notifier.notify("READY=1");
            }
            if let Some(interval) = watchdog
                && last_watchdog.elapsed() >= interval
            {
                // Only while the servo loop makes progress: a stalled loop
                // must let systemd's watchdog fire and restart us.
                let cycles = shared.status.read().cycles;
                if cycles != watchdog_cycles {
                    let _ = self.notifier.notify("WATCHDOG=1");
                    watchdog_cycles = cycles;
                }
                last_watchdog = Instant::now();
            }
            self.drain_events(shared);
            self.watch_for_fault(shared);
            self.serve(shared);
            std::thread::sleep(Duration::from_millis(1));
        }
        self.drain_events(shared);
    }

    fn reload(&self) {
        let Some(path) = &self.config_path else {
            tracing::warn!("SIGHUP: no --config file to re-read (running on the shipped default)");
            return;
        };
        match Config::load(path) {
            Ok(_) => tracing::info!(
                "SIGHUP: {} is valid; changes take effect on the next restart (live reload of loop and robot settings is not supported)",
                path.display()
            ),
            Err(e) => tracing::error!("SIGHUP: rejected, keeping the running config: {e}"),
        }
    }

    fn drain_events(&mut self, shared: &Shared) {
        while let Some(e) = self.channels.events.dequeue() {
            match e {
                Event::Transition {
                    transition: t,
                    cycle,
                } => {
                    if t.changed() {
                        tracing::info!(
                            cycle,
                            "supervisor {} -> {} ({})",
                            t.from.name(),
                            t.to.name(),
                            t.cause.name()
                        )
                    } else {
                        tracing::info!(cycle, "supervisor {}: {}", t.to.name(), t.cause.name())
                    }
                }
                Event::ChunkExhausted { cycle } => {
                    tracing::warn!(
                        cycle,
                        "the planner's chunk ran out: holding its last target"
                    )
                }
                Event::Refused { refusal, cycle } => tracing::info!(
                    cycle,
                    "request refused ({}, reason {}): {refusal}",
                    refusal.name(),
                    refusal.code()
                ),
                Event::StateRejected { error, cycle } => {
                    tracing::warn!(cycle, "state rejected: {error}")
                }
                Event::IkFailed { report, cycle } => tracing::warn!(
                    cycle,
                    "IK did not converge: position error {:.1} mm",
                    report.pos_err_m * 1e3
                ),
                Event::SmoothingFailed { error, cycle } => {
                    tracing::error!(cycle, "smoothing failed, braking: {error}")
                }
                Event::StateSourceChanged { cycle } => {
                    tracing::info!(
                        cycle,
                        "a new state publisher appeared (robot or simulator restarted)"
                    )
                }
            }
        }
        let dropped = shared.events_dropped.swap(0, Ordering::Relaxed);
        if dropped > 0 {
            tracing::warn!("{dropped} events dropped (event ring full)");
        }
    }

    fn serve(&mut self, shared: &Shared) {
        while let Ok(Some(active)) = self.server.receive() {
            let req = *active.payload();
            let response = self.answer(&req, shared);
            let _ = active.send_copy(response);
        }
    }

    fn answer(&mut self, req: &ControlRequest, shared: &Shared) -> ControlResponse {
        let status = current_status(shared);
        let reply = |result, message: &str| ControlResponse::new(req.seq, result, message, status);
        if req.abi_version != CONTROL_ABI_VERSION {
            return reply(
                control_result::UNSUPPORTED,
                &format!(
                    "abi_version {}: this ndapd speaks control version {CONTROL_ABI_VERSION}",
                    req.abi_version
                ),
            );
        }
        let request = match req.op {
            control_op::STATUS | control_op::STATS => return reply(control_result::OK, ""),
            control_op::RESET_STATS => return reset_stats(req, shared),
            control_op::GOTO => Request::Goto([req.x, req.y]),
            control_op::HOLD => Request::Hold,
            control_op::START => Request::Start,
            control_op::STOP => Request::Stop,
            control_op::RESET => Request::Reset,
            control_op::DUMP => {
                let (result, message) = self.dump_reply();
                return reply(result, &message);
            }
            _ => return reply(control_result::UNSUPPORTED, "unknown op"),
        };
        if let Request::Goto([x, y]) = request
            && !((0.0..=0.512).contains(&x) && (0.0..=0.512).contains(&y))
        {
            return reply(
                control_result::INVALID_ARGUMENT,
                "goto target must be inside the table, 0..=512 mm in x and y",
            );
        }
        if request == Request::Start && req.text.as_str() != self.task {
            return reply(
                control_result::INVALID_ARGUMENT,
                &format!(
                    "start {:?}: this daemon runs task {:?}",
                    req.text.as_str(),
                    self.task
                ),
            );
        }
        let id = self.next_id;
        self.next_id += 1;
        if self
            .channels
            .requests
            .enqueue(Tagged { id, value: request })
            .is_err()
        {
            return reply(control_result::REFUSED, "request queue full; retry");
        }
        // The servo loop answers within a cycle or two.
        let deadline = Instant::now() + Duration::from_millis(500);
        while Instant::now() < deadline {
            while let Some(r) = self.channels.replies.dequeue() {
                if r.id == id {
                    let status = current_status(shared);
                    return match r.value {
                        Ok(()) => ControlResponse::new(req.seq, control_result::OK, "ok", status),
                        Err(refusal) => ControlResponse {
                            refusal: refusal.code(),
                            ..ControlResponse::new(
                                req.seq,
                                control_result::REFUSED,
                                refusal.reason(),
                                status,
                            )
                        },
                    };
                }
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        reply(
            control_result::REFUSED,
            "the servo loop did not answer within 500 ms",
        )
    }
}

/// The latest snapshot, with the state age brought up to now and the
/// servo thread's page faults read.
pub fn current_status(shared: &Shared) -> StatusSnapshot {
    let mut s = shared.status_now();
    let last = shared.last_state_ns.load(Ordering::Relaxed);
    s.state_age_ns = if last == 0 {
        u64::MAX
    } else {
        monotonic_ns().saturating_sub(last)
    };
    shared.servo_memory.fill_status(&mut s);
    s
}

/// `RESET_STATS`: asks every histogram's writer to start over and waits
/// for the servo thread's (the planner thread starts its own at its next
/// period). Answers with the status of the window that ended.
fn reset_stats(req: &ControlRequest, shared: &Shared) -> ControlResponse {
    let ended = current_status(shared);
    let wanted = shared.stats_reset_requests.fetch_add(1, Ordering::Relaxed) + 1;
    let deadline = Instant::now() + Duration::from_millis(500);
    while Instant::now() < deadline {
        if shared.status.read().stats_resets >= wanted {
            tracing::info!("timing statistics reset (ndapctl stats --reset)");
            return ControlResponse::new(
                req.seq,
                control_result::OK,
                "timing statistics reset",
                ended,
            );
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    ControlResponse::new(
        req.seq,
        control_result::REFUSED,
        "the servo loop did not reset its statistics within 500 ms",
        ended,
    )
}

/// Name of a supervisor state code (for ndapctl).
pub fn state_name(code: u32) -> &'static str {
    SupervisorState::from_code(code).map_or("UNKNOWN", |s| s.name())
}

/// The thread that writes FAULT dumps, started with the daemon and woken
/// by a flag. Not a thread per dump: under `mlockall(MCL_FUTURE)` a new
/// thread's whole 2 MiB stack is faulted in and locked, and glibc keeps an
/// exited thread's stack for reuse, so each daemon's first FAULT stepped
/// its RSS up by 2048 KiB for good (measured: a 30-minute soak and
/// /proc/PID/status around a frozen simulator). Started at start-up, that
/// stack is part of the start-up memory.
struct FaultDumpThread {
    /// The reason of the dump asked for (None: none pending).
    wake: Arc<(std::sync::Mutex<Option<u32>>, std::sync::Condvar)>,
}

impl FaultDumpThread {
    fn start(dumper: Arc<Dumper>) -> std::io::Result<Self> {
        let wake = Arc::new((std::sync::Mutex::new(None), std::sync::Condvar::new()));
        let flag = wake.clone();
        std::thread::Builder::new()
            .name("ndapd-dump".into())
            .spawn(move || {
                let (pending, cv) = &*flag;
                loop {
                    let mut p = pending
                        .lock()
                        .unwrap_or_else(std::sync::PoisonError::into_inner);
                    while p.is_none() {
                        p = cv
                            .wait(p)
                            .unwrap_or_else(std::sync::PoisonError::into_inner);
                    }
                    // Events that came while a dump was written are in it or
                    // in the next one: one dump per wake-up.
                    let why = p.take().unwrap_or(ndap_rt::recorder::reason::FAULT);
                    drop(p);
                    let what = match why {
                        ndap_rt::recorder::reason::ROBOT_STOP => "the arm stopped by itself",
                        _ => "FAULT",
                    };
                    match dumper.dump(why) {
                        Ok(s) => {
                            tracing::warn!("{what}: flight recorder dumped to {}", s.describe())
                        }
                        Err(e) => tracing::error!("{what}: the flight-recorder dump failed: {e}"),
                    }
                }
            })?;
        Ok(Self { wake })
    }

    /// Asks for a dump (never blocks on the dump itself). A FAULT's reason
    /// wins over a pending robot stop's.
    fn request(&self, why: u32) {
        let (pending, cv) = &*self.wake;
        let mut p = pending
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if *p != Some(ndap_rt::recorder::reason::FAULT) {
            *p = Some(why);
        }
        drop(p);
        cv.notify_one();
    }
}
