//! DDPM training on a set with a known answer: the loss falls, the sampled
//! actions follow the demonstrator, and a run is reproducible from its seed.

use candle_core::{Device, Tensor};
use ndap_models::policy::dataset::Windows;
use ndap_models::policy::distill::sample_windows;
use ndap_models::policy::init::weights_by_name;
use ndap_models::policy::synthetic::synthetic_demos;
use ndap_models::policy::train::TrainLength;
use ndap_models::policy::{TrainOptions, train_dp};

/// Executed slices (mm) of the first `n` evenly spread windows, as the
/// demonstrator chose them.
fn true_slices(set: &ndap_models::data::TrajectorySet, h: ndap_models::policy::dataset::Horizons, n: usize) -> Vec<f32> {
    let w = Windows::new(set, h).unwrap();
    let n = n.min(w.len());
    let (lo, hi) = ((h.n_obs_steps - 1) * 2, (h.n_obs_steps - 1 + h.n_action_steps) * 2);
    (0..n)
        .flat_map(|k| w.action_row(k * w.len() / n)[lo..hi].to_vec())
        .collect()
}

fn mean_abs(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| f64::from((x - y).abs())).sum::<f64>() / a.len() as f64
}

#[test]
fn training_lowers_the_loss_and_the_policy_follows_the_demonstrator() {
    let set = synthetic_demos(16, 30, 11);
    let mut opts = TrainOptions::tiny();
    opts.optim.length = TrainLength::Steps(300);
    let t0 = std::time::Instant::now();
    let p = train_dp(&opts, &set, false).unwrap();
    let secs = t0.elapsed().as_secs_f64();
    let s = &p.meta.training_summary;
    println!(
        "{} steps in {secs:.1} s ({:.1} ms/step, batch {}): loss {:.4} -> {:.4}",
        s.steps,
        secs * 1e3 / s.steps as f64,
        opts.optim.batch_size,
        s.first_loss,
        s.final_loss
    );
    assert!(s.final_loss < 0.5 * s.first_loss, "{s:?}");

    let n = 64;
    let truth = true_slices(&set, p.meta.horizons, n);
    let got = sample_windows(&p, &set, n, 5).unwrap();
    let err = mean_abs(&got, &truth);
    // Chance: the demonstrator's slice for another window.
    let k = truth.len() / 2 / 16 * 16;
    let shifted: Vec<f32> = truth[k..].iter().chain(&truth[..k]).copied().collect();
    let chance = mean_abs(&shifted, &truth);
    println!("DDIM-8 sample error {err:.1} mm, chance {chance:.1} mm");
    assert!(err < 0.3 * chance, "error {err:.1} mm vs chance {chance:.1} mm");
}

#[test]
fn training_is_deterministic_for_a_seed() {
    let set = synthetic_demos(4, 20, 3);
    let mut opts = TrainOptions::tiny();
    opts.optim.length = TrainLength::Steps(15);
    opts.optim.batch_size = 16;
    let a = train_dp(&opts, &set, false).unwrap();
    let b = train_dp(&opts, &set, false).unwrap();
    assert_eq!(a.losses, b.losses);
    let (wa, wb) = (weights_by_name(&a.weights).unwrap(), weights_by_name(&b.weights).unwrap());
    assert_eq!(wa, wb, "same seed, same weights");
    opts.optim.seed = 1;
    let c = train_dp(&opts, &set, false).unwrap();
    assert_ne!(wa, weights_by_name(&c.weights).unwrap());
    // The meta records where the weights came from.
    assert_eq!(a.meta.data_hash, set.content_hash());
    assert_eq!(a.meta.n_demos, 4);
    let _ = Tensor::zeros(1, candle_core::DType::F32, &Device::Cpu);
}
