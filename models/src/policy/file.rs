//! The policy file: one safetensors file holding the U-Net's weights (f32,
//! under the variable names of [`crate::nn::unet`]) and, under the metadata
//! key [`META_KEY`], a JSON [`PolicyMeta`] with everything needed to run
//! and to trace the weights: shapes, horizons, normalisers, schedule,
//! sampler, training options, and the training data's hash.
//!
//! [`TrainedPolicy::load`] refuses a missing or corrupt file, metadata that
//! contradicts itself, and missing, extra, mis-typed, mis-shaped or
//! non-finite tensors; every error names the file and the field or tensor.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor, Var};
use candle_nn::VarMap;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};

use super::PolicyError;
use super::dataset::Horizons;
use super::init::{NamedWeights, expected_shapes, unet_on, weights_by_name};
use super::normalizer::PolicyNormalizer;
use super::recipe::{DistillRecord, ImportRecord, TrainOptions, TrainSummary};
use super::schedule::{NoiseSchedule, SamplerSpec, ScheduleSpec};
use crate::nn::unet::{ConditionalUnet1d, UnetConfig};
use crate::obs::{ACTION_DIM, OBS_DIM};
use crate::planner::MAX_CHUNK;

/// The safetensors metadata key holding [`PolicyMeta`] as JSON.
pub const META_KEY: &str = "ndap_policy";
/// Bumped whenever the meaning of a field changes.
pub const FORMAT_VERSION: u32 = 1;

/// What a policy is, how to run it, and where it came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyMeta {
    pub format_version: u32,
    /// Task name, e.g. `push-t`.
    pub task: String,
    pub unet: UnetConfig,
    pub horizons: Horizons,
    pub obs_dim: usize,
    pub action_dim: usize,
    /// The planner rate of the training data (one observation and one
    /// action step per tick): the daemon refuses a `planner.rate_hz` other
    /// than this. Files written before it was recorded are all 10 Hz.
    #[serde(default = "crate::obs::legacy_planner_rate_hz")]
    pub planner_rate_hz: u32,
    pub normalizer: PolicyNormalizer,
    pub schedule: ScheduleSpec,
    /// How to sample this network (its timesteps and parameterisation).
    pub sampler: SamplerSpec,
    /// The options the (teacher) network was trained with.
    pub training: TrainOptions,
    pub training_summary: TrainSummary,
    /// Set on distilled students: the rounds that made them.
    pub distillation: Option<DistillRecord>,
    /// `TrajectorySet::content_hash` of the training demonstrations.
    pub data_hash: String,
    /// Expert episodes in the training set (before augmentation).
    pub n_demos: usize,
    /// How the training set was augmented from those episodes (applied in
    /// order; `data_hash` is the augmented set's). Older files: none.
    #[serde(default)]
    pub augmentation: Vec<crate::augment::Augmentation>,
    /// Practice files (the policy's own successful episodes,
    /// [`crate::practice`]) added after the demonstrations and before the
    /// augmentation. Older files: none.
    #[serde(default)]
    pub practice: Vec<crate::practice::PracticeRecord>,
    /// The support region R of the demonstrations (opaque JSON, set by the
    /// tool that computes it).
    pub support_region: Option<String>,
    /// The demonstrations' state tube (`crate::tube::StateTube` as JSON,
    /// set by the tool): NDAP's fallback test. Files written before it
    /// existed have none.
    #[serde(default)]
    pub state_tube: Option<String>,
    /// Set on networks trained elsewhere and converted (`ndap import
    /// lerobot`): where they came from. Their `training` and
    /// `training_summary` then describe no ndap run (zero steps).
    #[serde(default)]
    pub imported: Option<ImportRecord>,
}

impl PolicyMeta {
    /// The frame the network sees and writes in (its training's; a
    /// student's is its teacher's, an imported network's the table).
    pub fn frame(&self) -> crate::obs::ObsFrame {
        self.training.frame
    }

