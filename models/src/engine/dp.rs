//! `train_dp` on the engine: the same data, batches, timesteps and noise as
//! [`crate::policy::train::train_dp`] (one ChaCha8 stream drawn in the same
//! order), so the two trainers see identical batches and differ only in
//! the arithmetic; plus checkpoints and resume.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use rand::Rng;

use super::checkpoint::{Checkpoint, CheckpointKey};
use super::params::ParamLayout;
use super::pool::BatchBuf;
use super::trainer::Trainer;
use crate::data::TrajectorySet;
use crate::kernels::Isa;
use crate::policy::PolicyError;
use crate::policy::dataset::fit_normalizer;
use crate::policy::file::TrainedPolicy;
use crate::policy::init::new_unet;
use crate::policy::noise::GaussianRng;
use crate::policy::schedule::NoiseSchedule;
use crate::policy::train::{Batches, TrainOptions, dp_policy, progress_bar};

/// How the engine runs: threads, ISA, checkpoints.
#[derive(Debug, Clone)]
pub struct EngineRun {
    pub threads: usize,
    pub isa: Isa,
    /// Write a checkpoint here every `checkpoint_every` (and at the end).
    pub checkpoint: Option<PathBuf>,
    pub checkpoint_every: Duration,
    /// Continue from this checkpoint.
    pub resume: Option<PathBuf>,
    /// Stop after this many steps in this sitting (the checkpoint then
    /// holds the state to continue); `None` runs to the end.
    pub stop_after: Option<usize>,
}

impl EngineRun {
    /// All cores, the best ISA, no checkpoints.
    pub fn all_cores() -> Self {
        Self {
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
            isa: Isa::detect(),
            checkpoint: None,
            checkpoint_every: Duration::from_secs(300),
            resume: None,
            stop_after: None,
        }
    }
}

/// DP's training batches: windows, timesteps, noise and z_t.
pub(crate) struct DpBatches {
    batches: Batches,
    schedule: NoiseSchedule,
    ts: Vec<usize>,
}

impl DpBatches {
    /// Draws the next batch into `b` in the candle trainer's order: the
    /// windows (reshuffled at each pass), every timestep, then every noise
    /// value. Allocates nothing.
    fn fill(&mut self, batch_size: usize, rng: &mut GaussianRng, b: &mut BatchBuf) {
        let r = self.batches.next_indices(batch_size, rng);
        let n = r.len();
        let t_max = self.schedule.train_steps();
        for t in &mut self.ts[..n] {
            *t = rng.uniform().random_range(0..t_max);
        }
        let w = &self.batches.windows;
        let (s, g) = (w.action_len(), w.cond_dim());
        rng.fill(&mut b.target[..n * s]);
        let order = self.batches.order_state().0;
        for (row, &i) in order[r].iter().enumerate() {
            let c = self.schedule.coef(self.ts[row], None, false);
            b.timestep[row] = c.timestep;
            b.cond[row * g..(row + 1) * g].copy_from_slice(w.cond_row(i));
            let x0 = w.action_row(i);
            let eps = &b.target[row * s..(row + 1) * s];
            for ((z, &x), &e) in b.sample[row * s..(row + 1) * s].iter_mut().zip(x0).zip(eps) {
                *z = x * c.sqrt_ab + e * c.sqrt_1m_ab;
            }
        }
        b.len = n;
    }
}

/// Trains a diffusion policy on `data` with the engine (see the module
/// docs); the result is the same kind of file `train_dp` writes.
pub fn train_dp_engine(
    opts: &TrainOptions,
    data: &TrajectorySet,
    run: &EngineRun,
    progress: bool,
) -> Result<TrainedPolicy, PolicyError> {
    opts.validate()?;
    data.meta.trainable_rate().map_err(PolicyError::Data)?;
    let normalizer = fit_normalizer(data, opts.horizons, opts.frame)?;
    let batches = Batches::new(data, opts.horizons, opts.frame, &normalizer)?;
    let o = &opts.optim;
    let windows = batches.windows.len();
    let steps = o.length.steps(windows, o.batch_size);
    let (_, init) = new_unet(&opts.unet, o.seed)?;
    let layout = ParamLayout::new(&opts.unet);
    let flat = layout.from_varmap(&init).map_err(PolicyError::Data)?;
    let engine_err = PolicyError::Engine;
    let mut trainer =
        Trainer::new(&opts.unet, flat, o, steps, run.threads, run.isa).map_err(engine_err)?;
    let mut src = DpBatches {
        batches,
        schedule: NoiseSchedule::new(&opts.schedule),
        ts: vec![0; o.batch_size],
    };
    let mut rng = GaussianRng::new(o.seed);
    let key = CheckpointKey::new(&opts.unet, &data.content_hash(), o, steps, run.threads);
    if let Some(path) = &run.resume {
        let ck = Checkpoint::load(path, &key).map_err(engine_err)?;
        ck.restore(&mut trainer, &mut rng, &mut src.batches)
            .map_err(engine_err)?;
    }
    let pb = progress_bar(steps, progress, "train dp (engine)");
    for _ in 0..trainer.steps_done() {
        pb.inc();
    }
    let mut last_save = Instant::now();
    let save = |t: &Trainer, rng: &GaussianRng, b: &Batches, p: &Path| {
        Checkpoint::capture(&key, t, rng, b)
            .save(p)
            .map_err(engine_err)
    };
    let mut this_sitting = 0;
    while trainer.steps_done() < steps {
        if run.stop_after.is_some_and(|n| this_sitting >= n) {
            break;
        }
        let l = trainer
            .step(|b| src.fill(o.batch_size, &mut rng, b))
            .map_err(engine_err)?;
        this_sitting += 1;
        pb.inc();
        let k = trainer.steps_done();
        if k % 10 == 0 || k == steps {
            pb.set_message(format!("{l:.4}"));
        }
        if let Some(p) = &run.checkpoint
            && last_save.elapsed() >= run.checkpoint_every
        {
            save(&trainer, &rng, &src.batches, p)?;
            last_save = Instant::now();
        }
    }
    pb.finish();
    if let Some(p) = &run.checkpoint {
        save(&trainer, &rng, &src.batches, p)?;
    }
    let weights = layout
        .to_varmap(&trainer.inference_params())
        .map_err(PolicyError::from)?;
    Ok(dp_policy(
        opts,
        data,
        normalizer,
        windows,
        weights,
        trainer.losses().to_vec(),
        // Every sitting's time: a resumed run reports the whole run.
        trainer.trained_seconds(),
    ))
}
