//! Progressive distillation (Salimans & Ho, 2022) of the DDIM teacher down
//! to one or two network evaluations.
//!
//! Why this method: it needs nothing beyond the teacher's own DDIM sampler
//! and a regression loss, each round is a short supervised fit that starts
//! from a network that already works, and its targets are exact (two
//! deterministic teacher steps), so a round's quality is easy to check.
//! Consistency distillation needs an ODE-solver teacher, a target network
//! and a distance/schedule design of its own for comparable results.
//!
//! Each round halves the step count. The teacher samples with DDIM on
//! timesteps τ₀ > τ₁ > … > τ_{N−1} (then the clean end); the student takes
//! the even ones, so its step from τ_{2i} lands where two teacher steps
//! (τ_{2i} → τ_{2i+1} → τ_{2i+2}) land. Training draws a window x₀, a
//! student step i and ε, forms z = α x₀ + σ ε at t = τ_{2i}, runs the two
//! teacher steps to z″ at t″, and solves for the x̃ that one DDIM step from
//! z would need to reach z″:
//!
//! x̃ = (z″ − (σ″/σ) z) / (α″ − (σ″/σ) α)   (x̃ = z″ when t″ is the clean end).
//!
//! The student regresses the matching v-target ṽ = α ε̃ − σ x̃, with
//! ε̃ = (z − α x̃)/σ; the v-loss is the x-loss weighted by 1 + SNR, the
//! "SNR+1" weighting of the paper. The student predicts **v**, not ε: with
//! ε-prediction x̂₀ = (z − σ ε̂)/α amplifies the network's error by 1/α at
//! the first (noisiest) step, which is all a 1-step student has.
//!
//! Because the teacher predicts ε, a first round re-parameterises it: a
//! v-student on the teacher's own timesteps learns to take the teacher's
//! single steps (the same target with one teacher step instead of two).
//! Every student starts from the previous network's weights (the features
//! carry over). The 8-step DDIM teacher (84, 72, …, 0) gives students on
//! (84, 72, …, 0) with v, then (84, 60, 36, 12), (84, 36) and (84).

use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{Device, Tensor};
use rand::Rng;

use super::PolicyError;
use super::file::{PolicyMeta, TrainedPolicy};
use super::init::{clone_varmap, unet_on};
use super::noise::GaussianRng;
use super::reference::{CoefTensors, ddim_step, diffuse};
use super::schedule::{NoiseSchedule, SamplerKind, SamplerSpec};
use super::train::{Batches, TrainSummary, optimize, progress_bar};
use crate::data::TrajectorySet;
use crate::engine::checkpoint::{Checkpoint, CheckpointKey};
use crate::engine::distill::{RoundCheckpoint, RoundSpec, engine_round};
use crate::engine::{EngineError, ParamLayout};

pub use super::recipe::{DistillOptions, DistillRecord, RoundRecord};

/// The timesteps the teacher is distilled from.
fn teacher_sampler(teacher: &TrainedPolicy, opts: &DistillOptions) -> SamplerSpec {
    match teacher.meta.sampler.kind {
        SamplerKind::Distilled => teacher.meta.sampler.clone(),
        SamplerKind::Ddim | SamplerKind::Ddpm => SamplerSpec {
            parameterisation: teacher.meta.sampler.parameterisation,
            ..SamplerSpec::ddim(teacher.meta.schedule.train_steps, opts.teacher_ddim_steps)
        },
    }
}

/// Distils `teacher` to `opts.target_nfe` evaluations; returns every
/// round's student, the last one with `target_nfe` steps (so one run gives
/// both the 2-step and the 1-step policy).
pub fn distill_rounds(
    teacher: &TrainedPolicy,
    opts: &DistillOptions,
    data: &TrajectorySet,
    progress: bool,
) -> Result<Vec<TrainedPolicy>, PolicyError> {
    distill_rounds_on(teacher, opts, data, progress, None)
}

