//! The standard real-time memory recipe (glibc), for every process with a
//! real-time thread: ndapd and ndap-sim. The malloc settings and a touched
//! heap reserve ([`configure_malloc`]), all pages locked ([`lock_all`]) and
//! the loop's stack prefaulted ([`prefault_stack`]).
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

/// Locks every page mapped now and every page mapped later in RAM
/// (`mlockall(MCL_CURRENT | MCL_FUTURE)`): the binary's code and data, the
/// heap reserve, the stacks and the shared-memory segments are resident
/// from here on, so a code path run for the first time in the middle of a
/// soak (rapier meeting a contact it has not met) neither takes a page
/// fault nor grows the RSS. Call it after the process has mapped what it
/// will use (the ports opened). Returns why it was refused, if it was.
pub fn lock_all() -> Option<String> {
    // SAFETY: plain syscall.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
        return Some(format!(
            "mlockall failed ({}); raise LimitMEMLOCK (systemd) or `ulimit -l`",
            std::io::Error::last_os_error()
        ));
    }
    None
}

/// Touches `bytes` of the calling thread's stack so its pages are mapped
/// (and, after [`lock_all`], locked) before its loop starts.
#[inline(never)]
pub fn prefault_stack(bytes: usize) {
    const CHUNK: usize = 16 * 1024;
    fn touch(remaining: usize) {
        let mut buf = [0u8; CHUNK];
        // SAFETY: a valid, exclusive pointer into `buf`; the volatile write
        // keeps the touch from being optimised away.
        unsafe { core::ptr::write_volatile(buf.as_mut_ptr(), 1) };
        std::hint::black_box(&mut buf);
        if remaining > CHUNK {
            touch(remaining - CHUNK);
        }
    }
    touch(bytes);
}

/// Mappings of this process now (lines of `/proc/self/maps`): a count that
/// does not change over a stretch of work proves it mapped and unmapped
/// nothing. Not for the real-time path (it reads a file).
pub fn mapping_count() -> std::io::Result<usize> {
    Ok(std::fs::read_to_string("/proc/self/maps")?.lines().count())
}

/// Resident set size of a process, KiB (`VmRSS` in /proc/<pid>/status;
/// None once it is gone).
pub fn rss_kib(pid: u32) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    text.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}
