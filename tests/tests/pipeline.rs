//! The learning pipeline end to end, at CI size, through the `ndap` tool as
//! a user runs it: collect expert demonstrations and random interactions,
//! train a tiny diffusion policy, distil it to 2 and 1 steps, train a tiny
//! dynamics model, and evaluate them in lockstep. It checks that every
//! stage produces what the next consumes and that bad inputs are refused
//! with useful messages — not the quality of the tiny models (that is
//! `docs/results.md`'s job, with the shipped weights).

mod common;

use common::{NDAP, Proc, TempDir};
use std::path::Path;
use std::time::Duration;

/// Bound on one tool run (seconds in practice).
const STEP: Duration = Duration::from_secs(600);

fn ndap(args: &[&str]) -> (bool, String) {
    let mut p = Proc::spawn(NDAP, args);
    let status = p.expect_exit(STEP);
    (status.success(), format!("{}{}", p.stdout(), p.stderr()))
}

fn ok(args: &[&str]) -> String {
    let (success, out) = ndap(args);
    assert!(success, "ndap {} failed:\n{out}", args.join(" "));
    out
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

#[test]
fn collect_train_distill_and_evaluate_a_tiny_policy() {
    let dir = TempDir::new();
    let demos = dir.path().join("demos.safetensors");
    let teacher = dir.path().join("dp.safetensors");
    let two = dir.path().join("dp2.safetensors");
    let one = dir.path().join("dp1.safetensors");
    let eval_json = dir.path().join("eval.json");

    let out = ok(&[
        "collect",
        "demos",
        "--n",
        "3",
        "--region",
        "config",
        "--seed",
        "7",
        "--out",
        &s(&demos),
    ]);
    assert!(out.contains("expert: 3 successes"), "{out}");
    ok(&[
        "train",
        "dp",
        "--data",
        &s(&demos),
        "--out",
        &s(&teacher),
        "--tiny",
    ]);
    ok(&[
        "train",
        "distill",
        "--teacher",
        &s(&teacher),
        "--data",
        &s(&demos),
        "--out2",
        &s(&two),
        "--out1",
        &s(&one),
        "--tiny",
    ]);
    for policy in [&teacher, &two, &one] {
        let out = ok(&[
            "eval",
            "--method",
            "dp",
            "--policy",
            &s(policy),
            "--episodes",
            "2",
            "--region",
            "config",
            "--json",
            &s(&eval_json),
        ]);
        assert!(out.contains("success"), "{out}");
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&eval_json).unwrap()).unwrap();
        assert_eq!(json["summary"]["episodes"], 2, "{json}");
        let episodes = json["episodes"].as_array().unwrap();
        assert_eq!(episodes.len(), 2);
        for e in episodes {
            // Whatever the tiny policy does, the arm never reflex-stops
            // and the episode ran to its end in RUN.
            assert_eq!(e["reflex_stop"], false, "{e}");
            assert_eq!(e["completed_in_run"], true, "{e}");
            let cov = e["max_coverage"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&cov), "{e}");
        }
    }

    // The dynamics side: random interactions, a tiny model, MPPI toward the
    // goal and NDAP (MPPI toward s_R, the policy inside R).
    let interactions = dir.path().join("interactions.safetensors");
    let dynamics = dir.path().join("dynamics.safetensors");
    let out = ok(&[
        "collect",
        "interactions",
        "--episodes",
        "6",
        "--seconds",
        "5",
        "--seed",
        "3",
        "--out",
        &s(&interactions),
    ]);
    assert!(out.contains("6 episodes"), "{out}");
    let out = ok(&[
        "train",
        "dynamics",
        "--data",
        &s(&interactions),
        "--held-out",
        &s(&interactions),
        "--out",
        &s(&dynamics),
        "--tiny",
    ]);
    assert!(out.contains("10-step open loop"), "{out}");
    for method in ["mppi", "ndap"] {
        let out = ok(&[
            "eval",
            "--method",
            method,
            "--policy",
            &s(&two),
            "--dynamics",
            &s(&dynamics),
            "--episodes",
            "2",
            "--seconds",
            "4",
            "--watch-region",
            "--json",
            &s(&eval_json),
        ]);
        assert!(out.contains("reach R within 4 s"), "{out}");
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&eval_json).unwrap()).unwrap();
        for e in json["episodes"].as_array().unwrap() {
            assert_eq!(e["reflex_stop"], false, "{method}: {e}");
            assert_eq!(e["completed_in_run"], true, "{method}: {e}");
        }
    }
    // The robot's own experience as interactions: NDAP pushing (its policy
    // choosing among 2 samples on a selector model of its own), every
    // episode kept, trained on together with the random pushes.
    let own = dir.path().join("own.safetensors");
    let own_config = dir.path().join("own.toml");
    std::fs::write(
        &own_config,
        format!(
            "[planner]\nmethod = \"ndap\"\npolicy_weights = {:?}\ndynamics_weights = {:?}\n\
             policy_candidates = 2\nselect_dynamics_weights = {:?}\n",
            s(&two),
            s(&dynamics),
            s(&dynamics)
        ),
    )
    .unwrap();
    let out = ok(&[
        "collect",
        "interactions",
        "--agent",
        "planner",
        "--config",
        &s(&own_config),
        "--episodes",
        "2",
        "--seconds",
        "3",
        "--seed",
        "100",
        "--out",
        &s(&own),
    ]);
    assert!(out.contains("2 episodes"), "{out}");
    let both = format!("{},{}", s(&interactions), s(&own));
    let out = ok(&[
        "train",
        "dynamics",
        "--data",
        &both,
        "--out",
        &s(&dir.path().join("dynamics_own.safetensors")),
        "--tiny",
        "--rollout-steps",
        "3",
    ]);
    assert!(out.contains("train dynamics: 8 episodes"), "{out}");
    assert!(out.contains("3-step rollout loss"), "{out}");
    // Demonstrations are not interactions (their actions are the expert's
    // intended ones): refused, naming the file.
    let (success, out) = ndap(&[
        "train",
        "dynamics",
        "--data",
        &format!("{},{}", s(&interactions), s(&demos)),
        "--out",
        &s(&dir.path().join("no.safetensors")),
        "--tiny",
    ]);
    assert!(
        !success && out.contains(&s(&demos)) && out.contains("\"demos\""),
        "{out}"
    );

    // Several methods on the same seeds, one JSON, the figures; then the
    // same figures again from the saved JSON.
    let plots = dir.path().join("plots");
    let out = ok(&[
        "eval",
        "--method",
        "dp,mppi",
        "--policy",
        &s(&two),
        "--dynamics",
        &s(&dynamics),
        "--episodes",
        "2",
        "--seconds",
        "2",
        "--json",
        &s(&eval_json),
        "--plot",
        &s(&plots),
    ]);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&eval_json).unwrap()).unwrap();
    let runs = json["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 2, "{out}");
    assert_eq!(runs[1]["summary"]["method"], "mppi");
    assert_eq!(
        runs[0]["episodes"][0]["seed"],
        runs[1]["episodes"][0]["seed"]
    );
    let svg = |name: &str| {
        let text = std::fs::read_to_string(plots.join(name))
            .unwrap_or_else(|e| panic!("{name}: {e}\n{out}"));
        assert!(text.starts_with("<svg"), "{name}");
        text
    };
    assert!(svg("success_by_method.svg").contains(">\nmppi\n<"));
    svg("initial_poses_dp.svg");
    std::fs::remove_dir_all(&plots).unwrap();
    ok(&[
        "plot",
        &s(&eval_json),
        "--policy",
        &s(&two),
        "--out",
        &s(&plots),
    ]);
    svg("initial_poses_mppi.svg");
    let (success, out) = ndap(&["plot", &s(&demos), "--out", &s(&plots)]);
    assert!(
        !success && out.contains("not an `ndap eval --json` file"),
        "{out}"
    );

    // Data efficiency at CI size: nested subsets of the demonstrations.
    let eff = dir.path().join("efficiency");
    let out = ok(&[
        "efficiency",
        "--data",
        &s(&demos),
        "--demos",
        "3",
        "--augment",
        "mirror",
        "--tiny",
        "--steps",
        "10",
        "--episodes",
        "1",
        "--seconds",
        "2",
        "--dynamics",
        &s(&dynamics),
        "--out",
        &s(&eff),
    ]);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(eff.join("efficiency.json")).unwrap())
            .unwrap_or_else(|e| panic!("{e}\n{out}"));
    let rows = json["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 1);
    assert_eq!(rows[0]["demos"], 3);
    assert_eq!(json["augment"], serde_json::json!(["mirror"]), "{out}");
    assert_eq!(json["tube_margin_mm"], 30.0, "{out}");
    assert!(out.contains("3 demos (+ mirror: 6 episodes)"), "{out}");
    assert_eq!(rows[0]["ndap"]["method"], "ndap");
    assert!(eff.join("dp_3demos.safetensors").exists());
    assert!(
        std::fs::read_to_string(eff.join("data_efficiency.svg"))
            .unwrap()
            .starts_with("<svg")
    );
    // The policy left by that run has the default 30 mm tube: a rerun that
    // asks for another tube must not reuse it silently.
    let (success, out) = ndap(&[
        "efficiency",
        "--data",
        &s(&demos),
        "--demos",
        "3",
        "--tube-margin-mm",
        "10",
        "--out",
        &s(&eff),
    ]);
    assert!(
        !success && out.contains("state tube of 30 mm") && out.contains("--tube-margin-mm 10"),
        "{out}"
    );
    let (success, out) = ndap(&[
        "efficiency",
        "--data",
        &s(&demos),
        "--demos",
        "3,5",
        "--out",
        &s(&eff),
    ]);
    assert!(
        !success && out.contains("holds 3 demonstrations") && out.contains("ndap collect demos"),
        "{out}"
    );
    // One demonstration leaves R without an inside for MPPI to plan into.
    let (success, out) = ndap(&[
        "efficiency",
        "--data",
        &s(&demos),
        "--demos",
        "1,3",
        "--out",
        &s(&eff),
    ]);
    assert!(
        !success && out.contains("--demos 1") && out.contains("at least 3"),
        "{out}"
    );

    // A dynamics file where a policy belongs, and the other way round.
    let (success, out) = ndap(&[
        "eval",
        "--method",
        "ndap",
        "--policy",
        &s(&dynamics),
        "--dynamics",
        &s(&dynamics),
        "--episodes",
        "1",
    ]);
    assert!(!success && out.contains("planner.policy_weights"), "{out}");
    let (success, out) = ndap(&[
        "eval",
        "--method",
        "mppi",
        "--dynamics",
        &s(&two),
        "--episodes",
        "1",
    ]);
    assert!(
        !success && out.contains("planner.dynamics_weights"),
        "{out}"
    );

    // Bad input: a demonstration set where a policy is expected, an unknown
    // method, and an interactions set passed as demonstrations.
    let (success, out) = ndap(&[
        "eval",
        "--method",
        "dp",
        "--policy",
        &s(&demos),
        "--episodes",
        "1",
    ]);
    assert!(
        !success && out.contains("planner.policy_weights") && out.contains("demos.safetensors"),
        "{out}"
    );
    let (success, out) = ndap(&["eval", "--method", "magic", "--episodes", "1"]);
    assert!(!success && out.contains("dp, mppi, ndap"), "{out}");
    let (success, out) = ndap(&["train", "dp", "--data", &s(&teacher), "--out", &s(&one)]);
    assert!(!success && out.contains("dp.safetensors"), "{out}");
}

