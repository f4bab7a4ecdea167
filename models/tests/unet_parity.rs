//! The allocation-free runtime U-Net against the candle model it mirrors:
//! same weights (every variable re-drawn from a seeded RNG, GroupNorm γ/β
//! included, so no parameter sits at a value that would hide a wiring bug),
//! batch-1 inputs at several timesteps and conditions.
//!
//! Relative error = max|runtime − candle| / max(max|candle|, 1e-6), ≤ 1e-4.

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use ndap_models::nn::{ConditionalUnet1d, UnetConfig};
use ndap_models::runtime::{Isa, RuntimeError, UnetRuntime};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const TOL: f64 = 1e-4;

/// Builds the candle model and re-draws every variable from `seed`.
fn seeded_model(cfg: &UnetConfig, seed: u64) -> (VarMap, ConditionalUnet1d) {
    let vm = VarMap::new();
    let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
    let model = ConditionalUnet1d::new(vb, cfg).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut names: Vec<String> = vm.data().lock().unwrap().keys().cloned().collect();
    names.sort(); // HashMap order is random; the draw order must not be.
    let data = vm.data().lock().unwrap();
    for name in names {
        let var = &data[&name];
        let shape = var.dims().to_vec();
        let n: usize = shape.iter().product();
        let is_norm = name.ends_with("block.1.weight") || name.ends_with("block.1.bias");
        let values: Vec<f32> = if is_norm && name.ends_with("weight") {
            (0..n).map(|_| rng.random_range(0.5..1.5)).collect()
        } else if name.ends_with("bias") {
            (0..n).map(|_| rng.random_range(-0.3..0.3)).collect()
        } else {
            // Uniform with unit-variance-preserving scale for the fan-in.
            let fan_in: usize = shape[1..].iter().product();
            let b = (3.0 / fan_in as f32).sqrt();
            (0..n).map(|_| rng.random_range(-b..b)).collect()
        };
        var.set(&Tensor::from_vec(values, shape, &Device::Cpu).unwrap())
            .unwrap();
    }
    drop(data);
    (vm, model)
}

fn candle_forward(
    m: &ConditionalUnet1d,
    cfg: &UnetConfig,
    x: &[f32],
    t: f32,
    c: &[f32],
) -> Vec<f32> {
    let dev = Device::Cpu;
    let xs = Tensor::from_slice(x, (1, cfg.horizon, cfg.action_dim), &dev).unwrap();
    let ts = Tensor::from_slice(&[t], 1, &dev).unwrap();
    let cs = Tensor::from_slice(c, (1, cfg.global_cond_dim), &dev).unwrap();
    m.forward(&xs, &ts, &cs)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap()
}

fn rel_err(a: &[f32], b: &[f32]) -> f64 {
    let num = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs() as f64)
        .fold(0.0, f64::max);
    let den = b
        .iter()
        .map(|y| y.abs() as f64)
        .fold(0.0, f64::max)
        .max(1e-6);
    num / den
}

/// Runs `cases` inputs through both and returns the worst relative error.
fn parity(cfg: &UnetConfig, seed: u64, isa: Isa) -> f64 {
    let (vm, model) = seeded_model(cfg, seed);
    let host: std::collections::HashMap<String, (Vec<usize>, Vec<f32>)> = vm
        .data()
        .lock()
        .unwrap()
        .iter()
        .map(|(k, v)| {
            (
                k.clone(),
                (
                    v.dims().to_vec(),
                    v.flatten_all().unwrap().to_vec1().unwrap(),
                ),
            )
        })
        .collect();
    let mut rt = UnetRuntime::from_tensors_isa(cfg, |n| host.get(n).cloned(), isa).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    let mut worst = 0.0f64;
    let n = cfg.horizon * cfg.action_dim;
    let mut out = vec![0.0; n];
    for &t in &[0.0f32, 1.0, 17.5, 63.0, 99.0] {
        for _ in 0..2 {
            let x: Vec<f32> = (0..n).map(|_| rng.random_range(-1.5..1.5)).collect();
            let c: Vec<f32> = (0..cfg.global_cond_dim)
                .map(|_| rng.random_range(-2.0..2.0))
                .collect();
            let want = candle_forward(&model, cfg, &x, t, &c);
            rt.forward(&x, t, &c, &mut out);
            let e = rel_err(&out, &want);
            assert!(
                want.iter().any(|v| v.abs() > 1e-3),
                "degenerate reference output"
            );
            worst = worst.max(e);
        }
    }
    worst
}

/// Every kernel path this CPU runs (each is checked against candle).
fn isas() -> Vec<Isa> {
    Isa::available()
}

#[test]
fn default_config_matches_candle() {
    let cfg = UnetConfig::default();
    for isa in isas() {
        let e = parity(&cfg, 1, isa);
        println!("default config {isa:?}: max relative error {e:.3e}");
        assert!(e <= TOL, "{isa:?}: {e}");
    }
}

#[test]
fn small_config_matches_candle() {
    let cfg = UnetConfig {
        action_dim: 2,
        horizon: 8,
        global_cond_dim: 12,
        down_dims: vec![32, 64],
        kernel_size: 5,
        n_groups: 8,
        step_embed_dim: 32,
        ..UnetConfig::default()
    };
    for isa in isas() {
        let e = parity(&cfg, 2, isa);
        println!("down_dims [32,64], horizon 8 {isa:?}: max relative error {e:.3e}");
        assert!(e <= TOL, "{isa:?}: {e}");
    }
}

