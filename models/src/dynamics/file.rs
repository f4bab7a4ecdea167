//! The dynamics model on disk: one safetensors file with the MLP's layers
//! (`layers.{i}.weight` `[out × in]`, `layers.{i}.bias` `[out]`, f32) and a
//! JSON metadata entry `ndap_dynamics` ([`DynamicsMeta`]) that says what the
//! numbers mean: state layout, feature version, normaliser, layer sizes and
//! where the training data came from.
//!
//! Loading checks the file against what the caller expects
//! ([`DynamicsSpec`]) and refuses a mismatch, naming both sides: a model fed
//! a state in another layout, or normalised differently, would predict
//! garbage without any error.

use std::collections::HashMap;
use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};

use super::DynamicsError;
use super::features::{
    ACTION_LAYOUT, CONTACT_GATE_MM, FEAT_DIM, FEATURE_NAMES, FEATURE_VERSION, OUT_DIM,
    RESIDUAL_NAMES, STATE_LAYOUT,
};
use super::norm::{NORMALISER_KIND, Normaliser};
use crate::obs::PLANNER_RATE_HZ;

const META_KEY: &str = "ndap_dynamics";
/// The `format` field of every dynamics file.
pub const FORMAT: &str = "ndap-dynamics-mlp";
/// The only activation the runtime implements.
pub const ACTIVATION: &str = "relu";

/// What a caller expects of a model file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DynamicsSpec {
    pub state_layout: String,
    pub action_layout: String,
    pub feature_version: u32,
    pub normaliser_kind: String,
    pub planner_rate_hz: u32,
}

impl DynamicsSpec {
    /// What this build's feature transform and runtime implement.
    pub fn current() -> Self {
        Self {
            state_layout: STATE_LAYOUT.into(),
            action_layout: ACTION_LAYOUT.into(),
            feature_version: FEATURE_VERSION,
            normaliser_kind: NORMALISER_KIND.into(),
            planner_rate_hz: PLANNER_RATE_HZ,
        }
    }
}

/// How the weights were made (reproducibility; not checked on load).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct TrainingMeta {
    /// [`crate::data::TrajectorySet::content_hash`] of the training set.
    pub data_hash: String,
    pub data_kind: String,
    pub data_episodes: usize,
    pub train_transitions: usize,
    pub val_episodes: usize,
    pub seed: u64,
    pub steps: usize,
    pub batch: usize,
    pub rollout_steps: usize,
    pub lr: f64,
    pub weight_decay: f64,
    /// The loss unit: mean squared one-step keypoint (+ weighted pusher)
    /// displacement of the training data, mm².
    pub loss_scale_mm2: f64,
    pub final_train_loss: f64,
    /// Rollout loss on the held-out episodes, and the zero-motion
    /// baseline's, in the same unit (None when no episode was held out:
    /// JSON has no NaN, so a NaN here would not load back).
    pub val_loss: Option<f64>,
    pub val_baseline_loss: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DynamicsMeta {
    pub format: String,
    pub state_layout: String,
    pub action_layout: String,
    pub feature_version: u32,
    pub feature_names: String,
    pub residual_names: String,
    /// The contact gate's radius, mm (part of the feature transform).
    pub contact_gate_mm: f32,
    pub normaliser: Normaliser,
    /// Widths from input to output, e.g. `[6, 256, 256, 5]`.
    pub layer_sizes: Vec<usize>,
    pub activation: String,
    pub planner_rate_hz: u32,
    pub training: TrainingMeta,
}

/// One linear layer: `y = x · Wᵀ + b`, `W` row-major `[out × in]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Linear {
    pub in_dim: usize,
    pub out_dim: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

/// A dynamics MLP: ReLU between layers, none after the last.
#[derive(Debug, Clone, PartialEq)]
pub struct DynamicsWeights {
    pub meta: DynamicsMeta,
    pub layers: Vec<Linear>,
}

