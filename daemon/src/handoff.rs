//! Lock-free hand-offs between the servo thread and the non-real-time thread.
//!
//! - [`SeqLock`]: the servo thread publishes a `Copy` snapshot (status,
//!   statistics); readers retry if they raced a write. The writer never
//!   waits.
//! - Requests and replies travel in bounded SPSC queues (`heapless::spsc`),
//!   one per direction; events travel in a third. A full queue drops and
//!   counts rather than blocks.

use core::cell::UnsafeCell;
use std::sync::atomic::{AtomicU64, Ordering, fence};

/// Single-writer sequence lock for a `Copy` value.
pub struct SeqLock<T: Copy> {
    seq: AtomicU64,
    value: UnsafeCell<T>,
}

// SAFETY: one writer (the servo thread) by contract; readers copy the value
// out and discard torn reads by checking the sequence.
unsafe impl<T: Copy + Send> Sync for SeqLock<T> {}

impl<T: Copy> SeqLock<T> {
    pub fn new(value: T) -> Self {
        Self {
            seq: AtomicU64::new(0),
            value: UnsafeCell::new(value),
        }
    }

    /// Writer side. Must only be called from one thread.
    pub fn write(&self, value: &T) {
        let s = self.seq.load(Ordering::Relaxed);
        self.seq.store(s + 1, Ordering::Relaxed);
        fence(Ordering::Release);
        // SAFETY: single writer; readers detect the odd sequence and retry.
        unsafe { core::ptr::write_volatile(self.value.get(), *value) };
        self.seq.store(s + 2, Ordering::Release);
    }

    /// Reader side: a consistent copy.
    pub fn read(&self) -> T {
        loop {
            let before = self.seq.load(Ordering::Acquire);
            if before % 2 == 1 {
                std::hint::spin_loop();
                continue;
            }
            // SAFETY: may race the writer; the copy is discarded if it did.
            let v = unsafe { core::ptr::read_volatile(self.value.get()) };
            fence(Ordering::Acquire);
            if self.seq.load(Ordering::Relaxed) == before {
                return v;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn readers_never_see_a_torn_value() {
        let lock = Arc::new(SeqLock::new([0u64; 16]));
        let writer = {
            let lock = lock.clone();
            std::thread::spawn(move || {
                for i in 0..200_000u64 {
                    lock.write(&[i; 16]);
                }
            })
        };
        for _ in 0..200_000 {
            let v = lock.read();
            assert!(v.iter().all(|&x| x == v[0]), "torn read: {v:?}");
        }
        writer.join().unwrap();
        assert_eq!(lock.read(), [199_999; 16]);
    }
}
