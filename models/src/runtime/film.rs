//! FiLM: per-channel `out = scale · x + bias` on a `[T][C]` buffer.
//!
//! The U-Net fuses this into the GroupNorm → Mish pass (see
//! `group_norm`); the row function is shared so both agree.

/// One time step (a row of `C` channels).
#[inline(always)]
pub fn film_row(x: &mut [f32], scale: &[f32], bias: &[f32]) {
    for ((v, &s), &b) in x.iter_mut().zip(scale).zip(bias) {
        *v = s * *v + b;
    }
}

/// Every row of a `[T][C]` buffer (`C = scale.len()`).
pub fn film(x: &mut [f32], scale: &[f32], bias: &[f32]) {
    assert_eq!(scale.len(), bias.len());
    for row in x.chunks_exact_mut(scale.len()) {
        film_row(row, scale, bias);
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn scales_and_shifts_each_channel() {
        let mut x = vec![1.0, 2.0, 3.0, 4.0];
        super::film(&mut x, &[2.0, -1.0], &[0.5, 1.0]);
        assert_eq!(x, vec![2.5, -1.0, 6.5, -3.0]);
    }
}
