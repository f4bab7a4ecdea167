//! The planner's models must agree with the config that loads them: weights
//! paths resolve from the config file's directory, a missing file names the
//! field, the path as written and the file looked at, and a model trained at
//! another planner rate than `planner.rate_hz` is refused with both rates.
//! The shipped weights are used as they are (nothing is trained here).

use ndap_config::{Config, PlannerMethod};
use ndap_daemon::planning::load_planner;
use std::path::{Path, PathBuf};

fn shipped(file: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../models/weights")
        .join(file)
}

/// `DIR/etc/ndap.toml` holding the shipped config with `[planner]` edited,
/// and the shipped weights linked as `DIR/weights/{policy,dynamics,select}.safetensors`.
struct Installed {
    dir: PathBuf,
}

impl Installed {
    fn new(tag: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("ndap-planning-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("etc")).unwrap();
        std::fs::create_dir_all(dir.join("weights")).unwrap();
        for (link, file) in [
            ("policy", "pusht_fewshot_trim_2step.safetensors"),
            ("dynamics", "pusht_dynamics.safetensors"),
            ("select", "pusht_select_dynamics.safetensors"),
        ] {
            let target = std::fs::canonicalize(shipped(file)).unwrap();
            std::os::unix::fs::symlink(target, dir.join(format!("weights/{link}.safetensors")))
                .unwrap();
        }
        Self { dir }
    }

    /// Writes the config with `edit` applied and loads it back from its file.
    fn config(&self, edit: impl FnOnce(&mut Config)) -> Config {
        let mut c = Config::shipped_default();
        c.planner.policy_weights = "../weights/policy.safetensors".into();
        c.planner.dynamics_weights = "../weights/dynamics.safetensors".into();
        c.planner.select_dynamics_weights = "../weights/select.safetensors".into();
        edit(&mut c);
        let file = self.dir.join("etc/ndap.toml");
        std::fs::write(&file, c.to_toml_string()).unwrap();
        Config::load(&file).unwrap()
    }

    fn load_err(&self, edit: impl FnOnce(&mut Config)) -> String {
        match load_planner(&self.config(edit)) {
            Ok(_) => panic!("the planner loaded"),
            Err(e) => e.to_string(),
        }
    }
}

impl Drop for Installed {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn assert_has(text: &str, needles: &[&str]) {
    for n in needles {
        assert!(text.contains(n), "lacks {n:?}:\n{text}");
    }
}

#[test]
fn relative_weights_load_from_the_config_files_directory() {
    let inst = Installed::new("relative");
    // NDAP loads both files (and the policy's region and tube). The test
    // runs in daemon/, where ../weights/ does not exist.
    let c = inst.config(|c| c.planner.method = PlannerMethod::Ndap);
    load_planner(&c).expect("both weights resolve from etc/");
}

#[test]
fn a_missing_weights_file_names_field_written_path_and_resolved_path() {
    let inst = Installed::new("missing");
    let etc = inst.dir.join("etc");
    let err = inst.load_err(|c| c.planner.policy_weights = "weights/gone.safetensors".into());
    let resolved = etc.join("weights/gone.safetensors");
    assert_has(
        &err,
        &[
            "planner.policy_weights",
            "\"weights/gone.safetensors\"",
            &resolved.display().to_string(),
            "no such file",
        ],
    );
    let err = inst.load_err(|c| {
        c.planner.method = PlannerMethod::Mppi;
        c.planner.dynamics_weights = "dyn.safetensors".into();
    });
    assert_has(
        &err,
        &[
            "planner.dynamics_weights",
            "\"dyn.safetensors\"",
            &etc.join("dyn.safetensors").display().to_string(),
            "no such file",
            "ndap train dynamics",
        ],
    );
}

#[test]
fn a_planner_rate_the_models_were_not_trained_for_is_refused_naming_both() {
    let inst = Installed::new("rate");
    // 20 Hz divides the 1 kHz loop: the config alone is valid.
    let err = inst.load_err(|c| c.planner.rate_hz = 20);
    assert_has(
        &err,
        &[
            "planner.policy_weights",
            "../weights/policy.safetensors",
            "trained for a 10 Hz planner",
            "planner.rate_hz = 20",
        ],
    );
    let err = inst.load_err(|c| {
        c.planner.rate_hz = 20;
        c.planner.method = PlannerMethod::Mppi;
    });
    assert_has(
        &err,
        &[
            "planner.dynamics_weights",
            "../weights/dynamics.safetensors",
            "trained for a 10 Hz planner",
            "planner.rate_hz = 20",
        ],
    );
}

#[test]
fn the_chunk_selectors_own_model_loads_from_its_field() {
    let inst = Installed::new("select");
    let c = inst.config(|c| {
        c.planner.policy_candidates = 4;
        c.planner.select_dynamics_weights = "../weights/dynamics.safetensors".into();
    });
    load_planner(&c).expect("the selector's model resolves from etc/");
    let err = inst.load_err(|c| {
        c.planner.policy_candidates = 4;
        c.planner.select_dynamics_weights = "sel.safetensors".into();
    });
    assert_has(
        &err,
        &[
            "planner.select_dynamics_weights",
            "\"sel.safetensors\"",
            "no such file",
            "ndap train dynamics",
        ],
    );
    // A policy file is not a dynamics model: refused under the selector's field.
    let err = inst.load_err(|c| {
        c.planner.policy_candidates = 4;
        c.planner.select_dynamics_weights = "../weights/policy.safetensors".into();
    });
    assert_has(&err, &["planner.select_dynamics_weights"]);
}
