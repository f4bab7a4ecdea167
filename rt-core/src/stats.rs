//! Fixed-bucket latency histograms: percentiles without allocation.
//!
//! Buckets are log-linear (HdrHistogram-style): each power of two is split
//! into 16 linear sub-buckets, so any recorded value is placed within about
//! 6 % of its true value, from 1 ns up to 2^40 ns (~18 min), in 41 × 16
//! fixed slots. Recording is a handful of integer operations.

use crate::wire::LatencySummary;
use std::sync::atomic::{AtomicU64, Ordering};

const SUB_BITS: u32 = 4;
const SUB: usize = 1 << SUB_BITS;
const OCTAVES: usize = 41;
const BUCKETS: usize = OCTAVES * SUB;

#[derive(Clone, Copy)]
pub struct Histogram {
    counts: [u64; BUCKETS],
    total: u64,
    max: u64,
    min: u64,
    sum: u128,
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

impl core::fmt::Debug for Histogram {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "Histogram({:?})", self.summary())
    }
}

fn bucket_of(v: u64) -> usize {
    if v < SUB as u64 {
        return v as usize;
    }
    let msb = 63 - v.leading_zeros(); // >= SUB_BITS
    let octave = (msb - SUB_BITS + 1) as usize;
    let sub = ((v >> (msb - SUB_BITS)) as usize) & (SUB - 1);
    (octave * SUB + sub).min(BUCKETS - 1)
}

/// Largest value that falls in bucket `b`.
fn bucket_upper(b: usize) -> u64 {
    let octave = b / SUB;
    let sub = (b % SUB) as u64;
    if octave == 0 {
        return sub;
    }
    let shift = octave as u32 - 1;
    (((SUB as u64) + sub + 1) << shift) - 1
}

impl Histogram {
    pub const fn new() -> Self {
        Self {
            counts: [0; BUCKETS],
            total: 0,
            max: 0,
            min: u64::MAX,
            sum: 0,
        }
    }

    #[inline]
    pub fn record(&mut self, v: u64) {
        self.counts[bucket_of(v)] += 1;
        self.total += 1;
        self.max = self.max.max(v);
        self.min = self.min.min(v);
        self.sum += u128::from(v);
    }

    /// Records `n` samples of value `v` (e.g. from another tool's histogram).
    pub fn record_n(&mut self, v: u64, n: u64) {
        if n == 0 {
            return;
        }
        self.counts[bucket_of(v)] += n;
        self.total += n;
        self.max = self.max.max(v);
        self.min = self.min.min(v);
        self.sum += u128::from(v) * u128::from(n);
    }

    pub fn reset(&mut self) {
        *self = Self::new();
    }

    pub fn count(&self) -> u64 {
        self.total
    }

    pub fn max(&self) -> u64 {
        self.max
    }

    pub fn min(&self) -> Option<u64> {
        (self.total > 0).then_some(self.min)
    }

    pub fn mean(&self) -> f64 {
        if self.total == 0 {
            0.0
        } else {
            self.sum as f64 / self.total as f64
        }
    }

    /// The value below which a fraction `q` (0..=1) of samples fall, reported
    /// as the upper edge of its bucket (never under-reports), capped at the
    /// exact maximum.
    pub fn quantile(&self, q: f64) -> u64 {
        if self.total == 0 {
            return 0;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.total as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (b, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return bucket_upper(b).min(self.max);
            }
        }
        self.max
    }

    pub fn merge(&mut self, other: &Histogram) {
        for (a, b) in self.counts.iter_mut().zip(other.counts.iter()) {
            *a += b;
        }
        self.total += other.total;
        self.max = self.max.max(other.max);
        self.min = self.min.min(other.min);
        self.sum += other.sum;
    }

    /// Non-empty buckets as (largest value in the bucket, count), in
    /// increasing order: for exporting a distribution (plots, JSON).
    pub fn buckets(&self) -> impl Iterator<Item = (u64, u64)> + '_ {
        self.counts
            .iter()
            .enumerate()
            .filter(|(_, c)| **c > 0)
            .map(|(b, c)| (bucket_upper(b), *c))
    }

    pub fn summary(&self) -> LatencySummary {
        LatencySummary {
            count: self.total,
            p50_ns: self.quantile(0.5),
            p99_ns: self.quantile(0.99),
            p999_ns: self.quantile(0.999),
            max_ns: self.max,
        }
    }
}