/// [`distill_rounds`] on the training engine (`Some`) or on candle.
///
/// On the engine with `EngineRun::checkpoint` set, every round checkpoints
/// there as DP training does (and at its end), and writes its student next
/// to it (`round_file`); `EngineRun::resume` continues a run that stopped,
/// bit for bit: the finished rounds' students are read back, the round the
/// checkpoint is in goes on from its step. With `EngineRun::stop_after`,
/// the sitting ends after that many steps and returns the rounds finished
/// so far (fewer than all).
pub fn distill_rounds_on(
    teacher: &TrainedPolicy,
    opts: &DistillOptions,
    data: &TrajectorySet,
    progress: bool,
    engine: Option<&crate::engine::EngineRun>,
) -> Result<Vec<TrainedPolicy>, PolicyError> {
    opts.optim.validate()?;
    let rate = data.meta.trainable_rate().map_err(PolicyError::Data)?;
    if rate != teacher.meta.planner_rate_hz {
        return Err(PolicyError::Data(format!(
            "the teacher was trained at planner_rate_hz = {}, the demonstrations were collected at {rate}",
            teacher.meta.planner_rate_hz
        )));
    }
    let start = teacher_sampler(teacher, opts);
    let n = start.nfe();
    if opts.target_nfe == 0
        || opts.target_nfe >= n
        || !n.is_multiple_of(opts.target_nfe)
        || !(n / opts.target_nfe).is_power_of_two()
    {
        return Err(PolicyError::options(
            "target_nfe",
            format!(
                "{} must be the teacher's {n} steps halved one or more times",
                opts.target_nfe
            ),
        ));
    }
    if data.content_hash() != teacher.meta.data_hash {
        // Distilling on other data is legitimate, but then the student's
        // normaliser (the teacher's) may not cover it; say so loudly.
        return Err(PolicyError::Data(
            "not the data the teacher was trained on (content hash differs)".into(),
        ));
    }
    let schedule = teacher.meta.noise_schedule();
    let mut batches = Batches::new(
        data,
        teacher.meta.horizons,
        teacher.meta.frame(),
        &teacher.meta.normalizer,
    )?;
    let mut record = DistillRecord {
        options: opts.clone(),
        teacher_sampler: start.clone(),
        rounds: Vec::new(),
    };
    let mut rng = GaussianRng::new(opts.optim.seed);
    let mut students = Vec::new();
    // Engine checkpoints: where the run is saved, where an earlier sitting
    // stopped (the key says which round, and the step inside it).
    let ck_path = engine.and_then(|e| e.checkpoint.as_deref());
    let resume_from = match engine.and_then(|e| e.resume.as_deref()) {
        Some(p) => Some((p, Checkpoint::peek(p)?)),
        None => None,
    };
    let teacher_digest = weights_digest(teacher)?;
    if let (Some(run), Some((path, (saved, _)))) = (engine, &resume_from) {
        // Before any round is skipped on its word: the checkpoint is of
        // this teacher, data, network, options and thread count.
        if !saved.stage.contains(&format!("teacher {teacher_digest}")) {
            return Err(PolicyError::Engine(EngineError::Checkpoint {
                file: path.display().to_string(),
                why: format!(
                    "not this run's checkpoint: stage {:?} is of another teacher (this one's weights digest is {teacher_digest})",
                    saved.stage
                ),
            }));
        }
        let probe = CheckpointKey::new(
            &teacher.meta.unet,
            &data.content_hash(),
            &opts.optim,
            saved.total_steps,
            run.threads,
        )
        .with_stage(saved.stage_index, saved.stage.clone());
        Checkpoint::load(path, &probe)?;
    }
    let mut budget = engine.and_then(|e| e.stop_after);
    let mut round_index = 0usize;
    let mut cur_sampler = start;
    let mut cur_weights = clone_varmap(&teacher.weights)?;
    // A teacher with another parameterisation than the students' is first
    // re-parameterised: a student on the same timesteps learns to take the
    // teacher's single steps (k = 1). The halving rounds (k = 2) then start
    // from a network that already predicts the students' quantity, so each
    // only has to learn to skip a step.
    let student_param = opts.student_parameterisation;
    let mut k = if cur_sampler.parameterisation == student_param {
        2
    } else {
        1
    };
    while cur_sampler.nfe() > opts.target_nfe || k == 1 {
        let started = Instant::now();
        let student_ts: Vec<usize> = cur_sampler.timesteps.iter().step_by(k).copied().collect();
        let what = format!("distill {}→{}", cur_sampler.nfe(), student_ts.len());
        let teacher_net = unet_on(&teacher.meta.unet, &cur_weights)?;
        let student_weights = clone_varmap(&cur_weights)?;
        let student_net = unet_on(&teacher.meta.unet, &student_weights)?;
        let o = &opts.optim;
        let length = if k == 1 {
            opts.reparam_length
        } else {
            o.length
        };
        let steps = length.steps(batches.windows.len(), o.batch_size);
        let pb = progress_bar(steps, progress, &what);
        let tts = cur_sampler.timesteps.clone();
        let t_param = cur_sampler.parameterisation;
        let clip = cur_sampler.clip_sample;
        let round = RoundSpec {
            schedule: &schedule,
            teacher_timesteps: &cur_sampler.timesteps,
            n_student_steps: student_ts.len(),
            k,
            teacher_param: cur_sampler.parameterisation,
            clip: cur_sampler.clip_sample,
        };
        let (weights, losses, seconds) = if let Some(run) = engine {
            let key = CheckpointKey::new(
                &teacher.meta.unet,
                &data.content_hash(),
                o,
                steps,
                run.threads,
            )
            .with_stage(
                round_index,
                format!(
                    "distill round {round_index} of teacher {teacher_digest}: timesteps {:?}, k {k}",
                    cur_sampler.timesteps
                ),
            );
            // A round an earlier sitting finished: its student is on disk.
            let finished_before = resume_from.as_ref().is_some_and(|(_, (saved, step))| {
                saved.stage_index > round_index
                    || (saved.stage_index == round_index && *step >= steps)
            });
            if finished_before {
                let (resume_path, (saved, _)) = resume_from.as_ref().expect("checked");
                if saved.stage_index == round_index {
                    // The next round continues from this one's stream.
                    Checkpoint::load(resume_path, &key)?.restore_stream(&mut rng, &mut batches)?;
                }
                let file = round_file(resume_path, round_index);
                let student = TrainedPolicy::load(&file)?;
                if student.meta.sampler.timesteps != student_ts {
                    return Err(PolicyError::Data(format!(
                        "{}: a student on timesteps {:?}, this round makes {student_ts:?}",
                        file.display(),
                        student.meta.sampler.timesteps
                    )));
                }
                record = student.meta.distillation.clone().ok_or_else(|| {
                    PolicyError::Data(format!("{}: not a distilled student", file.display()))
                })?;
                cur_sampler = student.meta.sampler.clone();
                cur_weights = clone_varmap(&student.weights)?;
                students.push(student);
                k = 2;
                round_index += 1;
                continue;
            }
            let resume = match &resume_from {
                Some((p, (saved, _))) if saved.stage_index == round_index => {
                    Some(Checkpoint::load(p, &key)?)
                }
                _ => None,
            };
            let ck = ck_path.map(|path| RoundCheckpoint { path, key, resume });
            match engine_round(
                &teacher.meta.unet,
                &cur_weights,
                &student_weights,
                o,
                steps,
                &mut batches,
                &mut rng,
                &pb,
                &round,
                run,
                ck,
                &mut budget,
            )? {
                Some(done) => done,
                // This sitting's steps ran out; the checkpoint holds the rest.
                None => return Ok(students),
            }
        } else {
            optimize(&student_weights, o, steps, &mut rng, &pb, |_, rng| {
                let (x0, cond) = batches.next(o.batch_size, rng)?;
                let b = x0.dim(0)?;
                let i: Vec<usize> = (0..b)
                    .map(|_| rng.uniform().random_range(0..student_ts.len()))
                    .collect();
                let at = |j: usize| tts.get(j).copied();
                // Student step from τ[k·i] to τ[k·i + k]; the teacher's k steps
                // pass through the timesteps in between.
                let coefs = (0..k)
                    .map(|j| {
                        let c: Vec<_> = i
                            .iter()
                            .map(|&i| schedule.coef(tts[k * i + j], at(k * i + j + 1), false))
                            .collect();
                        CoefTensors::new(&c)
                    })
                    .collect::<candle_core::Result<Vec<_>>>()?;
                let (first, last) = (&coefs[0], &coefs[k - 1]);
                let eps = Tensor::from_vec(rng.vec(x0.elem_count()), x0.shape(), &Device::Cpu)?;
                let z = diffuse(&x0, &eps, first)?;
                // Deterministic teacher steps (no gradient through them).
                let mut z_end = z.clone();
                for c in &coefs {
                    let m = teacher_net.forward(&z_end, &c.timestep, &cond)?.detach();
                    z_end = ddim_step(&z_end, &m, c, t_param, clip)?;
                }
                // The x̃ one DDIM step from z must predict to land on z_end:
                // α″, σ″ are the last step's target, α, σ the first step's start.
                let ratio = last.sqrt_1m_ab_prev.broadcast_div(&first.sqrt_1m_ab)?;
                let num = (&z_end - z.broadcast_mul(&ratio)?)?;
                let den = (&last.sqrt_ab_prev - ratio.broadcast_mul(&first.sqrt_ab)?)?;
                let x_t = num.broadcast_div(&den)?;
                let eps_t =
                    (&z - x_t.broadcast_mul(&first.sqrt_ab)?)?.broadcast_div(&first.sqrt_1m_ab)?;
                let v_t = (eps_t.broadcast_mul(&first.sqrt_ab)?
                    - x_t.broadcast_mul(&first.sqrt_1m_ab)?)?;
                let v = student_net.forward(&z, &first.timestep, &cond)?;
                (v - v_t.detach())?.sqr()?.mean_all()
            })
            .map(|(weights, losses)| (weights, losses, started.elapsed().as_secs_f64()))?
        };
        let student_sampler = SamplerSpec {
            kind: SamplerKind::Distilled,
            timesteps: student_ts.clone(),
            parameterisation: student_param,
            clip_sample: clip,
        };
        record.rounds.push(RoundRecord {
            teacher_timesteps: tts,
            student_timesteps: student_ts,
            summary: TrainSummary::from_losses(&losses, batches.windows.len(), seconds),
        });
        let meta = PolicyMeta {
            sampler: student_sampler.clone(),
            distillation: Some(record.clone()),
            ..teacher.meta.clone()
        };
        let student = TrainedPolicy {
            meta,
            weights: clone_varmap(&weights)?,
            losses,
        };
        if let Some(path) = ck_path {
            student.save(&round_file(path, round_index))?;
        }
        students.push(student);
        cur_sampler = student_sampler;
        cur_weights = weights;
        k = 2;
        round_index += 1;
    }
    Ok(students)
}

