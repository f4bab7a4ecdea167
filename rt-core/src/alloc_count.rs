//! Allocation counting for tests and benchmarks.
//!
//! The real-time rules say the servo loop and the planner never allocate after
//! start-up. Timing is noisy on shared machines, but allocation counts are
//! deterministic, so tests prove the rule by installing [`CountingAllocator`]
//! as the `#[global_allocator]` and comparing [`thread_allocations`] before and
//! after a block of steady-state cycles.
//!
//! The counting is [`crate::rt_alloc`]'s: its allocator already counts every
//! allocation per thread, and on a thread that has not entered the real-time
//! pool it is exactly the system allocator plus that counter. One allocator,
//! so a test and the daemon count the same way.

use crate::rt_alloc;

/// The system allocator with per-thread counters (see [`crate::rt_alloc`]).
pub use crate::rt_alloc::RtPoolAllocator as CountingAllocator;

/// Allocations made by the calling thread since it started (from the system
/// allocator or, on a real-time thread, from the pool).
pub fn thread_allocations() -> u64 {
    rt_alloc::thread_system_allocations() + rt_alloc::thread_pool_allocations()
}
