//! Element-wise and data-movement kernels of the training engine, forward
//! and backward, on time-major buffers: sample `b`'s time step `t` is row
//! `b·T + t` of a `[B·T][C]` matrix, channels contiguous.
//!
//! Every function here is `#[inline(always)]` and loops over `chunks_exact`
//! rows zipped with per-channel vectors, so the caller's
//! `#[target_feature]` wrapper (see `net`) compiles them to 8-lane
//! AVX2 (or 16-lane AVX-512) code and no bounds check sits in an inner loop.
//! Mish and `exp` are the inference runtime's ([`crate::runtime::mish`]),
//! so training and inference compute the same function.

use crate::runtime::mish::{exp, mish};

/// Above this Mish is the identity in f32, below it zero (as the runtime's).
const MISH_LINEAR_ABOVE: f32 = 20.0;
const MISH_ZERO_BELOW: f32 = -80.0;

/// `d mish(x) / dx`, overflow-safe. With `u = eˣ`, `n = u(u + 2)`:
/// `tanh(softplus(x)) = n/(n + 2)` and its derivative is
/// `4u(u + 1)/(n + 2)²`, so `mish' = n/(n + 2) + x·4u(u + 1)/(n + 2)²`.
/// For x ≤ 20 nothing overflows ((n+2)² ≤ 5.6e34).
#[inline(always)]
pub fn mish_grad(x: f32) -> f32 {
    let xc = x.clamp(MISH_ZERO_BELOW, MISH_LINEAR_ABOVE);
    let u = exp(xc);
    let n = u * (u + 2.0);
    let d = n + 2.0;
    let g = n / d + xc * 4.0 * u * (u + 1.0) / (d * d);
    if x > MISH_LINEAR_ABOVE { 1.0 } else { g }
}

/// `y = mish(x)`.
#[inline(always)]
pub fn mish_fwd(x: &[f32], y: &mut [f32]) {
    for (y, &x) in y.iter_mut().zip(x) {
        *y = mish(x);
    }
}

/// `dx += dy · mish'(x)`.
#[inline(always)]
pub fn mish_bwd(x: &[f32], dy: &[f32], dx: &mut [f32]) {
    for ((dx, &dy), &x) in dx.iter_mut().zip(dy).zip(x) {
        *dx += dy * mish_grad(x);
    }
}

/// `a += b`.
#[inline(always)]
pub fn add_into(a: &mut [f32], b: &[f32]) {
    for (a, &b) in a.iter_mut().zip(b) {
        *a += b;
    }
}

/// `y = a + b`.
#[inline(always)]
pub fn add(a: &[f32], b: &[f32], y: &mut [f32]) {
    for ((y, &a), &b) in y.iter_mut().zip(a).zip(b) {
        *y = a + b;
    }
}

/// `acc[c] += Σ_rows m[row][c]` (bias gradients).
#[inline(always)]
pub fn col_sums_into(m: &[f32], c: usize, acc: &mut [f32]) {
    let acc = &mut acc[..c];
    for row in m.chunks_exact(c) {
        add_into(acc, row);
    }
}

/// Every row of `y` (`c` wide) ← `bias`.
#[inline(always)]
pub fn fill_rows(y: &mut [f32], bias: &[f32]) {
    for row in y.chunks_exact_mut(bias.len()) {
        row.copy_from_slice(bias);
    }
}

/// Row concatenation: `y[r] = [a[r], b[r]]`.
#[inline(always)]
pub fn concat_rows(a: &[f32], ca: usize, b: &[f32], cb: usize, y: &mut [f32]) {
    let cy = ca + cb;
    for (i, row) in y.chunks_exact_mut(cy).enumerate() {
        row[..ca].copy_from_slice(&a[i * ca..(i + 1) * ca]);
        row[ca..].copy_from_slice(&b[i * cb..(i + 1) * cb]);
    }
}

