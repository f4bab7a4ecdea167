//! Mish, `x · tanh(softplus(x))`, written so it cannot overflow in f32.
//!
//! The textbook `ln(1 + eˣ)` overflows to `inf` for x ≳ 88, and
//! `inf · tanh(inf)` is fine but the gradient through it is NaN. The split
//! `softplus(x) = max(x, 0) + ln(1 + e^(−|x|))` only ever exponentiates a
//! non-positive number, so both value and gradient stay finite.

use candle_core::{Result, Tensor};

/// Overflow-safe Mish on any shape.
pub fn mish(x: &Tensor) -> Result<Tensor> {
    let softplus = (x.relu()? + ((x.abs()?.neg()?.exp()? + 1.0)?.log()?))?;
    x * softplus.tanh()?
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn matches_the_definition_and_stays_finite_at_large_inputs() {
        let xs = [-100.0f32, -5.0, -0.5, 0.0, 0.5, 5.0, 100.0, 1000.0];
        let t = Tensor::new(&xs, &Device::Cpu).unwrap();
        let y = mish(&t).unwrap().to_vec1::<f32>().unwrap();
        for (x, y) in xs.iter().zip(&y) {
            let x = *x as f64;
            // f64 reference is exact enough here: ln(1+e^x) does not
            // overflow in f64 for |x| ≤ 1000 only after the same split.
            let sp = x.max(0.0) + (1.0 + (-x.abs()).exp()).ln();
            let want = x * sp.tanh();
            assert!(y.is_finite());
            assert!(
                (*y as f64 - want).abs() <= 1e-5 * want.abs().max(1.0),
                "{x}: {y} vs {want}"
            );
        }
        // The gradient must be finite too (the naive form gives NaN here).
        let v = Var::new(&[1000.0f32, -1000.0], &Device::Cpu).unwrap();
        let g = mish(v.as_tensor())
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let g = g.get(v.as_tensor()).unwrap().to_vec1::<f32>().unwrap();
        assert!((g[0] - 1.0).abs() < 1e-5 && g[1].abs() < 1e-5, "{g:?}");
    }
}
