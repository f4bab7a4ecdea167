//! DDPM training on a set with a known answer: the loss falls, the sampled
//! actions follow the demonstrator far better than chance, and a run is
//! reproducible from its seed.

use ndap_models::data::TrajectorySet;
use ndap_models::policy::dataset::{Horizons, Windows};
use ndap_models::policy::distill::sample_windows;
use ndap_models::policy::init::weights_by_name;
use ndap_models::policy::synthetic::synthetic_demos;
use ndap_models::policy::train::TrainLength;
use ndap_models::policy::{TrainOptions, train_dp};
use sha2::{Digest, Sha256};

const N_EVAL: usize = 48;

/// The demonstrator's executed slices (mm) for the windows
/// `sample_windows` evaluates, one row of `n_action · 2` per window.
fn true_slices(set: &TrajectorySet, h: Horizons) -> Vec<Vec<f32>> {
    let w = Windows::new(set, h, ndap_models::obs::ObsFrame::Table).unwrap();
    let n = N_EVAL.min(w.len());
    let (lo, hi) = (
        (h.n_obs_steps - 1) * 2,
        (h.n_obs_steps - 1 + h.n_action_steps) * 2,
    );
    (0..n)
        .map(|k| w.action_row(k * w.len() / n)[lo..hi].to_vec())
        .collect()
}

fn mean_abs(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| f64::from((x - y).abs()))
        .sum::<f64>()
        / a.len() as f64
}

/// Mean error of the policy's samples against the demonstrator, and of
/// "chance": answering with another window's demonstrated slice (mean
/// over all pairs).
fn errors(p: &ndap_models::policy::TrainedPolicy, set: &TrajectorySet) -> (f64, f64) {
    let truth = true_slices(set, p.meta.horizons);
    let got = sample_windows(p, set, N_EVAL, 5).unwrap();
    let d = truth[0].len();
    let err = truth
        .iter()
        .enumerate()
        .map(|(i, t)| mean_abs(&got[i * d..(i + 1) * d], t))
        .sum::<f64>()
        / truth.len() as f64;
    let mut chance = 0.0;
    for (i, a) in truth.iter().enumerate() {
        for (j, b) in truth.iter().enumerate() {
            if i != j {
                chance += mean_abs(a, b);
            }
        }
    }
    let n = truth.len() as f64;
    (err, chance / (n * (n - 1.0)))
}

#[test]
fn training_lowers_the_loss_and_the_policy_follows_the_demonstrator() {
    let set = synthetic_demos(4, 30, 11);
    let mut opts = TrainOptions::tiny();
    opts.optim.length = TrainLength::Steps(1);
    let untrained = train_dp(&opts, &set, false).unwrap();
    opts.optim.length = TrainLength::Steps(500);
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
    assert!(s.final_loss < 0.3 * s.first_loss, "{s:?}");

    let (err, chance) = errors(&p, &set);
    let (err0, _) = errors(&untrained, &set);
    println!("DDIM-8 sample error {err:.1} mm; untrained {err0:.1} mm; chance {chance:.1} mm");
    // Measured with correct conv gradients (see the H2 report): 46 mm
    // against chance 66 mm and untrained 111 mm after 500 steps; 9 mm
    // after 1500 steps.
    assert!(
        err < 0.8 * chance,
        "error {err:.1} mm vs chance {chance:.1} mm"
    );
    assert!(
        err < 0.5 * err0,
        "error {err:.1} mm vs untrained {err0:.1} mm"
    );
}

fn digest(w: &ndap_models::policy::init::NamedWeights) -> String {
    let mut h = Sha256::new();
    for (k, (_, v)) in w {
        h.update(k.as_bytes());
        for x in v {
            h.update(x.to_le_bytes());
        }
    }
    h.finalize()
        .iter()
        .take(8)
        .map(|b| format!("{b:02x}"))
        .collect()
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
    let (wa, wb) = (
        weights_by_name(&a.weights).unwrap(),
        weights_by_name(&b.weights).unwrap(),
    );
    assert_eq!(wa, wb, "same seed, same weights");
    // Printed so runs under different RAYON_NUM_THREADS can be compared.
    println!("weights digest {}", digest(&wa));
    opts.optim.seed = 1;
    let c = train_dp(&opts, &set, false).unwrap();
    assert_ne!(wa, weights_by_name(&c.weights).unwrap());
    // The metadata records where the weights came from.
    assert_eq!(a.meta.data_hash, set.content_hash());
    assert_eq!(a.meta.n_demos, 4);
}
