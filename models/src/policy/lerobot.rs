//! LeRobot diffusion-policy checkpoints into ndap's policy file
//! (`ndap import lerobot`; docs/lerobot.md).
//!
//! A LeRobot checkpoint directory (`policy.save_pretrained` plus the
//! pre-processor's `save_pretrained`) holds `config.json`,
//! `model.safetensors` (the U-Net under `diffusion.unet.`) and the
//! normaliser: `policy_preprocessor.json`, whose normaliser step names a
//! `state_file` of `<feature>.min` / `<feature>.max` tensors.
//!
//! What the conversion does, once, so nothing changes at run time:
//! - tensor names: `conv1`/`conv2` → `blocks.0`/`blocks.1`, the bare
//!   down-sampling conv `down_modules.i.2` → `down_modules.i.2.conv`, the
//!   up-sampler `up_modules.j.2` → `up_modules.j.2.conv_transpose`
//!   ([`UpsampleKind::ConvTranspose`]);
//! - conditioning order: LeRobot concatenates `[step embedding, (state,
//!   environment_state) per observation step, oldest first]`; ndap's
//!   observation is `[9 keypoints, pusher]` ([`crate::obs::observation`]).
//!   The columns of every FiLM encoder are permuted so the network reads
//!   ndap's order;
//! - the normaliser: LeRobot's min/max statistics in ndap's observation
//!   order, with LeRobot's rule for constant dimensions
//!   ([`ConstantRule::Lerobot`]); an `IDENTITY` feature becomes the [−1, 1]
//!   box, which that rule maps onto itself;
//! - the scheduler (DDPM or DDIM, steps, spacing, clipping) into
//!   [`ScheduleSpec`] and [`SamplerSpec`].
//!
//! Anything ndap cannot run as LeRobot would is refused with the file and
//! the field named: images, another observation layout, horizons ndap's
//! planner cannot execute, other schedulers, β schedules or
//! parameterisations, FiLM without scale, GroupNorm groups other than the
//! 8 LeRobot's final block is hard-coded to, missing normaliser files.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor, Var};
use candle_nn::VarMap;
use safetensors::tensor::{Dtype, SafeTensors};
use serde_json::Value;

use super::dataset::Horizons;
use super::file::{FORMAT_VERSION, PolicyMeta, TrainedPolicy};
use super::normalizer::{ConstantRule, LEROBOT_EPS, MinMaxNormalizer, PolicyNormalizer};
use super::schedule::{BetaSchedule, Parameterisation, SamplerKind, SamplerSpec, ScheduleSpec};
use super::train::{TrainOptions, TrainSummary};
use crate::nn::unet::{UnetConfig, UpsampleKind};
use crate::obs::{ACTION_DIM, OBS_DIM};

/// LeRobot's feature names for Push-T from state (as its `pusht`
/// environment and datasets use them).
pub const STATE_KEY: &str = "observation.state";
pub const ENV_STATE_KEY: &str = "observation.environment_state";
pub const ACTION_KEY: &str = "action";
/// `observation.state`: the pusher, x and y (mm).
pub const STATE_DIM: usize = 2;
/// `observation.environment_state`: the block's 9 keypoints, x and y
/// interleaved, in [`crate::obs::observation`]'s order (mm).
pub const ENV_STATE_DIM: usize = 18;
/// LeRobot's final Conv1dBlock uses this many GroupNorm groups whatever
/// `n_groups` says; ndap's uses `n_groups`, so only this value converts.
pub const LEROBOT_FINAL_GROUPS: usize = 8;
/// Prefix of the U-Net's tensors in `model.safetensors`.
pub const UNET_PREFIX: &str = "diffusion.unet.";

pub use super::recipe::ImportRecord;

