//! Loading the configured planner at start-up: the daemon and `ndap eval`
//! build it the same way, and a missing or mismatched model stops start-up
//! with an error that names the file and what is wrong, before any thread
//! runs (the daemon never starts half-configured).

use std::path::{Path, PathBuf};

use ndap_config::{Config, PlannerMethod};
use ndap_models::planner::Planner;
use ndap_models::policy::planner::DiffusionPlanner;

#[derive(Debug, thiserror::Error)]
pub enum PlannerLoadError {
    #[error(
        "planner.policy_weights = {path:?}: {detail}\n  (train one with `ndap train dp`, or use the shipped models/weights/)"
    )]
    Policy { path: String, detail: String },
    #[error(
        "planner.dynamics_weights = {path:?}: {detail}\n  (train one with `ndap train dynamics`, or use the shipped models/weights/)"
    )]
    Dynamics { path: String, detail: String },
    #[error("planner.method = \"{method}\": {detail}")]
    Method {
        method: &'static str,
        detail: String,
    },
}

/// A relative weights path is looked up from the working directory first,
/// then from the workspace this binary was built in (so `cargo run` and the
/// tests find the shipped weights from anywhere).
pub fn resolve_weights(path: &str) -> PathBuf {
    let p = Path::new(path);
    if p.is_absolute() || p.exists() {
        return p.to_path_buf();
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(p);
    if root.exists() { root } else { p.to_path_buf() }
}

/// The diffusion policy at `path` (error names the config field).
pub fn load_policy(path: &str, seed: u64) -> Result<DiffusionPlanner, PlannerLoadError> {
    let resolved = resolve_weights(path);
    DiffusionPlanner::load(&resolved, seed).map_err(|e| PlannerLoadError::Policy {
        path: resolved.display().to_string(),
        detail: e.to_string(),
    })
}

/// The planner `config.planner` asks for.
pub fn load_planner(config: &Config) -> Result<Box<dyn Planner>, PlannerLoadError> {
    let p = &config.planner;
    match p.method {
        PlannerMethod::Dp => Ok(Box::new(load_policy(&p.policy_weights, 0)?)),
        method => Err(PlannerLoadError::Method {
            method: method.name(),
            detail: "not available in this build yet".into(),
        }),
    }
}
