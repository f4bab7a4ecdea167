//! GroupNorm on a `[T][C]` buffer, fused with what follows it in the U-Net:
//! Mish, then optionally FiLM or an add into the residual sum.
//!
//! Statistics are two-pass (mean, then mean squared deviation), as candle
//! computes them, so the f32 rounding is close to the reference. The
//! normalisation is folded into one per-channel affine map
//! `x·a[c] + b[c]`, `a = γ/√(var+ε)`, `b = β − mean·a`, and applied in the
//! same pass as Mish and the epilogue: one read and one write per element.

use super::film::film_row;
use super::mish::mish;
use crate::kernels::{Isa, IsaKind};

/// Learned parameters of one GroupNorm.
#[derive(Debug, Clone)]
pub struct GroupNormParams {
    pub groups: usize,
    pub eps: f32,
    pub gamma: Vec<f32>,
    pub beta: Vec<f32>,
}

/// Per-channel scratch, sized for the widest layer.
#[derive(Debug, Clone)]
pub struct GnScratch {
    sum: Vec<f32>,
    a: Vec<f32>,
    b: Vec<f32>,
}

impl GnScratch {
    pub fn new(max_channels: usize) -> Self {
        Self {
            sum: vec![0.0; max_channels],
            a: vec![0.0; max_channels],
            b: vec![0.0; max_channels],
        }
    }
}

/// What to do after `mish(group_norm(x))`.
pub enum Then<'a> {
    /// Keep it in `x`.
    Nothing,
    /// `x = scale·x + bias` (FiLM).
    Film { scale: &'a [f32], bias: &'a [f32] },
    /// `dst += x` (the residual sum; `x` is scratch afterwards).
    AddInto(&'a mut [f32]),
}

