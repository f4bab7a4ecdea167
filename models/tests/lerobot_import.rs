//! `ndap import lerobot` against LeRobot itself, without torch: the fixture
//! in `tests/fixtures/lerobot/` (written once by
//! `scripts/lerobot/make_fixture.py` with LeRobot's own modules) holds a
//! tiny checkpoint and LeRobot's numbers for it. Targets (issue 23): one
//! network evaluation within 1e-5, a full DDIM chain within 1e-4, in
//! normalised action space; bad checkpoints refused with file and field.

use std::path::{Path, PathBuf};

use ndap_models::kernels::Isa;
use ndap_models::nn::unet::UpsampleKind;
use ndap_models::policy::TrainedPolicy;
use ndap_models::policy::lerobot::{import_lerobot, lerobot_cond_column};
use ndap_models::policy::schedule::{NoiseSchedule, SamplerKind, step_in_place};
use ndap_models::runtime::UnetRuntime;
use serde_json::Value;

fn fixture_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/lerobot")
}

fn parity() -> Value {
    let text = std::fs::read_to_string(fixture_dir().join("parity.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn floats(v: &Value) -> Vec<f32> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap() as f32)
        .collect()
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// ndap's observation window (per step: 18 keypoint coordinates, then the
/// pusher) from LeRobot's raw `state` / `environment_state` rows.
fn ndap_window(case: &Value) -> Vec<f32> {
    let st = floats(&case["state"]);
    let en = floats(&case["environment_state"]);
    let mut w = Vec::new();
    for s in 0..2 {
        w.extend_from_slice(&en[s * 18..(s + 1) * 18]);
        w.extend_from_slice(&st[s * 2..(s + 1) * 2]);
    }
    w
}

fn imported() -> TrainedPolicy {
    import_lerobot(&fixture_dir().join("ckpt")).unwrap()
}

/// ndap's normalised conditioning for a fixture case.
fn ndap_cond(p: &TrainedPolicy, case: &Value) -> Vec<f32> {
    let mut c = ndap_window(case);
    p.meta.normalizer.obs.normalize(&mut c);
    c
}

#[test]
fn import_reads_the_checkpoint_and_survives_the_policy_file() {
    let p = imported();
    let m = &p.meta;
    assert_eq!(m.unet.down_dims, [8, 16, 32]);
    assert_eq!(m.unet.upsample, UpsampleKind::ConvTranspose);
    assert_eq!(m.sampler.kind, SamplerKind::Ddim);
    let fx = parity();
    let want_ts: Vec<usize> = fx["ddim_chain"]["timesteps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_u64().unwrap() as usize)
        .collect();
    assert_eq!(m.sampler.timesteps, want_ts, "LeRobot's DDIM timesteps");
    assert_eq!(m.imported.as_ref().unwrap().source, "lerobot");

    let dir = tempdir("roundtrip");
    let path = dir.join("p.safetensors");
    p.save(&path).unwrap();
    let back = TrainedPolicy::load(&path).unwrap();
    assert_eq!(back.meta, p.meta);
    let a = p.tensors().unwrap();
    let b = back.tensors().unwrap();
    assert_eq!(a, b);
}

#[test]
fn conditioning_matches_lerobot_preprocessing() {
    let p = imported();
    for (i, case) in parity()["cond"].as_array().unwrap().iter().enumerate() {
        let ours = ndap_cond(&p, case);
        let theirs = floats(&case["global_cond"]);
        let permuted: Vec<f32> = (0..ours.len())
            .map(|j| theirs[lerobot_cond_column(j)])
            .collect();
        let err = max_abs_diff(&ours, &permuted);
        println!("cond case {i}: max |Δ| = {err:e}");
        assert!(err <= 1e-5, "cond case {i}: {err}");
        // The constant environment dimension (5) maps to −1, LeRobot's rule.
        assert_eq!(ours[5], -1.0);
        assert_eq!(ours[20 + 5], -1.0);
    }
}

#[test]
fn one_network_evaluation_matches_lerobot_on_every_isa() {
    let p = imported();
    let fx = parity();
    let conds: Vec<Vec<f32>> = fx["cond"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| ndap_cond(&p, c))
        .collect();
    let tensors = p.tensors().unwrap();
    let cases = fx["unet"].as_array().unwrap();
    assert!(cases.len() >= 4);
    for isa in Isa::available() {
        let mut rt =
            UnetRuntime::from_tensors_isa(&p.meta.unet, |n| tensors.get(n).cloned(), isa).unwrap();
        let mut worst = 0.0f32;
        for case in cases {
            let x = floats(&case["sample"]);
            let want = floats(&case["output"]);
            let t = case["timestep"].as_f64().unwrap() as f32;
            let cond = &conds[case["cond_case"].as_u64().unwrap() as usize];
            let mut out = vec![0.0; x.len()];
            rt.forward(&x, t, cond, &mut out);
            let err = max_abs_diff(&out, &want);
            assert!(err <= 1e-5, "{isa} t={t}: max |Δ| = {err}");
            worst = worst.max(err);
        }
        println!(
            "{isa}: {} U-Net evaluations, max |Δ| = {worst:e}",
            cases.len()
        );
    }
    // The candle network (the numerical reference of ndap's samplers) on
    // the same weights, through its own ConvTranspose1d.
    let net = p.network().unwrap();
    let mut worst = 0.0f32;
    for case in cases {
        let x = floats(&case["sample"]);
        let want = floats(&case["output"]);
        let t = case["timestep"].as_f64().unwrap() as f32;
        let cond = &conds[case["cond_case"].as_u64().unwrap() as usize];
        let dev = candle_core::Device::Cpu;
        let xs = candle_core::Tensor::from_vec(x.clone(), (1, 16, 2), &dev).unwrap();
        let ts = candle_core::Tensor::from_vec(vec![t], 1, &dev).unwrap();
        let cs = candle_core::Tensor::from_vec(cond.clone(), (1, cond.len()), &dev).unwrap();
        let out: Vec<f32> = net
            .forward(&xs, &ts, &cs)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        worst = worst.max(max_abs_diff(&out, &want));
    }
    println!("candle: max |Δ| = {worst:e}");
    assert!(worst <= 1e-5, "candle reference: {worst}");
}

#[test]
fn the_ddim_chain_matches_lerobot_on_every_isa() {
    let p = imported();
    let fx = parity();
    let chain = &fx["ddim_chain"];
    let cond = ndap_cond(
        &p,
        &fx["cond"][chain["cond_case"].as_u64().unwrap() as usize],
    );
    let noise = floats(&chain["noise"]);
    let want = floats(&chain["sample"]);
    let coefs = NoiseSchedule::new(&p.meta.schedule).coefs(&p.meta.sampler);
    let tensors = p.tensors().unwrap();
    for isa in Isa::available() {
        let mut rt =
            UnetRuntime::from_tensors_isa(&p.meta.unet, |n| tensors.get(n).cloned(), isa).unwrap();
        let mut z = noise.clone();
        let mut m = vec![0.0; z.len()];
        let empty = vec![0.0; z.len()];
        let s = &p.meta.sampler;
        for c in &coefs {
            rt.forward(&z, c.timestep, &cond, &mut m);
            step_in_place(
                c,
                s.kind,
                s.parameterisation,
                s.clip_sample,
                &mut z,
                &m,
                &empty,
            );
        }
        let err = max_abs_diff(&z, &want);
        println!(
            "{isa}: DDIM chain of {} steps, max |Δ| = {err:e}",
            coefs.len()
        );
        assert!(err <= 1e-4, "{isa}: {err}");
        // The post-processor's raw actions (mm), through ndap's unnormaliser.
        p.meta.normalizer.action.unnormalize(&mut z);
        let raw = floats(&chain["actions_raw"]);
        let err_mm = max_abs_diff(&z, &raw);
        println!("{isa}: raw actions max |Δ| = {err_mm:e} mm");
        assert!(err_mm <= 1e-4 * 460.0, "{isa}: {err_mm} mm");
    }
}

fn tempdir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ndap-lerobot-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A copy of the fixture checkpoint, with `edit` applied to its config.json.
fn broken(tag: &str, edit: impl FnOnce(&mut Value, &Path)) -> PathBuf {
    let dir = tempdir(tag);
    for e in std::fs::read_dir(fixture_dir().join("ckpt")).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), dir.join(e.file_name())).unwrap();
    }
    let cfg_path = dir.join("config.json");
    let mut cfg: Value =
        serde_json::from_str(&std::fs::read_to_string(&cfg_path).unwrap()).unwrap();
    edit(&mut cfg, &dir);
    std::fs::write(&cfg_path, serde_json::to_string_pretty(&cfg).unwrap()).unwrap();
    dir
}

fn refusal(dir: &Path) -> String {
    let e = import_lerobot(dir).expect_err("a bad checkpoint must be refused");
    let msg = e.to_string();
    println!("{msg}");
    msg
}

#[test]
fn bad_checkpoints_are_refused_with_file_and_field() {
    // Images.
    let d = broken("images", |c, _| {
        c["input_features"]["observation.image"] =
            serde_json::json!({"type": "VISUAL", "shape": [3, 96, 96]});
    });
    let m = refusal(&d);
    assert!(m.contains("config.json") && m.contains("input_features.observation.image"));
    assert!(m.contains("image"), "{m}");

    // Another observation layout.
    let d = broken("layout", |c, _| {
        c["input_features"]["observation.environment_state"]["shape"] = serde_json::json!([16]);
    });
    let m = refusal(&d);
    assert!(
        m.contains("config.json") && m.contains("input_features.observation.environment_state")
    );

    // Another horizon the U-Net cannot halve twice.
    let d = broken("horizon", |c, _| c["horizon"] = serde_json::json!(10));
    let m = refusal(&d);
    assert!(m.contains("config.json") && m.contains("`horizon`"), "{m}");

    // An action chunk longer than ndap's planner executes.
    let d = broken("chunk", |c, _| {
        c["horizon"] = serde_json::json!(32);
        c["n_action_steps"] = serde_json::json!(20);
    });
    let m = refusal(&d);
    assert!(
        m.contains("config.json") && m.contains("`n_action_steps`"),
        "{m}"
    );

    // Unknown scheduler.
    let d = broken("sched", |c, _| {
        c["noise_scheduler_type"] = serde_json::json!("PNDM");
    });
    let m = refusal(&d);
    assert!(
        m.contains("config.json") && m.contains("`noise_scheduler_type`") && m.contains("PNDM")
    );

    // Missing normaliser files.
    let d = broken("nopre", |_, dir| {
        std::fs::remove_file(dir.join("policy_preprocessor.json")).unwrap();
    });
    let m = refusal(&d);
    assert!(
        m.contains("policy_preprocessor.json") && m.contains("missing"),
        "{m}"
    );
    let d = broken("nostats", |_, dir| {
        let pre: Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join("policy_preprocessor.json")).unwrap(),
        )
        .unwrap();
        let f = pre["steps"]
            .as_array()
            .unwrap()
            .iter()
            .find_map(|s| s["state_file"].as_str())
            .unwrap()
            .to_string();
        std::fs::remove_file(dir.join(f)).unwrap();
    });
    let m = refusal(&d);
    assert!(m.contains(".safetensors") && m.contains("missing"), "{m}");

    // GroupNorm groups LeRobot's hard-coded final block would not use.
    let d = broken("groups", |c, _| c["n_groups"] = serde_json::json!(4));
    let m = refusal(&d);
    assert!(m.contains("`n_groups`"), "{m}");

    // Not a directory at all.
    let m = refusal(&fixture_dir().join("parity.json"));
    assert!(
        m.contains("parity.json") && m.contains("not a directory"),
        "{m}"
    );
}

