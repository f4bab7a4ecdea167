//! Min/max scaling of each dimension to [−1, 1], as Diffusion Policy's
//! `LinearNormalizer` in "limits" mode: the network sees every observation
//! and action coordinate in the same box, and `clip_sample` clips to it.

use serde::{Deserialize, Serialize};

/// Below this range a dimension counts as constant (DP's `range_eps`).
pub const RANGE_EPS: f32 = 1e-4;

/// LeRobot's stand-in for a zero range (its normaliser's `eps`).
pub const LEROBOT_EPS: f32 = 1e-8;

/// What a constant dimension maps to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ConstantRule {
    /// Diffusion Policy's: a range below [`RANGE_EPS`] is treated as
    /// constant, with scale 1 and the constant at 0.
    #[default]
    Dp,
    /// LeRobot's: `y = 2(x − min)/d − 1` with `d = max − min`, or
    /// [`LEROBOT_EPS`] where that is exactly 0 (the constant maps to −1);
    /// evaluated in that order, as LeRobot does, for parity.
    Lerobot,
}

/// Per-dimension limits; stored in the policy file's metadata.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MinMaxNormalizer {
    pub min: Vec<f32>,
    pub max: Vec<f32>,
    /// Files written before the field existed use DP's rule.
    #[serde(default)]
    pub rule: ConstantRule,
}

impl MinMaxNormalizer {
    /// Fits the limits over `rows` (each `dim` long).
    ///
    /// # Panics
    /// If a row is not `dim` long.
    pub fn fit<'a>(dim: usize, rows: impl IntoIterator<Item = &'a [f32]>) -> Self {
        let mut min = vec![f32::INFINITY; dim];
        let mut max = vec![f32::NEG_INFINITY; dim];
        let mut any = false;
        for r in rows {
            assert_eq!(r.len(), dim, "row length");
            any = true;
            for (i, &v) in r.iter().enumerate() {
                min[i] = min[i].min(v);
                max[i] = max[i].max(v);
            }
        }
        if !any {
            // No data: the identity map (the trainer refuses empty sets first).
            return Self {
                min: vec![-1.0; dim],
                max: vec![1.0; dim],
                rule: ConstantRule::Dp,
            };
        }
        Self {
            min,
            max,
            rule: ConstantRule::Dp,
        }
    }

    pub fn dim(&self) -> usize {
        self.min.len()
    }

    /// (scale, offset) of dimension `i`: `y = x·scale + offset`. A constant
    /// dimension maps to 0 with scale 1, as DP does, instead of dividing by
    /// a zero range.
    #[inline]
    fn affine(&self, i: usize) -> (f32, f32) {
        let range = self.max[i] - self.min[i];
        if range < RANGE_EPS {
            (1.0, -self.min[i])
        } else {
            let scale = 2.0 / range;
            (scale, -1.0 - scale * self.min[i])
        }
    }

    /// LeRobot's denominator of dimension `i`.
    #[inline]
    fn lerobot_denom(&self, i: usize) -> f32 {
        let d = self.max[i] - self.min[i];
        if d == 0.0 { LEROBOT_EPS } else { d }
    }

    /// In place; `x` is laid out `[.., dim]` (any number of rows).
    #[inline]
    pub fn normalize(&self, x: &mut [f32]) {
        let d = self.dim();
        match self.rule {
            ConstantRule::Dp => {
                for (k, v) in x.iter_mut().enumerate() {
                    let (s, o) = self.affine(k % d);
                    *v = *v * s + o;
                }
            }
            ConstantRule::Lerobot => {
                for (k, v) in x.iter_mut().enumerate() {
                    let i = k % d;
                    *v = 2.0 * (*v - self.min[i]) / self.lerobot_denom(i) - 1.0;
                }
            }
        }
    }

    /// The inverse of [`Self::normalize`], in place.
    #[inline]
    pub fn unnormalize(&self, x: &mut [f32]) {
        let d = self.dim();
        match self.rule {
            ConstantRule::Dp => {
                for (k, v) in x.iter_mut().enumerate() {
                    let (s, o) = self.affine(k % d);
                    *v = (*v - o) / s;
                }
            }
            ConstantRule::Lerobot => {
                for (k, v) in x.iter_mut().enumerate() {
                    let i = k % d;
                    *v = (*v + 1.0) / 2.0 * self.lerobot_denom(i) + self.min[i];
                }
            }
        }
    }

    /// The first problem with stored limits, if any (for file loading).
    pub fn check(&self, dim: usize) -> Result<(), String> {
        if self.min.len() != dim || self.max.len() != dim {
            return Err(format!(
                "{} min and {} max values, expected {dim}",
                self.min.len(),
                self.max.len()
            ));
        }
        if let Some(i) = (0..dim).find(|&i| !(self.min[i].is_finite() && self.max[i].is_finite())) {
            return Err(format!("dimension {i} is not finite"));
        }
        if let Some(i) = (0..dim).find(|&i| self.max[i] < self.min[i]) {
            return Err(format!(
                "dimension {i}: max {} < min {}",
                self.max[i], self.min[i]
            ));
        }
        Ok(())
    }
}

