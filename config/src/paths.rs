//! Where the paths a config names point.
//!
//! A relative weights path is relative to the directory of the config file
//! that names it, never to the working directory or the build tree: the same
//! file then means the same models whether it is run from the repository
//! (`config/ndap.toml` names `../models/weights/…`), from a test's temp dir,
//! or installed (`/etc/ndap/ndap.toml` names absolute paths under the
//! install prefix; docs/operations.md). An absolute path is used as written.

use std::path::{Path, PathBuf};

use crate::Config;

impl Config {
    /// Where `written` (a path as it stands in this config) points: joined
    /// to [`Config::base_dir`] unless it is absolute, made absolute against
    /// the working directory when the base itself is relative.
    pub fn resolve_path(&self, written: &str) -> PathBuf {
        let joined = self.base_dir.join(written);
        std::path::absolute(&joined).unwrap_or(joined)
    }

    /// Rewrites the weights paths to the absolute paths they resolve to,
    /// so this config can be written to a file elsewhere (a derived config
    /// for a child process or a test) and still name the same models.
    pub fn pin_weights_paths(&mut self) {
        let policy = self.resolve_path(&self.planner.policy_weights);
        let dynamics = self.resolve_path(&self.planner.dynamics_weights);
        self.planner.policy_weights = policy.display().to_string();
        self.planner.dynamics_weights = dynamics.display().to_string();
        let select = self.resolve_path(&self.planner.select_dynamics_weights);
        self.planner.select_dynamics_weights = select.display().to_string();
    }

    /// The directory a config file's relative paths are relative to.
    /// (Not `canonicalize`: the directory of a config being written need
    /// not resolve symlinks, and a missing one is reported when it is used.)
    pub(crate) fn dir_of(file: &Path) -> PathBuf {
        let dir = file.parent().unwrap_or(Path::new(""));
        std::path::absolute(dir).unwrap_or_else(|_| dir.to_path_buf())
    }
}

/// A path given on the command line (`--policy`, `--dynamics`), as a config
/// value: made absolute against the working directory, because that is what
/// a shell user means, and a config value is otherwise read relative to the
/// config file.
pub fn cli_path(written: impl AsRef<Path>) -> String {
    let p = written.as_ref();
    std::path::absolute(p)
        .unwrap_or_else(|_| p.to_path_buf())
        .display()
        .to_string()
}
