//! Z-score normalisation of the features and the residual, fitted on the
//! training transitions and stored in the weights file (the runtime must
//! apply exactly the statistics the network was trained with).

use serde::{Deserialize, Serialize};

use super::features::{FEAT_DIM, OUT_DIM, features, residual};
use crate::data::TrajectorySet;

/// The only normaliser kind: per-column `(x − mean) / std` on the inputs,
/// `y · std + mean` on the outputs.
pub const NORMALISER_KIND: &str = "zscore";

/// Smallest standard deviation kept, so a column that never varies in the
/// data (e.g. a block that was never pushed) cannot divide by zero. Units
/// are the column's (mm or rad); 1e-3 is far below any motion that matters.
const STD_FLOOR: f64 = 1e-3;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normaliser {
    pub kind: String,
    pub in_mean: Vec<f32>,
    pub in_std: Vec<f32>,
    pub out_mean: Vec<f32>,
    pub out_std: Vec<f32>,
}

/// Mean and standard deviation per column, in f64 (millions of rows).
struct Moments<const N: usize> {
    n: f64,
    sum: [f64; N],
    sq: [f64; N],
}

impl<const N: usize> Moments<N> {
    fn new() -> Self {
        Self {
            n: 0.0,
            sum: [0.0; N],
            sq: [0.0; N],
        }
    }

    fn push(&mut self, x: &[f32; N]) {
        self.n += 1.0;
        for ((s, q), &v) in self.sum.iter_mut().zip(&mut self.sq).zip(x) {
            let v = f64::from(v);
            *s += v;
            *q += v * v;
        }
    }

    fn finish(&self) -> (Vec<f32>, Vec<f32>) {
        let mean: Vec<f64> = self.sum.iter().map(|s| s / self.n).collect();
        let std = self
            .sq
            .iter()
            .zip(&mean)
            .map(|(q, m)| (q / self.n - m * m).max(0.0).sqrt().max(STD_FLOOR) as f32)
            .collect();
        (mean.into_iter().map(|m| m as f32).collect(), std)
    }
}

impl Normaliser {
    /// The identity (mean 0, std 1): for tests and untrained models.
    pub fn identity() -> Self {
        Self {
            kind: NORMALISER_KIND.into(),
            in_mean: vec![0.0; FEAT_DIM],
            in_std: vec![1.0; FEAT_DIM],
            out_mean: vec![0.0; OUT_DIM],
            out_std: vec![1.0; OUT_DIM],
        }
    }

    /// Statistics of every one-step transition of the given episodes.
    /// Returns `None` when they hold no transition.
    pub fn fit(set: &TrajectorySet, episodes: &[usize]) -> Option<Self> {
        let mut fi = Moments::<FEAT_DIM>::new();
        let mut fo = Moments::<OUT_DIM>::new();
        for &e in episodes {
            let ep = &set.episodes[e];
            for (t, a) in ep.actions.iter().enumerate() {
                fi.push(&features(&ep.states[t], a));
                fo.push(&residual(&ep.states[t], &ep.states[t + 1]));
            }
        }
        if fi.n == 0.0 {
            return None;
        }
        let (in_mean, in_std) = fi.finish();
        let (out_mean, out_std) = fo.finish();
        Some(Self {
            kind: NORMALISER_KIND.into(),
            in_mean,
            in_std,
            out_mean,
            out_std,
        })
    }

    /// Checks the kind, the column counts and the values; the error names
    /// the offending field.
    pub fn validate(&self) -> Result<(), String> {
        if self.kind != NORMALISER_KIND {
            return Err(format!(
                "normaliser.kind is `{}` but the caller expects `{NORMALISER_KIND}`",
                self.kind
            ));
        }
        let cols = [
            ("in_mean", &self.in_mean, FEAT_DIM, false),
            ("in_std", &self.in_std, FEAT_DIM, true),
            ("out_mean", &self.out_mean, OUT_DIM, false),
            ("out_std", &self.out_std, OUT_DIM, true),
        ];
        for (name, v, n, positive) in cols {
            if v.len() != n {
                return Err(format!(
                    "normaliser.{name} has {} columns but the caller expects {n}",
                    v.len()
                ));
            }
            if let Some(i) = v
                .iter()
                .position(|x| !x.is_finite() || (positive && *x <= 0.0))
            {
                return Err(format!(
                    "normaliser.{name}[{i}] = {} is not a finite{} number",
                    v[i],
                    if positive { " positive" } else { "" }
                ));
            }
        }
        Ok(())
    }
}