/// `x` `[T][C]` ← `mish(group_norm(x))`, then `then`.
pub fn group_norm_mish(
    isa: Isa,
    x: &mut [f32],
    p: &GroupNormParams,
    s: &mut GnScratch,
    then: Then,
) {
    let c = p.gamma.len();
    assert!(
        c > 0 && x.len().is_multiple_of(c) && c.is_multiple_of(p.groups),
        "GroupNorm shape"
    );
    assert!(s.sum.len() >= c, "GnScratch too small");
    match isa.kind() {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: an AVX-512 `Isa` only comes from run-time detection.
        IsaKind::Avx512 => unsafe { body_avx512(x, p, s, then) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: an AVX2+FMA `Isa` only comes from run-time detection.
        IsaKind::Avx2Fma => unsafe { body_avx2(x, p, s, then) },
        _ => body(x, p, s, then),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn body_avx512(x: &mut [f32], p: &GroupNormParams, s: &mut GnScratch, then: Then) {
    // The same code, compiled so the per-row loops use 16-lane vectors.
    body(x, p, s, then)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn body_avx2(x: &mut [f32], p: &GroupNormParams, s: &mut GnScratch, then: Then) {
    // The same code, compiled so the per-row loops use 8-lane vectors.
    body(x, p, s, then)
}

#[inline(always)]
fn body(x: &mut [f32], p: &GroupNormParams, s: &mut GnScratch, then: Then) {
    let c = p.gamma.len();
    let t = x.len() / c;
    let cg = c / p.groups;
    let n = (t * cg) as f32;
    let sum = &mut s.sum[..c];
    let a = &mut s.a[..c];
    let b = &mut s.b[..c];

    // Pass 1: per-channel sums → group means (kept per channel in `b`).
    sum.fill(0.0);
    for row in x.chunks_exact(c) {
        for (acc, &v) in sum.iter_mut().zip(row) {
            *acc += v;
        }
    }
    for (g, mean) in sum.chunks_exact(cg).zip(b.chunks_exact_mut(cg)) {
        let m = g.iter().sum::<f32>() / n;
        mean.fill(m);
    }
    // Pass 2: squared deviations → per-channel affine map.
    sum.fill(0.0);
    for row in x.chunks_exact(c) {
        for ((acc, &v), &m) in sum.iter_mut().zip(row).zip(b.iter()) {
            let d = v - m;
            *acc += d * d;
        }
    }
    for g in 0..p.groups {
        let r = g * cg..(g + 1) * cg;
        let var = sum[r.clone()].iter().sum::<f32>() / n;
        let inv = 1.0 / (var + p.eps).sqrt();
        for ch in r {
            a[ch] = p.gamma[ch] * inv;
            b[ch] = p.beta[ch] - b[ch] * a[ch];
        }
    }
    // Pass 3: normalise, Mish, epilogue.
    let apply = |row: &mut [f32]| {
        for ((v, &aa), &bb) in row.iter_mut().zip(a.iter()).zip(b.iter()) {
            *v = mish(*v * aa + bb);
        }
    };
    match then {
        Then::Nothing => x.chunks_exact_mut(c).for_each(apply),
        Then::Film { scale, bias } => {
            for row in x.chunks_exact_mut(c) {
                apply(row);
                film_row(row, scale, bias);
            }
        }
        Then::AddInto(dst) => {
            assert_eq!(dst.len(), x.len(), "residual length");
            for (row, d) in x.chunks_exact_mut(c).zip(dst.chunks_exact_mut(c)) {
                apply(row);
                for (o, &v) in d.iter_mut().zip(row.iter()) {
                    *o += v;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(x: &[f32], t: usize, p: &GroupNormParams) -> Vec<f64> {
        let c = p.gamma.len();
        let cg = c / p.groups;
        let mut y = vec![0.0f64; x.len()];
        for g in 0..p.groups {
            let idx: Vec<usize> = (0..t)
                .flat_map(|tt| (g * cg..(g + 1) * cg).map(move |ch| tt * c + ch))
                .collect();
            let m = idx.iter().map(|&i| x[i] as f64).sum::<f64>() / idx.len() as f64;
            let v = idx.iter().map(|&i| (x[i] as f64 - m).powi(2)).sum::<f64>() / idx.len() as f64;
            for &i in &idx {
                let ch = i % c;
                let z = (x[i] as f64 - m) / (v + p.eps as f64).sqrt() * p.gamma[ch] as f64
                    + p.beta[ch] as f64;
                let sp = z.max(0.0) + (1.0 + (-z.abs()).exp()).ln();
                y[i] = z * sp.tanh();
            }
        }
        y
    }

    #[test]
    fn matches_naive_with_film_and_residual() {
        let (t, c) = (5, 12);
        let p = GroupNormParams {
            groups: 3,
            eps: 1e-5,
            gamma: (0..c).map(|i| 0.5 + i as f32 * 0.1).collect(),
            beta: (0..c).map(|i| i as f32 * 0.05 - 0.3).collect(),
        };
        let x: Vec<f32> = (0..t * c)
            .map(|i| ((i * 37 % 17) as f32 - 8.0) * 0.7 + 3.0)
            .collect();
        let want = naive(&x, t, &p);
        for isa in Isa::available() {
            let mut s = GnScratch::new(32);
            let mut y = x.clone();
            group_norm_mish(isa, &mut y, &p, &mut s, Then::Nothing);
            for (a, b) in y.iter().zip(&want) {
                assert!((*a as f64 - b).abs() < 1e-5, "{isa:?} {a} {b}");
            }
            let scale: Vec<f32> = (0..c).map(|i| i as f32 - 5.0).collect();
            let bias: Vec<f32> = (0..c).map(|i| i as f32 * 0.5).collect();
            let mut y = x.clone();
            group_norm_mish(
                isa,
                &mut y,
                &p,
                &mut s,
                Then::Film {
                    scale: &scale,
                    bias: &bias,
                },
            );
            for (i, (a, b)) in y.iter().zip(&want).enumerate() {
                let w = b * scale[i % c] as f64 + bias[i % c] as f64;
                assert!((*a as f64 - w).abs() < 1e-4, "{isa:?} film {a} {w}");
            }
            let mut dst = vec![1.0f32; t * c];
            let mut y = x.clone();
            group_norm_mish(isa, &mut y, &p, &mut s, Then::AddInto(&mut dst));
            for (a, b) in dst.iter().zip(&want) {
                assert!((*a as f64 - (1.0 + b)).abs() < 1e-5, "{isa:?} add {a} {b}");
            }
        }
    }
}