/// Rewrites the copy's `model.safetensors` through `edit` (name → tensor).
fn rewrite_model(
    dir: &Path,
    edit: impl FnOnce(&mut std::collections::BTreeMap<String, (Vec<usize>, Vec<u8>)>),
) {
    let path = dir.join("model.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut all: std::collections::BTreeMap<String, (Vec<usize>, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(n, v)| (n, (v.shape().to_vec(), v.data().to_vec())))
        .collect();
    edit(&mut all);
    let views: Vec<(String, safetensors::tensor::TensorView)> = all
        .iter()
        .map(|(n, (s, b))| {
            (
                n.clone(),
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b)
                    .unwrap(),
            )
        })
        .collect();
    safetensors::serialize_to_file(views, None, &path).unwrap();
}

#[test]
fn bad_tensors_are_refused_by_lerobot_name() {
    // A missing tensor is named as LeRobot names it.
    let d = broken("missing-tensor", |_, _| {});
    rewrite_model(&d, |m| {
        m.remove("diffusion.unet.up_modules.0.2.weight").unwrap();
    });
    let msg = refusal(&d);
    assert!(
        msg.contains("model.safetensors")
            && msg.contains("`diffusion.unet.up_modules.0.2.weight`")
            && msg.contains("missing"),
        "{msg}"
    );

    // An image encoder's tensors: not a state-only policy.
    let d = broken("encoder", |_, _| {});
    rewrite_model(&d, |m| {
        m.insert(
            "diffusion.rgb_encoder.backbone.0.weight".into(),
            (vec![1], vec![0; 4]),
        );
    });
    let msg = refusal(&d);
    assert!(
        msg.contains("diffusion.rgb_encoder.backbone.0.weight"),
        "{msg}"
    );

    // A shape that does not fit config.json's U-Net.
    let d = broken("shape", |_, _| {});
    rewrite_model(&d, |m| {
        let t = m.get_mut("diffusion.unet.final_conv.1.bias").unwrap();
        t.0 = vec![1];
        t.1.truncate(4);
    });
    let msg = refusal(&d);
    assert!(
        msg.contains("`diffusion.unet.final_conv.1.bias`") && msg.contains("shape [1]"),
        "{msg}"
    );
}
