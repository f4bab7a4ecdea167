//! The DDPM ε-prediction loss, `mean((pred − target)²)` over the whole
//! batch, and its gradient.

/// Writes `d loss / d pred = 2 (pred − target) / n_total` into `dpred` and
/// returns `Σ (pred − target)²` over these rows. `n_total` is the element
/// count of the whole batch (all workers), so the workers' gradients sum
/// to the gradient of the batch mean.
#[inline(always)]
pub fn mse_grad(pred: &[f32], target: &[f32], n_total: usize, dpred: &mut [f32]) -> f64 {
    assert!(pred.len() == target.len() && dpred.len() == pred.len());
    let scale = 2.0 / n_total as f32;
    let mut sum = 0.0f64;
    // Partial sums per row of 64 keep the f64 accumulation off the hot path.
    for ((p, t), d) in pred
        .chunks(64)
        .zip(target.chunks(64))
        .zip(dpred.chunks_mut(64))
    {
        let mut s = 0.0f32;
        for ((&p, &t), d) in p.iter().zip(t).zip(d.iter_mut()) {
            let e = p - t;
            *d = scale * e;
            s += e * e;
        }
        sum += f64::from(s);
    }
    sum
}
