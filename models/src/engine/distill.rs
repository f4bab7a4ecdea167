//! One progressive-distillation round on the engine: the same batches,
//! student steps, noise and targets as the candle round in
//! `policy::distill` (the same draws in the same order), the
//! teacher's DDIM steps run by the engine's forward pass, the student
//! trained by [`Trainer`].

use std::path::Path;
use std::time::Instant;

use candle_nn::VarMap;
use rand::Rng;

use super::checkpoint::{Checkpoint, CheckpointKey};
use super::dp::EngineRun;
use super::net::{Net, Workspace};
use super::params::ParamLayout;
use super::pool::BatchBuf;
use super::trainer::Trainer;
use crate::nn::unet::UnetConfig;
use crate::policy::PolicyError;
use crate::policy::noise::GaussianRng;
use crate::policy::schedule::{
    NoiseSchedule, Parameterisation, SamplerKind, StepCoef, step_in_place,
};
use crate::policy::train::{Batches, OptimOptions};
use crate::progress::Progress;

/// What one round distils: the student's step `i` covers the teacher's
/// steps `k·i … k·i + k − 1` on `teacher_timesteps`.
pub(crate) struct RoundSpec<'a> {
    pub schedule: &'a NoiseSchedule,
    pub teacher_timesteps: &'a [usize],
    pub n_student_steps: usize,
    pub k: usize,
    pub teacher_param: Parameterisation,
    pub clip: bool,
}

/// The teacher and the per-row scratch a round's batches need.
struct Targets {
    net: Net,
    ws: Workspace,
    teacher: Vec<f32>,
    z_end: Vec<f32>,
    /// `[k][B]` step coefficients.
    coefs: Vec<StepCoef>,
    steps: Vec<usize>,
    timesteps: Vec<f32>,
}

impl Targets {
    /// The candle round's batch, with the v-target the student regresses.
    fn fill(
        &mut self,
        r: &RoundSpec,
        batches: &mut Batches,
        batch: usize,
        rng: &mut GaussianRng,
        b: &mut BatchBuf,
    ) -> Result<(), PolicyError> {
        let range = batches.next_indices(batch, rng);
        let n = range.len();
        for i in &mut self.steps[..n] {
            *i = rng.uniform().random_range(0..r.n_student_steps);
        }
        let w = &batches.windows;
        let (s, g) = (w.action_len(), w.cond_dim());
        // ε into the target slot first (the candle round's draw order).
        rng.fill(&mut b.target[..n * s]);
        let tts = r.teacher_timesteps;
        for (row, &win) in batches.order_state().0[range].iter().enumerate() {
            let i = self.steps[row];
            for j in 0..r.k {
                let at = tts.get(r.k * i + j + 1).copied();
                self.coefs[j * batch + row] = r.schedule.coef(tts[r.k * i + j], at, false);
            }
            let first = self.coefs[row];
            b.timestep[row] = first.timestep;
            b.cond[row * g..(row + 1) * g].copy_from_slice(w.cond_row(win));
            let z = &mut b.sample[row * s..(row + 1) * s];
            for ((z, &x), &e) in z
                .iter_mut()
                .zip(w.action_row(win))
                .zip(&b.target[row * s..])
            {
                *z = x * first.sqrt_ab + e * first.sqrt_1m_ab;
            }
        }
        self.z_end[..n * s].copy_from_slice(&b.sample[..n * s]);
        let ts = &mut self.timesteps[..n];
        for j in 0..r.k {
            for (row, t) in ts.iter_mut().enumerate() {
                *t = self.coefs[j * batch + row].timestep;
            }
            self.net.forward(
                &mut self.ws,
                &self.teacher,
                &self.z_end[..n * s],
                ts,
                &b.cond[..n * g],
            )?;
            let m = self.ws.output(&self.net);
            for row in 0..n {
                step_in_place(
                    &self.coefs[j * batch + row],
                    SamplerKind::Ddim,
                    r.teacher_param,
                    r.clip,
                    &mut self.z_end[row * s..(row + 1) * s],
                    &m[row * s..(row + 1) * s],
                    &[],
                );
            }
        }
        // x̃ that one DDIM step from z must predict to land on z_end, and
        // its v-target (see `policy/distill.rs`).
        for row in 0..n {
            let (first, last) = (self.coefs[row], self.coefs[(r.k - 1) * batch + row]);
            let ratio = last.sqrt_1m_ab_prev / first.sqrt_1m_ab;
            let den = last.sqrt_ab_prev - ratio * first.sqrt_ab;
            let rows = row * s..(row + 1) * s;
            for ((tgt, &z), &ze) in b.target[rows.clone()]
                .iter_mut()
                .zip(&b.sample[rows.clone()])
                .zip(&self.z_end[rows])
            {
                let x_t = (ze - z * ratio) / den;
                let eps_t = (z - x_t * first.sqrt_ab) / first.sqrt_1m_ab;
                *tgt = eps_t * first.sqrt_ab - x_t * first.sqrt_1m_ab;
            }
        }
        b.len = n;
        Ok(())
    }
}

