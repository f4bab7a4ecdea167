//! Seeded weight initialisation and weight-set plumbing for candle.
//!
//! candle's CPU device cannot be seeded (`set_seed` fails) and its
//! initialisers draw from the thread RNG, so a VarMap-built model differs
//! from run to run. [`seeded_varbuilder`] hands the model constructor a
//! backend that draws each variable from ChaCha8 seeded by (seed, variable
//! name). Seeding by name also makes the weights independent of the order
//! layers are built in.
//!
//! The initialiser is PyTorch's default layer init, which Diffusion
//! Policy's network starts from, rather than candle's: candle's `linear` and
//! `conv1d` ask for Kaiming-normal with the ReLU gain (std √2/√fan_in),
//! √6 times wider than PyTorch's `kaiming_uniform_(a = √5)` (uniform
//! ±1/√fan_in). With the wider init a small U-Net starts with an ε-loss
//! near 2.5 instead of about 1 and trains several times slower. Biases,
//! GroupNorm and explicit initialisers are drawn as asked.

use std::collections::BTreeMap;

use candle_core::{DType, Device, Result, Shape, Tensor, Var};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, VarBuilder, VarMap};
use rand::Rng;
use sha2::{Digest, Sha256};

use super::noise::GaussianRng;
use crate::nn::unet::{ConditionalUnet1d, UnetConfig};

/// A per-variable seed from the run's seed and the variable's name.
fn name_seed(seed: u64, name: &str) -> u64 {
    let mut h = Sha256::new();
    h.update(seed.to_le_bytes());
    h.update(name.as_bytes());
    u64::from_le_bytes(h.finalize()[..8].try_into().expect("8 bytes"))
}

/// Draws a tensor of `shape` from `init`, deterministically.
pub fn seeded_tensor(init: Init, shape: &Shape, seed: u64) -> Result<Tensor> {
    let n = shape.elem_count();
    let mut rng = GaussianRng::new(seed);
    let uniform = |rng: &mut GaussianRng, lo: f64, up: f64| -> Vec<f32> {
        (0..n)
            .map(|_| (lo + (up - lo) * rng.uniform().random::<f64>()) as f32)
            .collect()
    };
    let normal = |rng: &mut GaussianRng, mean: f64, std: f64| -> Vec<f32> {
        (0..n)
            .map(|_| (mean + std * f64::from(rng.draw())) as f32)
            .collect()
    };
    let data = match init {
        Init::Const(c) => vec![c as f32; n],
        Init::Uniform { lo, up } => uniform(&mut rng, lo, up),
        Init::Randn { mean, stdev } => normal(&mut rng, mean, stdev),
        Init::Kaiming { fan, .. } => {
            // PyTorch's default weight init (see the module docs).
            let bound = 1.0 / (fan.for_shape(shape) as f64).sqrt();
            uniform(&mut rng, -bound, bound)
        }
    };
    Tensor::from_vec(data, shape.clone(), &Device::Cpu)
}

/// Creates missing variables in a VarMap from the seeded initialiser;
/// existing ones are returned as they are (shape-checked), as VarMap does.
struct SeededBackend<'a> {
    map: &'a VarMap,
    seed: u64,
}

impl SimpleBackend for SeededBackend<'_> {
    fn get(&self, s: Shape, name: &str, h: Init, dtype: DType, dev: &Device) -> Result<Tensor> {
        let mut data = self.map.data().lock().expect("varmap lock");
        if let Some(v) = data.get(name) {
            if v.shape() != &s {
                candle_core::bail!("{name}: shape {:?}, expected {s:?}", v.shape());
            }
            return Ok(v.as_tensor().clone());
        }
        let t = seeded_tensor(h, &s, name_seed(self.seed, name))?
            .to_dtype(dtype)?
            .to_device(dev)?;
        let v = Var::from_tensor(&t)?;
        let out = v.as_tensor().clone();
        data.insert(name.to_string(), v);
        Ok(out)
    }

    fn get_unchecked(&self, name: &str, _dtype: DType, _dev: &Device) -> Result<Tensor> {
        candle_core::bail!("{name}: a seeded VarMap needs the shape")
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.map
            .data()
            .lock()
            .expect("varmap lock")
            .contains_key(name)
    }
}

/// A VarBuilder (f32, CPU) that fills `map` with seeded initial weights.
pub fn seeded_varbuilder(map: &VarMap, seed: u64) -> VarBuilder<'_> {
    VarBuilder::from_backend(
        Box::new(SeededBackend { map, seed }),
        DType::F32,
        Device::Cpu,
    )
}

/// A freshly initialised U-Net and its weights.
pub fn new_unet(cfg: &UnetConfig, seed: u64) -> Result<(ConditionalUnet1d, VarMap)> {
    let vm = VarMap::new();
    let net = ConditionalUnet1d::new(seeded_varbuilder(&vm, seed), cfg)?;
    Ok((net, vm))
}

/// The U-Net over existing weights (they must all be present).
pub fn unet_on(cfg: &UnetConfig, weights: &VarMap) -> Result<ConditionalUnet1d> {
    ConditionalUnet1d::new(
        VarBuilder::from_varmap(weights, DType::F32, &Device::Cpu),
        cfg,
    )
}

/// The variables a U-Net of `cfg` has, by name, with their shapes.
pub fn expected_shapes(cfg: &UnetConfig) -> BTreeMap<String, Vec<usize>> {
    cfg.param_shapes().into_iter().collect()
}

/// A deep copy of a weight set (the optimizer updates Vars in place, so a
/// student must not share storage with its teacher).
pub fn clone_varmap(vm: &VarMap) -> Result<VarMap> {
    let out = VarMap::new();
    {
        let src = vm.data().lock().expect("varmap lock");
        let mut dst = out.data().lock().expect("varmap lock");
        for (k, v) in src.iter() {
            dst.insert(k.clone(), Var::from_tensor(&v.as_tensor().copy()?)?);
        }
    }
    Ok(out)
}

/// Weights by name: (shape, row-major f32), sorted.
pub type NamedWeights = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// Every weight, sorted by name, as (shape, row-major f32).
pub fn weights_by_name(vm: &VarMap) -> Result<NamedWeights> {
    let data = vm.data().lock().expect("varmap lock");
    data.iter()
        .map(|(k, v)| {
            let t = v.as_tensor();
            Ok((
                k.clone(),
                (t.dims().to_vec(), t.flatten_all()?.to_vec1::<f32>()?),
            ))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeded_weights_depend_on_seed_and_name_only() {
        let draw = |seed, names: &[&str]| {
            let vm = VarMap::new();
            let vb = seeded_varbuilder(&vm, seed);
            for n in names {
                vb.get_with_hints((3, 4), n, candle_nn::init::DEFAULT_KAIMING_UNIFORM)
                    .unwrap();
            }
            weights_by_name(&vm).unwrap()
        };
        let a = draw(1, &["x", "y"]);
        assert_eq!(a, draw(1, &["y", "x"]), "order-independent");
        assert_ne!(a["x"], draw(2, &["x"])["x"]);
        assert_ne!(a["x"].1, a["y"].1);
        // PyTorch's default: uniform ±1/√fan_in, fan-in 4.
        let v = &a["x"].1;
        assert!(v.iter().all(|v| v.abs() <= 0.5));
        assert!(
            v.iter().any(|v| v.abs() > 0.3),
            "spread over the range: {v:?}"
        );
    }
}
