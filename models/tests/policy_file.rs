//! The policy file: a save/load round trip keeps everything, and every kind
//! of corruption is refused with an error naming the file and the field or
//! tensor at fault.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use ndap_models::policy::file::META_KEY;
use ndap_models::policy::init::weights_by_name;
use ndap_models::policy::synthetic::synthetic_demos;
use ndap_models::policy::train::TrainLength;
use ndap_models::policy::{PolicyError, TrainOptions, TrainedPolicy, train_dp};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde_json::Value;

fn dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("ndap-policy-file-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn trained() -> TrainedPolicy {
    let mut o = TrainOptions::tiny();
    o.optim.length = TrainLength::Steps(3);
    o.optim.batch_size = 8;
    let mut p = train_dp(&o, &synthetic_demos(2, 12, 4), false).unwrap();
    p.meta.support_region = Some(r#"{"kind":"hull","points":[[0.2,0.3,0.0]]}"#.into());
    p
}

type Tensors = BTreeMap<String, (Dtype, Vec<usize>, Vec<u8>)>;
/// (case name, the edit, what the error must mention).
type Case<'a, T> = (&'a str, Box<dyn FnOnce(&mut T)>, &'a str);

/// Copies `src` to `dst`, editing the metadata JSON and the tensors.
fn rewrite(
    src: &Path,
    dst: &Path,
    meta: impl FnOnce(&mut Value),
    tensors: impl FnOnce(&mut Tensors),
) {
    let bytes = std::fs::read(src).unwrap();
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let mut json: Value =
        serde_json::from_str(&header.metadata().as_ref().unwrap()[META_KEY]).unwrap();
    meta(&mut json);
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut ts: Tensors = st
        .tensors()
        .into_iter()
        .map(|(n, v)| (n, (v.dtype(), v.shape().to_vec(), v.data().to_vec())))
        .collect();
    tensors(&mut ts);
    let views: Vec<(String, TensorView)> = ts
        .iter()
        .map(|(n, (d, s, b))| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()))
        .collect();
    let md = HashMap::from([(META_KEY.to_string(), json.to_string())]);
    safetensors::serialize_to_file(views, Some(md), dst).unwrap();
}

fn load_err(path: &Path) -> (PolicyError, String) {
    let e = TrainedPolicy::load(path).unwrap_err();
    let s = e.to_string();
    assert!(s.contains(&path.display().to_string()), "no path in: {s}");
    (e, s)
}

#[test]
fn a_policy_round_trips_through_its_file() {
    let p = trained();
    let path = dir().join("rt.safetensors");
    p.save(&path).unwrap();
    let back = TrainedPolicy::load(&path).unwrap();
    assert_eq!(back.meta, p.meta);
    assert_eq!(
        weights_by_name(&back.weights).unwrap(),
        weights_by_name(&p.weights).unwrap()
    );
    assert_eq!(back.meta.support_region, p.meta.support_region);
    assert_eq!(back.meta.horizons.n_action_steps, 8);
    assert_eq!(back.meta.sampler.timesteps, [84, 72, 60, 48, 36, 24, 12, 0]);
    // The runtime loads the same weights.
    ndap_models::policy::RuntimeSampler::new(&back).unwrap();
}