/// Where a round checkpoints (with `--checkpoint`) and the state it
/// continues from.
pub(crate) struct RoundCheckpoint<'a> {
    pub path: &'a Path,
    pub key: CheckpointKey,
    /// This round's saved state, when resuming inside it.
    pub resume: Option<Checkpoint>,
}

/// Trains the student of one round for `steps` steps; returns its
/// inference weights (EMA if on), the losses and the round's training
/// time over every sitting (s), or `None` when `budget`
/// (the steps left for this sitting, `EngineRun::stop_after`) ran out
/// first: the checkpoint then holds the state to continue from.
#[allow(clippy::too_many_arguments)]
pub(crate) fn engine_round(
    cfg: &UnetConfig,
    teacher: &VarMap,
    student: &VarMap,
    o: &OptimOptions,
    steps: usize,
    batches: &mut Batches,
    rng: &mut GaussianRng,
    pb: &Progress,
    r: &RoundSpec,
    run: &EngineRun,
    mut ck: Option<RoundCheckpoint>,
    budget: &mut Option<usize>,
) -> Result<Option<(VarMap, Vec<f32>, f64)>, PolicyError> {
    let layout = ParamLayout::new(cfg);
    let net = Net::new(cfg)?;
    let s = net.sample_len();
    let mut targets = Targets {
        ws: Workspace::new(&net, o.batch_size, run.isa)?,
        teacher: layout.from_varmap(teacher).map_err(PolicyError::Data)?,
        z_end: vec![0.0; o.batch_size * s],
        coefs: vec![r.schedule.coef(0, None, true); r.k * o.batch_size],
        steps: vec![0; o.batch_size],
        timesteps: vec![0.0; o.batch_size],
        net,
    };
    let flat = layout.from_varmap(student).map_err(PolicyError::Data)?;
    let mut trainer = Trainer::new(cfg, flat, o, steps, run.threads, run.isa)?;
    if let Some(saved) = ck.as_mut().and_then(|c| c.resume.take()) {
        saved.restore(&mut trainer, rng, batches)?;
        for _ in 0..trainer.steps_done() {
            pb.inc();
        }
    }
    let save = |t: &Trainer, rng: &GaussianRng, b: &Batches| -> Result<(), PolicyError> {
        match &ck {
            Some(c) => Ok(Checkpoint::capture(&c.key, t, rng, b).save(c.path)?),
            None => Ok(()),
        }
    };
    let mut last_save = Instant::now();
    while trainer.steps_done() < steps {
        if *budget == Some(0) {
            save(&trainer, rng, batches)?;
            return Ok(None);
        }
        let mut filled = Ok(());
        let l = trainer.step(|b| filled = targets.fill(r, batches, o.batch_size, rng, b))?;
        filled?;
        if let Some(n) = budget.as_mut() {
            *n -= 1;
        }
        pb.inc();
        if trainer.steps_done() % 10 == 0 {
            pb.set_message(format!("{l:.4}"));
        }
        if last_save.elapsed() >= run.checkpoint_every {
            save(&trainer, rng, batches)?;
            last_save = Instant::now();
        }
    }
    pb.finish();
    // The finished round too: a resume continues with the next one from
    // this noise stream and batch order.
    save(&trainer, rng, batches)?;
    let weights = layout.to_varmap(&trainer.inference_params())?;
    Ok(Some((
        weights,
        trainer.losses().to_vec(),
        trainer.trained_seconds(),
    )))
}
