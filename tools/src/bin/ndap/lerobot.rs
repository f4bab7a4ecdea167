//! `ndap import lerobot` and `ndap export lerobot` (docs/lerobot.md).
//!
//! Import is pure Rust ([`ndap_models::policy::lerobot`]). Export hands the
//! demonstrations, already in LeRobot's Push-T feature layout, to
//! `scripts/lerobot/export_dataset.py`, which writes the dataset with
//! LeRobot's own writer: its on-disk format (parquet, its metadata files)
//! stays LeRobot's business, and ndap does not build an arrow stack.

use anyhow::{Context, Result, bail};
use ndap_models::obs::{OBS_DIM, TaskState, observation};
use ndap_models::policy::lerobot::{
    ACTION_KEY, ENV_STATE_DIM, ENV_STATE_KEY, STATE_DIM, STATE_KEY, import_lerobot,
};
use std::path::{Path, PathBuf};
use std::process::Command;

use crate::train;

#[derive(Debug, clap::Subcommand)]
pub enum ImportCmd {
    /// A LeRobot diffusion-policy checkpoint directory (`config.json`,
    /// `model.safetensors`, `policy_preprocessor.json` and its statistics)
    /// into an ndap policy file.
    Lerobot {
        /// The checkpoint directory (e.g. LeRobot's
        /// `outputs/train/.../checkpoints/last/pretrained_model`).
        ckpt: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// The ndap demonstrations it was trained on (exported with `ndap
        /// export lerobot`): stores their support region and state tube, as
        /// `ndap train dp` does, so `--region support` and NDAP can use it.
        #[arg(long)]
        data: Option<PathBuf>,
        #[arg(long, default_value_t = 5.0)]
        region_margin_mm: f64,
        #[arg(long, default_value_t = train::DEFAULT_TUBE_MARGIN_MM)]
        tube_margin_mm: f64,
    },
}

#[derive(Debug, clap::Subcommand)]
pub enum ExportCmd {
    /// Demonstrations as a LeRobot dataset (state only, fps 10), written by
    /// LeRobot's own dataset writer through a Python helper.
    Lerobot {
        /// Demonstrations from `ndap collect demos`.
        #[arg(long)]
        data: PathBuf,
        /// The dataset's root directory (must not exist).
        #[arg(long)]
        out: PathBuf,
        /// The dataset's repo id (stored in its metadata only; nothing is
        /// uploaded).
        #[arg(long, default_value = "ndap/push-t")]
        repo_id: String,
        /// A Python that has `lerobot` installed (default: $NDAP_LEROBOT_PYTHON,
        /// else `python3`).
        #[arg(long)]
        python: Option<PathBuf>,
    },
}

pub fn run_import(c: ImportCmd) -> Result<()> {
    let ImportCmd::Lerobot {
        ckpt,
        out,
        data,
        region_margin_mm,
        tube_margin_mm,
    } = c;
    let mut policy = import_lerobot(&ckpt)?;
    if let Some(d) = &data {
        let set = train::load_set(d, "demos")?;
        let region = train::support_region(&set, region_margin_mm)?;
        policy.meta.support_region = Some(serde_json::to_string(&region)?);
        policy.meta.state_tube = Some(train::state_tube_json(&set, tube_margin_mm)?);
        policy.meta.data_hash = set.content_hash();
        policy.meta.n_demos = set.episodes.len();
    }
    policy.save(&out)?;
    let m = &policy.meta;
    println!(
        "wrote {}: LeRobot U-Net {:?} ({} parameters, ConvTranspose1d upsampler), \
         horizons {}/{}/{}, {:?} sampler with {} steps{}",
        out.display(),
        m.unet.down_dims,
        m.unet.n_params(),
        m.horizons.n_obs_steps,
        m.horizons.horizon,
        m.horizons.n_action_steps,
        m.sampler.kind,
        m.sampler.nfe(),
        if data.is_some() {
            format!(", support region and tube of {} demos", m.n_demos)
        } else {
            String::new()
        }
    );
    Ok(())
}

/// The helper script, found from the executable's repository or the
/// current directory.
fn helper_script() -> Result<PathBuf> {
    let rel = Path::new("scripts/lerobot/export_dataset.py");
    let mut tried = Vec::new();
    let mut roots: Vec<PathBuf> = vec![PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")];
    if let Ok(cwd) = std::env::current_dir() {
        roots.push(cwd);
    }
    for r in roots {
        let p = r.join(rel);
        if p.is_file() {
            return Ok(p);
        }
        tried.push(p.display().to_string());
    }
    bail!("the export helper {} is not at {tried:?}", rel.display())
}

/// What the helper reads: one JSON document, features in LeRobot's names.
#[derive(serde::Serialize)]
struct ExportDoc<'a> {
    repo_id: &'a str,
    fps: u32,
    source: String,
    features: serde_json::Value,
    episodes: Vec<ExportEpisode>,
}

