//! The learning-rate schedule of Diffusion Policy's training: diffusers'
//! `get_cosine_schedule_with_warmup` (half a cosine period).

/// The multiplier of the base rate at optimizer step `step` (0-based): a
/// linear ramp from 0 over `warmup` steps, then a cosine decay to 0 at
/// `total`. As in PyTorch's `LambdaLR`, step 0 runs at multiplier 0 when
/// there is a warm-up.
pub fn cosine_with_warmup(step: usize, warmup: usize, total: usize) -> f64 {
    if step < warmup {
        return step as f64 / warmup.max(1) as f64;
    }
    // diffusers lets the cosine rise again past `total`; clamping keeps a
    // caller that overruns at rate 0 instead.
    let progress = ((step - warmup) as f64 / (total.saturating_sub(warmup)).max(1) as f64).min(1.0);
    (0.5 * (1.0 + (std::f64::consts::PI * progress).cos())).max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ramps_up_then_decays_along_a_half_cosine() {
        assert_eq!(cosine_with_warmup(0, 10, 110), 0.0);
        assert_eq!(cosine_with_warmup(5, 10, 110), 0.5);
        assert_eq!(cosine_with_warmup(10, 10, 110), 1.0);
        assert!((cosine_with_warmup(60, 10, 110) - 0.5).abs() < 1e-12);
        assert!(cosine_with_warmup(110, 10, 110).abs() < 1e-12);
        assert_eq!(cosine_with_warmup(0, 0, 100), 1.0, "no warm-up");
        assert_eq!(
            cosine_with_warmup(200, 10, 110),
            0.0,
            "clamped after the end"
        );
    }
}
