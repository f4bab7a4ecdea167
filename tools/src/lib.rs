//! ndap-tools: everything ndap runs offline, on the far side of the
//! real-time line from ndapd (crate `ndap-daemon`).
//!
//! - [`lockstep`]: in-process episodes, the simulator core and the servo
//!   cycle's controller stepped together (collection, evaluation, tests).
//! - [`mcap_export`]: flight-recorder dumps and lockstep episodes as MCAP
//!   (`ndap export`, `ndap eval --record-mcap`).
//! - [`bench`]: `ndap bench latency`, the servo loop's timing measured
//!   side by side with cyclictest.
//! - [`child_process`]: the processes the tools start (the simulator, the
//!   daemon, the benchmarks' helpers), found next to `ndap` and never left
//!   behind.
//! - [`oracle`]: the simulator's own physics as MPPI's dynamics (`ndap eval
//!   --dynamics oracle`).
//!
//! The `ndap` binary itself is `src/bin/ndap/main.rs`.

pub mod bench;
pub mod child_process;
pub mod lockstep;
pub mod mcap_export;
pub mod oracle;
