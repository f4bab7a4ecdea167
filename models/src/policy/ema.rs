//! The exponential moving average of the weights that inference uses, as
//! Diffusion Policy's `EMAModel` (inv_gamma 1, power 0.75, max 0.9999,
//! update_after_step 0): the decay grows with the step count, so early
//! averages follow the fast-moving weights and late ones smooth them.

use std::collections::BTreeMap;

use candle_core::{Result, Tensor, Var};
use candle_nn::VarMap;

/// DP's `EMAModel.get_decay` for the `step`-th update (0-based).
pub fn ema_decay(step: u64, power: f64, max_value: f64) -> f64 {
    // DP: step = max(0, optimization_step − update_after_step − 1), decay 0
    // while step ≤ 0, so the first two updates copy the weights.
    let s = step.saturating_sub(1);
    if s == 0 {
        return 0.0;
    }
    let value = 1.0 - (1.0 + s as f64).powf(-power);
    value.clamp(0.0, max_value)
}

/// The averaged weights, by variable name (sorted, so updates are ordered).
pub struct Ema {
    pub power: f64,
    pub max_value: f64,
    updates: u64,
    shadow: BTreeMap<String, Tensor>,
}

impl Ema {
    /// Starts from a copy of the current weights.
    pub fn new(weights: &VarMap, power: f64, max_value: f64) -> Result<Self> {
        let data = weights.data().lock().expect("varmap lock");
        let shadow = data
            .iter()
            .map(|(k, v)| Ok((k.clone(), v.as_tensor().copy()?)))
            .collect::<Result<_>>()?;
        Ok(Self {
            power,
            max_value,
            updates: 0,
            shadow,
        })
    }

    /// The decay the next update uses.
    pub fn next_decay(&self) -> f64 {
        ema_decay(self.updates, self.power, self.max_value)
    }

    /// After an optimizer step: shadow ← d·shadow + (1 − d)·weights.
    pub fn update(&mut self, weights: &VarMap) -> Result<()> {
        let d = self.next_decay();
        let data = weights.data().lock().expect("varmap lock");
        for (name, avg) in self.shadow.iter_mut() {
            let w = data
                .get(name)
                .ok_or_else(|| candle_core::Error::Msg(format!("EMA: no variable `{name}`")))?
                .as_tensor();
            // `copy`/affine make fresh storage: the optimizer updates a Var's
            // storage in place, so sharing it would alias the average.
            // `detach`: the weights are variables, so without it every
            // average would record the op graph back to all earlier ones
            // and memory would grow with every step.
            let w = w.detach();
            *avg = if d == 0.0 {
                w.copy()?
            } else {
                ((&*avg * d)? + (w * (1.0 - d))?)?.detach()
            };
        }
        self.updates += 1;
        Ok(())
    }

    /// The averaged weights as a fresh VarMap.
    pub fn to_varmap(&self) -> Result<VarMap> {
        let vm = VarMap::new();
        {
            let mut data = vm.data().lock().expect("varmap lock");
            for (k, t) in &self.shadow {
                data.insert(k.clone(), Var::from_tensor(t)?);
            }
        }
        Ok(vm)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    #[test]
    fn decay_follows_dp_ema_model() {
        assert_eq!(ema_decay(0, 0.75, 0.9999), 0.0);
        assert_eq!(ema_decay(1, 0.75, 0.9999), 0.0);
        let d2 = ema_decay(2, 0.75, 0.9999);
        assert!((d2 - (1.0 - 2f64.powf(-0.75))).abs() < 1e-12, "{d2}");
        assert_eq!(ema_decay(1 << 40, 0.75, 0.9999), 0.9999);
    }

    #[test]
    fn the_average_tracks_the_weights() {
        let vm = VarMap::new();
        let w = vm
            .get(
                2,
                "w",
                candle_nn::Init::Const(1.0),
                DType::F32,
                &Device::Cpu,
            )
            .unwrap();
        let mut ema = Ema::new(&vm, 0.75, 0.9999).unwrap();
        let set = |v: f32| {
            let data = vm.data().lock().unwrap();
            data["w"]
                .set(&Tensor::new(&[v, v], &Device::Cpu).unwrap())
                .unwrap();
        };
        let avg = |e: &Ema| {
            e.to_varmap().unwrap().data().lock().unwrap()["w"]
                .as_tensor()
                .to_vec1::<f32>()
                .unwrap()[0]
        };
        set(3.0);
        ema.update(&vm).unwrap();
        assert_eq!(avg(&ema), 3.0, "the first update copies");
        set(5.0);
        ema.update(&vm).unwrap();
        set(9.0);
        ema.update(&vm).unwrap();
        let d = 1.0 - 2f64.powf(-0.75);
        let want = d * 5.0 + (1.0 - d) * 9.0;
        assert!((f64::from(avg(&ema)) - want).abs() < 1e-5);
        assert_eq!(w.to_vec1::<f32>().unwrap()[0], 9.0, "weights untouched");
    }
}