/// A refused or unreadable checkpoint: the file, and the field or tensor.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    #[error("{path}: {what}")]
    File { path: String, what: String },
    #[error("{path}: field `{field}`: {what}")]
    Field {
        path: String,
        field: String,
        what: String,
    },
    #[error("{path}: tensor `{name}`: {what}")]
    Tensor {
        path: String,
        name: String,
        what: String,
    },
    #[error("converted policy: {0}")]
    Policy(#[from] super::PolicyError),
}

fn field_err(path: &Path, field: &str, what: impl Into<String>) -> ImportError {
    ImportError::Field {
        path: path.display().to_string(),
        field: field.into(),
        what: what.into(),
    }
}

fn file_err(path: &Path, what: impl Into<String>) -> ImportError {
    ImportError::File {
        path: path.display().to_string(),
        what: what.into(),
    }
}

fn read_json(path: &Path) -> Result<Value, ImportError> {
    let text = std::fs::read_to_string(path).map_err(|e| file_err(path, e.to_string()))?;
    serde_json::from_str(&text).map_err(|e| file_err(path, format!("not JSON: {e}")))
}

/// Typed access to `config.json`, every error naming the field.
struct Config<'a> {
    path: &'a Path,
    v: &'a Value,
}

impl Config<'_> {
    fn get(&self, field: &str) -> Result<&Value, ImportError> {
        self.v
            .get(field)
            .ok_or_else(|| field_err(self.path, field, "missing"))
    }

    fn usize(&self, field: &str) -> Result<usize, ImportError> {
        self.get(field)?
            .as_u64()
            .map(|v| v as usize)
            .ok_or_else(|| field_err(self.path, field, "expected a non-negative integer"))
    }

    fn str(&self, field: &str) -> Result<&str, ImportError> {
        self.get(field)?
            .as_str()
            .ok_or_else(|| field_err(self.path, field, "expected a string"))
    }

    fn bool(&self, field: &str) -> Result<bool, ImportError> {
        self.get(field)?
            .as_bool()
            .ok_or_else(|| field_err(self.path, field, "expected true or false"))
    }

    fn f64(&self, field: &str) -> Result<f64, ImportError> {
        self.get(field)?
            .as_f64()
            .ok_or_else(|| field_err(self.path, field, "expected a number"))
    }

    fn usizes(&self, field: &str) -> Result<Vec<usize>, ImportError> {
        let bad = || field_err(self.path, field, "expected a list of non-negative integers");
        self.get(field)?
            .as_array()
            .ok_or_else(bad)?
            .iter()
            .map(|x| x.as_u64().map(|v| v as usize).ok_or_else(bad))
            .collect()
    }

    /// `features` (`input_features` / `output_features`): name → (type, shape).
    fn features(&self, field: &str) -> Result<BTreeMap<String, (String, Vec<usize>)>, ImportError> {
        let obj = self
            .get(field)?
            .as_object()
            .ok_or_else(|| field_err(self.path, field, "expected an object of features"))?;
        let mut out = BTreeMap::new();
        for (name, f) in obj {
            let fname = format!("{field}.{name}");
            let ty = f
                .get("type")
                .and_then(Value::as_str)
                .ok_or_else(|| field_err(self.path, &format!("{fname}.type"), "missing"))?;
            let shape = f
                .get("shape")
                .and_then(Value::as_array)
                .and_then(|a| a.iter().map(|x| x.as_u64().map(|v| v as usize)).collect())
                .ok_or_else(|| {
                    field_err(
                        self.path,
                        &format!("{fname}.shape"),
                        "expected a list of sizes",
                    )
                })?;
            out.insert(name.clone(), (ty.to_string(), shape));
        }
        Ok(out)
    }
}

/// What the conversion read from `config.json`.
#[derive(Debug, Clone)]
struct Parsed {
    unet: UnetConfig,
    horizons: Horizons,
    schedule: ScheduleSpec,
    sampler: SamplerSpec,
    scheduler_type: String,
}

