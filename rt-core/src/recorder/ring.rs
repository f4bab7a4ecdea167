//! The flight recorder's real-time side: a [`Ring`] with one writer that
//! never waits, the [`FlightRecorder`] of one controller (a ring of
//! records and a smaller one of checkpoints) and its unique
//! [`RecordWriter`]. Nothing here does I/O; only the readers allocate.

use super::{Checkpoint, CycleRecord};
use core::cell::UnsafeCell;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering, fence};

struct Slot<T> {
    /// `2·i + 1` while record `i` is being written, `2·i + 2` once it is.
    seq: AtomicU64,
    value: UnsafeCell<T>,
}

/// Single-writer ring of the last `capacity` values, all slots allocated
/// and written (so touched) at construction.
pub struct Ring<T: Copy> {
    slots: Box<[Slot<T>]>,
    /// Values written so far (the next value's index).
    written: AtomicU64,
}

// SAFETY: one writer by contract ([`RecordWriter`] enforces it for the
// flight recorder); readers copy a slot out and discard it unless its
// sequence word was the expected, even one before and after the copy.
unsafe impl<T: Copy + Send> Sync for Ring<T> {}

/// What a reader got: the contiguous newest window it could copy intact.
#[derive(Debug, Clone, PartialEq)]
pub struct Window<T> {
    pub values: Vec<T>,
    /// Index (in write order) of `values[0]`.
    pub first_index: u64,
    /// Values of the window the writer overwrote (or was writing) while
    /// they were copied: dropped from the front.
    pub dropped: u64,
}

impl<T: Copy> Ring<T> {
    /// A ring of `capacity` (at least 1) slots, each initialised to `fill`.
    pub fn new(capacity: usize, fill: T) -> Self {
        let slots: Vec<Slot<T>> = (0..capacity.max(1))
            .map(|_| Slot {
                seq: AtomicU64::new(0),
                value: UnsafeCell::new(fill),
            })
            .collect();
        Self {
            slots: slots.into_boxed_slice(),
            written: AtomicU64::new(0),
        }
    }

    pub fn capacity(&self) -> usize {
        self.slots.len()
    }

    /// Values written so far.
    pub fn written(&self) -> u64 {
        self.written.load(Ordering::Acquire)
    }

    /// Writer side: no allocation, no lock, no wait. Only one thread may
    /// ever call it.
    pub fn push(&self, value: &T) {
        let i = self.written.load(Ordering::Relaxed);
        let slot = &self.slots[(i % self.slots.len() as u64) as usize];
        slot.seq.store(2 * i + 1, Ordering::Relaxed);
        fence(Ordering::Release);
        // SAFETY: single writer; a reader that races this write sees the
        // odd (or a later) sequence word and drops its copy.
        unsafe { core::ptr::write_volatile(slot.value.get(), *value) };
        slot.seq.store(2 * i + 2, Ordering::Release);
        self.written.store(i + 1, Ordering::Release);
    }

    /// Reader side: copies the newest window (up to `capacity` values).
    /// Slots the writer laps while they are copied fail their sequence
    /// check; since the writer only overwrites the oldest, they are at the
    /// front, and everything up to the last failed one is dropped so the
    /// window stays contiguous.
    pub fn snapshot(&self) -> Window<T> {
        let mut values = Vec::with_capacity(self.slots.len());
        let (first_index, dropped) = self.snapshot_into(&mut values);
        Window {
            values,
            first_index,
            dropped,
        }
    }

    /// [`Self::snapshot`] into `values` (cleared first), returning
    /// `(first_index, dropped)`. With `values` sized to the capacity once,
    /// repeated dumps reuse its memory instead of growing the process's.
    pub fn snapshot_into(&self, values: &mut Vec<T>) -> (u64, u64) {
        values.clear();
        let end = self.written();
        let start = end.saturating_sub(self.slots.len() as u64);
        let mut first_index = start;
        for i in start..end {
            match self.read_slot(i) {
                Some(v) => values.push(v),
                None => {
                    values.clear();
                    first_index = i + 1;
                }
            }
        }
        (first_index, first_index - start)
    }

