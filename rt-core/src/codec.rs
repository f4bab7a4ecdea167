//! Little-endian field-by-field encoding, shared by the flight recorder's
//! file format and the controller checkpoints it carries.
//!
//! Every f64 is written as its IEEE-754 bits, so NaN payloads and −0.0
//! survive, which bit-for-bit replay needs. Nothing depends on a type's
//! in-memory layout.
//!
//! Two sinks: a `Vec<u8>` (the dump writer, off the real-time path) and a
//! [`FixedSink`] over a caller-owned buffer, which never allocates and so
//! can encode a checkpoint on the servo thread. Both it and the
//! [`Decoder`] keep a sticky "ran out of room" flag instead of returning a
//! `Result` from every call: the caller checks once, at the end.

/// Where encoded bytes go.
pub trait Sink {
    fn put_bytes(&mut self, bytes: &[u8]);

    fn put_u32(&mut self, v: u32) {
        self.put_bytes(&v.to_le_bytes());
    }
    fn put_u64(&mut self, v: u64) {
        self.put_bytes(&v.to_le_bytes());
    }
    fn put_f64(&mut self, v: f64) {
        self.put_u64(v.to_bits());
    }
    fn put_f64s(&mut self, v: &[f64]) {
        for &x in v {
            self.put_f64(x);
        }
    }
    /// A bool as a u32: 0 or 1.
    fn put_bool(&mut self, v: bool) {
        self.put_u32(u32::from(v));
    }
}

impl Sink for Vec<u8> {
    fn put_bytes(&mut self, bytes: &[u8]) {
        self.extend_from_slice(bytes);
    }
}

/// Encodes into a fixed buffer without allocating. Bytes that do not fit
/// are dropped and [`Self::overflowed`] turns true.
pub struct FixedSink<'a> {
    buf: &'a mut [u8],
    at: usize,
    overflow: bool,
}

impl<'a> FixedSink<'a> {
    pub fn new(buf: &'a mut [u8]) -> Self {
        Self {
            buf,
            at: 0,
            overflow: false,
        }
    }
    /// Bytes written.
    pub fn len(&self) -> usize {
        self.at
    }
    pub fn is_empty(&self) -> bool {
        self.at == 0
    }
    /// Something did not fit: the encoding is incomplete.
    pub fn overflowed(&self) -> bool {
        self.overflow
    }
}

impl Sink for FixedSink<'_> {
    fn put_bytes(&mut self, bytes: &[u8]) {
        match self.buf.get_mut(self.at..self.at + bytes.len()) {
            Some(dst) if !self.overflow => {
                dst.copy_from_slice(bytes);
                self.at += bytes.len();
            }
            _ => self.overflow = true,
        }
    }
}

/// Reads little-endian fields. Reading past the end yields zeros and sets
/// [`Self::overran`], which the caller checks once it is done.
pub struct Decoder<'a> {
    bytes: &'a [u8],
    at: usize,
    overrun: bool,
}

impl<'a> Decoder<'a> {
    pub fn new(bytes: &'a [u8]) -> Self {
        Self {
            bytes,
            at: 0,
            overrun: false,
        }
    }
    /// Starts reading at byte `at`.
    pub fn at(bytes: &'a [u8], at: usize) -> Self {
        Self {
            bytes,
            at,
            overrun: false,
        }
    }
    /// Bytes read so far (the offset of the next field).
    pub fn position(&self) -> usize {
        self.at
    }
    /// Bytes left.
    pub fn remaining(&self) -> usize {
        self.bytes.len().saturating_sub(self.at)
    }
    /// A read went past the end: what was read is incomplete.
    pub fn overran(&self) -> bool {
        self.overrun
    }

    pub fn take(&mut self, n: usize) -> &'a [u8] {
        match self.bytes.get(self.at..self.at + n) {
            Some(s) if !self.overrun => {
                self.at += n;
                s
            }
            _ => {
                self.overrun = true;
                &[]
            }
        }
    }
    pub fn u32(&mut self) -> u32 {
        self.take(4).try_into().map_or(0, u32::from_le_bytes)
    }
    pub fn u64(&mut self) -> u64 {
        self.take(8).try_into().map_or(0, u64::from_le_bytes)
    }
    pub fn f64(&mut self) -> f64 {
        f64::from_bits(self.u64())
    }
    pub fn f64s(&mut self, out: &mut [f64]) {
        for x in out {
            *x = self.f64();
        }
    }
    /// A bool written by [`Sink::put_bool`]; any other value is `None`.
    pub fn bool(&mut self) -> Option<bool> {
        match self.u32() {
            0 => Some(false),
            1 => Some(true),
            _ => None,
        }
    }
}

/// A checkpoint that does not restore: which part, and what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{part}: {problem}")]
pub struct RestoreError {
    pub part: &'static str,
    pub problem: String,
}

impl RestoreError {
    pub fn new(part: &'static str, problem: impl Into<String>) -> Self {
        Self {
            part,
            problem: problem.into(),
        }
    }
}

/// Reads a bool field of `part`, or says which one was not 0 or 1.
pub fn restore_bool(
    d: &mut Decoder<'_>,
    part: &'static str,
    field: &str,
) -> Result<bool, RestoreError> {
    d.bool()
        .ok_or_else(|| RestoreError::new(part, format!("{field} is neither 0 nor 1")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_bits_and_flags_overflow_and_overrun() {
        let mut buf = [0u8; 24];
        let mut s = FixedSink::new(&mut buf);
        s.put_u32(7);
        s.put_f64(-0.0);
        s.put_bool(true);
        assert_eq!(s.len(), 16);
        s.put_u64(9); // 24 bytes: fits exactly
        assert!(!s.overflowed());
        s.put_u32(1);
        assert!(s.overflowed(), "a field that does not fit is reported");
        assert_eq!(s.len(), 24);

        let mut d = Decoder::new(&buf);
        assert_eq!(d.u32(), 7);
        assert_eq!(d.f64().to_bits(), (-0.0f64).to_bits());
        assert_eq!(d.bool(), Some(true));
        assert_eq!(d.u64(), 9);
        assert!(!d.overran());
        assert_eq!(d.remaining(), 0);
        assert_eq!(d.u32(), 0);
        assert!(d.overran(), "reading past the end is reported");
    }

    #[test]
    fn a_bool_that_is_not_0_or_1_is_refused() {
        let mut v = Vec::new();
        v.put_u32(2);
        assert_eq!(Decoder::new(&v).bool(), None);
    }
}