/// Backward of [`concat_rows`]: `da += dy[:, ..ca]`, `db += dy[:, ca..]`.
#[inline(always)]
pub fn concat_rows_bwd(dy: &[f32], ca: usize, da: &mut [f32], cb: usize, db: &mut [f32]) {
    let cy = ca + cb;
    for (i, row) in dy.chunks_exact(cy).enumerate() {
        add_into(&mut da[i * ca..(i + 1) * ca], &row[..ca]);
        if cb > 0 {
            add_into(&mut db[i * cb..(i + 1) * cb], &row[ca..]);
        }
    }
}

/// The geometry of one 1-D convolution over a batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvGeom {
    pub c_in: usize,
    pub k: usize,
    pub pad: usize,
    pub stride: usize,
    /// Nearest ×2 upsampling of the input before the convolution (fused:
    /// the columns read input row `src/2`).
    pub upsample: bool,
    /// Input length per sample (before upsampling).
    pub t_in: usize,
}

impl ConvGeom {
    /// Output length per sample (as candle's conv1d: floor division).
    pub fn t_out(&self) -> usize {
        let len = if self.upsample {
            2 * self.t_in
        } else {
            self.t_in
        };
        (len + 2 * self.pad - self.k) / self.stride + 1
    }

    /// The input row time `t` tap `kk` reads, or `None` in the padding.
    #[inline(always)]
    fn source(&self, t: usize, kk: usize) -> Option<usize> {
        let len = if self.upsample {
            2 * self.t_in
        } else {
            self.t_in
        };
        let s = (t * self.stride + kk).checked_sub(self.pad)?;
        if s >= len {
            return None;
        }
        Some(if self.upsample { s / 2 } else { s })
    }
}

/// im2col: `cols[(b·T' + t)][kk·Cin + ci] = x[b·T + src(t, kk)][ci]`
/// (zero in the padding). Tap-major columns make every copy a contiguous
/// `Cin`-float row; the engine stores conv weights `[Cout][K][Cin]` to match.
#[inline(always)]
pub fn im2col(g: &ConvGeom, batch: usize, x: &[f32], cols: &mut [f32]) {
    let (ci, k, t_in, t_out) = (g.c_in, g.k, g.t_in, g.t_out());
    let w = k * ci;
    for b in 0..batch {
        let xb = &x[b * t_in * ci..(b + 1) * t_in * ci];
        for t in 0..t_out {
            let row = &mut cols[(b * t_out + t) * w..(b * t_out + t + 1) * w];
            for (kk, dst) in row.chunks_exact_mut(ci).enumerate() {
                match g.source(t, kk) {
                    Some(s) => dst.copy_from_slice(&xb[s * ci..(s + 1) * ci]),
                    None => dst.fill(0.0),
                }
            }
        }
    }
}

/// col2im, the adjoint of [`im2col`]: `dx[b·T + src(t, kk)] += dcols[..]`.
#[inline(always)]
pub fn col2im_add(g: &ConvGeom, batch: usize, dcols: &[f32], dx: &mut [f32]) {
    let (ci, k, t_in, t_out) = (g.c_in, g.k, g.t_in, g.t_out());
    let w = k * ci;
    for b in 0..batch {
        let dxb = &mut dx[b * t_in * ci..(b + 1) * t_in * ci];
        for t in 0..t_out {
            let row = &dcols[(b * t_out + t) * w..(b * t_out + t + 1) * w];
            for (kk, src) in row.chunks_exact(ci).enumerate() {
                if let Some(s) = g.source(t, kk) {
                    add_into(&mut dxb[s * ci..(s + 1) * ci], src);
                }
            }
        }
    }
}

/// Per-channel scratch of GroupNorm, sized for the widest layer.
#[derive(Debug, Clone)]
pub struct ChannelScratch {
    s1: Vec<f32>,
    s2: Vec<f32>,
    p: Vec<f32>,
    q: Vec<f32>,
    r: Vec<f32>,
}

