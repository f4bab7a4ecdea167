//! The training engine against candle's autodiff, which stays the reference
//! definition of the network: the same weights and batch must give the
//! same loss and, parameter by parameter, the same gradient (≤ 1e-4
//! relative error), on networks that exercise every layer type; and a
//! finite-difference check on a tiny network that does not lean on candle.
//!
//! candle's own conv1d backward is wrong for batch > 1 (see
//! `models/src/nn/conv1d.rs`); the reference network uses the project's
//! unfold conv1d, which is finite-difference checked.

use candle_core::{Device, Tensor};
use ndap_models::engine::loss::mse_grad;
use ndap_models::engine::{Net, ParamLayout, Workspace};
use ndap_models::kernels::Isa;
use ndap_models::nn::unet::UnetConfig;
use ndap_models::policy::init::{new_unet, unet_on};
use ndap_models::policy::noise::GaussianRng;

struct Batch {
    x: Vec<f32>,
    t: Vec<f32>,
    cond: Vec<f32>,
    target: Vec<f32>,
}

fn batch(cfg: &UnetConfig, b: usize, seed: u64) -> Batch {
    let mut g = GaussianRng::new(seed);
    let n = b * cfg.horizon * cfg.action_dim;
    Batch {
        x: g.vec(n),
        t: (0..b).map(|i| ((i * 37 + 5) % 100) as f32).collect(),
        cond: g.vec(b * cfg.global_cond_dim),
        target: g.vec(n),
    }
}

/// Seeded weights with every parameter perturbed, so GroupNorm's γ and β
/// are not the 1 and 0 they start from (their gradients then matter).
fn weights(cfg: &UnetConfig, seed: u64) -> Vec<f32> {
    let (_, vm) = new_unet(cfg, seed).unwrap();
    let layout = ParamLayout::new(cfg);
    let mut flat = layout.from_varmap(&vm).unwrap();
    let mut g = GaussianRng::new(seed + 1);
    for v in &mut flat {
        *v += 0.05 * g.draw();
    }
    flat
}

fn candle_loss_and_grads(cfg: &UnetConfig, flat: &[f32], b: &Batch) -> (f32, Vec<Vec<f32>>) {
    let layout = ParamLayout::new(cfg);
    let vm = layout.to_varmap(flat).unwrap();
    let net = unet_on(cfg, &vm).unwrap();
    let n = b.t.len();
    let dev = Device::Cpu;
    let x = Tensor::from_vec(b.x.clone(), (n, cfg.horizon, cfg.action_dim), &dev).unwrap();
    let t = Tensor::from_vec(b.t.clone(), n, &dev).unwrap();
    let c = Tensor::from_vec(b.cond.clone(), (n, cfg.global_cond_dim), &dev).unwrap();
    let target = Tensor::from_vec(b.target.clone(), x.shape(), &dev).unwrap();
    let loss = (net.forward(&x, &t, &c).unwrap() - target)
        .unwrap()
        .sqr()
        .unwrap()
        .mean_all()
        .unwrap();
    let grads = loss.backward().unwrap();
    let data = vm.data().lock().unwrap();
    let per = layout
        .slots
        .iter()
        .map(|s| {
            grads
                .get(data[&s.name].as_tensor())
                .unwrap_or_else(|| panic!("candle: no gradient for {}", s.name))
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap()
        })
        .collect();
    (loss.to_scalar().unwrap(), per)
}

/// The engine's loss and flat (engine-layout) gradient; `n_total` scales
/// the loss (the element count for a mean, 1 for a sum).
fn engine_loss_and_grads(
    cfg: &UnetConfig,
    flat: &[f32],
    b: &Batch,
    isa: Isa,
    n_total: usize,
) -> (f64, Vec<f32>) {
    let net = Net::new(cfg).unwrap();
    let mut ws = Workspace::new(&net, b.t.len(), isa).unwrap();
    net.forward(&mut ws, flat, &b.x, &b.t, &b.cond).unwrap();
    let (pred, dpred) = ws.output_and_grad(&net);
    let sse = mse_grad(pred, &b.target, n_total, dpred);
    let mut grads = vec![0.0; flat.len()];
    net.backward(&mut ws, flat, &mut grads).unwrap();
    (sse / n_total as f64, grads)
}