#[derive(serde::Serialize)]
struct ExportEpisode {
    task: String,
    seed: u64,
    success: bool,
    /// Per frame: [STATE_DIM], [ENV_STATE_DIM], [ACTION_DIM].
    state: Vec<[f32; STATE_DIM]>,
    environment_state: Vec<Vec<f32>>,
    action: Vec<[f32; 2]>,
}

pub fn run_export(c: ExportCmd) -> Result<()> {
    let ExportCmd::Lerobot {
        data,
        out,
        repo_id,
        python,
    } = c;
    if out.exists() {
        bail!(
            "{}: already exists (LeRobot creates the dataset root)",
            out.display()
        );
    }
    let set = train::load_set(&data, "demos")?;
    // One task string per task, as LeRobot's datasets phrase them.
    let task = match set.meta.task.as_str() {
        "push-t" => "Push the T-shaped block onto the T-shaped target.".to_string(),
        other => other.to_string(),
    };
    let kp_names: Vec<String> = (0..ENV_STATE_DIM)
        .map(|i| format!("keypoint{}_{}", i / 2, if i % 2 == 0 { "x" } else { "y" }))
        .collect();
    // Units and frames: the table frame of ndap's Push-T (docs/frames.md),
    // in the reference Push-T's millimetres (1 px = 1 mm), as ndap learns.
    let features = serde_json::json!({
        STATE_KEY: {
            "dtype": "float32", "shape": [STATE_DIM], "names": ["x", "y"],
            "description": "pusher position, mm, table frame (ndap obs::observation[18..20])"
        },
        ENV_STATE_KEY: {
            "dtype": "float32", "shape": [ENV_STATE_DIM], "names": kp_names,
            "description": "the block's 9 keypoints (x, y interleaved), mm, table frame (ndap obs::observation[0..18])"
        },
        ACTION_KEY: {
            "dtype": "float32", "shape": [2], "names": ["x", "y"],
            "description": "pusher target, mm, table frame, applied for the next 100 ms"
        },
    });
    let mut episodes = Vec::with_capacity(set.episodes.len());
    for ep in &set.episodes {
        let n = ep.actions.len();
        let mut state = Vec::with_capacity(n);
        let mut env = Vec::with_capacity(n);
        for row in &ep.states[..n] {
            let mut o = [0.0f32; OBS_DIM];
            observation(&TaskState::from_row(row), &mut o);
            state.push([o[ENV_STATE_DIM], o[ENV_STATE_DIM + 1]]);
            env.push(o[..ENV_STATE_DIM].to_vec());
        }
        episodes.push(ExportEpisode {
            task: task.clone(),
            seed: ep.seed,
            success: ep.success,
            state,
            environment_state: env,
            action: ep.actions.clone(),
        });
    }
    let doc = ExportDoc {
        repo_id: &repo_id,
        fps: set.meta.planner_rate_hz,
        source: format!("{} (sha256 {})", data.display(), set.content_hash()),
        features,
        episodes,
    };
    let tmp = std::env::temp_dir().join(format!("ndap-export-{}.json", std::process::id()));
    std::fs::write(&tmp, serde_json::to_vec(&doc)?)
        .with_context(|| format!("writing {}", tmp.display()))?;
    let python = python
        .or_else(|| std::env::var_os("NDAP_LEROBOT_PYTHON").map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from("python3"));
    let script = helper_script()?;
    let status = Command::new(&python)
        .arg(&script)
        .arg("--input")
        .arg(&tmp)
        .arg("--out")
        .arg(&out)
        .env("HF_HUB_OFFLINE", "1")
        .status()
        .with_context(|| format!("running {} {}", python.display(), script.display()));
    let _ = std::fs::remove_file(&tmp);
    let status = status?;
    if !status.success() {
        bail!(
            "{} {} failed ({status}); it needs `lerobot` installed (--python or NDAP_LEROBOT_PYTHON)",
            python.display(),
            script.display()
        );
    }
    println!(
        "wrote {}: {} episodes, {} frames at {} fps",
        out.display(),
        set.episodes.len(),
        set.total_actions(),
        doc.fps
    );
    Ok(())
}
