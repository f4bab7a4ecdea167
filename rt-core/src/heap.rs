//! The standard real-time malloc recipe (glibc), for every process with a
//! real-time thread: ndapd and ndap-sim.
//!
//! Every allocation comes from the one `brk` heap (`M_MMAP_MAX = 0`: no
//! `mmap` per large block; `M_ARENA_MAX = 1`: no per-thread arena, each of
//! which is a fresh mapping), freed memory is never given back
//! (`M_TRIM_THRESHOLD = -1`), and a reserve of that heap is grown and
//! touched at start-up. Why:
//!
//! - under `mlockall(MCL_FUTURE)` every new mapping is populated and locked
//!   inside the kernel, and a `munmap` shoots down TLBs; either, done by a
//!   lower-priority thread on a non-preemptible kernel, held a real-time
//!   thread off its CPU for tens of ms in the soaks (docs/reliability.md);
//! - a process whose steady state still allocates (the simulator: most
//!   likely rapier's contact manifolds, which grow when the block meets a
//!   configuration it has not met before; not traced) otherwise grows its heap, and so its RSS, in steps of
//!   glibc's 128 KiB top pad at each new high-water mark. The reserve
//!   serves those from pages already resident: a 30-minute soak measured
//!   ndap-sim's RSS step by 132 KiB at minute 27.7 without it.

/// Applies the recipe and grows and touches `reserve_bytes` of heap. Call
/// it first in `main`, before any model or physics world is built and
/// before any thread exists. Returns what could not be applied (empty when
/// all of it was), for the caller to report as its start-up does.
pub fn configure_malloc(reserve_bytes: usize) -> Vec<String> {
    #[cfg(target_env = "gnu")]
    {
        let mut problems = Vec::new();
        for (name, param, value) in [
            ("M_MMAP_MAX", libc::M_MMAP_MAX, 0),
            ("M_TRIM_THRESHOLD", libc::M_TRIM_THRESHOLD, -1),
            ("M_ARENA_MAX", libc::M_ARENA_MAX, 1),
        ] {
            // SAFETY: mallopt only sets allocator parameters.
            if unsafe { libc::mallopt(param, value) } != 1 {
                problems.push(format!("mallopt({name}, {value}) was refused"));
            }
        }
        // Grow the heap by the reserve and touch every page; with trimming
        // off, freeing it leaves it mapped for later allocations.
        let mut reserve = vec![0u8; reserve_bytes];
        for page in reserve.chunks_mut(4096) {
            // SAFETY: a valid, exclusive pointer into `reserve`.
            unsafe { core::ptr::write_volatile(page.as_mut_ptr(), 1) };
        }
        drop(std::hint::black_box(reserve));
        problems
    }
    #[cfg(not(target_env = "gnu"))]
    {
        let _ = reserve_bytes;
        vec!["not glibc: the malloc recipe (no mmap, no trim, one arena) is not applied".into()]
    }
}

/// Mappings of this process now (lines of `/proc/self/maps`): a count that
/// does not change over a stretch of work proves it mapped and unmapped
/// nothing. Not for the real-time path (it reads a file).
pub fn mapping_count() -> std::io::Result<usize> {
    Ok(std::fs::read_to_string("/proc/self/maps")?.lines().count())
}
