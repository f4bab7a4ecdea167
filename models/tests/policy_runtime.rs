//! The runtime sampler against the candle reference, and the planner's
//! behaviour: when it replans, what it writes, and its error paths.

use candle_core::{Device, Tensor};
use ndap_models::obs::{
    OBS_DIM, ObsFrame, TaskState, action_from_frame, observation, observation_in,
};
use ndap_models::planner::{ActionChunk, PlanError, PlanInput, PlanOutcome, Planner};
use ndap_models::policy::noise::GaussianRng;
use ndap_models::policy::reference;
use ndap_models::policy::synthetic::synthetic_demos;
use ndap_models::policy::train::TrainLength;
use ndap_models::policy::{
    DiffusionPlanner, Parameterisation, RuntimeSampler, SamplerKind, SamplerSpec, TrainOptions,
    TrainedPolicy, train_dp,
};
use ndap_rt::task::Pose2;

/// A briefly trained tiny policy (the weights only need to be non-trivial).
fn policy() -> TrainedPolicy {
    let mut o = TrainOptions::tiny();
    o.optim.length = TrainLength::Steps(5);
    o.optim.batch_size = 16;
    train_dp(&o, &synthetic_demos(3, 20, 1), false).unwrap()
}

fn samplers() -> Vec<(&'static str, SamplerSpec)> {
    let student = |ts: Vec<usize>| SamplerSpec {
        kind: SamplerKind::Distilled,
        timesteps: ts,
        parameterisation: Parameterisation::V,
        clip_sample: true,
    };
    vec![
        ("ddim-8", SamplerSpec::ddim(100, 8)),
        ("ddpm-100", SamplerSpec::ddpm(100)),
        ("distilled-2", student(vec![84, 36])),
        ("distilled-1", student(vec![84])),
    ]
}

fn with_sampler(p: &TrainedPolicy, s: &SamplerSpec) -> TrainedPolicy {
    let mut meta = p.meta.clone();
    meta.sampler = s.clone();
    TrainedPolicy {
        meta,
        weights: ndap_models::policy::init::clone_varmap(&p.weights).unwrap(),
        losses: vec![],
    }
}

#[test]
fn the_runtime_sampler_matches_the_candle_reference_on_the_same_noise() {
    let base = policy();
    let mut rng = GaussianRng::new(99);
    for (name, spec) in samplers() {
        let p = with_sampler(&base, &spec);
        let net = p.network().unwrap();
        let schedule = p.meta.noise_schedule();
        let mut rt = RuntimeSampler::new(&p).unwrap();
        let mut worst = 0.0f32;
        for trial in 0..4u64 {
            let cond = rng.vec(p.meta.unet.global_cond_dim);
            let c = Tensor::from_vec(cond.clone(), (1, cond.len()), &Device::Cpu).unwrap();
            let want = reference::sample(&net, &schedule, &spec, &c, &mut GaussianRng::new(trial))
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            let mut got = vec![0.0; rt.sample_len()];
            rt.sample(&cond, &mut GaussianRng::new(trial), &mut got);
            let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-6);
            let err = got
                .iter()
                .zip(&want)
                .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()))
                / scale;
            worst = worst.max(err);
        }
        println!("{name}: max relative error {worst:.2e}");
        assert!(worst <= 1e-4, "{name}: {worst}");
    }
}

fn input(tick: u64, pusher: [f64; 2]) -> PlanInput {
    PlanInput {
        state: TaskState {
            block: Pose2::new(0.25, 0.22, 0.4),
            pusher_xy: pusher,
        },
        tick,
    }
}

/// The sequence (mm, unnormalised) the policy samples with noise `seed`
/// for a first window: `obs` repeated, as a planner's first tick has it.
fn first_sequence(p: &TrainedPolicy, obs: &[f32; OBS_DIM], seed: u64) -> Vec<f32> {
    let mut cond: Vec<f32> = obs.iter().chain(obs).copied().collect();
    p.meta.normalizer.obs.normalize(&mut cond);
    let mut rt = RuntimeSampler::new(p).unwrap();
    let mut seq = vec![0.0; rt.sample_len()];
    rt.sample(&cond, &mut GaussianRng::new(seed), &mut seq);
    p.meta.normalizer.action.unnormalize(&mut seq);
    seq
}