fn parse_config(path: &Path, v: &Value) -> Result<Parsed, ImportError> {
    let c = Config { path, v };
    let ty = c.str("type")?;
    if ty != "diffusion" {
        return Err(field_err(
            path,
            "type",
            format!("`{ty}`: only LeRobot's `diffusion` policy converts"),
        ));
    }

    // Observation layout: exactly Push-T's state-only features.
    let inputs = c.features("input_features")?;
    if let Some((name, (t, _))) = inputs.iter().find(|(_, (t, _))| t == "VISUAL") {
        return Err(field_err(
            path,
            &format!("input_features.{name}"),
            format!(
                "type {t}: image inputs are not supported (ndap's policies run from \
                 state: `{STATE_KEY}` [{STATE_DIM}] and `{ENV_STATE_KEY}` [{ENV_STATE_DIM}])"
            ),
        ));
    }
    let want_in = [
        (STATE_KEY, "STATE", STATE_DIM),
        (ENV_STATE_KEY, "ENV", ENV_STATE_DIM),
    ];
    for (name, (t, shape)) in &inputs {
        match want_in.iter().find(|(n, _, _)| n == name) {
            None => {
                return Err(field_err(
                    path,
                    &format!("input_features.{name}"),
                    format!(
                        "not part of the Push-T state layout (expected exactly `{STATE_KEY}` \
                         [{STATE_DIM}] and `{ENV_STATE_KEY}` [{ENV_STATE_DIM}])"
                    ),
                ));
            }
            Some(&(_, wt, wd)) if t != wt || shape.as_slice() != [wd] => {
                return Err(field_err(
                    path,
                    &format!("input_features.{name}"),
                    format!("type {t} shape {shape:?}, expected type {wt} shape [{wd}]"),
                ));
            }
            Some(_) => {}
        }
    }
    if let Some((n, _, _)) = want_in.iter().find(|(n, _, _)| !inputs.contains_key(*n)) {
        return Err(field_err(
            path,
            &format!("input_features.{n}"),
            "missing (the Push-T state layout needs both observation features)",
        ));
    }
    let outputs = c.features("output_features")?;
    match outputs.get(ACTION_KEY) {
        Some((t, shape))
            if outputs.len() == 1 && t == "ACTION" && shape.as_slice() == [ACTION_DIM] => {}
        _ => {
            return Err(field_err(
                path,
                "output_features",
                format!(
                    "{outputs:?}: expected exactly `{ACTION_KEY}` of type ACTION, shape [{ACTION_DIM}]"
                ),
            ));
        }
    }

    // Horizons.
    let horizons = Horizons {
        n_obs_steps: c.usize("n_obs_steps")?,
        horizon: c.usize("horizon")?,
        n_action_steps: c.usize("n_action_steps")?,
    };
    if let Err((f, what)) = horizons.validate() {
        return Err(field_err(path, f, what));
    }
    if horizons.n_action_steps > crate::planner::MAX_CHUNK {
        return Err(field_err(
            path,
            "n_action_steps",
            format!(
                "{} exceeds ndap's action chunk of {}",
                horizons.n_action_steps,
                crate::planner::MAX_CHUNK
            ),
        ));
    }

    // The U-Net.
    let down_dims = c.usizes("down_dims")?;
    let n_groups = c.usize("n_groups")?;
    if n_groups != LEROBOT_FINAL_GROUPS {
        return Err(field_err(
            path,
            "n_groups",
            format!(
                "{n_groups}: LeRobot's final block always uses {LEROBOT_FINAL_GROUPS} groups \
                 and ndap's uses n_groups, so only {LEROBOT_FINAL_GROUPS} converts exactly"
            ),
        ));
    }
    if !c.bool("use_film_scale_modulation")? {
        return Err(field_err(
            path,
            "use_film_scale_modulation",
            "false: ndap's FiLM has both scale and bias (true)",
        ));
    }
    let unet = UnetConfig {
        action_dim: ACTION_DIM,
        horizon: horizons.horizon,
        global_cond_dim: horizons.n_obs_steps * OBS_DIM,
        down_dims,
        kernel_size: c.usize("kernel_size")?,
        n_groups,
        step_embed_dim: c.usize("diffusion_step_embed_dim")?,
        upsample: UpsampleKind::ConvTranspose,
    };
    if let Err(e) = unet.validate() {
        // UnetConfig's messages name its own fields; say which config field.
        let field = if e.starts_with("horizon") {
            "horizon"
        } else if e.starts_with("down_dims") {
            "down_dims"
        } else if e.starts_with("kernel_size") {
            "kernel_size"
        } else if e.starts_with("step_embed_dim") {
            "diffusion_step_embed_dim"
        } else {
            "down_dims"
        };
        return Err(field_err(path, field, e));
    }

    // Scheduler.
    let beta = c.str("beta_schedule")?;
    if beta != "squaredcos_cap_v2" {
        return Err(field_err(
            path,
            "beta_schedule",
            format!("`{beta}`: ndap implements squaredcos_cap_v2 only"),
        ));
    }
    let prediction = c.str("prediction_type")?;
    if prediction != "epsilon" {
        return Err(field_err(
            path,
            "prediction_type",
            format!("`{prediction}`: ndap runs epsilon networks from LeRobot"),
        ));
    }
    let clip_sample = c.bool("clip_sample")?;
    if clip_sample {
        let r = c.f64("clip_sample_range")?;
        if r != 1.0 {
            return Err(field_err(
                path,
                "clip_sample_range",
                format!("{r}: ndap clips x̂₀ to [−1, 1] (1.0)"),
            ));
        }
    }
    let train_steps = c.usize("num_train_timesteps")?;
    let schedule = ScheduleSpec {
        beta_schedule: BetaSchedule::SquaredcosCapV2,
        train_steps,
        max_beta: 0.999,
    };
    if let Err((_, what)) = schedule.validate() {
        return Err(field_err(path, "num_train_timesteps", what));
    }
    // LeRobot runs `num_inference_steps` (null: as many as training had)
    // with diffusers' default "leading" spacing: i·⌊T/N⌋ for i = N−1 … 0.
    let steps = match c.get("num_inference_steps")? {
        Value::Null => train_steps,
        v => v.as_u64().map(|v| v as usize).ok_or_else(|| {
            field_err(
                path,
                "num_inference_steps",
                "expected null or a positive integer",
            )
        })?,
    };
    if steps == 0 || steps > train_steps {
        return Err(field_err(
            path,
            "num_inference_steps",
            format!("{steps} is outside 1..={train_steps} (num_train_timesteps)"),
        ));
    }
    let scheduler_type = c.str("noise_scheduler_type")?.to_string();
    let kind = match scheduler_type.as_str() {
        "DDPM" => SamplerKind::Ddpm,
        "DDIM" => SamplerKind::Ddim,
        other => {
            return Err(field_err(
                path,
                "noise_scheduler_type",
                format!("`{other}`: expected DDPM or DDIM"),
            ));
        }
    };
    let ratio = train_steps / steps;
    let sampler = SamplerSpec {
        kind,
        timesteps: (0..steps).rev().map(|i| i * ratio).collect(),
        parameterisation: Parameterisation::Epsilon,
        clip_sample,
    };
    Ok(Parsed {
        unet,
        horizons,
        schedule,
        sampler,
        scheduler_type,
    })
}