impl ChannelScratch {
    pub fn new(max_c: usize) -> Self {
        let v = || vec![0.0; max_c];
        Self {
            s1: v(),
            s2: v(),
            p: v(),
            q: v(),
            r: v(),
        }
    }
}

/// GroupNorm + Mish forward over a batch. `x` `[B·T][C]` (the conv output),
/// `yn` ← GroupNorm(x) (kept for Mish's backward), `y` ← Mish(yn), and
/// `stats[b·2G + 2g..]` ← (mean, 1/√(var+ε)). Two-pass statistics, as
/// candle's GroupNorm.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn group_norm_mish_fwd(
    x: &[f32],
    t: usize,
    gamma: &[f32],
    beta: &[f32],
    groups: usize,
    eps: f32,
    yn: &mut [f32],
    y: &mut [f32],
    stats: &mut [f32],
    s: &mut ChannelScratch,
) {
    let c = gamma.len();
    let cg = c / groups;
    let n = (t * cg) as f32;
    let rows = t * c;
    let (sum, mean_c) = (&mut s.s1[..c], &mut s.s2[..c]);
    let (a, bb) = (&mut s.p[..c], &mut s.q[..c]);
    for ((xb, (ynb, yb)), st) in x
        .chunks_exact(rows)
        .zip(yn.chunks_exact_mut(rows).zip(y.chunks_exact_mut(rows)))
        .zip(stats.chunks_exact_mut(2 * groups))
    {
        sum.fill(0.0);
        for row in xb.chunks_exact(c) {
            add_into(sum, row);
        }
        for (g, (sg, mg)) in sum
            .chunks_exact(cg)
            .zip(mean_c.chunks_exact_mut(cg))
            .enumerate()
        {
            let m = sg.iter().sum::<f32>() / n;
            mg.fill(m);
            st[2 * g] = m;
        }
        sum.fill(0.0);
        for row in xb.chunks_exact(c) {
            for ((acc, &v), &m) in sum.iter_mut().zip(row).zip(mean_c.iter()) {
                let d = v - m;
                *acc += d * d;
            }
        }
        for g in 0..groups {
            let var = sum[g * cg..(g + 1) * cg].iter().sum::<f32>() / n;
            let rstd = 1.0 / (var + eps).sqrt();
            st[2 * g + 1] = rstd;
            for ch in g * cg..(g + 1) * cg {
                a[ch] = gamma[ch] * rstd;
                bb[ch] = beta[ch] - mean_c[ch] * a[ch];
            }
        }
        for ((xr, ynr), yr) in xb
            .chunks_exact(c)
            .zip(ynb.chunks_exact_mut(c))
            .zip(yb.chunks_exact_mut(c))
        {
            for ((((&v, o), m), &aa), &b0) in xr
                .iter()
                .zip(ynr.iter_mut())
                .zip(yr.iter_mut())
                .zip(a.iter())
                .zip(bb.iter())
            {
                let z = v * aa + b0;
                *o = z;
                *m = mish(z);
            }
        }
    }
}

