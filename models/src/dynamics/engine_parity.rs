//! The engine's rollout-loss gradient (`engine.rs`) against candle's
//! autodiff of the trainer's loss (`train.rs`), parameter by parameter,
//! and the properties the worker pool relies on.

use super::engine::{MlpLayout, RolloutLoss};
use super::features::{FEAT_DIM, OUT_DIM};
use super::file::DynamicsWeights;
use super::train::{Metric, batch_of, rollout_loss};
use crate::dynamics::model::DynamicsModel;
use crate::dynamics::norm::Normaliser;
use crate::engine::pool::ShardedLoss;
use crate::kernels::Isa;
use candle_core::Device;
use rand::{Rng, SeedableRng};
use std::ops::Range;

/// Per window: the states (one more than the actions) and the actions.
type Windows = Vec<Vec<[f32; 5]>>;
type Actions = Vec<Vec<[f32; 2]>>;

/// A small random model with a trained model's scales, and random
/// windows around the block so that the gate opens for most rows.
fn setup(hidden: &[usize], b: usize, l: usize) -> (DynamicsWeights, Windows, Actions) {
    let norm = Normaliser {
        in_mean: vec![5.0, 40.0, 8.0, 42.0, 3.0, 2.0],
        in_std: vec![60.0, 60.0, 60.0, 60.0, 10.0, 10.0],
        out_mean: vec![0.1, 0.2, 0.001, 0.5, -0.3],
        out_std: vec![2.0, 2.0, 0.02, 5.0, 5.0],
        ..Normaliser::identity()
    };
    let w = DynamicsWeights::random_init(hidden, norm, 7);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let mut states = Vec::new();
    let mut actions = Vec::new();
    for _ in 0..b {
        let s0 = [
            rng.random_range(150.0..350.0f32),
            rng.random_range(150.0..350.0f32),
            rng.random_range(-3.0..3.0f32),
            0.0,
            0.0,
        ];
        let mut s = vec![[
            s0[0],
            s0[1],
            s0[2],
            s0[0] + rng.random_range(-90.0..90.0f32),
            s0[1] + rng.random_range(-90.0..90.0f32),
        ]];
        let mut a = Vec::new();
        for _ in 0..l {
            let p = *s.last().unwrap();
            a.push([
                p[3] + rng.random_range(-20.0..20.0f32),
                p[4] + rng.random_range(-20.0..20.0f32),
            ]);
            s.push([
                p[0] + rng.random_range(-3.0..3.0f32),
                p[1] + rng.random_range(-3.0..3.0f32),
                p[2] + rng.random_range(-0.05..0.05f32),
                p[3] + rng.random_range(-10.0..10.0f32),
                p[4] + rng.random_range(-10.0..10.0f32),
            ]);
        }
        states.push(s);
        actions.push(a);
    }
    (w, states, actions)
}

fn engine_grad(
    w: &DynamicsWeights,
    states: &[Vec<[f32; 5]>],
    actions: &[Vec<[f32; 2]>],
    l: usize,
    rows_per_worker: &[Range<usize>],
) -> (f64, Vec<f32>) {
    let loss = RolloutLoss::new(w, l, 1.0, 25.0).unwrap();
    let params = loss.layout().flatten(w).unwrap();
    let mut batch = loss.batch(states.len());
    batch.len = states.len();
    for j in 0..states.len() {
        batch.set_row(j, &states[j], &actions[j]);
    }
    let mut total = vec![0.0f32; params.len()];
    let mut sum = 0.0;
    for rows in rows_per_worker {
        let mut ws = loss.workspace(rows.len().max(1), Isa::detect()).unwrap();
        let mut g = vec![0.0f32; params.len()];
        sum += loss.run(&mut ws, &params, &batch, rows.clone(), &mut g);
        for (t, v) in total.iter_mut().zip(&g) {
            *t += v;
        }
    }
    (sum, total)
}

fn candle_grad(
    w: &DynamicsWeights,
    states: &[Vec<[f32; 5]>],
    actions: &[Vec<[f32; 2]>],
    l: usize,
) -> (f64, Vec<f32>) {
    let dev = Device::Cpu;
    let model = DynamicsModel::from_weights(w, &dev).unwrap();
    let metric = Metric::new(1.0, 25.0, &dev).unwrap();
    let b = batch_of(states, actions, l, &dev).unwrap();
    let loss = rollout_loss(Some(&model), &metric, &b, l).unwrap();
    let grads = loss.backward().unwrap();
    let mut flat = Vec::new();
    for v in model.vars() {
        flat.extend(
            grads
                .get(&v)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap(),
        );
    }
    (f64::from(loss.to_scalar::<f32>().unwrap()), flat)
}

fn worst_relative(a: &[f32], b: &[f32]) -> f32 {
    let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-12);
    a.iter()
        .zip(b)
        .fold(0.0f32, |m, (x, y)| m.max((x - y).abs() / scale))
}

#[test]
fn the_engine_gradient_matches_candle_autodiff() {
    let (l, b) = (4, 24);
    let (w, states, actions) = setup(&[32, 16], b, l);
    let (loss_e, g_e) = engine_grad(&w, &states, &actions, l, std::slice::from_ref(&(0..b)));
    let (loss_c, g_c) = candle_grad(&w, &states, &actions, l);
    assert!(
        ((loss_e - loss_c) / loss_c).abs() < 1e-4,
        "loss {loss_e} vs candle {loss_c}"
    );
    // Per layer: weight and bias separately, relative to their largest.
    let layout = MlpLayout::of(&w);
    for layer in 0..layout.layers() {
        for r in [layout.weight(layer), layout.bias(layer)] {
            let e = worst_relative(&g_e[r.clone()], &g_c[r.clone()]);
            eprintln!("layer {layer} {r:?}: worst relative error {e:.2e}");
            assert!(e < 1e-4, "layer {layer} {r:?}: worst relative error {e}");
        }
    }
}

#[test]
fn shards_sum_to_the_whole_batch() {
    let (l, b) = (3, 10);
    let (w, states, actions) = setup(&[16], b, l);
    let (whole_loss, whole) = engine_grad(&w, &states, &actions, l, std::slice::from_ref(&(0..b)));
    let (split_loss, split) = engine_grad(&w, &states, &actions, l, &[0..4, 4..10]);
    assert!((whole_loss - split_loss).abs() < 1e-6 * whole_loss.abs().max(1.0));
    assert!(worst_relative(&split, &whole) < 1e-5);
}

#[test]
fn a_layout_round_trips_the_weights() {
    let (w, _, _) = setup(&[16, 8], 1, 1);
    let layout = MlpLayout::of(&w);
    assert_eq!(layout.dims, vec![FEAT_DIM, 16, 8, OUT_DIM]);
    let flat = layout.flatten(&w).unwrap();
    assert_eq!(flat.len(), layout.total);
    let mut back = DynamicsWeights::random_init(&[16, 8], w.meta.normaliser.clone(), 99);
    layout.unflatten(&flat, &mut back);
    assert_eq!(back.layers, w.layers);
    assert!(MlpLayout::new(&[16]).flatten(&w).is_err());
}