/// LeRobot's U-Net tensor name (without the prefix) → ndap's.
pub fn rename(lerobot: &str) -> String {
    let mut parts: Vec<&str> = lerobot.split('.').collect();
    // `<block>.conv1.` / `.conv2.` → `.blocks.0.` / `.blocks.1.`
    let mut out: Vec<String> = Vec::with_capacity(parts.len() + 1);
    let is_sampler = matches!(parts.first(), Some(&"down_modules" | &"up_modules"))
        && parts.len() == 4
        && parts[2] == "2";
    if is_sampler {
        let tail = parts.pop().expect("4 parts");
        out.extend(parts.iter().map(|s| s.to_string()));
        out.push(if lerobot.starts_with("down_modules") {
            "conv".into()
        } else {
            "conv_transpose".into()
        });
        out.push(tail.into());
        return out.join(".");
    }
    for p in parts {
        match p {
            "conv1" => out.extend(["blocks".into(), "0".into()]),
            "conv2" => out.extend(["blocks".into(), "1".into()]),
            _ => out.push(p.into()),
        }
    }
    out.join(".")
}

/// For ndap conditioning column `j` (`0..n_obs·OBS_DIM`), LeRobot's column
/// (both after the step embedding). Per observation step, ndap has the 18
/// keypoint coordinates then the pusher's 2; LeRobot has `state` (the
/// pusher) then `environment_state` (the keypoints).
pub fn lerobot_cond_column(j: usize) -> usize {
    let (step, i) = (j / OBS_DIM, j % OBS_DIM);
    let per_step = STATE_DIM + ENV_STATE_DIM;
    step * per_step
        + if i < ENV_STATE_DIM {
            STATE_DIM + i
        } else {
            i - ENV_STATE_DIM
        }
}

