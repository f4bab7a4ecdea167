//! A counting global allocator for tests and benchmarks.
//!
//! The real-time rules say the servo loop and the planner never allocate after
//! start-up. Timing is noisy on shared machines, but allocation counts are
//! deterministic, so tests prove the rule by installing [`CountingAllocator`]
//! as the `#[global_allocator]` and comparing [`thread_allocations`] before and
//! after a block of steady-state cycles.
//!
//! Counts are kept per thread (a `const` thread-local `Cell`, which never
//! allocates itself), so a test measures only the thread it cares about and is
//! not disturbed by the test harness or by other threads.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

thread_local! {
    static THREAD_ALLOCS: Cell<u64> = const { Cell::new(0) };
    static THREAD_BYTES: Cell<u64> = const { Cell::new(0) };
}

static TOTAL_ALLOCS: AtomicU64 = AtomicU64::new(0);

/// Wraps [`System`] and counts every `alloc`, `alloc_zeroed` and `realloc`.
pub struct CountingAllocator;

#[inline]
fn record(size: usize) {
    TOTAL_ALLOCS.fetch_add(1, Ordering::Relaxed);
    // `try_with` because the allocator may run while a thread's locals are
    // being torn down.
    let _ = THREAD_ALLOCS.try_with(|c| c.set(c.get() + 1));
    let _ = THREAD_BYTES.try_with(|c| c.set(c.get() + size as u64));
}

// SAFETY: every call is forwarded unchanged to `System`.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        record(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        record(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        record(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// Allocations made by the calling thread since it started.
pub fn thread_allocations() -> u64 {
    THREAD_ALLOCS.with(|c| c.get())
}

/// Bytes requested by the calling thread since it started.
pub fn thread_allocated_bytes() -> u64 {
    THREAD_BYTES.with(|c| c.get())
}

/// Allocations made by all threads of the process.
pub fn total_allocations() -> u64 {
    TOTAL_ALLOCS.load(Ordering::Relaxed)
}

/// Runs `f` and returns its result with the number of allocations the calling
/// thread made while it ran.
pub fn count_allocations<R>(f: impl FnOnce() -> R) -> (R, u64) {
    let before = thread_allocations();
    let r = f();
    (r, thread_allocations() - before)
}
