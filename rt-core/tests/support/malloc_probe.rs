//! Counts calls to malloc/calloc/realloc, including the ones C++ makes.
//!
//! `CountingAllocator` only sees Rust allocations, but ruckig is C++: its
//! `operator new` calls malloc directly. To prove that the shim does not
//! allocate, a binary that includes this module interposes malloc, calloc and realloc (the
//! executable's definitions take precedence over libc's for every shared
//! library, libstdc++ included) and forwards them to glibc's `__libc_*`
//! entry points, which share the same heap, so `free` and the aligned
//! variants can stay glibc's. The counter is a `const` thread-local without a
//! destructor, so touching it never allocates or recurses.
//! `tests/smoothing.rs::malloc_probe_works` checks that the probe really sees C++ allocations.
//!
//! Shared by `tests/smoothing.rs` and `benches/ruckig_shim.rs` (each
//! includes it with `#[path]`); it must never live in the library.

use std::cell::Cell;
use std::ffi::c_void;

thread_local! {
    static CALLS: Cell<u64> = const { Cell::new(0) };
}

unsafe extern "C" {
    fn __libc_malloc(size: usize) -> *mut c_void;
    fn __libc_calloc(n: usize, size: usize) -> *mut c_void;
    fn __libc_realloc(ptr: *mut c_void, size: usize) -> *mut c_void;
}

#[inline]
fn record() {
    let _ = CALLS.try_with(|c| c.set(c.get() + 1));
}

#[unsafe(no_mangle)]
unsafe extern "C" fn malloc(size: usize) -> *mut c_void {
    record();
    unsafe { __libc_malloc(size) }
}

#[unsafe(no_mangle)]
unsafe extern "C" fn calloc(n: usize, size: usize) -> *mut c_void {
    record();
    unsafe { __libc_calloc(n, size) }
}

#[unsafe(no_mangle)]
unsafe extern "C" fn realloc(ptr: *mut c_void, size: usize) -> *mut c_void {
    record();
    unsafe { __libc_realloc(ptr, size) }
}

/// malloc-family calls made by the calling thread (Rust and C/C++).
pub fn thread_calls() -> u64 {
    CALLS.with(|c| c.get())
}
