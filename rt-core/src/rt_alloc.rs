//! A global allocator for processes with a real-time thread.
//!
//! Some libraries allocate on their hot path: iceoryx2 0.10 allocates one
//! reference-counted cell (`ChunkMutSharedState`) per loaned sample, and
//! frees it when the sample is sent. Those blocks are small and live for
//! microseconds. A thread that calls [`enter_rt_pool`] gets such allocations
//! from a preallocated pool of fixed-size blocks instead of `malloc`: O(1),
//! lock-free (an atomic bitmap), no system call, no page fault (the pool is
//! static, so `mlockall` locks it and start-up prefaults it). Anything larger
//! than a block, or on other threads, goes to the system allocator.
//!
//! The allocator also counts, per thread, allocations that reached the
//! system allocator and those served by the pool, so tests can assert the
//! real-time rule precisely: zero system allocations per steady-state cycle,
//! and a bounded, constant number of pool blocks in use.

use core::cell::{Cell, UnsafeCell};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};

/// Bytes per pool block.
pub const BLOCK_SIZE: usize = 256;
/// Blocks in the pool.
pub const BLOCKS: usize = 512;
const WORDS: usize = BLOCKS / 64;

#[repr(C, align(64))]
struct Pool(UnsafeCell<[[u8; BLOCK_SIZE]; BLOCKS]>);
// SAFETY: blocks are handed out exclusively through the atomic bitmap.
unsafe impl Sync for Pool {}

static POOL: Pool = Pool(UnsafeCell::new([[0; BLOCK_SIZE]; BLOCKS]));
/// Bit set = block in use.
static USED: [AtomicU64; WORDS] = [const { AtomicU64::new(0) }; WORDS];
static IN_USE: AtomicUsize = AtomicUsize::new(0);
static HIGH_WATER: AtomicUsize = AtomicUsize::new(0);
static POOL_EXHAUSTED: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static USE_POOL: Cell<bool> = const { Cell::new(false) };
    static SYSTEM_ALLOCS: Cell<u64> = const { Cell::new(0) };
    static POOL_ALLOCS: Cell<u64> = const { Cell::new(0) };
}

/// Serve this thread's small allocations from the pool from now on.
pub fn enter_rt_pool() {
    USE_POOL.with(|c| c.set(true));
}

/// Back to the system allocator for this thread.
pub fn leave_rt_pool() {
    USE_POOL.with(|c| c.set(false));
}

/// Allocations by the calling thread that reached the system allocator.
pub fn thread_system_allocations() -> u64 {
    SYSTEM_ALLOCS.with(|c| c.get())
}

/// Allocations by the calling thread served from the pool.
pub fn thread_pool_allocations() -> u64 {
    POOL_ALLOCS.with(|c| c.get())
}

/// Pool blocks in use right now, the most ever in use, and how many
/// allocations fell back to the system because the pool was full.
pub fn pool_usage() -> (usize, usize, u64) {
    (
        IN_USE.load(Ordering::Relaxed),
        HIGH_WATER.load(Ordering::Relaxed),
        POOL_EXHAUSTED.load(Ordering::Relaxed),
    )
}

fn pool_range() -> (usize, usize) {
    let start = POOL.0.get() as usize;
    (start, start + BLOCK_SIZE * BLOCKS)
}

fn take_block() -> Option<*mut u8> {
    for (w, word) in USED.iter().enumerate() {
        let mut bits = word.load(Ordering::Relaxed);
        while bits != u64::MAX {
            let free = (!bits).trailing_zeros() as usize;
            match word.compare_exchange_weak(
                bits,
                bits | (1 << free),
                Ordering::Acquire,
                Ordering::Relaxed,
            ) {
                Ok(_) => {
                    let n = IN_USE.fetch_add(1, Ordering::Relaxed) + 1;
                    HIGH_WATER.fetch_max(n, Ordering::Relaxed);
                    let index = w * 64 + free;
                    return Some(unsafe { (POOL.0.get() as *mut u8).add(index * BLOCK_SIZE) });
                }
                Err(now) => bits = now,
            }
        }
    }
    None
}

fn give_back(ptr: *mut u8) {
    let index = (ptr as usize - pool_range().0) / BLOCK_SIZE;
    USED[index / 64].fetch_and(!(1 << (index % 64)), Ordering::Release);
    IN_USE.fetch_sub(1, Ordering::Relaxed);
}

fn bump(counter: &'static std::thread::LocalKey<Cell<u64>>) {
    let _ = counter.try_with(|c| c.set(c.get() + 1));
}

/// The allocator: install with `#[global_allocator]`.
pub struct RtPoolAllocator;

// SAFETY: pool blocks are exclusively owned between take_block and
// give_back; everything else is forwarded to `System`.
unsafe impl GlobalAlloc for RtPoolAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let pooled = USE_POOL.try_with(|c| c.get()).unwrap_or(false);
        if pooled && layout.size() <= BLOCK_SIZE && layout.align() <= 64 {
            if let Some(p) = take_block() {
                bump(&POOL_ALLOCS);
                return p;
            }
            POOL_EXHAUSTED.fetch_add(1, Ordering::Relaxed);
        }
        bump(&SYSTEM_ALLOCS);
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        let (start, end) = pool_range();
        if (start..end).contains(&(ptr as usize)) {
            give_back(ptr);
        } else {
            unsafe { System.dealloc(ptr, layout) }
        }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let (start, end) = pool_range();
        if (start..end).contains(&(ptr as usize)) {
            // Move out of the pool block (or into another one).
            let new_layout = unsafe { Layout::from_size_align_unchecked(new_size, layout.align()) };
            let new = unsafe { self.alloc(new_layout) };
            if !new.is_null() {
                unsafe { core::ptr::copy_nonoverlapping(ptr, new, layout.size().min(new_size)) };
                give_back(ptr);
            }
            new
        } else {
            bump(&SYSTEM_ALLOCS);
            unsafe { System.realloc(ptr, layout, new_size) }
        }
    }
}