/// Reads f32 tensors of a safetensors file: name → (shape, values).
type Host = HashMap<String, (Vec<usize>, Vec<f32>)>;

fn read_safetensors(path: &Path) -> Result<(Host, Vec<u8>), ImportError> {
    let bytes = std::fs::read(path).map_err(|e| file_err(path, e.to_string()))?;
    let st = SafeTensors::deserialize(&bytes)
        .map_err(|e| file_err(path, format!("not a safetensors file: {e}")))?;
    let mut out = HashMap::new();
    for (name, view) in st.tensors() {
        let values: Vec<f32> = match view.dtype() {
            Dtype::F32 => view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect(),
            // LeRobot keeps step counters and similar as integers; nothing
            // ndap reads is one, so they are skipped, not converted.
            Dtype::I64 | Dtype::I32 | Dtype::BOOL => continue,
            other => {
                return Err(ImportError::Tensor {
                    path: path.display().to_string(),
                    name,
                    what: format!("dtype {other:?}, expected F32"),
                });
            }
        };
        out.insert(name, (view.shape().to_vec(), values));
    }
    Ok((out, bytes))
}

/// The pre-processor's normaliser step: its statistics file and the
/// normalisation mode of each of the three features.
struct NormStep {
    state_file: PathBuf,
    modes: BTreeMap<&'static str, String>,
}

