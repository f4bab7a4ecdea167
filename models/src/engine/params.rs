//! The U-Net's parameters as one flat f32 vector, in
//! [`UnetConfig::param_shapes`] order, so AdamW, the EMA, the gradient
//! reduction and checkpoints are single loops over one slice.
//!
//! Convolution weights are stored tap-major, `[Cout][K][Cin]`, instead of
//! candle's `[Cout][Cin][K]`: the engine's im2col columns are tap-major so
//! each copy is one contiguous row (see `ops::im2col`). The
//! permutation happens only here, when weights cross to or from candle.

use std::collections::HashMap;

use candle_core::{Device, Tensor, Var};
use candle_nn::VarMap;

use crate::nn::unet::UnetConfig;

/// Where one named parameter lives in the flat vector.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParamSlot {
    pub name: String,
    /// candle's shape (`[Cout, Cin, K]` for a conv weight).
    pub shape: Vec<usize>,
    pub offset: usize,
    pub len: usize,
}

impl ParamSlot {
    pub fn range(&self) -> std::ops::Range<usize> {
        self.offset..self.offset + self.len
    }

    /// A conv weight with more than one tap is stored permuted.
    fn permuted(&self) -> bool {
        self.shape.len() == 3 && self.shape[2] > 1
    }
}

/// The layout of every parameter of one network shape.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParamLayout {
    pub slots: Vec<ParamSlot>,
    pub total: usize,
    by_name: HashMap<String, usize>,
}

impl ParamLayout {
    pub fn new(cfg: &UnetConfig) -> Self {
        let mut slots = Vec::new();
        let mut offset = 0;
        for (name, shape) in cfg.param_shapes() {
            let len = shape.iter().product();
            slots.push(ParamSlot {
                name,
                shape,
                offset,
                len,
            });
            offset += len;
        }
        let by_name = slots
            .iter()
            .enumerate()
            .map(|(i, s)| (s.name.clone(), i))
            .collect();
        Self {
            slots,
            total: offset,
            by_name,
        }
    }

    /// The slot of `name`.
    ///
    /// # Panics
    /// If the network has no such parameter (a bug in the graph builder).
    pub fn slot(&self, name: &str) -> &ParamSlot {
        &self.slots[*self
            .by_name
            .get(name)
            .unwrap_or_else(|| panic!("engine: no parameter `{name}`"))]
    }

    /// Copies candle-layout values of `slot` into engine layout.
    fn to_engine(slot: &ParamSlot, src: &[f32], dst: &mut [f32]) {
        if !slot.permuted() {
            dst.copy_from_slice(src);
            return;
        }
        let (co, ci, k) = (slot.shape[0], slot.shape[1], slot.shape[2]);
        for o in 0..co {
            for i in 0..ci {
                for kk in 0..k {
                    dst[(o * k + kk) * ci + i] = src[(o * ci + i) * k + kk];
                }
            }
        }
    }

    /// Copies engine-layout values of `slot` back to candle layout.
    pub fn to_candle(slot: &ParamSlot, src: &[f32], dst: &mut [f32]) {
        if !slot.permuted() {
            dst.copy_from_slice(src);
            return;
        }
        let (co, ci, k) = (slot.shape[0], slot.shape[1], slot.shape[2]);
        for o in 0..co {
            for i in 0..ci {
                for kk in 0..k {
                    dst[(o * ci + i) * k + kk] = src[(o * k + kk) * ci + i];
                }
            }
        }
    }

    /// The flat engine vector of a VarMap's weights; the error names a
    /// missing or mis-shaped variable.
    pub fn from_varmap(&self, vm: &VarMap) -> Result<Vec<f32>, String> {
        let data = vm.data().lock().expect("varmap lock");
        let mut out = vec![0.0; self.total];
        for s in &self.slots {
            let v = data
                .get(&s.name)
                .ok_or_else(|| format!("weights: no variable `{}`", s.name))?;
            if v.dims() != s.shape.as_slice() {
                return Err(format!(
                    "weights: `{}` is {:?}, the network needs {:?}",
                    s.name,
                    v.dims(),
                    s.shape
                ));
            }
            let vals: Vec<f32> = v
                .as_tensor()
                .flatten_all()
                .and_then(|t| t.to_vec1())
                .map_err(|e| format!("weights: `{}`: {e}", s.name))?;
            Self::to_engine(s, &vals, &mut out[s.range()]);
        }
        Ok(out)
    }

    /// A fresh VarMap holding `flat` (engine layout) under candle's names.
    pub fn to_varmap(&self, flat: &[f32]) -> candle_core::Result<VarMap> {
        let vm = VarMap::new();
        {
            let mut data = vm.data().lock().expect("varmap lock");
            for s in &self.slots {
                data.insert(s.name.clone(), Var::from_tensor(&self.tensor(s, flat)?)?);
            }
        }
        Ok(vm)
    }

    /// One slot of `flat` (engine layout; a gradient works too) as a candle
    /// tensor in candle's layout.
    pub fn tensor(&self, s: &ParamSlot, flat: &[f32]) -> candle_core::Result<Tensor> {
        let mut v = vec![0.0; s.len];
        Self::to_candle(s, &flat[s.range()], &mut v);
        Tensor::from_vec(v, s.shape.as_slice(), &Device::Cpu)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::unet::new_f32_cpu;

    #[test]
    fn varmap_round_trip_is_exact_and_conv_weights_are_tap_major() {
        let cfg = UnetConfig {
            down_dims: vec![8, 16],
            horizon: 8,
            n_groups: 4,
            step_embed_dim: 8,
            ..UnetConfig::default()
        };
        let vm = VarMap::new();
        let _m = new_f32_cpu(&cfg, &vm).unwrap();
        let layout = ParamLayout::new(&cfg);
        assert_eq!(layout.total, cfg.n_params());
        let flat = layout.from_varmap(&vm).unwrap();
        let back = layout.to_varmap(&flat).unwrap();
        let (a, b) = (vm.data().lock().unwrap(), back.data().lock().unwrap());
        for (name, v) in a.iter() {
            let d = (v.as_tensor() - b[name].as_tensor())
                .unwrap()
                .abs()
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            assert_eq!(d, 0.0, "{name}");
        }
        // One element checked by hand: w[o=1][i=2][kk=3] of a k=5 conv.
        let s = layout.slot("down_modules.0.0.blocks.1.block.0.weight");
        let (ci, k) = (s.shape[1], s.shape[2]);
        let w: Vec<f32> = a[&s.name]
            .as_tensor()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert_eq!(flat[s.offset + (k + 3) * ci + 2], w[(ci + 2) * k + 3]);
    }
}
