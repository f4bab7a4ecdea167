use iceoryx2::prelude::ZeroCopySend;

/// A fixed-capacity, NUL-padded UTF-8 string for messages (task names, error
/// text). Longer input is cut at a character boundary rather than refused,
/// because it only ever carries human-readable text.
#[derive(Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct FixedText<const N: usize> {
    bytes: [u8; N],
}

impl<const N: usize> FixedText<N> {
    pub const EMPTY: Self = Self { bytes: [0; N] };

    pub fn new(s: &str) -> Self {
        let mut t = Self::EMPTY;
        t.set(s);
        t
    }

    pub fn set(&mut self, s: &str) {
        let mut end = s.len().min(N);
        while !s.is_char_boundary(end) {
            end -= 1;
        }
        self.bytes = [0; N];
        self.bytes[..end].copy_from_slice(&s.as_bytes()[..end]);
    }

    /// The text up to the first NUL; invalid UTF-8 (from a foreign client)
    /// yields the valid prefix.
    pub fn as_str(&self) -> &str {
        let len = self.bytes.iter().position(|&b| b == 0).unwrap_or(N);
        match core::str::from_utf8(&self.bytes[..len]) {
            Ok(s) => s,
            Err(e) => core::str::from_utf8(&self.bytes[..e.valid_up_to()]).unwrap_or(""),
        }
    }
}

impl<const N: usize> Default for FixedText<N> {
    fn default() -> Self {
        Self::EMPTY
    }
}

impl<const N: usize> core::fmt::Debug for FixedText<N> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_truncation() {
        assert_eq!(FixedText::<8>::new("push-t").as_str(), "push-t");
        assert_eq!(FixedText::<4>::new("abcdef").as_str(), "abcd");
        // 'é' is two bytes; cutting inside it must not produce invalid UTF-8.
        assert_eq!(FixedText::<2>::new("aé").as_str(), "a");
    }
}
