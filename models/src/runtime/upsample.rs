//! Nearest-neighbour ×2 upsampling along time on `[T][C]` buffers
//! (candle's `upsample_nearest1d(2T)`): output row `2t` and `2t+1` = input
//! row `t`.

/// `x` `[T][C]` → `y` `[2T][C]`.
pub fn upsample_nearest2x(x: &[f32], c: usize, y: &mut [f32]) {
    assert_eq!(y.len(), 2 * x.len(), "output must be twice the input");
    for (row, out) in x.chunks_exact(c).zip(y.chunks_exact_mut(2 * c)) {
        out[..c].copy_from_slice(row);
        out[c..].copy_from_slice(row);
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn repeats_each_time_step() {
        let mut y = vec![0.0; 8];
        super::upsample_nearest2x(&[1.0, 2.0, 3.0, 4.0], 2, &mut y);
        assert_eq!(y, vec![1.0, 2.0, 1.0, 2.0, 3.0, 4.0, 3.0, 4.0]);
    }
}