/// Reads the normaliser step of `policy_preprocessor.json`: the step that
/// runs decides the modes (its `norm_map`, keyed by feature type; a type
/// it does not list is IDENTITY, as LeRobot treats it).
fn normalizer_step(dir: &Path) -> Result<NormStep, ImportError> {
    let pre = dir.join("policy_preprocessor.json");
    if !pre.exists() {
        return Err(file_err(
            &pre,
            "missing: LeRobot writes the normaliser's statistics with the pre-processor \
             (`preprocessor.save_pretrained(dir)`), and ndap needs them",
        ));
    }
    let v = read_json(&pre)?;
    let steps = v
        .get("steps")
        .and_then(Value::as_array)
        .ok_or_else(|| field_err(&pre, "steps", "missing or not a list"))?;
    let Some((i, step)) = steps.iter().enumerate().find(|(_, s)| {
        s.get("registry_name").and_then(Value::as_str) == Some("normalizer_processor")
    }) else {
        return Err(field_err(
            &pre,
            "steps",
            "no `normalizer_processor` step: the checkpoint has no normaliser",
        ));
    };
    let f = |name: &str| format!("steps[{i}].{name}");
    let file = step
        .get("state_file")
        .and_then(Value::as_str)
        .ok_or_else(|| field_err(&pre, &f("state_file"), "missing: no statistics"))?;
    let cfg = step
        .get("config")
        .ok_or_else(|| field_err(&pre, &f("config"), "missing"))?;
    let eps = cfg
        .get("eps")
        .and_then(Value::as_f64)
        .ok_or_else(|| field_err(&pre, &f("config.eps"), "missing or not a number"))?;
    if (eps as f32) != LEROBOT_EPS {
        return Err(field_err(
            &pre,
            &f("config.eps"),
            format!("{eps}: ndap implements LeRobot's rule with eps {LEROBOT_EPS}"),
        ));
    }
    let map = cfg
        .get("norm_map")
        .and_then(Value::as_object)
        .ok_or_else(|| field_err(&pre, &f("config.norm_map"), "missing or not an object"))?;
    let mut modes = BTreeMap::new();
    for (name, ftype) in [
        (STATE_KEY, "STATE"),
        (ENV_STATE_KEY, "ENV"),
        (ACTION_KEY, "ACTION"),
    ] {
        let field = f(&format!("config.norm_map.{ftype}"));
        let mode = match map.get(ftype) {
            None => "IDENTITY".to_string(),
            Some(m) => m
                .as_str()
                .ok_or_else(|| field_err(&pre, &field, "expected a string"))?
                .to_string(),
        };
        if mode != "MIN_MAX" && mode != "IDENTITY" {
            return Err(field_err(
                &pre,
                &field,
                format!("`{mode}` for `{name}`: ndap's normaliser is MIN_MAX (or IDENTITY)"),
            ));
        }
        modes.insert(name, mode);
    }
    Ok(NormStep {
        state_file: dir.join(file),
        modes,
    })
}

/// min/max of `feature` in the statistics file, or the identity box.
fn stats(
    path: &Path,
    host: &Host,
    feature: &str,
    dim: usize,
    mode: &str,
) -> Result<(Vec<f32>, Vec<f32>), ImportError> {
    if mode == "IDENTITY" {
        // 2(x + 1)/2 − 1 = x: the [−1, 1] box under LeRobot's rule.
        return Ok((vec![-1.0; dim], vec![1.0; dim]));
    }
    let get = |which: &str| -> Result<Vec<f32>, ImportError> {
        let name = format!("{feature}.{which}");
        let (shape, v) = host.get(&name).ok_or_else(|| ImportError::Tensor {
            path: path.display().to_string(),
            name: name.clone(),
            what: format!("missing (the MIN_MAX normaliser of `{feature}` needs it)"),
        })?;
        if v.len() != dim {
            return Err(ImportError::Tensor {
                path: path.display().to_string(),
                name,
                what: format!("shape {shape:?}, expected [{dim}]"),
            });
        }
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err(ImportError::Tensor {
                path: path.display().to_string(),
                name,
                what: format!("dimension {i} is not finite"),
            });
        }
        Ok(v.clone())
    };
    let (min, max) = (get("min")?, get("max")?);
    if let Some(i) = (0..dim).find(|&i| max[i] < min[i]) {
        return Err(ImportError::Tensor {
            path: path.display().to_string(),
            name: format!("{feature}.max"),
            what: format!("dimension {i}: max {} < min {}", max[i], min[i]),
        });
    }
    Ok((min, max))
}

fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    let d = sha2::Sha256::digest(bytes);
    d.iter().map(|b| format!("{b:02x}")).collect()
}