    /// Value `i` if its slot still holds it, intact.
    fn read_slot(&self, i: u64) -> Option<T> {
        let slot = &self.slots[(i % self.slots.len() as u64) as usize];
        let expected = 2 * i + 2;
        if slot.seq.load(Ordering::Acquire) != expected {
            return None;
        }
        // SAFETY: may race the writer; the copy is discarded if it did.
        let v = unsafe { core::ptr::read_volatile(slot.value.get()) };
        fence(Ordering::Acquire);
        (slot.seq.load(Ordering::Relaxed) == expected).then_some(v)
    }
}

/// A checkpoint's window of the ring: one every `capacity / 10` cycles, so
/// that any full window holds at least nine of them.
pub const CHECKPOINTS_PER_RING: usize = 10;

/// The flight recorder of one controller: a [`Ring`] of [`CycleRecord`]s
/// and a smaller one of [`Checkpoint`]s, with at most one writer.
pub struct FlightRecorder {
    ring: Ring<CycleRecord>,
    checkpoints: Ring<Checkpoint>,
    checkpoint_every: u64,
    writer_taken: AtomicBool,
}

impl FlightRecorder {
    /// Allocates and touches `capacity` records and the checkpoints that
    /// cover them (call at start-up).
    pub fn new(capacity: usize) -> Arc<Self> {
        let capacity = capacity.max(1);
        let every = (capacity / CHECKPOINTS_PER_RING).max(1);
        Arc::new(Self {
            ring: Ring::new(capacity, CycleRecord::zeroed()),
            // The window's checkpoints, plus one the writer may be filling
            // and one at the window's very end.
            checkpoints: Ring::new(capacity.div_ceil(every) + 2, Checkpoint::zeroed()),
            checkpoint_every: every as u64,
            writer_taken: AtomicBool::new(false),
        })
    }

    /// The one writer; `None` if it was already taken.
    pub fn writer(self: &Arc<Self>) -> Option<RecordWriter> {
        (!self.writer_taken.swap(true, Ordering::AcqRel)).then(|| RecordWriter {
            recorder: self.clone(),
        })
    }

    pub fn capacity(&self) -> usize {
        self.ring.capacity()
    }

    /// Checkpoint slots.
    pub fn checkpoint_capacity(&self) -> usize {
        self.checkpoints.capacity()
    }

    /// Cycles between two checkpoints.
    pub fn checkpoint_every(&self) -> u64 {
        self.checkpoint_every
    }

    pub fn written(&self) -> u64 {
        self.ring.written()
    }

    /// The newest window (allocates: not for the real-time path).
    pub fn snapshot(&self) -> Window<CycleRecord> {
        self.ring.snapshot()
    }

    /// The newest window into a reused buffer: see [`Ring::snapshot_into`].
    pub fn snapshot_into(&self, values: &mut Vec<CycleRecord>) -> (u64, u64) {
        self.ring.snapshot_into(values)
    }

    /// The newest checkpoints into a reused buffer. Take them *after* the
    /// records: a checkpoint the writer adds in between lies past the
    /// records' window and is left out by [`checkpoints_in_window`].
    pub fn checkpoints_into(&self, values: &mut Vec<Checkpoint>) {
        self.checkpoints.snapshot_into(values);
    }
}

/// Keeps the checkpoints a replay of `records` can start from: those of
/// a cycle inside the window (a checkpoint of cycle `c` needs record `c`).
pub fn checkpoints_in_window(checkpoints: &mut Vec<Checkpoint>, records: &[CycleRecord]) {
    let (Some(first), Some(last)) = (records.first(), records.last()) else {
        checkpoints.clear();
        return;
    };
    checkpoints.retain(|c| (first.cycle..=last.cycle).contains(&c.cycle));
}

/// The unique write handle of a [`FlightRecorder`].
pub struct RecordWriter {
    recorder: Arc<FlightRecorder>,
}

impl RecordWriter {
    /// Real-time safe: one slot copy and three atomic stores.
    #[inline]
    pub fn write(&self, record: &CycleRecord) {
        self.recorder.ring.push(record);
    }