/// The two normalisers of a policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyNormalizer {
    /// Over single observations (`OBS_DIM`), applied to each step of the window.
    pub obs: MinMaxNormalizer,
    /// Over single actions (`ACTION_DIM`), applied to each step of the sequence.
    pub action: MinMaxNormalizer,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fitted_data_maps_onto_the_box_and_back() {
        let rows: Vec<[f32; 3]> = vec![[0.0, 10.0, 5.0], [4.0, -10.0, 5.0], [2.0, 0.0, 5.0]];
        let n = MinMaxNormalizer::fit(3, rows.iter().map(|r| &r[..]));
        assert_eq!(n.min, [0.0, -10.0, 5.0]);
        let mut flat: Vec<f32> = rows.iter().flatten().copied().collect();
        let orig = flat.clone();
        n.normalize(&mut flat);
        assert_eq!(
            &flat[..3],
            &[-1.0, 1.0, 0.0],
            "extremes on the box, constant at 0"
        );
        assert_eq!(&flat[3..6], &[1.0, -1.0, 0.0]);
        assert_eq!(flat[6], 0.0);
        n.unnormalize(&mut flat);
        for (a, b) in flat.iter().zip(&orig) {
            assert!((a - b).abs() < 1e-5, "{flat:?} vs {orig:?}");
        }
        assert!(n.check(3).is_ok());
        assert!(n.check(2).unwrap_err().contains("expected 2"));
        let mut bad = n.clone();
        bad.max[1] = f32::NAN;
        assert!(bad.check(3).unwrap_err().contains("dimension 1"));
    }

    #[test]
    fn lerobot_rule_sends_a_constant_to_minus_one_and_back() {
        let n = MinMaxNormalizer {
            min: vec![0.0, 5.0, 1.0],
            max: vec![4.0, 5.0, 1.00005],
            rule: ConstantRule::Lerobot,
        };
        let mut x = vec![4.0, 5.0, 1.00005, 2.0, 5.0, 1.0];
        let orig = x.clone();
        n.normalize(&mut x);
        // Dimension 2's range is below RANGE_EPS but not zero: LeRobot
        // scales it like any other; only an exactly zero range is special.
        assert_eq!(x[..3], [1.0, -1.0, 1.0]);
        assert_eq!(x[3..], [0.0, -1.0, -1.0]);
        n.unnormalize(&mut x);
        for (a, b) in x.iter().zip(&orig) {
            assert!((a - b).abs() < 1e-4, "{x:?} vs {orig:?}");
        }
        // DP's rule on the same limits puts both near-constants at 0.
        let dp = MinMaxNormalizer {
            rule: ConstantRule::Dp,
            ..n
        };
        let mut y = vec![0.0, 5.0, 1.0];
        dp.normalize(&mut y);
        assert_eq!(y[1..], [0.0, 0.0]);
    }
}