impl DynamicsWeights {
    /// A fresh MLP with the given hidden widths, initialised like PyTorch's
    /// `nn.Linear` (uniform ±1/√in for weights and biases), from `seed`.
    /// The last layer is scaled by 0.1 so an untrained model predicts close
    /// to the mean residual, a sane start for a rollout loss.
    pub fn random_init(hidden: &[usize], normaliser: Normaliser, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut sizes = vec![FEAT_DIM];
        sizes.extend_from_slice(hidden);
        sizes.push(OUT_DIM);
        let n = sizes.len() - 1;
        let layers = (0..n)
            .map(|i| {
                let (fan_in, out) = (sizes[i], sizes[i + 1]);
                let bound = 1.0 / (fan_in as f32).sqrt();
                let scale = if i + 1 == n { 0.1 } else { 1.0 };
                let mut draw = || rng.random_range(-bound..bound) * scale;
                Linear {
                    in_dim: fan_in,
                    out_dim: out,
                    weight: (0..out * fan_in).map(|_| draw()).collect(),
                    bias: (0..out).map(|_| draw()).collect(),
                }
            })
            .collect();
        Self {
            meta: DynamicsMeta {
                format: FORMAT.into(),
                state_layout: STATE_LAYOUT.into(),
                action_layout: ACTION_LAYOUT.into(),
                feature_version: FEATURE_VERSION,
                feature_names: FEATURE_NAMES.into(),
                residual_names: RESIDUAL_NAMES.into(),
                contact_gate_mm: CONTACT_GATE_MM,
                normaliser,
                layer_sizes: sizes,
                activation: ACTIVATION.into(),
                planner_rate_hz: PLANNER_RATE_HZ,
                training: TrainingMeta::default(),
            },
            layers,
        }
    }

    /// Multiply-adds per sample per forward pass (FLOPs = 2 × this).
    pub fn macs_per_sample(&self) -> usize {
        self.layers.iter().map(|l| l.in_dim * l.out_dim).sum()
    }

    pub fn save(&self, path: &Path) -> Result<(), DynamicsError> {
        let p = path.display().to_string();
        self.check_shapes().map_err(|what| DynamicsError::Format {
            path: p.clone(),
            what,
        })?;
        let bytes = |v: &[f32]| -> Vec<u8> { v.iter().flat_map(|x| x.to_le_bytes()).collect() };
        let mut buffers: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        for (i, l) in self.layers.iter().enumerate() {
            buffers.push((
                format!("layers.{i}.weight"),
                vec![l.out_dim, l.in_dim],
                bytes(&l.weight),
            ));
            buffers.push((format!("layers.{i}.bias"), vec![l.out_dim], bytes(&l.bias)));
        }
        let views: Vec<(String, TensorView<'_>)> = buffers
            .iter()
            .map(|(name, shape, b)| {
                let view =
                    TensorView::new(Dtype::F32, shape.clone(), b).expect("shape matches bytes");
                (name.clone(), view)
            })
            .collect();
        let meta = HashMap::from([(
            META_KEY.to_string(),
            serde_json::to_string(&self.meta).expect("metadata serialises"),
        )]);
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| DynamicsError::Io {
                path: p.clone(),
                source,
            })?;
        }
        safetensors::serialize_to_file(views, Some(meta), path).map_err(|e| DynamicsError::Format {
            path: p,
            what: e.to_string(),
        })
    }

    /// Reads a model file and checks it against `expect`.
    pub fn load(path: &Path, expect: &DynamicsSpec) -> Result<Self, DynamicsError> {
        let p = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| DynamicsError::Io {
            path: p.clone(),
            source,
        })?;
        let bad = |what: String| DynamicsError::Format {
            path: p.clone(),
            what,
        };
        let meta: DynamicsMeta = crate::file_meta::metadata(&bytes, META_KEY).map_err(bad)?;
        check_meta(&meta, expect, &p)?;
        let st = SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
        let sizes = &meta.layer_sizes;
        let mut layers = Vec::with_capacity(sizes.len() - 1);
        for i in 0..sizes.len() - 1 {
            let (fan_in, out) = (sizes[i], sizes[i + 1]);
            let get = |name: String, shape: Vec<usize>| -> Result<Vec<f32>, DynamicsError> {
                let t = st
                    .tensor(&name)
                    .map_err(|_| bad(format!("missing tensor `{name}`")))?;
                if t.dtype() != Dtype::F32 || t.shape() != shape.as_slice() {
                    return Err(bad(format!(
                        "tensor `{name}` is {:?} {:?}, but metadata layer_sizes say F32 {shape:?}",
                        t.dtype(),
                        t.shape()
                    )));
                }
                let v: Vec<f32> = t
                    .data()
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                    .collect();
                if let Some(j) = v.iter().position(|x| !x.is_finite()) {
                    return Err(bad(format!("tensor `{name}`[{j}] is not finite")));
                }
                Ok(v)
            };
            layers.push(Linear {
                in_dim: fan_in,
                out_dim: out,
                weight: get(format!("layers.{i}.weight"), vec![out, fan_in])?,
                bias: get(format!("layers.{i}.bias"), vec![out])?,
            });
        }
        Ok(Self { meta, layers })
    }

    fn check_shapes(&self) -> Result<(), String> {
        let s = &self.meta.layer_sizes;
        if s.len() != self.layers.len() + 1 {
            return Err(format!(
                "layer_sizes {s:?} does not fit {} layers",
                self.layers.len()
            ));
        }
        for (i, l) in self.layers.iter().enumerate() {
            if l.in_dim != s[i]
                || l.out_dim != s[i + 1]
                || l.weight.len() != l.in_dim * l.out_dim
                || l.bias.len() != l.out_dim
            {
                return Err(format!("layers.{i} does not match layer_sizes {s:?}"));
            }
        }
        Ok(())
    }
}