    /// A checkpoint is due before cycle `next_cycle` (never before cycle 0:
    /// replay builds that state from the config).
    #[inline]
    pub fn checkpoint_due(&self, next_cycle: u64) -> bool {
        next_cycle > 0 && next_cycle.is_multiple_of(self.recorder.checkpoint_every)
    }

    /// Real-time safe, like [`Self::write`] (a 4 KiB slot copy).
    #[inline]
    pub fn write_checkpoint(&self, checkpoint: &Checkpoint) {
        self.recorder.checkpoints.push(checkpoint);
    }
}

#[cfg(test)]
mod tests {
    use super::super::testing::{checkpoint, record};
    use super::*;

    #[test]
    fn the_ring_keeps_the_newest_window_across_wraparound() {
        let ring = Ring::new(5, 0u64);
        assert_eq!(ring.snapshot().values, Vec::<u64>::new());
        for i in 0..3 {
            ring.push(&i);
        }
        let w = ring.snapshot();
        assert_eq!((w.values, w.first_index, w.dropped), (vec![0, 1, 2], 0, 0));
        for i in 3..13 {
            ring.push(&i);
        }
        let w = ring.snapshot();
        assert_eq!(w.values, vec![8, 9, 10, 11, 12]);
        assert_eq!(w.first_index, 8);
        assert_eq!(ring.written(), 13);
    }

    #[test]
    fn a_lapped_or_half_written_slot_is_detected_and_dropped() {
        let ring = Ring::new(4, 0u64);
        for i in 0..6 {
            ring.push(&i);
        }
        // As if the writer were in the middle of writing value 6 into the
        // slot of value 2 (the oldest): odd sequence word.
        let slot = &ring.slots[2];
        slot.seq.store(2 * 6 + 1, Ordering::Relaxed);
        let w = ring.snapshot();
        assert_eq!((w.values, w.first_index, w.dropped), (vec![3, 4, 5], 3, 1));
        // A slot holding a later value than the window expects (lapped).
        slot.seq.store(2 * 6 + 2, Ordering::Relaxed);
        let w = ring.snapshot();
        assert_eq!(w.values, vec![3, 4, 5]);
    }

    #[test]
    fn concurrent_readers_never_see_a_torn_or_out_of_order_record() {
        let ring = Arc::new(Ring::new(64, [0u64; 32]));
        let writer = {
            let ring = ring.clone();
            std::thread::spawn(move || {
                for i in 0..300_000u64 {
                    ring.push(&[i; 32]);
                }
            })
        };
        let mut windows = 0;
        let mut dropped = 0;
        while ring.written() < 300_000 {
            let w = ring.snapshot();
            for (k, v) in w.values.iter().enumerate() {
                assert!(v.iter().all(|&x| x == v[0]), "torn record {v:?}");
                assert_eq!(v[0], w.first_index + k as u64, "window not contiguous");
            }
            windows += 1;
            dropped += w.dropped;
        }
        writer.join().unwrap();
        assert!(windows > 0);
        println!("{windows} windows read while writing, {dropped} lapped records dropped");
    }

    #[test]
    fn only_one_writer() {
        let rec = FlightRecorder::new(8);
        let w = rec.writer().expect("first writer");
        assert!(rec.writer().is_none());
        w.write(&record(0));
        assert_eq!(rec.written(), 1);
    }

    #[test]
    fn the_recorder_keeps_the_checkpoints_that_cover_its_window() {
        let rec = FlightRecorder::new(100);
        assert_eq!(rec.checkpoint_every(), 10);
        let w = rec.writer().unwrap();
        for cycle in 0..1000u64 {
            w.write(&record(cycle));
            if w.checkpoint_due(cycle + 1) {
                w.write_checkpoint(&checkpoint(cycle + 1, 8));
            }
        }
        let window = rec.snapshot();
        let mut cps = Vec::new();
        rec.checkpoints_into(&mut cps);
        checkpoints_in_window(&mut cps, &window.values);
        let cycles: Vec<u64> = cps.iter().map(|c| c.cycle).collect();
        assert_eq!(window.values[0].cycle, 900);
        assert_eq!(cycles, (90..=99).map(|k| k * 10).collect::<Vec<_>>());
    }
}
