//! The real-time pool allocator: small allocations on a thread that entered
//! the pool come from the pool, are returned to it, and never reach the
//! system allocator; everything else is unaffected.

use ndap_rt::rt_alloc::{self, BLOCK_SIZE, RtPoolAllocator};

#[global_allocator]
static ALLOC: RtPoolAllocator = RtPoolAllocator;

/// Runs `f` outside the pool (its own allocations must not disturb counts).
fn leave_and(f: impl FnOnce()) {
    rt_alloc::leave_rt_pool();
    f();
    rt_alloc::enter_rt_pool();
}

#[test]
fn small_allocations_on_a_pool_thread_come_from_the_pool() {
    // One test function: the pool's in-use count is process-wide.
    std::thread::spawn(|| {
        let (in_use_before, _, _) = rt_alloc::pool_usage();
        rt_alloc::enter_rt_pool();
        let sys = rt_alloc::thread_system_allocations();
        let pool = rt_alloc::thread_pool_allocations();

        // A short-lived small allocation per "cycle", like iceoryx2's Rc.
        for i in 0..10_000u64 {
            let b = std::hint::black_box(Box::new([i; 8]));
            assert_eq!(b[7], i);
        }
        assert_eq!(rt_alloc::thread_system_allocations(), sys);
        assert_eq!(rt_alloc::thread_pool_allocations(), pool + 10_000);
        assert_eq!(rt_alloc::pool_usage().0, in_use_before, "blocks leaked");

        // Larger than a block: the system allocator, counted as such.
        let big = std::hint::black_box(vec![0u8; BLOCK_SIZE + 1]);
        assert_eq!(rt_alloc::thread_system_allocations(), sys + 1);
        drop(big);

        // Growing a pooled value (realloc) keeps its contents, whether it
        // stays in a block (up to 256 bytes) or moves out of the pool.
        let mut v: Vec<u8> = Vec::with_capacity(16);
        v.extend(0..=255u8);
        v.extend(std::iter::repeat_n(7u8, 100));
        let expected: Vec<u8> = (0..=255u8).chain(std::iter::repeat_n(7u8, 100)).collect();
        leave_and(|| assert_eq!(v, expected));
        drop(v);

        rt_alloc::leave_rt_pool();
        let sys = rt_alloc::thread_system_allocations();
        drop(std::hint::black_box(Box::new(1u64)));
        assert_eq!(
            rt_alloc::thread_system_allocations(),
            sys + 1,
            "left the pool"
        );
        assert_eq!(rt_alloc::pool_usage().0, in_use_before);
        assert_eq!(rt_alloc::pool_usage().2, 0, "the pool never ran out");
    })
    .join()
    .unwrap();
}

#[test]
fn other_threads_use_the_system_allocator() {
    std::thread::spawn(|| {
        let pool = rt_alloc::thread_pool_allocations();
        let sys = rt_alloc::thread_system_allocations();
        drop(std::hint::black_box(Box::new(5u32)));
        assert_eq!(rt_alloc::thread_pool_allocations(), pool);
        assert_eq!(rt_alloc::thread_system_allocations(), sys + 1);
    })
    .join()
    .unwrap();
}