/// A histogram one thread records into and others read, without locks or
/// copies: each bucket is an atomic counter. The writer's cost is the same
/// as [`Histogram::record`] (relaxed loads and stores, no read-modify-write
/// instructions, since there is one writer); a reader scans the buckets
/// whenever it likes. A read racing a write may miss that one sample, which
/// is harmless for statistics.
pub struct SharedHistogram {
    counts: [AtomicU64; BUCKETS],
    total: AtomicU64,
    max: AtomicU64,
    min: AtomicU64,
    sum: AtomicU64,
}

impl Default for SharedHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl SharedHistogram {
    pub const fn new() -> Self {
        Self {
            counts: [const { AtomicU64::new(0) }; BUCKETS],
            total: AtomicU64::new(0),
            max: AtomicU64::new(0),
            min: AtomicU64::new(u64::MAX),
            sum: AtomicU64::new(0),
        }
    }

    /// Writer side; one thread only.
    #[inline]
    pub fn record(&self, v: u64) {
        let bump = |a: &AtomicU64, by: u64| {
            a.store(
                a.load(Ordering::Relaxed).wrapping_add(by),
                Ordering::Relaxed,
            )
        };
        bump(&self.counts[bucket_of(v)], 1);
        bump(&self.sum, v);
        if v > self.max.load(Ordering::Relaxed) {
            self.max.store(v, Ordering::Relaxed);
        }
        if v < self.min.load(Ordering::Relaxed) {
            self.min.store(v, Ordering::Relaxed);
        }
        // Last, with release: a reader that sees the count sees the bucket.
        self.total
            .store(self.total.load(Ordering::Relaxed) + 1, Ordering::Release);
    }

    /// Starts over (writer side only, like [`Self::record`]): e.g. a
    /// benchmark discarding its warm-up.
    pub fn reset(&self) {
        for c in &self.counts {
            c.store(0, Ordering::Relaxed);
        }
        self.sum.store(0, Ordering::Relaxed);
        self.max.store(0, Ordering::Relaxed);
        self.min.store(u64::MAX, Ordering::Relaxed);
        self.total.store(0, Ordering::Release);
    }

    /// Reader side: a copy to compute percentiles from.
    pub fn snapshot(&self) -> Histogram {
        let mut h = Histogram::new();
        h.total = self.total.load(Ordering::Acquire);
        let mut counted = 0;
        for (dst, src) in h.counts.iter_mut().zip(self.counts.iter()) {
            *dst = src.load(Ordering::Relaxed);
            counted += *dst;
        }
        // Buckets may run a sample ahead of `total`; keep them consistent.
        h.total = h.total.max(counted);
        h.max = self.max.load(Ordering::Relaxed);
        h.min = self.min.load(Ordering::Relaxed);
        h.sum = u128::from(self.sum.load(Ordering::Relaxed));
        h
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_bound_values_within_resolution() {
        for v in [
            0u64,
            1,
            15,
            16,
            17,
            31,
            32,
            1000,
            27_000,
            1_600_000,
            123_456_789,
        ] {
            let b = bucket_of(v);
            assert!(bucket_upper(b) >= v, "v={v}");
            if v >= 16 {
                assert!(
                    (bucket_upper(b) - v) as f64 <= v as f64 / 16.0 + 1.0,
                    "v={v}"
                );
            }
            if b > 0 {
                assert!(bucket_upper(b - 1) < v, "v={v}");
            }
        }
    }

    #[test]
    fn percentiles_of_a_uniform_ramp() {
        let mut h = Histogram::new();
        for v in 1..=10_000u64 {
            h.record(v);
        }
        let s = h.summary();
        assert_eq!(s.count, 10_000);
        assert_eq!(s.max_ns, 10_000);
        let within = |got: u64, want: f64| (got as f64 - want).abs() <= want / 16.0 + 1.0;
        assert!(within(s.p50_ns, 5000.0), "{s:?}");
        assert!(within(s.p99_ns, 9900.0), "{s:?}");
        assert!(within(s.p999_ns, 9990.0), "{s:?}");
        assert_eq!(h.min(), Some(1));
        assert!((h.mean() - 5000.5).abs() < 1e-9);
    }

    #[test]
    fn shared_histogram_matches_the_plain_one() {
        let shared = SharedHistogram::new();
        let mut plain = Histogram::new();
        for v in (0..5000u64).map(|i| i * i % 100_003) {
            shared.record(v);
            plain.record(v);
        }
        assert_eq!(shared.snapshot().summary(), plain.summary());
        assert_eq!(shared.snapshot().min(), plain.min());
    }

    #[test]
    fn empty_and_merge() {
        let mut a = Histogram::new();
        assert_eq!(a.quantile(0.5), 0);
        let mut b = Histogram::new();
        b.record(100);
        a.merge(&b);
        assert_eq!(a.count(), 1);
        assert_eq!(a.quantile(0.99), 100);
    }
}