    /// The first inconsistency, as (field path, why).
    pub fn validate(&self) -> Result<(), (String, String)> {
        let f = |field: &str, what: String| Err((field.to_string(), what));
        if self.format_version != FORMAT_VERSION {
            return f(
                "format_version",
                format!(
                    "{} (this build reads {FORMAT_VERSION})",
                    self.format_version
                ),
            );
        }
        if let Err(e) = self.unet.validate() {
            return f("unet", e);
        }
        if let Err((field, what)) = self.horizons.validate() {
            return f(&format!("horizons.{field}"), what);
        }
        let h = &self.horizons;
        if h.horizon != self.unet.horizon {
            return f(
                "horizons.horizon",
                format!("{} but unet.horizon is {}", h.horizon, self.unet.horizon),
            );
        }
        if h.n_action_steps > MAX_CHUNK {
            return f(
                "horizons.n_action_steps",
                format!("{} exceeds the chunk size {MAX_CHUNK}", h.n_action_steps),
            );
        }
        // The planner builds observations with `obs::observation` and
        // writes pusher targets: other layouts cannot run here.
        if self.obs_dim != OBS_DIM {
            return f("obs_dim", format!("{} (expected {OBS_DIM})", self.obs_dim));
        }
        if self.action_dim != ACTION_DIM || self.unet.action_dim != ACTION_DIM {
            return f(
                "action_dim",
                format!(
                    "{} with unet.action_dim {} (expected {ACTION_DIM})",
                    self.action_dim, self.unet.action_dim
                ),
            );
        }
        if self.unet.global_cond_dim != h.n_obs_steps * self.obs_dim {
            return f(
                "unet.global_cond_dim",
                format!(
                    "{} but n_obs_steps × obs_dim is {}",
                    self.unet.global_cond_dim,
                    h.n_obs_steps * self.obs_dim
                ),
            );
        }
        if let Err(e) = self.normalizer.obs.check(self.obs_dim) {
            return f("normalizer.obs", e);
        }
        if let Err(e) = self.normalizer.action.check(self.action_dim) {
            return f("normalizer.action", e);
        }
        if let Err((field, what)) = self.schedule.validate() {
            return f(&format!("schedule.{field}"), what);
        }
        if let Err((field, what)) = self.sampler.validate(self.schedule.train_steps) {
            return f(&format!("sampler.{field}"), what);
        }
        Ok(())
    }

    pub fn noise_schedule(&self) -> NoiseSchedule {
        NoiseSchedule::new(&self.schedule)
    }
}

/// A policy in memory: its metadata and weights (the EMA weights, which
/// inference uses), plus the per-step losses when it was just trained.
pub struct TrainedPolicy {
    pub meta: PolicyMeta,
    pub weights: VarMap,
    /// Loss of every optimizer step (empty for a loaded file).
    pub losses: Vec<f32>,
}

impl std::fmt::Debug for TrainedPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TrainedPolicy")
            .field("meta", &self.meta)
            .field("losses", &self.losses.len())
            .finish_non_exhaustive()
    }
}

impl TrainedPolicy {
    /// The candle network over these weights.
    pub fn network(&self) -> Result<ConditionalUnet1d, PolicyError> {
        Ok(unet_on(&self.meta.unet, &self.weights)?)
    }

    /// Another sampler for the same network: an ε-network can be run by
    /// DDPM or by DDIM with any number of steps.
    pub fn with_sampler(mut self, sampler: SamplerSpec) -> Result<Self, PolicyError> {
        if sampler.parameterisation != self.meta.sampler.parameterisation {
            return Err(PolicyError::options(
                "sampler.parameterisation",
                "differs from what the network was trained to output",
            ));
        }
        if let Err((field, what)) = sampler.validate(self.meta.schedule.train_steps) {
            return Err(PolicyError::options(&format!("sampler.{field}"), what));
        }
        self.meta.sampler = sampler;
        Ok(self)
    }

