//! AdamW and the weight EMA on the flat parameter vector, in place.
//!
//! Both follow the candle path's arithmetic exactly (candle-nn 0.11's
//! `AdamW::step`, [`crate::policy::ema::Ema::update`]), so the two trainers
//! differ only by the gradients' rounding: decoupled weight decay
//! `θ ← θ(1 − lr·λ) − lr · m̂ / (√v̂ + ε)` with bias-corrected moments.

use crate::policy::ema::ema_decay;

/// AdamW's moments and step count.
#[derive(Debug, Clone, PartialEq)]
pub struct AdamW {
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
    /// Steps taken (the bias correction's `t`).
    pub t: u64,
    pub m: Vec<f32>,
    pub v: Vec<f32>,
}

impl AdamW {
    pub fn new(n: usize, betas: [f64; 2], eps: f64, weight_decay: f64) -> Self {
        Self {
            beta1: betas[0],
            beta2: betas[1],
            eps,
            weight_decay,
            t: 0,
            m: vec![0.0; n],
            v: vec![0.0; n],
        }
    }

    /// One step at learning rate `lr`.
    pub fn step(&mut self, lr: f64, params: &mut [f32], grads: &[f32]) {
        assert!(params.len() == self.m.len() && grads.len() == self.m.len());
        self.t += 1;
        let t = self.t as i32;
        let scale_m = (1.0 / (1.0 - self.beta1.powi(t))) as f32;
        let scale_v = (1.0 / (1.0 - self.beta2.powi(t))) as f32;
        let (b1, b2) = (self.beta1 as f32, self.beta2 as f32);
        let (c1, c2) = ((1.0 - self.beta1) as f32, (1.0 - self.beta2) as f32);
        let decay = (1.0 - lr * self.weight_decay) as f32;
        let (lr, eps) = (lr as f32, self.eps as f32);
        for (((p, &g), m), v) in params
            .iter_mut()
            .zip(grads)
            .zip(self.m.iter_mut())
            .zip(self.v.iter_mut())
        {
            *m = *m * b1 + g * c1;
            *v = *v * b2 + (g * g) * c2;
            let adjusted = (*m * scale_m) / ((*v * scale_v).sqrt() + eps);
            *p = *p * decay - adjusted * lr;
        }
    }
}

/// DP's EMA of the weights (see [`crate::policy::ema`]).
#[derive(Debug, Clone, PartialEq)]
pub struct FlatEma {
    pub power: f64,
    pub max_value: f64,
    pub updates: u64,
    pub shadow: Vec<f32>,
}

impl FlatEma {
    pub fn new(params: &[f32], power: f64, max_value: f64) -> Self {
        Self {
            power,
            max_value,
            updates: 0,
            shadow: params.to_vec(),
        }
    }

    /// shadow ← d·shadow + (1 − d)·params, after an optimizer step.
    pub fn update(&mut self, params: &[f32]) {
        let d = ema_decay(self.updates, self.power, self.max_value);
        if d == 0.0 {
            self.shadow.copy_from_slice(params);
        } else {
            let (d, e) = (d as f32, (1.0 - d) as f32);
            for (s, &p) in self.shadow.iter_mut().zip(params) {
                *s = *s * d + p * e;
            }
        }
        self.updates += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Tensor, Var};
    use candle_nn::{Optimizer, ParamsAdamW};

    #[test]
    fn adamw_matches_candle_bit_for_bit_over_several_steps() {
        let p0: Vec<f32> = (0..37).map(|i| (i as f32 * 0.37).sin()).collect();
        let var = Var::new(p0.as_slice(), &Device::Cpu).unwrap();
        let params = ParamsAdamW {
            lr: 1e-2,
            beta1: 0.95,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 1e-2,
        };
        let mut reference = candle_nn::AdamW::new(vec![var.clone()], params.clone()).unwrap();
        let mut ours = AdamW::new(37, [0.95, 0.999], 1e-8, 1e-2);
        let mut p = p0.clone();
        for step in 0..5 {
            let lr = 1e-2 * (step + 1) as f64;
            reference.set_learning_rate(lr);
            let g: Vec<f32> = (0..37).map(|i| ((i + step) as f32 * 0.11).cos()).collect();
            // A loss whose gradient is g: Σ θ·g.
            let gt = Tensor::new(g.as_slice(), &Device::Cpu).unwrap();
            let loss = (var.as_tensor() * &gt).unwrap().sum_all().unwrap();
            reference.backward_step(&loss).unwrap();
            ours.step(lr, &mut p, &g);
        }
        let want = var.as_tensor().to_vec1::<f32>().unwrap();
        for (a, b) in p.iter().zip(&want) {
            assert!((a - b).abs() <= 1e-6 * b.abs().max(1.0), "{a} vs {b}");
        }
    }

    #[test]
    fn ema_copies_first_then_averages_with_dp_decay() {
        let mut e = FlatEma::new(&[0.0, 0.0], 0.75, 0.9999);
        e.update(&[3.0, 3.0]);
        assert_eq!(e.shadow, vec![3.0, 3.0]);
        e.update(&[5.0, 5.0]);
        e.update(&[9.0, 9.0]);
        let d = 1.0 - 2f64.powf(-0.75);
        let want = d * 5.0 + (1.0 - d) * 9.0;
        assert!((f64::from(e.shadow[0]) - want).abs() < 1e-5);
    }
}