#[test]
fn every_corruption_is_refused_with_the_file_and_the_field() {
    let p = trained();
    let d = dir();
    let good = d.join("good.safetensors");
    p.save(&good).unwrap();

    // Missing and unreadable files.
    let (e, _) = load_err(&d.join("absent.safetensors"));
    assert!(matches!(e, PolicyError::Io { .. }));
    let garbage = d.join("garbage.safetensors");
    std::fs::write(&garbage, b"definitely not safetensors").unwrap();
    assert!(matches!(load_err(&garbage).0, PolicyError::Format { .. }));
    let truncated = d.join("truncated.safetensors");
    let bytes = std::fs::read(&good).unwrap();
    std::fs::write(&truncated, &bytes[..bytes.len() - 100]).unwrap();
    assert!(matches!(load_err(&truncated).0, PolicyError::Format { .. }));

    // A plain safetensors file without our metadata.
    let bare = d.join("bare.safetensors");
    let data = vec![0u8; 8];
    let v = TensorView::new(Dtype::F32, vec![2], &data).unwrap();
    safetensors::serialize_to_file(vec![("x", v)], None, &bare).unwrap();
    let (e, s) = load_err(&bare);
    assert!(
        matches!(e, PolicyError::Format { .. }) && s.contains(META_KEY),
        "{s}"
    );

    // Metadata faults: (what to change, the field the error must name).
    let cases: Vec<Case<Value>> = vec![
        (
            "version",
            Box::new(|m| m["format_version"] = 2.into()),
            "format_version",
        ),
        (
            "horizon",
            Box::new(|m| m["horizons"]["horizon"] = 24.into()),
            "horizons.horizon",
        ),
        (
            "unet",
            Box::new(|m| m["unet"]["down_dims"] = serde_json::json!([16, 30])),
            "unet",
        ),
        (
            "cond",
            Box::new(|m| m["unet"]["global_cond_dim"] = 20.into()),
            "unet.global_cond_dim",
        ),
        (
            "obs-normaliser",
            Box::new(|m| {
                m["normalizer"]["obs"]["min"].as_array_mut().unwrap().pop();
            }),
            "normalizer.obs",
        ),
        (
            "action-normaliser",
            Box::new(|m| m["normalizer"]["action"]["max"][0] = (-1e9).into()),
            "normalizer.action",
        ),
        (
            "timesteps",
            Box::new(|m| m["sampler"]["timesteps"] = serde_json::json!([84, 90])),
            "sampler.timesteps",
        ),
        (
            "train-steps",
            Box::new(|m| m["schedule"]["train_steps"] = 1.into()),
            "schedule.train_steps",
        ),
        (
            "missing-field",
            Box::new(|m| {
                m.as_object_mut().unwrap().remove("schedule");
            }),
            "schedule",
        ),
        (
            "action-horizon",
            Box::new(|m| m["horizons"]["n_action_steps"] = 16.into()),
            "horizons.n_action_steps",
        ),
    ];
    for (name, edit, field) in cases {
        let path = d.join(format!("meta-{name}.safetensors"));
        rewrite(&good, &path, edit, |_| {});
        let (e, s) = load_err(&path);
        println!("{s}");
        assert!(matches!(e, PolicyError::Field { .. }), "{name}: {s}");
        assert!(s.contains(field), "{name}: `{field}` not in: {s}");
    }

    // Tensor faults: each names the tensor.
    let victim = "final_conv.1.weight";
    let tensor_cases: Vec<Case<Tensors>> = vec![
        (
            "missing",
            Box::new(|t| {
                t.remove(victim);
            }),
            "missing",
        ),
        (
            "shape",
            Box::new(|t| {
                let e = t.get_mut(victim).unwrap();
                e.1 = vec![e.1.iter().product()];
            }),
            "shape",
        ),
        (
            "dtype",
            Box::new(|t| {
                let e = t.get_mut(victim).unwrap();
                e.0 = Dtype::I32;
            }),
            "dtype",
        ),
        (
            "nan",
            Box::new(|t| {
                let e = t.get_mut(victim).unwrap();
                e.2[..4].copy_from_slice(&f32::NAN.to_le_bytes());
            }),
            "NaN",
        ),
        (
            "extra",
            Box::new(|t| {
                let e = t[victim].clone();
                t.insert("stray.weight".into(), e);
            }),
            "stray.weight",
        ),
    ];
    for (name, edit, what) in tensor_cases {
        let path = d.join(format!("tensor-{name}.safetensors"));
        rewrite(&good, &path, |_| {}, edit);
        let (e, s) = load_err(&path);
        println!("{s}");
        assert!(matches!(e, PolicyError::Tensor { .. }), "{name}: {s}");
        assert!(s.contains(what), "{name}: `{what}` not in: {s}");
        if name != "extra" {
            assert!(s.contains(victim), "{name}: {s}");
        }
    }
    std::fs::remove_dir_all(&d).ok();
}