/// Backward of [`group_norm_mish_fwd`]. `dy` (the gradient of Mish's
/// output) is overwritten with the gradient of GroupNorm's output;
/// `dx` ← the gradient of `x` (overwritten: the conv output has no other
/// consumer); `dgamma`, `dbeta` accumulate.
///
/// With `x̂ = (x − μ)·r`, `A_c = Σ_t dŷ`, `B_c = Σ_t dŷ·x̂`, per group
/// `m1 = Σ γ_c A_c / N`, `m2 = Σ γ_c B_c / N`:
/// `dx = r·(γ_c dŷ − m1 − x̂·m2)`, an affine map per channel
/// `dŷ·p_c + x·q_c + r_c`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn group_norm_mish_bwd(
    x: &[f32],
    yn: &[f32],
    t: usize,
    gamma: &[f32],
    groups: usize,
    stats: &[f32],
    dy: &mut [f32],
    dx: &mut [f32],
    dgamma: &mut [f32],
    dbeta: &mut [f32],
    s: &mut ChannelScratch,
) {
    let c = gamma.len();
    let cg = c / groups;
    let n = (t * cg) as f32;
    let rows = t * c;
    let (sa, sb) = (&mut s.s1[..c], &mut s.s2[..c]);
    let (p, q, r) = (&mut s.p[..c], &mut s.q[..c], &mut s.r[..c]);
    let (dgamma, dbeta) = (&mut dgamma[..c], &mut dbeta[..c]);
    for (((xb, ynb), (dyb, dxb)), st) in x
        .chunks_exact(rows)
        .zip(yn.chunks_exact(rows))
        .zip(dy.chunks_exact_mut(rows).zip(dx.chunks_exact_mut(rows)))
        .zip(stats.chunks_exact(2 * groups))
    {
        // Per-channel mean and rstd of the channel's group, in p and q.
        for g in 0..groups {
            p[g * cg..(g + 1) * cg].fill(st[2 * g]);
            q[g * cg..(g + 1) * cg].fill(st[2 * g + 1]);
        }
        sa.fill(0.0);
        sb.fill(0.0);
        for ((dyr, ynr), xr) in dyb
            .chunks_exact_mut(c)
            .zip(ynb.chunks_exact(c))
            .zip(xb.chunks_exact(c))
        {
            for (((((d, &z), &v), a), b), (&m, &rs)) in dyr
                .iter_mut()
                .zip(ynr)
                .zip(xr)
                .zip(sa.iter_mut())
                .zip(sb.iter_mut())
                .zip(p.iter().zip(q.iter()))
            {
                let dz = *d * mish_grad(z);
                *d = dz;
                *a += dz;
                *b += dz * (v - m) * rs;
            }
        }
        add_into(dgamma, sb);
        add_into(dbeta, sa);
        for g in 0..groups {
            let rg = g * cg..(g + 1) * cg;
            let (mut m1, mut m2) = (0.0f32, 0.0f32);
            for ch in rg.clone() {
                m1 += gamma[ch] * sa[ch];
                m2 += gamma[ch] * sb[ch];
            }
            let (m1, m2) = (m1 / n, m2 / n);
            let (mean, rstd) = (st[2 * g], st[2 * g + 1]);
            for ch in rg {
                p[ch] = rstd * gamma[ch];
                q[ch] = -rstd * rstd * m2;
                r[ch] = -rstd * m1 + mean * rstd * rstd * m2;
            }
        }
        for ((dxr, dyr), xr) in dxb
            .chunks_exact_mut(c)
            .zip(dyb.chunks_exact(c))
            .zip(xb.chunks_exact(c))
        {
            for (((o, &d), &v), ((&pp, &qq), &rr)) in dxr
                .iter_mut()
                .zip(dyr)
                .zip(xr)
                .zip(p.iter().zip(q.iter()).zip(r.iter()))
            {
                *o = d * pp + v * qq + rr;
            }
        }
    }
}

/// FiLM forward: `y[b, t, c] = x·film[b][c] + film[b][C + c]`.
#[inline(always)]
pub fn film_fwd(x: &[f32], t: usize, c: usize, film: &[f32], y: &mut [f32]) {
    for ((xb, yb), f) in x
        .chunks_exact(t * c)
        .zip(y.chunks_exact_mut(t * c))
        .zip(film.chunks_exact(2 * c))
    {
        let (scale, bias) = f.split_at(c);
        for (xr, yr) in xb.chunks_exact(c).zip(yb.chunks_exact_mut(c)) {
            for (((o, &v), &s), &b) in yr.iter_mut().zip(xr).zip(scale).zip(bias) {
                *o = v * s + b;
            }
        }
    }
}

