//! `ndap export lerobot` round trip: export a small demonstration set with
//! LeRobot's own writer, read it back with LeRobot
//! (`scripts/lerobot/read_dataset.py`) and compare every frame.
//!
//! It needs a Python with `lerobot` (and so torch) installed, which CI does
//! not install: when `$NDAP_LEROBOT_PYTHON` (default `python3`) cannot
//! `import lerobot`, the test prints why and returns without checking
//! anything. Run it for real with e.g.
//! `NDAP_LEROBOT_PYTHON=/work/venv-lerobot/bin/python cargo test --release
//! -p ndap-tools --test lerobot_export -- --nocapture`.

use std::path::{Path, PathBuf};
use std::process::Command;

use ndap_models::obs::{OBS_DIM, TaskState, observation};
use ndap_models::policy::synthetic::synthetic_demos;
use serde_json::Value;

fn python() -> PathBuf {
    std::env::var_os("NDAP_LEROBOT_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("python3"))
}

fn has_lerobot(py: &Path) -> bool {
    Command::new(py)
        .args(["-c", "import lerobot"])
        .output()
        .is_ok_and(|o| o.status.success())
}

#[test]
fn exported_demos_read_back_frame_for_frame() {
    let py = python();
    if !has_lerobot(&py) {
        println!(
            "SKIPPED: {} cannot import lerobot (CI installs no torch); set \
             NDAP_LEROBOT_PYTHON to a Python with lerobot 0.4.4 to run this round trip",
            py.display()
        );
        return;
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let tmp = std::env::temp_dir().join(format!("ndap-export-rt-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).unwrap();
    let mut set = synthetic_demos(3, 12, 7);
    // The exporter words each task as LeRobot's datasets do.
    set.meta.task = "push-t".into();
    let demos = tmp.join("demos.safetensors");
    set.save(&demos).unwrap();
    let out = tmp.join("ds");

    let st = Command::new(env!("CARGO_BIN_EXE_ndap"))
        .args(["export", "lerobot", "--data"])
        .arg(&demos)
        .arg("--out")
        .arg(&out)
        .args(["--repo-id", "ndap/test"])
        .arg("--python")
        .arg(&py)
        .status()
        .unwrap();
    assert!(st.success(), "ndap export lerobot failed");

    let o = Command::new(&py)
        .arg(root.join("scripts/lerobot/read_dataset.py"))
        .arg("--root")
        .arg(&out)
        .args(["--repo-id", "ndap/test"])
        .env("HF_HUB_OFFLINE", "1")
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "read_dataset.py failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let back: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(back["fps"].as_u64(), Some(10));
    assert_eq!(
        back["tasks"],
        serde_json::json!(["Push the T-shaped block onto the T-shaped target."])
    );
    for k in [
        "observation.state",
        "observation.environment_state",
        "action",
    ] {
        let d = back["info_features"][k]["description"].as_str().unwrap();
        assert!(d.contains("mm") && d.contains("table frame"), "{k}: {d}");
    }

    let frames = back["frames"].as_array().unwrap();
    assert_eq!(frames.len(), set.total_actions());
    let f = |v: &Value| -> Vec<f32> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap() as f32)
            .collect()
    };
    let mut i = 0;
    for (e, ep) in set.episodes.iter().enumerate() {
        for (t, row) in ep.states[..ep.actions.len()].iter().enumerate() {
            let fr = &frames[i];
            i += 1;
            assert_eq!(fr["episode_index"].as_u64(), Some(e as u64));
            assert_eq!(fr["frame_index"].as_u64(), Some(t as u64));
            assert!((fr["timestamp"].as_f64().unwrap() - t as f64 / 10.0).abs() < 1e-4);
            let mut obs = [0.0f32; OBS_DIM];
            observation(&TaskState::from_row(row), &mut obs);
            // float32 in, float32 out: exact.
            assert_eq!(f(&fr["observation.state"]), obs[18..20], "ep {e} t {t}");
            assert_eq!(f(&fr["observation.environment_state"]), obs[..18]);
            assert_eq!(f(&fr["action"]), ep.actions[t]);
        }
    }
    // The trainer's view: 2 observations, 16 actions, frame 1 of episode 0
    // (its first action step is the previous frame's, none padded).
    let w = &back["window"];
    assert_eq!(w["observation.state"], serde_json::json!([2, 2]));
    assert_eq!(w["action"], serde_json::json!([16, 2]));
    println!(
        "round trip: {} frames of {} episodes identical",
        frames.len(),
        set.episodes.len()
    );
    let _ = std::fs::remove_dir_all(&tmp);
}
