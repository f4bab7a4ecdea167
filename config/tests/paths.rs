//! Where a config's weights paths point: relative to the config file's
//! directory, whichever directory the program runs in; and `--task`
//! switching to that task's shipped policy.

use ndap_config::{Config, TaskName};
use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("config/ is in the workspace")
        .to_path_buf()
}

/// A fresh scratch directory for `tag` (removed first if a previous run
/// left it).
fn scratch(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ndap-config-paths-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(d.join("etc")).unwrap();
    d
}

#[test]
fn relative_weights_paths_are_relative_to_the_config_files_directory() {
    let d = scratch("relative");
    let file = d.join("etc/ndap.toml");
    std::fs::write(
        &file,
        "[planner]\npolicy_weights = \"../weights/p.safetensors\"\ndynamics_weights = \"/abs/d.safetensors\"\nselect_dynamics_weights = \"sel.safetensors\"\n",
    )
    .unwrap();
    let c = Config::load(&file).unwrap();
    // Not the working directory (the test runs in config/), not the build tree.
    assert_eq!(
        c.resolve_path(&c.planner.policy_weights),
        d.join("etc/../weights/p.safetensors")
    );
    assert_eq!(
        c.resolve_path(&c.planner.dynamics_weights),
        Path::new("/abs/d.safetensors")
    );
    // Pinned, the config names the same files from anywhere it is written.
    let mut pinned = c.clone();
    pinned.pin_weights_paths();
    let copy = Config::from_toml_str(&pinned.to_toml_string(), "copy").unwrap();
    assert_eq!(
        copy.resolve_path(&copy.planner.policy_weights),
        d.join("etc/../weights/p.safetensors")
    );
    assert_eq!(
        copy.resolve_path(&copy.planner.select_dynamics_weights),
        d.join("etc/sel.safetensors")
    );
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn the_shipped_configs_name_the_shipped_weights() {
    for name in ["ndap.toml", "gantry2.toml"] {
        let c = Config::load(repo().join("config").join(name)).unwrap();
        for w in [
            &c.planner.policy_weights,
            &c.planner.dynamics_weights,
            &c.planner.select_dynamics_weights,
        ] {
            let p = c.resolve_path(w);
            assert!(
                p.is_file(),
                "config/{name}: {w:?} resolves to {}, not a file",
                p.display()
            );
        }
    }
    // The compiled-in default stands for config/ndap.toml under the
    // working directory: from the repository's root, models/weights/.
    let shipped = Config::shipped_default();
    assert_eq!(
        shipped.base_dir,
        std::env::current_dir().unwrap().join("config")
    );
}

#[test]
fn selecting_another_task_selects_its_shipped_policy_next_to_the_configured_one() {
    let mut c = Config::load(repo().join("config/ndap.toml")).unwrap();
    assert_eq!(c.planner.policy_candidates, 8, "push-t chooses among 8");
    c.select_task("insert-t").unwrap();
    assert_eq!(c.task.name, TaskName::InsertT);
    // Insert-T's policy runs alone: the dynamics model has no slot.
    assert_eq!(c.planner.policy_candidates, 1);
    let insert_t = c.resolve_path(&c.planner.policy_weights);
    assert_eq!(
        std::fs::canonicalize(&insert_t).unwrap(),
        repo().join("models/weights/insertt_fewshot_handover_2step.safetensors")
    );
    // The dynamics model is both tasks'.
    assert!(
        c.planner
            .dynamics_weights
            .ends_with("pusht_dynamics.safetensors")
    );
    // And back.
    c.select_task("push-t").unwrap();
    assert_eq!(c.planner.policy_candidates, 8);
    assert!(
        c.planner
            .policy_weights
            .ends_with(TaskName::PushT.shipped_policy()),
        "{}",
        c.planner.policy_weights
    );
    // The config's own task keeps the config's own policy.
    c.planner.policy_weights = "mine.safetensors".into();
    c.select_task("push-t").unwrap();
    assert_eq!(c.planner.policy_weights, "mine.safetensors");
}

#[test]
fn a_command_line_path_is_relative_to_the_working_directory() {
    let cwd = std::env::current_dir().unwrap();
    assert_eq!(
        ndap_config::cli_path("p.safetensors"),
        cwd.join("p.safetensors").display().to_string()
    );
    assert_eq!(
        ndap_config::cli_path("/abs/p.safetensors"),
        "/abs/p.safetensors"
    );
}

/// The install recipe (docs/operations.md, daemon/systemd/ndapd.service)
/// rewrites the prefix `"../models/weights/` of the shipped config's
/// weights paths to the install prefix; a path written any other way would
/// stay relative to /etc/ndap/ and not be found.
#[test]
fn the_installed_config_rewrite_covers_every_weights_path() {
    let text = std::fs::read_to_string(repo().join("config/ndap.toml")).unwrap();
    let rewritten = text.replace("\"../models/weights/", "\"/usr/local/share/ndap/weights/");
    let c = Config::from_toml_str(&rewritten, "installed ndap.toml").unwrap();
    for w in [
        &c.planner.policy_weights,
        &c.planner.dynamics_weights,
        &c.planner.select_dynamics_weights,
    ] {
        assert!(w.starts_with("/usr/local/share/ndap/weights/"), "{w}");
    }
    for doc in ["docs/operations.md", "daemon/systemd/ndapd.service"] {
        let recipe = std::fs::read_to_string(repo().join(doc)).unwrap();
        assert!(
            recipe.contains(r#"sed 's|"\.\./models/weights/|"/usr/local/share/ndap/weights/|'"#),
            "{doc} lost the rewrite this test checks"
        );
    }
}