/// Converts the LeRobot checkpoint in `dir` (see the module docs).
pub fn import_lerobot(dir: &Path) -> Result<TrainedPolicy, ImportError> {
    if !dir.is_dir() {
        return Err(file_err(
            dir,
            "not a directory (expected a LeRobot checkpoint dir)",
        ));
    }
    let cfg_path = dir.join("config.json");
    let cfg_json = read_json(&cfg_path)?;
    let parsed = parse_config(&cfg_path, &cfg_json)?;

    // Weights.
    let model_path = dir.join("model.safetensors");
    let (host, model_bytes) = read_safetensors(&model_path)?;
    if let Some(name) = host
        .keys()
        .filter(|n| n.starts_with("diffusion.") && !n.starts_with(UNET_PREFIX))
        .min()
    {
        return Err(ImportError::Tensor {
            path: model_path.display().to_string(),
            name: name.clone(),
            what: "outside the U-Net (an image encoder?): only state-only policies convert".into(),
        });
    }
    let expected: BTreeMap<String, Vec<usize>> = parsed.unet.param_shapes().into_iter().collect();
    let mut renamed: BTreeMap<String, (String, Vec<usize>, Vec<f32>)> = BTreeMap::new();
    for (name, (shape, v)) in &host {
        let Some(rest) = name.strip_prefix(UNET_PREFIX) else {
            continue;
        };
        let ours = rename(rest);
        if !expected.contains_key(&ours) {
            return Err(ImportError::Tensor {
                path: model_path.display().to_string(),
                name: name.clone(),
                what: format!(
                    "not a tensor of the U-Net config.json describes (converted name `{ours}`)"
                ),
            });
        }
        renamed.insert(ours, (name.clone(), shape.clone(), v.clone()));
    }
    let cond_off = parsed.unet.step_embed_dim;
    let g = parsed.unet.global_cond_dim;
    let weights = VarMap::new();
    {
        let mut data = weights.data().lock().expect("varmap lock");
        for (ours, shape) in &expected {
            let (theirs, got, v) = renamed.get(ours).ok_or_else(|| ImportError::Tensor {
                path: model_path.display().to_string(),
                name: format!("{UNET_PREFIX}{}", lerobot_name(ours)),
                what: format!("missing (expected shape {shape:?})"),
            })?;
            if got != shape {
                return Err(ImportError::Tensor {
                    path: model_path.display().to_string(),
                    name: theirs.clone(),
                    what: format!("shape {got:?}, expected {shape:?} for config.json's U-Net"),
                });
            }
            if v.iter().any(|x| !x.is_finite()) {
                return Err(ImportError::Tensor {
                    path: model_path.display().to_string(),
                    name: theirs.clone(),
                    what: "holds NaN or Inf".into(),
                });
            }
            let mut v = v.clone();
            if ours.ends_with("cond_encoder.1.weight") {
                // [2c][step_embed + global_cond]: put LeRobot's columns in
                // ndap's observation order.
                let cols = shape[1];
                for row in v.chunks_exact_mut(cols) {
                    let src = row.to_vec();
                    for j in 0..g {
                        row[cond_off + j] = src[cond_off + lerobot_cond_column(j)];
                    }
                }
            }
            let t = Tensor::from_vec(v, shape.as_slice(), &Device::Cpu)
                .map_err(super::PolicyError::from)?;
            data.insert(
                ours.clone(),
                Var::from_tensor(&t).map_err(super::PolicyError::from)?,
            );
        }
    }

    // Normaliser.
    let norm = normalizer_step(dir)?;
    let stats_path = norm.state_file;
    if !stats_path.exists() {
        return Err(file_err(
            &stats_path,
            "missing: policy_preprocessor.json's normaliser step names it",
        ));
    }
    let (stats_host, _) = read_safetensors(&stats_path)?;
    let mode = |k: &str| norm.modes[k].as_str();
    let (s_min, s_max) = stats(
        &stats_path,
        &stats_host,
        STATE_KEY,
        STATE_DIM,
        mode(STATE_KEY),
    )?;
    let (e_min, e_max) = stats(
        &stats_path,
        &stats_host,
        ENV_STATE_KEY,
        ENV_STATE_DIM,
        mode(ENV_STATE_KEY),
    )?;
    let (a_min, a_max) = stats(
        &stats_path,
        &stats_host,
        ACTION_KEY,
        ACTION_DIM,
        mode(ACTION_KEY),
    )?;
    // ndap's observation order: keypoints, then pusher.
    let cat = |a: Vec<f32>, b: Vec<f32>| a.into_iter().chain(b).collect::<Vec<f32>>();
    let normalizer = PolicyNormalizer {
        obs: MinMaxNormalizer {
            min: cat(e_min, s_min),
            max: cat(e_max, s_max),
            rule: ConstantRule::Lerobot,
        },
        action: MinMaxNormalizer {
            min: a_min,
            max: a_max,
            rule: ConstantRule::Lerobot,
        },
    };

    let training = TrainOptions {
        task: "push-t".into(),
        unet: parsed.unet.clone(),
        horizons: parsed.horizons,
        schedule: parsed.schedule.clone(),
        ..TrainOptions::default()
    };
    let meta = PolicyMeta {
        format_version: FORMAT_VERSION,
        task: "push-t".into(),
        unet: parsed.unet,
        horizons: parsed.horizons,
        obs_dim: OBS_DIM,
        action_dim: ACTION_DIM,
        // `ndap export lerobot` writes datasets at this fps.
        planner_rate_hz: crate::obs::PLANNER_RATE_HZ,
        normalizer,
        schedule: parsed.schedule,
        sampler: parsed.sampler,
        training,
        training_summary: TrainSummary {
            steps: 0,
            windows: 0,
            first_loss: 0.0,
            final_loss: 0.0,
            seconds: 0.0,
        },
        distillation: None,
        data_hash: String::new(),
        n_demos: 0,
        augmentation: Vec::new(),
        practice: Vec::new(),
        support_region: None,
        state_tube: None,
        imported: Some(ImportRecord {
            source: "lerobot".into(),
            checkpoint: dir.display().to_string(),
            model_sha256: sha256_hex(&model_bytes),
            noise_scheduler_type: parsed.scheduler_type,
            config_json: cfg_json.to_string(),
        }),
    };
    if let Err((f, what)) = meta.validate() {
        return Err(field_err(&cfg_path, &f, what));
    }
    Ok(TrainedPolicy {
        meta,
        weights,
        losses: Vec::new(),
    })
}