/// Where a checkpointed distillation keeps round `index`'s student: next
/// to the checkpoint `path`, as `<path>.round<index>.safetensors`.
pub fn round_file(path: &Path, index: usize) -> PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(format!(".round{index}.safetensors"));
    PathBuf::from(name)
}

/// SHA-256 of the teacher's weights in the engine's flat order: which
/// teacher a checkpoint belongs to.
fn weights_digest(teacher: &TrainedPolicy) -> Result<String, PolicyError> {
    use sha2::{Digest, Sha256};
    let flat = ParamLayout::new(&teacher.meta.unet)
        .from_varmap(&teacher.weights)
        .map_err(PolicyError::Data)?;
    let mut h = Sha256::new();
    for v in flat {
        h.update(v.to_le_bytes());
    }
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// Distils `teacher` to `opts.target_nfe` evaluations (the last round of
/// [`distill_rounds`]).
pub fn distill(
    teacher: &TrainedPolicy,
    opts: &DistillOptions,
    data: &TrajectorySet,
) -> Result<TrainedPolicy, PolicyError> {
    let mut rounds = distill_rounds(teacher, opts, data, false)?;
    Ok(rounds.pop().expect("at least one round"))
}

/// Mean absolute difference (mm) between two policies' executed action
/// slices on the same conditioning windows and the same initial noise:
/// how closely a student follows its teacher. Uses up to `n` windows of
/// `data`, the candle sampler and noise seeded by `seed`.
pub fn chunk_gap_mm(
    a: &TrainedPolicy,
    b: &TrainedPolicy,
    data: &TrajectorySet,
    n: usize,
    seed: u64,
) -> Result<f64, PolicyError> {
    let (sa, sb) = (
        sample_windows(a, data, n, seed)?,
        sample_windows(b, data, n, seed)?,
    );
    Ok(mean_abs(&sa, &sb))
}

pub(crate) fn mean_abs(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| f64::from((x - y).abs()))
        .sum::<f64>()
        / a.len().max(1) as f64
}

