//! Mish on f32 slices, overflow-safe and vectorisable.
//!
//! `tanh(softplus(x)) = ((1+eˣ)² − 1) / ((1+eˣ)² + 1) = n / (n + 2)` with
//! `n = eˣ(eˣ + 2)`: one exponential instead of exp + log + tanh, which is
//! what makes the element-wise work cheap next to the convolutions. It is
//! stable: for x ≤ 20 no term overflows (n ≤ 2.4e17) and for very negative x
//! `n/(n+2) ≈ eˣ` keeps its relative accuracy (no cancellation); above 20,
//! `tanh(softplus(x)) = 1` to f32 precision, so the result is x.
//!
//! [`exp`] is a branch-free Cephes-style `expf` (relative error ≈ 2e-7) so
//! LLVM can vectorise the loops that call it.

/// Above this, `mish(x) = x` in f32.
const MISH_LINEAR_ABOVE: f32 = 20.0;
/// Below this, `|mish(x)| < 1e-33`: evaluated at the bound.
const MISH_ZERO_BELOW: f32 = -80.0;

/// Branch-free `eˣ` for x in [−87, 88] (clamped outside), rel. error ≈ 2e-7.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // ln 2 split in two so n·ln2 is subtracted without rounding error.
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // Adding 1.5·2²³ rounds x·log2(e) to an integer held in the low mantissa
    // bits; reading it back through the bits (not an `as i32` cast, whose
    // saturating semantics LLVM cannot vectorise) keeps the loop SIMD.
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.0);
    let z = x * LOG2E + ROUND;
    let n = z - ROUND;
    let ni = (z.to_bits() as i32).wrapping_sub(0x4B40_0000);
    let r = x - n * LN2_HI - n * LN2_LO;
    let p = 1.987_569_1e-4_f32;
    let p = p * r + 1.398_199_9e-3;
    let p = p * r + 8.333_452e-3;
    let p = p * r + 4.166_579_6e-2;
    let p = p * r + 1.666_666_5e-1;
    let p = p * r + 0.5;
    let y = p * r * r + r + 1.0;
    // 2ⁿ by building the exponent bits; n ∈ [−126, 127] after the clamp.
    let two_n = f32::from_bits(((ni + 127) as u32) << 23);
    y * two_n
}

/// `x · tanh(softplus(x))`.
#[inline(always)]
pub fn mish(x: f32) -> f32 {
    // Below −80, mish(x) is below 1e-33 in magnitude: evaluating at −80
    // keeps `x · n` from growing with |x| (exp is clamped at −87).
    let xc = x.clamp(MISH_ZERO_BELOW, MISH_LINEAR_ABOVE);
    let u = exp(xc);
    let n = u * (u + 2.0);
    let y = xc * n / (n + 2.0);
    if x > MISH_LINEAR_ABOVE { x } else { y }
}

/// Mish in place.
pub fn mish_in_place(xs: &mut [f32]) {
    for x in xs {
        *x = mish(*x);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reference(x: f64) -> f64 {
        let sp = x.max(0.0) + (1.0 + (-x.abs()).exp()).ln();
        x * sp.tanh()
    }

    #[test]
    fn exp_is_accurate_across_the_range() {
        let mut worst = 0.0f64;
        for i in -8700..=8800 {
            let x = i as f32 * 0.01;
            let want = (x as f64).exp();
            worst = worst.max(((exp(x) as f64) - want).abs() / want);
        }
        assert!(worst < 5e-7, "worst relative error {worst}");
    }

    #[test]
    fn mish_matches_the_stable_definition_everywhere() {
        let mut worst = 0.0f64;
        for i in -20000..=20000 {
            let x = i as f32 * 0.005; // −100 … 100
            let want = reference(x as f64);
            let got = mish(x) as f64;
            assert!(got.is_finite());
            worst = worst.max((got - want).abs() / want.abs().max(1e-3));
        }
        assert!(worst < 2e-6, "worst error {worst}");
        for x in [1e4f32, f32::MAX, -1e4, -f32::MAX] {
            let got = mish(x);
            assert!(got.is_finite(), "{x} -> {got}");
        }
        assert_eq!(mish(1e4), 1e4);
        assert!(mish(-1e4).abs() < 1e-30 && mish(-f32::MAX).abs() < 1e-30);
    }
}