/// The inverse of [`rename`], for naming a missing tensor as LeRobot would.
fn lerobot_name(ours: &str) -> String {
    ours.replace(".blocks.0.", ".conv1.")
        .replace(".blocks.1.", ".conv2.")
        .replace(".2.conv_transpose.", ".2.")
        .replace(".2.conv.", ".2.")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renames_follow_lerobot_module_paths() {
        assert_eq!(
            rename("down_modules.0.1.conv2.block.1.weight"),
            "down_modules.0.1.blocks.1.block.1.weight"
        );
        assert_eq!(
            rename("down_modules.1.2.bias"),
            "down_modules.1.2.conv.bias"
        );
        assert_eq!(
            rename("up_modules.0.2.weight"),
            "up_modules.0.2.conv_transpose.weight"
        );
        assert_eq!(
            rename("mid_modules.0.cond_encoder.1.weight"),
            "mid_modules.0.cond_encoder.1.weight"
        );
        assert_eq!(rename("final_conv.1.weight"), "final_conv.1.weight");
        for n in [
            "down_modules.0.1.blocks.1.block.1.weight",
            "down_modules.1.2.conv.bias",
            "up_modules.0.2.conv_transpose.weight",
        ] {
            assert_eq!(rename(&lerobot_name(n)), n);
        }
    }

    #[test]
    fn the_cond_permutation_is_a_bijection_onto_lerobot_columns() {
        let n = 2 * OBS_DIM;
        let mut seen = vec![false; n];
        for j in 0..n {
            let c = lerobot_cond_column(j);
            assert!(!seen[c], "column {c} hit twice");
            seen[c] = true;
        }
        // ndap's pusher x of the newest step is LeRobot's state[0] there.
        assert_eq!(lerobot_cond_column(OBS_DIM + 18), OBS_DIM);
        // ndap's first keypoint x of the oldest step follows the state.
        assert_eq!(lerobot_cond_column(0), STATE_DIM);
    }
}