/// The executed slices (mm, `[n][n_action · 2]`) a policy samples for the
/// first `n` windows of `data` (evenly spread), noise seeded by `seed`.
pub fn sample_windows(
    p: &TrainedPolicy,
    data: &TrajectorySet,
    n: usize,
    seed: u64,
) -> Result<Vec<f32>, PolicyError> {
    let m = &p.meta;
    let mut w = super::dataset::Windows::new(data, m.horizons, m.frame())?;
    w.normalize(&m.normalizer);
    let n = n.min(w.len()).max(1);
    let idx: Vec<usize> = (0..n).map(|k| k * w.len() / n).collect();
    let cond: Vec<f32> = idx
        .iter()
        .flat_map(|&i| w.cond_row(i).iter().copied())
        .collect();
    let cond = Tensor::from_vec(cond, (n, w.cond_dim()), &Device::Cpu)?;
    let net = p.network()?;
    let mut rng = GaussianRng::new(seed);
    let out = super::reference::sample(
        &net,
        &NoiseSchedule::new(&m.schedule),
        &m.sampler,
        &cond,
        &mut rng,
    )?;
    let mut v = out.flatten_all()?.to_vec1::<f32>()?;
    m.normalizer.action.unnormalize(&mut v);
    let h = &m.horizons;
    let a = m.action_dim;
    let lo = (h.n_obs_steps - 1) * a;
    let hi = lo + h.n_action_steps * a;
    Ok(v.chunks(h.horizon * a)
        .flat_map(|c| c[lo..hi].iter().copied())
        .collect())
}
