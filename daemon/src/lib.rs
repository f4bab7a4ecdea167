//! ndap-daemon: the ndapd daemon and the ndapctl control CLI (the offline
//! tools, the lockstep rig and the benchmarks are crate `ndap-tools`).
//!
//! - [`controller`]: the servo cycle's logic, free of I/O.
//! - [`servo`]: the real-time thread around it (ports, clock, statistics).
//! - [`control`]: the non-real-time thread (ndapctl service, logging, systemd).
//! - [`handoff`]: every type that crosses a thread, and the lock-free
//!   hand-offs (seqlocks with one writer each, SPSC queues) that carry them.
//! - [`planner_task`]: the planner period ([`planner_task::PlannerDriver`]),
//!   on its own thread or inline in lockstep.
//! - [`planning`]: the configured planner loaded at start-up, as `ndap eval`
//!   loads it too.
//! - [`client`]: the control service's client (ndapctl, the `ndap` tool).
//! - [`rt_setup`]: mlockall, SCHED_FIFO, affinity, prefaulting.
//! - [`notify`]: the systemd notification protocol (READY, WATCHDOG).
//! - [`daemon`]: start-up and shutdown of the whole daemon.
//! - [`status_text`]: how ndapctl prints a status.
//! - [`recording`]: flight-recorder dumps and their bit-for-bit replay.
//! - [`driver_check`]: `ndapctl check-driver`, a robot driver's state stream
//!   judged as ndapd would take it.

pub mod client;
pub mod control;
pub mod controller;
pub mod daemon;
pub mod driver_check;
pub mod handoff;
pub mod notify;
pub mod planner_task;
pub mod planning;
pub mod recording;
pub mod rt_setup;
pub mod servo;
pub mod status_text;