/// FiLM backward: `dx += dy·scale`, `dfilm[scale] += Σ_t dy·x`,
/// `dfilm[bias] += Σ_t dy`.
#[inline(always)]
pub fn film_bwd(
    x: &[f32],
    t: usize,
    c: usize,
    film: &[f32],
    dy: &[f32],
    dx: &mut [f32],
    dfilm: &mut [f32],
) {
    for ((((xb, dyb), dxb), f), df) in x
        .chunks_exact(t * c)
        .zip(dy.chunks_exact(t * c))
        .zip(dx.chunks_exact_mut(t * c))
        .zip(film.chunks_exact(2 * c))
        .zip(dfilm.chunks_exact_mut(2 * c))
    {
        let scale = &f[..c];
        let (ds, db) = df.split_at_mut(c);
        for ((xr, dyr), dxr) in xb
            .chunks_exact(c)
            .zip(dyb.chunks_exact(c))
            .zip(dxb.chunks_exact_mut(c))
        {
            for (((((o, &d), &v), &s), gs), gb) in dxr
                .iter_mut()
                .zip(dyr)
                .zip(xr)
                .zip(scale)
                .zip(ds.iter_mut())
                .zip(db.iter_mut())
            {
                *o += d * s;
                *gs += d * v;
                *gb += d;
            }
        }
    }
}

/// DP's sinusoidal step embedding: row `b` = `[sin(t_b·f), cos(t_b·f)]`.
#[inline(always)]
pub fn sinusoidal(timesteps: &[f32], freqs: &[f32], y: &mut [f32]) {
    let h = freqs.len();
    for (row, &t) in y.chunks_exact_mut(2 * h).zip(timesteps) {
        let (s, c) = row.split_at_mut(h);
        for ((s, c), &f) in s.iter_mut().zip(c.iter_mut()).zip(freqs) {
            let a = t * f;
            *s = a.sin();
            *c = a.cos();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mish_grad_matches_central_differences_and_stays_finite() {
        for i in -400..=400 {
            let x = i as f64 * 0.05;
            let f = |x: f64| x * (x.max(0.0) + (1.0 + (-x.abs()).exp()).ln()).tanh();
            let h = 1e-5;
            let want = (f(x + h) - f(x - h)) / (2.0 * h);
            let got = f64::from(mish_grad(x as f32));
            assert!((got - want).abs() < 2e-5, "{x}: {got} vs {want}");
        }
        for x in [1e4f32, f32::MAX, -1e4, -f32::MAX, 20.5, -85.0] {
            assert!(mish_grad(x).is_finite(), "{x}");
        }
        assert_eq!(mish_grad(1e4), 1.0);
    }

    #[test]
    fn col2im_is_the_adjoint_of_im2col() {
        // <im2col(x), c> == <x, col2im(c)> for every geometry the U-Net uses.
        for g in [
            ConvGeom {
                c_in: 3,
                k: 5,
                pad: 2,
                stride: 1,
                upsample: false,
                t_in: 8,
            },
            ConvGeom {
                c_in: 3,
                k: 3,
                pad: 1,
                stride: 2,
                upsample: false,
                t_in: 8,
            },
            ConvGeom {
                c_in: 2,
                k: 3,
                pad: 1,
                stride: 1,
                upsample: true,
                t_in: 4,
            },
        ] {
            let batch = 2;
            let x: Vec<f32> = (0..batch * g.t_in * g.c_in)
                .map(|i| (i as f32 * 0.37).sin())
                .collect();
            let n = batch * g.t_out() * g.k * g.c_in;
            let c: Vec<f32> = (0..n).map(|i| (i as f32 * 0.11).cos()).collect();
            let mut cols = vec![0.0; n];
            im2col(&g, batch, &x, &mut cols);
            let mut dx = vec![0.0; x.len()];
            col2im_add(&g, batch, &c, &mut dx);
            let lhs: f32 = cols.iter().zip(&c).map(|(a, b)| a * b).sum();
            let rhs: f32 = x.iter().zip(&dx).map(|(a, b)| a * b).sum();
            assert!((lhs - rhs).abs() < 1e-4, "{g:?}: {lhs} vs {rhs}");
        }
    }
}