#[test]
fn a_mirror_augmented_policy_distils_and_rebuilds_its_tube_from_the_expert_file() {
    // `--augment mirror` trains on the demonstrations and their
    // reflections; the file records it, so the distiller and `train tube`
    // rebuild the same training set from the expert's file alone.
    let dir = TempDir::new();
    let demos = dir.path().join("demos.safetensors");
    let teacher = dir.path().join("dp.safetensors");
    ok(&[
        "collect",
        "demos",
        "--n",
        "2",
        "--region",
        "config",
        "--seed",
        "5",
        "--out",
        &s(&demos),
    ]);
    let out = ok(&[
        "train",
        "dp",
        "--data",
        &s(&demos),
        "--out",
        &s(&teacher),
        "--tiny",
        "--augment",
        "mirror",
    ]);
    assert!(out.contains("2 demos (+ mirror: 4 episodes)"), "{out}");
    // R is the expert's: 2 starts, not 4.
    assert!(out.contains("support region of 2 demos"), "{out}");
    let out = ok(&[
        "train",
        "distill",
        "--teacher",
        &s(&teacher),
        "--data",
        &s(&demos),
        "--out2",
        &s(&dir.path().join("dp2.safetensors")),
        "--out1",
        &s(&dir.path().join("dp1.safetensors")),
        "--tiny",
    ]);
    assert!(out.contains("wrote"), "{out}");
    let out = ok(&[
        "train",
        "tube",
        "--policy",
        &s(&teacher),
        "--data",
        &s(&demos),
    ]);
    assert!(
        out.contains("state tube of 2 demos (+ mirror: 4 episodes)"),
        "{out}"
    );

    let (success, out) = ndap(&[
        "train",
        "dp",
        "--data",
        &s(&demos),
        "--out",
        &s(&teacher),
        "--tiny",
        "--augment",
        "flip",
    ]);
    assert!(
        !success && out.contains("flip") && out.contains("mirror"),
        "{out}"
    );
}