#[test]
fn odd_config_matches_candle() {
    // One level (no up path), kernel 3, 3-D actions, no observation input.
    let cfg = UnetConfig {
        action_dim: 3,
        horizon: 6,
        global_cond_dim: 0,
        down_dims: vec![24],
        kernel_size: 3,
        n_groups: 4,
        step_embed_dim: 16,
        ..UnetConfig::default()
    };
    for isa in isas() {
        let e = parity(&cfg, 3, isa);
        println!("one level, k3 {isa:?}: max relative error {e:.3e}");
        assert!(e <= TOL, "{isa:?}: {e}");
    }
    // Four levels down to length 1.
    let cfg = UnetConfig {
        action_dim: 2,
        horizon: 8,
        global_cond_dim: 4,
        down_dims: vec![16, 16, 32, 32],
        kernel_size: 5,
        n_groups: 4,
        step_embed_dim: 8,
        ..UnetConfig::default()
    };
    for isa in isas() {
        let e = parity(&cfg, 4, isa);
        println!("four levels {isa:?}: max relative error {e:.3e}");
        assert!(e <= TOL, "{isa:?}: {e}");
    }
}

#[test]
fn a_varmap_and_its_safetensors_file_give_the_same_network() {
    let cfg = UnetConfig {
        down_dims: vec![16, 32],
        horizon: 8,
        ..UnetConfig::default()
    };
    let (vm, _) = seeded_model(&cfg, 5);
    let path = std::env::temp_dir().join(format!(
        "ndap-unet-parity-{}.safetensors",
        std::process::id()
    ));
    vm.save(&path).unwrap();
    let mut a = UnetRuntime::from_varmap(&cfg, &vm).unwrap();
    let mut b = UnetRuntime::from_safetensors_file(&cfg, &path).unwrap();
    std::fs::remove_file(&path).ok();
    let x: Vec<f32> = (0..16).map(|i| (i as f32 * 0.3).sin()).collect();
    let c: Vec<f32> = (0..40).map(|i| (i as f32 * 0.7).cos()).collect();
    let (mut ya, mut yb) = (vec![0.0; 16], vec![0.0; 16]);
    a.forward(&x, 12.0, &c, &mut ya);
    b.forward(&x, 12.0, &c, &mut yb);
    assert_eq!(ya, yb);

    let missing = std::env::temp_dir().join("ndap-unet-parity-no-such-file.safetensors");
    let err = UnetRuntime::from_safetensors_file(&cfg, &missing)
        .unwrap_err()
        .to_string();
    assert!(err.contains("no-such-file"), "{err}");
}

#[test]
fn a_mis_shaped_or_missing_tensor_is_named_in_the_error() {
    let cfg = UnetConfig {
        down_dims: vec![16, 32],
        horizon: 8,
        ..UnetConfig::default()
    };
    let (vm, _) = seeded_model(&cfg, 6);
    let host: std::collections::HashMap<String, (Vec<usize>, Vec<f32>)> = vm
        .data()
        .lock()
        .unwrap()
        .iter()
        .map(|(k, v)| {
            (
                k.clone(),
                (
                    v.dims().to_vec(),
                    v.flatten_all().unwrap().to_vec1().unwrap(),
                ),
            )
        })
        .collect();
    let bad = "mid_modules.1.blocks.0.block.0.weight";
    let err = UnetRuntime::from_tensors(&cfg, |n| {
        let (shape, data) = host.get(n).cloned()?;
        if n == bad {
            Some((vec![shape[0], shape[1], 3], data))
        } else {
            Some((shape, data))
        }
    })
    .unwrap_err();
    let msg = err.to_string();
    println!("{msg}");
    assert!(matches!(err, RuntimeError::Shape { .. }), "{err:?}");
    assert!(msg.contains(bad) && msg.contains("[32, 32, 5]"), "{msg}");

    let gone = "up_modules.0.0.cond_encoder.1.bias";
    let err = UnetRuntime::from_tensors(&cfg, |n| {
        if n == gone {
            None
        } else {
            host.get(n).cloned()
        }
    })
    .unwrap_err();
    let msg = err.to_string();
    println!("{msg}");
    assert!(
        matches!(err, RuntimeError::Missing { .. }) && msg.contains(gone) && msg.contains("[32]"),
        "{msg}"
    );

    let short = "final_conv.1.weight";
    let err = UnetRuntime::from_tensors(&cfg, |n| {
        let (shape, mut data) = host.get(n).cloned()?;
        if n == short {
            data.pop();
        }
        Some((shape, data))
    })
    .unwrap_err();
    assert!(
        matches!(err, RuntimeError::Length { .. }) && err.to_string().contains(short),
        "{err}"
    );

    let bad_cfg = UnetConfig { horizon: 7, ..cfg };
    let err = UnetRuntime::from_tensors(&bad_cfg, |n| host.get(n).cloned()).unwrap_err();
    assert!(err.to_string().contains("horizon"), "{err}");
}

#[test]
fn a_nan_input_reaches_the_output_as_in_candle() {
    // A broken observation must not be laundered into a plausible action
    // (the planner checks the output for finiteness).
    let cfg = UnetConfig {
        down_dims: vec![16, 32],
        horizon: 8,
        ..UnetConfig::default()
    };
    let (vm, model) = seeded_model(&cfg, 7);
    let mut rt = UnetRuntime::from_varmap(&cfg, &vm).unwrap();
    let x = vec![0.1f32; 16];
    let mut c = vec![0.2f32; 40];
    c[3] = f32::NAN;
    let mut out = vec![0.0; 16];
    rt.forward(&x, 5.0, &c, &mut out);
    assert!(out.iter().all(|v| v.is_nan()), "{out:?}");
    assert!(
        candle_forward(&model, &cfg, &x, 5.0, &c)
            .iter()
            .all(|v| v.is_nan())
    );
}