    /// Writes the file (atomically: a temporary file renamed into place).
    pub fn save(&self, path: &Path) -> Result<(), PolicyError> {
        let p = path.display().to_string();
        if let Err((field, what)) = self.meta.validate() {
            return Err(PolicyError::Field {
                path: p,
                field,
                what,
            });
        }
        let weights = weights_by_name(&self.weights)?;
        let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = weights
            .into_iter()
            .map(|(k, (shape, v))| (k, shape, v.iter().flat_map(|x| x.to_le_bytes()).collect()))
            .collect();
        let views = bytes
            .iter()
            .map(|(k, shape, b)| {
                TensorView::new(Dtype::F32, shape.clone(), b)
                    .map(|v| (k.as_str(), v))
                    .map_err(|e| PolicyError::Tensor {
                        path: p.clone(),
                        name: k.clone(),
                        what: e.to_string(),
                    })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let json = serde_json::to_string(&self.meta).expect("metadata serialises");
        let meta = HashMap::from([(META_KEY.to_string(), json)]);
        let io = |source| PolicyError::Io {
            path: p.clone(),
            source,
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let tmp = path.with_extension("safetensors.tmp");
        safetensors::serialize_to_file(views, Some(meta), &tmp).map_err(|e| {
            PolicyError::Format {
                path: p.clone(),
                what: e.to_string(),
            }
        })?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    pub fn load(path: &Path) -> Result<Self, PolicyError> {
        let p = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| PolicyError::Io {
            path: p.clone(),
            source,
        })?;
        let format = |what: String| PolicyError::Format {
            path: p.clone(),
            what,
        };
        let field = |field: &str, what: String| PolicyError::Field {
            path: p.clone(),
            field: field.to_string(),
            what,
        };
        let json = crate::file_meta::metadata_json(&bytes, META_KEY).map_err(format)?;
        let value: serde_json::Value =
            serde_json::from_str(&json).map_err(|e| field(META_KEY, format!("not JSON: {e}")))?;
        // Check the version before the layout, so a newer file says so
        // instead of failing on a field this build does not know.
        match value.get("format_version").and_then(|v| v.as_u64()) {
            Some(v) if v == u64::from(FORMAT_VERSION) => {}
            Some(v) => {
                return Err(field(
                    "format_version",
                    format!("{v} (this build reads {FORMAT_VERSION})"),
                ));
            }
            None => return Err(field("format_version", "missing".into())),
        }
        let meta: PolicyMeta =
            serde_json::from_value(value).map_err(|e| field(META_KEY, e.to_string()))?;
        if let Err((f, what)) = meta.validate() {
            return Err(field(&f, what));
        }

        let st =
            SafeTensors::deserialize(&bytes).map_err(|e| format(format!("safetensors: {e}")))?;
        let tensor_err = |name: &str, what: String| PolicyError::Tensor {
            path: p.clone(),
            name: name.to_string(),
            what,
        };
        let expected = expected_shapes(&meta.unet);
        let mut names: Vec<String> = st.names().into_iter().map(String::from).collect();
        names.sort();
        if let Some(extra) = names.iter().find(|n| !expected.contains_key(*n)) {
            return Err(tensor_err(
                extra,
                "not a variable of the U-Net the metadata describes".into(),
            ));
        }
        let weights = VarMap::new();
        {
            let mut data = weights.data().lock().expect("varmap lock");
            for (name, shape) in &expected {
                let t = st
                    .tensor(name)
                    .map_err(|_| tensor_err(name, format!("missing (expected shape {shape:?})")))?;
                if t.dtype() != Dtype::F32 {
                    return Err(tensor_err(
                        name,
                        format!("dtype {:?}, expected F32", t.dtype()),
                    ));
                }
                if t.shape() != shape.as_slice() {
                    return Err(tensor_err(
                        name,
                        format!("shape {:?}, expected {shape:?}", t.shape()),
                    ));
                }
                let v: Vec<f32> = t
                    .data()
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
                    .collect();
                if v.iter().any(|x| !x.is_finite()) {
                    return Err(tensor_err(name, "holds NaN or Inf".into()));
                }
                let t = Tensor::from_vec(v, shape.as_slice(), &Device::Cpu)?;
                data.insert(name.clone(), Var::from_tensor(&t)?);
            }
        }
        Ok(Self {
            meta,
            weights,
            losses: Vec::new(),
        })
    }

    /// Weights by name, for [`crate::runtime::UnetRuntime::from_tensors`].
    pub fn tensors(&self) -> Result<NamedWeights, PolicyError> {
        Ok(weights_by_name(&self.weights)?)
    }
}