fn rel_err(a: &[f32], b: &[f32]) -> f64 {
    let num: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (f64::from(*x) - f64::from(*y)).powi(2))
        .sum();
    let den: f64 = b.iter().map(|y| f64::from(*y).powi(2)).sum();
    (num / den.max(1e-30)).sqrt()
}

fn check_parity(cfg: &UnetConfig, batch_size: usize, isa: Isa) {
    let flat = weights(cfg, 11);
    let b = batch(cfg, batch_size, 5);
    let (l_ref, g_ref) = candle_loss_and_grads(cfg, &flat, &b);
    let n_total = b.target.len();
    let (l, g) = engine_loss_and_grads(cfg, &flat, &b, isa, n_total);
    assert!(
        (l - f64::from(l_ref)).abs() <= 1e-5 * f64::from(l_ref),
        "loss: engine {l} vs candle {l_ref}"
    );
    let layout = ParamLayout::new(cfg);
    let mut worst = (0.0, String::new());
    for (s, want) in layout.slots.iter().zip(&g_ref) {
        let mut got = vec![0.0; s.len];
        ParamLayout::to_candle(s, &g[s.range()], &mut got);
        let e = rel_err(&got, want);
        assert!(
            e <= 1e-4,
            "{} ({:?}, isa {}): relative gradient error {e:.2e}",
            s.name,
            s.shape,
            isa.name()
        );
        if e > worst.0 {
            worst = (e, s.name.clone());
        }
    }
    eprintln!(
        "{cfg:?} batch {batch_size} isa {}: worst relative error {:.2e} at {}",
        isa.name(),
        worst.0,
        worst.1
    );
}

/// Two levels (one stride-2 downsample, one upsample, a skip, residual
/// 1×1 convs), k = 3, every layer type.
fn small() -> UnetConfig {
    UnetConfig {
        action_dim: 2,
        horizon: 8,
        global_cond_dim: 6,
        down_dims: vec![8, 16],
        kernel_size: 3,
        n_groups: 4,
        step_embed_dim: 8,
        ..UnetConfig::default()
    }
}

#[test]
fn every_parameter_gradient_matches_candle_on_a_small_network() {
    for isa in [Isa::PORTABLE, Isa::detect()] {
        check_parity(&small(), 4, isa);
    }
}

#[test]
fn every_parameter_gradient_matches_candle_on_the_shipped_network() {
    // The shipped U-Net (`--down-dims 32,64,128`, k = 5, 16-step horizon).
    let cfg = UnetConfig {
        down_dims: vec![32, 64, 128],
        ..UnetConfig::default()
    };
    check_parity(&cfg, 6, Isa::detect());
}

#[test]
fn no_global_conditioning_and_a_single_level_work_too() {
    let cfg = UnetConfig {
        global_cond_dim: 0,
        down_dims: vec![8],
        kernel_size: 5,
        ..small()
    };
    check_parity(&cfg, 3, Isa::detect());
}

#[test]
fn gradients_match_central_finite_differences_on_a_tiny_network() {
    let cfg = UnetConfig {
        action_dim: 2,
        horizon: 4,
        global_cond_dim: 3,
        down_dims: vec![4, 8],
        kernel_size: 3,
        n_groups: 2,
        step_embed_dim: 4,
        ..UnetConfig::default()
    };
    let flat = weights(&cfg, 3);
    let b = batch(&cfg, 2, 9);
    // A sum, not a mean, so gradients are large next to f32 rounding.
    let (_, g) = engine_loss_and_grads(&cfg, &flat, &b, Isa::PORTABLE, 1);
    let loss_at = |w: &[f32]| engine_loss_and_grads(&cfg, w, &b, Isa::PORTABLE, 1).0;
    let mut checked = 0;
    let stride = (flat.len() / 97).max(1);
    for i in (0..flat.len()).step_by(stride) {
        let eps = 1e-2f32;
        let mut w = flat.clone();
        w[i] += eps;
        let up = loss_at(&w);
        w[i] -= 2.0 * eps;
        let down = loss_at(&w);
        let fd = (up - down) / (2.0 * f64::from(eps));
        let got = f64::from(g[i]);
        assert!(
            (fd - got).abs() <= 2e-2 * fd.abs().max(0.05),
            "param {i}: engine {got} vs finite difference {fd}"
        );
        checked += 1;
    }
    assert!(checked > 90, "{checked} parameters checked");
}