/// Compares a file's metadata with the caller's expectations.
fn check_meta(meta: &DynamicsMeta, expect: &DynamicsSpec, path: &str) -> Result<(), DynamicsError> {
    let mismatch = |field: &str, found: String, expected: String| DynamicsError::Mismatch {
        path: path.into(),
        field: field.into(),
        found,
        expected,
    };
    if meta.format != FORMAT {
        return Err(mismatch("format", meta.format.clone(), FORMAT.into()));
    }
    if meta.state_layout != expect.state_layout {
        return Err(mismatch(
            "state_layout",
            meta.state_layout.clone(),
            expect.state_layout.clone(),
        ));
    }
    if meta.action_layout != expect.action_layout {
        return Err(mismatch(
            "action_layout",
            meta.action_layout.clone(),
            expect.action_layout.clone(),
        ));
    }
    if meta.feature_version != expect.feature_version {
        return Err(mismatch(
            "feature_version",
            meta.feature_version.to_string(),
            expect.feature_version.to_string(),
        ));
    }
    if meta.contact_gate_mm != CONTACT_GATE_MM {
        return Err(mismatch(
            "contact_gate_mm",
            meta.contact_gate_mm.to_string(),
            CONTACT_GATE_MM.to_string(),
        ));
    }
    if meta.planner_rate_hz != expect.planner_rate_hz {
        return Err(mismatch(
            "planner_rate_hz",
            meta.planner_rate_hz.to_string(),
            expect.planner_rate_hz.to_string(),
        ));
    }
    if meta.normaliser.kind != expect.normaliser_kind {
        return Err(mismatch(
            "normaliser.kind",
            meta.normaliser.kind.clone(),
            expect.normaliser_kind.clone(),
        ));
    }
    meta.normaliser
        .validate()
        .map_err(|what| DynamicsError::Format {
            path: path.into(),
            what,
        })?;
    if meta.activation != ACTIVATION {
        return Err(mismatch(
            "activation",
            meta.activation.clone(),
            ACTIVATION.into(),
        ));
    }
    let s = &meta.layer_sizes;
    if s.len() < 2 || s[0] != FEAT_DIM || s[s.len() - 1] != OUT_DIM || s.contains(&0) {
        return Err(mismatch(
            "layer_sizes",
            format!("{s:?}"),
            format!("[{FEAT_DIM}, hidden.., {OUT_DIM}] with nonzero widths"),
        ));
    }
    Ok(())
}
