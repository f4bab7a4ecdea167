//! Per-layer and whole-network timing of the runtime kernels against candle,
//! at the shapes the default U-Net uses at batch 1.
//!
//! `cargo bench -p ndap-models --bench nn_layers`

use std::hint::black_box;
use std::time::Duration;

use candle_core::{Device, Tensor};
use candle_nn::{Module, VarMap};
use criterion::{Criterion, criterion_group, criterion_main};
use ndap_models::nn::UnetConfig;
use ndap_models::nn::unet::new_f32_cpu;
use ndap_models::runtime::act::Act;
use ndap_models::runtime::conv1d::Conv1d;
use ndap_models::runtime::group_norm::{GnScratch, GroupNormParams, Then, group_norm_mish};
use ndap_models::runtime::{Isa, UnetRuntime};

fn values(n: usize, seed: f32) -> Vec<f32> {
    (0..n)
        .map(|i| ((i as f32 + seed) * 0.618).sin() * 0.2)
        .collect()
}

/// Conv1d at (T, C_in, C_out, k): runtime packed kernel vs candle conv1d.
fn conv_layers(c: &mut Criterion) {
    let isa = Isa::detect();
    for &(t, ci, co, k) in &[(16, 64, 64, 5), (4, 256, 256, 5), (4, 512, 128, 5)] {
        let w = values(co * ci * k, 1.0);
        let b = values(co, 2.0);
        let x = values(t * ci, 3.0);
        let conv = Conv1d::new(isa, ci, co, k, 1, k / 2, t, &w, &b);
        let mut act = Act::new(k / 2, Act::size_for(k / 2, t, ci));
        act.set_shape(t, ci);
        act.interior_mut().copy_from_slice(&x);
        let mut y = vec![0.0; t * co];
        c.bench_function(&format!("conv1d_runtime_t{t}_{ci}x{co}_k{k}"), |bch| {
            bch.iter(|| conv.forward(black_box(&act), &mut y))
        });

        let dev = Device::Cpu;
        let wt = Tensor::from_vec(w.clone(), (co, ci, k), &dev).unwrap();
        let bt = Tensor::from_vec(b.clone(), co, &dev).unwrap();
        let cfg = candle_nn::Conv1dConfig {
            padding: k / 2,
            ..Default::default()
        };
        let cconv = candle_nn::Conv1d::new(wt, Some(bt), cfg);
        // candle is channels-major [B, C, T].
        let xt = Tensor::from_vec(x.clone(), (1, t, ci), &dev)
            .unwrap()
            .transpose(1, 2)
            .unwrap()
            .contiguous()
            .unwrap();
        c.bench_function(&format!("conv1d_candle_t{t}_{ci}x{co}_k{k}"), |bch| {
            bch.iter(|| black_box(cconv.forward(black_box(&xt)).unwrap()))
        });
    }
}

fn norm_layers(c: &mut Criterion) {
    let isa = Isa::detect();
    for &(t, ch) in &[(16, 64), (4, 256)] {
        let p = GroupNormParams {
            groups: 8,
            eps: 1e-5,
            gamma: values(ch, 4.0),
            beta: values(ch, 5.0),
        };
        let mut s = GnScratch::new(ch);
        let x0 = values(t * ch, 6.0);
        let mut x = x0.clone();
        let scale = values(ch, 7.0);
        let bias = values(ch, 8.0);
        c.bench_function(&format!("group_norm_mish_film_runtime_t{t}_c{ch}"), |bch| {
            bch.iter(|| {
                x.copy_from_slice(&x0);
                group_norm_mish(
                    isa,
                    &mut x,
                    &p,
                    &mut s,
                    Then::Film {
                        scale: &scale,
                        bias: &bias,
                    },
                );
            })
        });
    }
}

fn whole_network(c: &mut Criterion) {
    let cfg = UnetConfig::default();
    let vm = VarMap::new();
    let model = new_f32_cpu(&cfg, &vm).unwrap();
    let mut rt = UnetRuntime::from_varmap(&cfg, &vm).unwrap();
    let n = cfg.horizon * cfg.action_dim;
    let x = values(n, 9.0);
    let cond = values(cfg.global_cond_dim, 10.0);
    let mut out = vec![0.0; n];
    c.bench_function("unet_forward_runtime_default", |bch| {
        bch.iter(|| rt.forward(black_box(&x), 42.0, black_box(&cond), &mut out))
    });
    let dev = Device::Cpu;
    let xt = Tensor::from_vec(x.clone(), (1, cfg.horizon, cfg.action_dim), &dev).unwrap();
    let tt = Tensor::new(&[42.0f32], &dev).unwrap();
    let ct = Tensor::from_vec(cond.clone(), (1, cfg.global_cond_dim), &dev).unwrap();
    c.bench_function("unet_forward_candle_default", |bch| {
        bch.iter(|| black_box(model.forward(&xt, &tt, &ct).unwrap()))
    });
}

fn config() -> Criterion {
    Criterion::default()
        .sample_size(30)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2))
}

criterion_group! {
    name = benches;
    config = config();
    targets = conv_layers, norm_layers, whole_network
}
criterion_main!(benches);
