//! Typed, validated configuration for ndap.
//!
//! A config is read from TOML into [`Config`] (unknown fields are refused by
//! serde), then [`Config::validate`] checks every value and reports *all*
//! problems at once, each with its field path and the allowed range, so an
//! operator fixes a file in one pass and a bad file never starts half a
//! daemon.
//!
//! - `schema`: the config's sections and fields, re-exported here
//!   ([`Config`], [`RobotProfile`], [`PlannerMethod`], …); the shipped
//!   configs themselves are [`SHIPPED_NDAP_TOML`] and [`SHIPPED_GANTRY2_TOML`].
//! - `task_defaults`: what a file that names a task other than push-t
//!   gets for the task fields it leaves out (that task's, not push-t's).
//! - `validate`: the value checks behind [`Config::validate`].
//! - `error`: [`ConfigError`] and [`FieldProblem`], one problem a field.
//! - `paths`: where the paths a config names point (relative to the config
//!   file, never to the build tree); [`cli_path`].
//! - [`physics`]: `[sim.physics]`, the simulated table's properties and
//!   their allowed ranges.
//! - [`perturb`]: `--perturb SPEC`, per-episode physics drawn from ranges.

pub mod cpus;
mod error;
mod paths;
pub mod perturb;
pub mod physics;
mod schema;
mod task_defaults;
mod validate;

pub use error::{ConfigError, FieldProblem};
pub use paths::cli_path;
pub use physics::PhysicsConfig;
pub use schema::*;

use std::path::Path;

impl Config {
    /// Reads, parses and validates a config file; its relative weights
    /// paths are relative to the file's directory (`paths.rs`).
    pub fn load(path: impl AsRef<Path>) -> Result<Config, ConfigError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            file: path.display().to_string(),
            source,
        })?;
        let mut config = Config::from_toml_str(&text, &path.display().to_string())?;
        config.base_dir = Config::dir_of(path);
        Ok(config)
    }

    /// Parses and validates TOML text; `origin` names the source in errors.
    /// Text read from no file has its relative paths relative to the
    /// working directory.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Config, ConfigError> {
        let config = Config::parse_unvalidated(text, origin)?;
        config.validate().map_err(|problems| ConfigError::Invalid {
            file: origin.to_string(),
            problems,
        })?;
        Ok(config)
    }

    /// The config a TOML text says, before [`Config::validate`]: serde's
    /// parse, with the task-dependent defaults of the task it names
    /// (`task_defaults`) for what it leaves out.
    pub fn parse_unvalidated(text: &str, origin: &str) -> Result<Config, ConfigError> {
        let parse_error = |message: String| ConfigError::Parse {
            file: origin.to_string(),
            message,
        };
        let mut config: Config = toml::from_str(text).map_err(|e| parse_error(e.to_string()))?;
        // The file's own keys, to tell a value it left out from one it set
        // (it parsed as a `Config`, so it parses as a table).
        let given: toml::Table = toml::from_str(text).map_err(|e| parse_error(e.to_string()))?;
        task_defaults::fill(&mut config, &given).map_err(parse_error)?;
        Ok(config)
    }

    /// The shipped default config (`config/ndap.toml`), compiled in so tools
    /// and tests always have a known-good starting point. It stands for
    /// `config/ndap.toml` under the working directory, so from the
    /// repository's root its weights paths name `models/weights/`.
    pub fn shipped_default() -> Config {
        let mut config = Config::from_toml_str(SHIPPED_NDAP_TOML, "config/ndap.toml")
            .expect("the shipped config/ndap.toml is valid (tested)");
        config.base_dir = Config::dir_of(Path::new("config/ndap.toml"));
        config
    }

    /// Serialises back to TOML (used to write derived configs for tests).
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("every config value is representable in TOML")
    }
}

/// Text of the shipped `config/ndap.toml` (panda7, push-t, 1 kHz).
pub const SHIPPED_NDAP_TOML: &str = include_str!("../ndap.toml");
/// Text of the shipped `config/gantry2.toml`.
pub const SHIPPED_GANTRY2_TOML: &str = include_str!("../gantry2.toml");
