//! Self-practice through the `ndap` tool: a policy trained with `--practice`
//! keeps the expert's R, records the practice file, and the distiller and
//! `train tube` rebuild its training set only from the same files; `collect
//! practice` refuses to write a set the policy finished nothing of.
//!
//! Tiny networks on synthetic episodes: this checks the plumbing and the
//! refusals, not what practice does for a policy (docs/results.md).

use std::path::{Path, PathBuf};
use std::process::Command;

use ndap_models::policy::file::TrainedPolicy;
use ndap_models::policy::synthetic::synthetic_demos;
use ndap_models::practice::PRACTICE_KIND;

struct Scratch(PathBuf);

impl Scratch {
    fn new(name: &str) -> Self {
        let d = std::env::temp_dir().join(format!("ndap-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        Self(d)
    }

    fn file(&self, name: &str) -> String {
        self.0.join(name).display().to_string()
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Runs `ndap args`: (exited 0, stdout + stderr).
fn ndap(args: &[&str]) -> (bool, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_ndap"))
        .args(args)
        .output()
        .unwrap();
    (
        o.status.success(),
        format!(
            "{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        ),
    )
}

fn ok(args: &[&str]) -> String {
    let (success, out) = ndap(args);
    assert!(success, "ndap {} failed:\n{out}", args.join(" "));
    out
}

fn write_set(path: &str, episodes: usize, seed: u64, kind: &str) {
    let mut set = synthetic_demos(episodes, 24, seed);
    set.meta.task = "push-t".into();
    set.meta.kind = kind.into();
    set.save(Path::new(path)).unwrap();
}

#[test]
fn a_policy_trained_with_practice_keeps_the_experts_region_and_needs_the_same_files_again() {
    let dir = Scratch::new("practice");
    let (demos, practice, other) = (
        dir.file("demos.safetensors"),
        dir.file("practice.safetensors"),
        dir.file("other_practice.safetensors"),
    );
    write_set(&demos, 3, 7, "demos");
    write_set(&practice, 2, 8, PRACTICE_KIND);
    write_set(&other, 2, 9, PRACTICE_KIND);
    let teacher = dir.file("dp.safetensors");

    let out = ok(&[
        "train",
        "dp",
        "--data",
        &demos,
        "--practice",
        &practice,
        "--augment",
        "mirror",
        "--out",
        &teacher,
        "--tiny",
    ]);
    assert!(
        out.contains("3 demos + 2 practice episodes (+ mirror: 10 episodes)"),
        "{out}"
    );
    // R is the expert's: 3 starts, not 5 or 10.
    assert!(out.contains("support region of 3 demos"), "{out}");
    // So is the state tube: the 3 demonstrations and their reflections,
    // not the practice episodes.
    let tube_paths = |file: &str| {
        let p = TrainedPolicy::load(Path::new(file)).unwrap();
        let tube: serde_json::Value =
            serde_json::from_str(p.meta.state_tube.as_deref().unwrap()).unwrap();
        tube["paths"].as_array().unwrap().len()
    };
    assert_eq!(tube_paths(&teacher), 6);

    // The distiller rebuilds the teacher's set from the same two files.
    let out = ok(&[
        "train",
        "distill",
        "--teacher",
        &teacher,
        "--data",
        &demos,
        "--practice",
        &practice,
        "--out2",
        &dir.file("dp2.safetensors"),
        "--out1",
        &dir.file("dp1.safetensors"),
        "--tiny",
    ]);
    assert!(out.contains("wrote"), "{out}");

    // Without the practice file, with another one, or with a file that is
    // not practice, it is refused with the file named.
    let tube = |practice: Option<&str>| {
        let mut args = vec!["train", "tube", "--policy", &teacher, "--data", &demos];
        args.extend(practice.map(|p| ["--practice", p]).into_iter().flatten());
        ndap(&args)
    };
    let (success, out) = tube(None);
    assert!(
        !success && out.contains("1 practice file(s)") && out.contains("--practice"),
        "{out}"
    );
    let (success, out) = tube(Some(&other));
    assert!(
        !success && out.contains("other_practice.safetensors") && out.contains("content hash"),
        "{out}"
    );
    let (success, out) = tube(Some(&demos));
    assert!(
        !success && out.contains("demos.safetensors") && out.contains("\"practice\""),
        "{out}"
    );
    let (success, out) = tube(Some(&practice));
    assert!(success, "{out}");
    assert!(
        out.contains("state tube of 3 demos (+ mirror: 6 episodes)"),
        "{out}"
    );
    assert_eq!(tube_paths(&teacher), 6);
}

#[test]
fn practice_that_finishes_nothing_writes_nothing() {
    let dir = Scratch::new("practice-none");
    let demos = dir.file("demos.safetensors");
    write_set(&demos, 3, 7, "demos");
    let policy = dir.file("dp.safetensors");
    ok(&["train", "dp", "--data", &demos, "--out", &policy, "--tiny"]);
    let out_file = dir.file("practice.safetensors");
    // A tiny network trained for seconds on synthetic motions does not
    // solve push-t, alone from R or after NDAP's hand-overs (MPPI on the
    // shipped dynamics model).
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/ndap.toml");
    for from in ["support", "handover"] {
        let (success, out) = ndap(&[
            "collect",
            "practice",
            "--config",
            config,
            "--from",
            from,
            "--policy",
            &policy,
            "--episodes",
            "2",
            "--threads",
            "2",
            "--out",
            &out_file,
        ]);
        assert!(
            !success && out.contains("finished none of its 2 practice episodes"),
            "--from {from}: {out}"
        );
        assert!(!Path::new(&out_file).exists());
    }
}

#[test]
fn a_tube_fitted_to_episodes_is_just_wide_enough_for_them() {
    let dir = Scratch::new("practice-margin");
    let demos = dir.file("demos.safetensors");
    write_set(&demos, 3, 7, "demos");
    let policy = dir.file("dp.safetensors");
    ok(&["train", "dp", "--data", &demos, "--out", &policy, "--tiny"]);
    let tube = |from: &str, share: &str| {
        ndap(&[
            "train",
            "tube",
            "--policy",
            &policy,
            "--data",
            &demos,
            "--margin-from",
            from,
            "--margin-share",
            share,
        ])
    };
    // Episodes that retrace the demonstrations need no margin at all.
    let same = dir.file("same.safetensors");
    write_set(&same, 3, 7, PRACTICE_KIND);
    let (success, out) = tube(&same, "1.0");
    assert!(success, "{out}");
    assert!(
        out.contains("max 0.0 scaled mm") && out.contains("margin 0.0 mm"),
        "{out}"
    );
    // Elsewhere on the table: a wider tube, the printed quantile.
    let other = dir.file("other.safetensors");
    write_set(&other, 4, 99, PRACTICE_KIND);
    let (success, out) = tube(&other, "0.9");
    assert!(success, "{out}");
    let p90: f64 = out
        .split("p90 ")
        .nth(1)
        .and_then(|r| r.split(',').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no p90 in {out}"));
    assert!(p90 > 1.0, "{out}");
    assert!(
        out.lines()
            .any(|l| l.starts_with("wrote") && l.contains(&format!("margin {p90:.1} mm"))),
        "{out}"
    );
    // Not practice, or a share outside 0..=1: refused, naming what.
    let (success, out) = tube(&demos, "0.9");
    assert!(
        !success && out.contains("demos.safetensors") && out.contains("\"practice\""),
        "{out}"
    );
    let (success, out) = tube(&other, "1.5");
    assert!(!success && out.contains("--margin-share 1.5"), "{out}");
}
