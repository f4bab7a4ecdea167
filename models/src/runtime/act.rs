//! A `[T][C]` activation buffer with zero rows above and below.
//!
//! Time-major layout (channels contiguous) lets a stride-s convolution with
//! kernel k read its input as a matrix whose row t starts at time `s·t` and
//! runs `k·C` floats, i.e. `k` consecutive time rows: no im2col copy (see
//! `conv1d`). The zero rows are that convolution's padding.

/// Capacity is fixed at construction; [`Act::set_shape`] picks the live
/// `T×C` view and re-zeroes its padding rows (a buffer is reused for
/// different shapes, so stale values may sit where the pads go).
#[derive(Debug, Clone)]
pub struct Act {
    data: Vec<f32>,
    pad: usize,
    t: usize,
    c: usize,
}

impl Act {
    /// Room for any shape with `(t + 2·pad)·c ≤ capacity`.
    pub fn new(pad: usize, capacity: usize) -> Self {
        Self {
            data: vec![0.0; capacity],
            pad,
            t: 0,
            c: 0,
        }
    }

    /// Floats needed for a `t×c` view with `pad` rows each side.
    pub fn size_for(pad: usize, t: usize, c: usize) -> usize {
        (t + 2 * pad) * c
    }

    /// Selects the live shape and zeroes its padding rows.
    ///
    /// # Panics
    /// If the shape does not fit the capacity.
    pub fn set_shape(&mut self, t: usize, c: usize) {
        let total = Self::size_for(self.pad, t, c);
        assert!(
            total <= self.data.len(),
            "Act: {t}x{c} exceeds capacity {}",
            self.data.len()
        );
        self.t = t;
        self.c = c;
        self.data[..self.pad * c].fill(0.0);
        self.data[(self.pad + t) * c..total].fill(0.0);
    }

    pub fn t(&self) -> usize {
        self.t
    }

    pub fn c(&self) -> usize {
        self.c
    }

    pub fn pad(&self) -> usize {
        self.pad
    }

    /// The live rows, without padding.
    pub fn interior(&self) -> &[f32] {
        &self.data[self.pad * self.c..(self.pad + self.t) * self.c]
    }

    pub fn interior_mut(&mut self) -> &mut [f32] {
        let c = self.c;
        &mut self.data[self.pad * c..(self.pad + self.t) * c]
    }

    /// The live rows with their padding (what a convolution reads).
    pub fn padded(&self) -> &[f32] {
        &self.data[..Self::size_for(self.pad, self.t, self.c)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reshaping_rezeroes_the_padding() {
        let mut a = Act::new(2, 64);
        a.set_shape(4, 4);
        a.interior_mut().fill(1.0);
        a.set_shape(3, 2); // pads now overlap old interior values
        let p = a.padded();
        assert_eq!(p.len(), 14);
        assert!(p[..4].iter().all(|&v| v == 0.0) && p[10..].iter().all(|&v| v == 0.0));
    }
}
