//! Cost measurements for budgeting real training runs (ignored by default:
//! they take a minute and their numbers are for reading, not asserting).
//!
//! `cargo test --release -p ndap-models --test policy_bench -- --ignored --nocapture`

use ndap_models::policy::distill::{DistillOptions, distill_rounds};
use ndap_models::policy::sampler::measure_latency;
use ndap_models::policy::synthetic::synthetic_demos;
use ndap_models::policy::train::TrainLength;
use ndap_models::policy::{
    Parameterisation, RuntimeSampler, SamplerKind, SamplerSpec, TrainOptions, TrainedPolicy,
    train_dp,
};

#[test]
#[ignore]
fn training_distillation_and_sampler_costs_for_the_default_unet() {
    let set = synthetic_demos(30, 30, 1);
    let steps = 4;
    let mut o = TrainOptions::default();
    o.optim.length = TrainLength::Steps(steps);
    let t = std::time::Instant::now();
    let teacher = train_dp(&o, &set, false).unwrap();
    let train_ms = t.elapsed().as_secs_f64() * 1e3 / steps as f64;
    println!(
        "train: default UnetConfig ({} params), batch {}: {train_ms:.0} ms/step",
        o.unet.n_params(),
        o.optim.batch_size
    );

    let mut d = DistillOptions::default();
    d.optim.length = TrainLength::Steps(steps);
    d.target_nfe = 4;
    let t = std::time::Instant::now();
    distill_rounds(&teacher, &d, &set, false).unwrap();
    let distill_ms = t.elapsed().as_secs_f64() * 1e3 / steps as f64;
    println!(
        "distill: batch {}: {distill_ms:.0} ms/step (2 teacher forwards + 1 student forward/backward)",
        d.optim.batch_size
    );

    let student = |ts: Vec<usize>| SamplerSpec {
        kind: SamplerKind::Distilled,
        timesteps: ts,
        parameterisation: Parameterisation::V,
        clip_sample: true,
    };
    for spec in [
        student(vec![84]),
        student(vec![84, 36]),
        SamplerSpec::ddim(100, 8),
        SamplerSpec::ddpm(100),
    ] {
        let mut meta = teacher.meta.clone();
        meta.sampler = spec;
        let p = TrainedPolicy {
            meta,
            weights: ndap_models::policy::init::clone_varmap(&teacher.weights).unwrap(),
            losses: vec![],
        };
        let mut s = RuntimeSampler::new(&p).unwrap();
        let iters = if s.nfe() > 10 { 50 } else { 300 };
        let l = measure_latency(&mut s, iters);
        println!(
            "sampler {:?} nfe {}: p50 {:.0} µs, p99 {:.0} µs per chunk ({:.1} GFLOP/s at p50)",
            l.kind,
            l.nfe,
            l.p50_us,
            l.p99_us,
            l.flops_per_chunk as f64 / (l.p50_us * 1e3)
        );
    }
}