#[test]
fn the_planner_replans_every_action_horizon_and_writes_the_executed_slice() {
    let p = policy();
    let mut planner = DiffusionPlanner::new(&p, 5).unwrap();
    assert_eq!((planner.name(), planner.mode().name()), ("dp", "dp"));
    let mut chunk = ActionChunk::default();
    let mut outcomes = Vec::new();
    let mut first = None;
    for tick in 0..20u64 {
        let o = planner
            .step(&input(tick, [0.1 + 0.001 * tick as f64, 0.3]), &mut chunk)
            .unwrap();
        outcomes.push(o);
        if tick == 0 {
            first = Some(chunk);
        }
    }
    let replans: Vec<u64> = (0..20u64)
        .filter(|&t| outcomes[t as usize] == PlanOutcome::NewChunk)
        .collect();
    assert_eq!(replans, [0, 8, 16]);
    let first = first.unwrap();
    assert_eq!(first.len, 8);

    // The first chunk: the sampler's steps 1..9 for a window that repeats
    // the first observation, unnormalised and in metres.
    let mut obs = [0.0f32; OBS_DIM];
    observation(&input(0, [0.1, 0.3]).state, &mut obs);
    let seq = first_sequence(&p, &obs, 5);
    for i in 0..8 {
        let want = [
            f64::from(seq[2 * (i + 1)]) * 1e-3,
            f64::from(seq[2 * (i + 1) + 1]) * 1e-3,
        ];
        for (got, want) in first.targets_m[i].iter().zip(want) {
            assert!((got - want).abs() < 1e-9, "step {i}");
        }
    }

    // Reset re-seeds: the same episode gives the same first chunk.
    planner.reset();
    let mut again = ActionChunk::default();
    assert_eq!(
        planner.step(&input(0, [0.1, 0.3]), &mut again).unwrap(),
        PlanOutcome::NewChunk
    );
    assert_eq!(again, first);

    // A new episode without reset (tick back to 0) also replans.
    planner.step(&input(1, [0.1, 0.3]), &mut again).unwrap();
    assert_eq!(
        planner.step(&input(0, [0.1, 0.3]), &mut again).unwrap(),
        PlanOutcome::NewChunk
    );
}

#[test]
fn a_block_frame_policy_sees_from_the_block_and_writes_table_targets() {
    let mut o = TrainOptions::tiny();
    o.optim.length = TrainLength::Steps(5);
    o.optim.batch_size = 16;
    o.frame = ObsFrame::Block;
    let p = train_dp(&o, &synthetic_demos(3, 20, 1), false).unwrap();
    assert_eq!(p.meta.frame(), ObsFrame::Block);
    let mut planner = DiffusionPlanner::new(&p, 5).unwrap();
    let mut chunk = ActionChunk::default();
    let at = input(0, [0.1, 0.3]);
    planner.step(&at, &mut chunk).unwrap();

    // What the network was given: the goal and the pusher from the block,
    // so not the table observation; its targets come back through the
    // newest block pose.
    let mut obs = [0.0f32; OBS_DIM];
    observation_in(ObsFrame::Block, &at.state, &mut obs);
    let mut table = [0.0f32; OBS_DIM];
    observation(&at.state, &mut table);
    assert_ne!(obs, table);
    let seq = first_sequence(&p, &obs, 5);
    for i in 0..8 {
        let a = [seq[2 * (i + 1)], seq[2 * (i + 1) + 1]];
        let want = action_from_frame(ObsFrame::Block, &at.state, a);
        for (got, want) in chunk.targets_m[i].iter().zip(want) {
            assert!((got - f64::from(want) * 1e-3).abs() < 1e-9, "step {i}");
        }
    }

    // The file keeps the frame: a reloaded policy plans the same chunk.
    let path = std::env::temp_dir().join(format!(
        "ndap-block-frame-{}.safetensors",
        std::process::id()
    ));
    p.save(&path).unwrap();
    let mut reloaded = DiffusionPlanner::load(&path, 5).unwrap();
    std::fs::remove_file(&path).unwrap();
    let mut again = ActionChunk::default();
    reloaded.step(&at, &mut again).unwrap();
    assert_eq!(again, chunk);
}

#[test]
fn a_shorter_replan_period_samples_sooner_and_keeps_full_chunks() {
    let p = policy();
    let mut planner = DiffusionPlanner::new(&p, 5).unwrap();
    assert!(planner.set_replan_steps(0).is_err());
    let err = planner.set_replan_steps(9).unwrap_err();
    assert!(err.contains("1..=8"), "{err}");
    assert_eq!(planner.replan_steps(), 8, "a refused value changes nothing");
    planner.set_replan_steps(3).unwrap();
    let mut chunk = ActionChunk::default();
    let mut replans = Vec::new();
    for tick in 0..10u64 {
        let o = planner
            .step(&input(tick, [0.1 + 0.001 * tick as f64, 0.3]), &mut chunk)
            .unwrap();
        if o == PlanOutcome::NewChunk {
            replans.push(tick);
            assert_eq!(chunk.len, 8, "a chunk still covers n_action_steps");
        }
    }
    assert_eq!(replans, [0, 3, 6, 9]);
}

#[test]
fn bad_input_and_non_finite_output_are_errors() {
    let p = policy();
    let mut planner = DiffusionPlanner::new(&p, 0).unwrap();
    let mut chunk = ActionChunk::default();
    let bad = input(0, [f64::NAN, 0.3]);
    assert_eq!(planner.step(&bad, &mut chunk), Err(PlanError::BadInput));

    // A network that outputs NaN (one poisoned bias) must not produce a chunk.
    {
        let data = p.weights.data().lock().unwrap();
        let b = &data["final_conv.1.bias"];
        b.set(&Tensor::new(&[f32::NAN, 0.0], &Device::Cpu).unwrap())
            .unwrap();
    }
    let mut planner = DiffusionPlanner::new(&p, 0).unwrap();
    let before = chunk;
    assert_eq!(
        planner.step(&input(0, [0.1, 0.3]), &mut chunk),
        Err(PlanError::NonFinite)
    );
    assert_eq!(chunk, before, "the chunk is untouched");
}
