//! `ndap train dp|distill|dynamics`: candle training, safetensors out.

use anyhow::{Context, Result, bail};
use ndap_models::augment::{Augmentation, augmented};
use ndap_models::data::TrajectorySet;
use ndap_models::engine::{EngineRun, train_dp_engine};
use ndap_models::obs::TaskState;
use ndap_models::policy::distill::{DistillOptions, distill_rounds_on};
use ndap_models::policy::file::TrainedPolicy;
use ndap_models::policy::train::{TrainLength, TrainOptions, train_dp};
use ndap_models::practice::{PRACTICE_KIND, PracticeRecord, with_practice};
use ndap_models::region::SupportRegion;
use ndap_models::tube::StateTube;
use std::path::{Path, PathBuf};

pub fn load_set(path: &Path, kind: &str) -> Result<TrajectorySet> {
    let set = TrajectorySet::load(path)?;
    if set.meta.kind != kind {
        bail!(
            "{}: holds {:?}, expected {kind:?} (make one with `ndap collect {kind}`)",
            path.display(),
            set.meta.kind
        );
    }
    if set.episodes.is_empty() {
        bail!("{}: no episodes", path.display());
    }
    Ok(set)
}

/// Several sets of `kind` as one: the episodes of all, in order, under the
/// first file's metadata. Every file must be of the first one's task and
/// planner rate (a model of mixed rates or tasks would be meaningless).
pub fn load_sets(paths: &[PathBuf], kind: &str) -> Result<TrajectorySet> {
    let (first, rest) = paths
        .split_first()
        .context("--data: name at least one file")?;
    let mut set = load_set(first, kind)?;
    for path in rest {
        let more = load_set(path, kind)?;
        for (field, theirs, ours) in [
            ("task", more.meta.task.clone(), set.meta.task.clone()),
            (
                "planner_rate_hz",
                more.meta.planner_rate_hz.to_string(),
                set.meta.planner_rate_hz.to_string(),
            ),
        ] {
            if theirs != ours {
                bail!(
                    "{}: {field} = {theirs}, but {} has {field} = {ours}; train on sets of one {field}",
                    path.display(),
                    first.display()
                );
            }
        }
        set.episodes.extend(more.episodes);
    }
    Ok(set)
}

/// R of a demonstration set: the hull of its initial block poses.
pub fn support_region(set: &TrajectorySet, margin_mm: f64) -> Result<SupportRegion> {
    let poses: Vec<_> = set
        .episodes
        .iter()
        .map(|e| TaskState::from_row(&e.states[0]).block)
        .collect();
    Ok(SupportRegion::from_poses(&poses, margin_mm)?)
}

/// Which trainer runs, and the engine's threads and checkpoints.
#[derive(Debug, Clone, clap::Args)]
pub struct EngineArgs {
    /// `engine` (the hand-written backward, default) or `candle` (the
    /// reference path).
    #[arg(long, default_value = "engine", value_parser = ["engine", "candle"])]
    pub engine: String,
    /// Worker threads of the engine (default: every core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Write a checkpoint here every --checkpoint-minutes and at the end.
    #[arg(long)]
    pub checkpoint: Option<std::path::PathBuf>,
    #[arg(long, default_value_t = 5.0)]
    pub checkpoint_minutes: f64,
    /// Continue from --checkpoint (bit for bit).
    #[arg(long, requires = "checkpoint")]
    pub resume: bool,
}

impl Default for EngineArgs {
    /// The engine on every core, no checkpoints (what the CLI defaults to).
    fn default() -> Self {
        Self {
            engine: "engine".into(),
            threads: None,
            checkpoint: None,
            checkpoint_minutes: 5.0,
            resume: false,
        }
    }
}

impl EngineArgs {
    /// The engine settings, or `None` for the candle path.
    fn run(&self) -> Result<Option<EngineRun>> {
        if self.engine == "candle" {
            if self.checkpoint.is_some() {
                bail!("--checkpoint: only the engine (--engine engine) checkpoints");
            }
            return Ok(None);
        }
        let mut run = EngineRun::all_cores();
        if let Some(t) = self.threads {
            if t == 0 {
                bail!("--threads must be at least 1");
            }
            run.threads = t;
        }
        if !(self.checkpoint_minutes > 0.0 && self.checkpoint_minutes.is_finite()) {
            bail!(
                "--checkpoint-minutes {} must be > 0",
                self.checkpoint_minutes
            );
        }
        run.checkpoint_every = std::time::Duration::from_secs_f64(60.0 * self.checkpoint_minutes);
        run.checkpoint = self.checkpoint.clone();
        if self.resume {
            run.resume = self.checkpoint.clone();
        }
        Ok(Some(run))
    }
}

pub struct DpArgs<'a> {
    pub data: &'a Path,
    pub out: &'a Path,
    pub steps: Option<usize>,
    pub epochs: Option<usize>,
    pub batch: Option<usize>,
    pub lr: Option<f64>,
    pub seed: u64,
    pub tiny: bool,
    pub down_dims: Option<Vec<usize>>,
    pub region_margin_mm: f64,
    /// Width of the demonstrations' state tube (scaled mm).
    pub tube_margin_mm: f64,
    pub demos: Option<usize>,
    /// Practice files (`ndap collect practice`) added after the
    /// demonstrations, before the augmentation.
    pub practice: &'a [std::path::PathBuf],
    /// Applied to the (possibly truncated) demonstrations and the practice
    /// before training.
    pub augment: Vec<Augmentation>,
    /// The frame the policy sees and writes in.
    pub frame: ndap_models::obs::ObsFrame,
    pub engine: EngineArgs,
}

pub fn dp(a: &DpArgs) -> Result<TrainedPolicy> {
    let mut set = load_set(a.data, "demos")?;
    if let Some(n) = a.demos {
        if n == 0 || n > set.episodes.len() {
            bail!(
                "--demos {n}: {} holds {} demonstrations",
                a.data.display(),
                set.episodes.len()
            );
        }
        // The first n: data-efficiency runs use nested subsets.
        set.episodes.truncate(n);
    }
    let mut opts = if a.tiny {
        TrainOptions::tiny()
    } else {
        TrainOptions::few_shot()
    };
    opts.task = set.meta.task.clone();
    if let Some(s) = a.steps {
        opts.optim.length = TrainLength::Steps(s);
    }
    if let Some(e) = a.epochs {
        opts.optim.length = TrainLength::Epochs(e);
    }
    if let Some(b) = a.batch {
        opts.optim.batch_size = b;
    }
    if let Some(lr) = a.lr {
        opts.optim.lr = lr;
    }
    if let Some(d) = &a.down_dims {
        opts.unet.down_dims = d.clone();
    }
    opts.optim.seed = a.seed;
    opts.frame = a.frame;
    // R stays the hull of the expert's own starts: the region the policy is
    // evaluated in does not grow with the augmentation. The tube (NDAP's
    // fallback test) is the demonstrations' (see `tube_source`).
    let region = support_region(&set, a.region_margin_mm)?;
    let tube = state_tube_json(&tube_source(&set, &a.augment)?, a.tube_margin_mm)?;
    let n_expert = set.episodes.len();
    let (set, practice) = add_practice(&set, a.practice)?;
    let set = augmented(&set, &a.augment).map_err(|e| anyhow::anyhow!("--augment: {e}"))?;
    println!(
        "train dp: {} demos{}{}, {} steps of data, {} frame, U-Net {:?} ({} parameters), {:?} at batch {}",
        n_expert,
        practice_note(&practice),
        augment_note(&a.augment, set.episodes.len()),
        set.total_actions(),
        opts.frame.name(),
        opts.unet.down_dims,
        opts.unet.n_params(),
        opts.optim.length,
        opts.optim.batch_size
    );
    let mut policy = match a.engine.run()? {
        Some(run) => {
            println!(
                "engine: {} threads, {} kernels",
                run.threads,
                run.isa.name()
            );
            train_dp_engine(&opts, &set, &run, true)?
        }
        None => train_dp(&opts, &set, true)?,
    };
    policy.meta.n_demos = n_expert;
    policy.meta.augmentation = a.augment.clone();
    policy.meta.practice = practice;
    policy.meta.support_region = Some(serde_json::to_string(&region)?);
    policy.meta.state_tube = Some(tube);
    policy.save(a.out)?;
    let s = &policy.meta.training_summary;
    println!(
        "wrote {}: {} steps in {:.0} s, loss {:.4} -> {:.4}; support region of {} demos, s_R = ({:.1} mm, {:.1} mm, {:.1}°)",
        a.out.display(),
        s.steps,
        s.seconds,
        s.first_loss,
        s.final_loss,
        region.len(),
        region.center().x * 1e3,
        region.center().y * 1e3,
        region.center().theta.to_degrees()
    );
    Ok(policy)
}

/// ` (+ mirror: 20 episodes)` when the set was augmented, else nothing.
fn augment_note(augs: &[Augmentation], episodes: usize) -> String {
    if augs.is_empty() {
        return String::new();
    }
    let names: Vec<_> = augs.iter().map(|a| a.name()).collect();
    format!(" (+ {}: {episodes} episodes)", names.join(", "))
}

/// `demos` with the practice files appended, and what the policy file
/// records of them.
fn add_practice(
    demos: &TrajectorySet,
    paths: &[std::path::PathBuf],
) -> Result<(TrajectorySet, Vec<PracticeRecord>)> {
    let sets = paths
        .iter()
        .map(|p| load_set(p, PRACTICE_KIND))
        .collect::<Result<Vec<_>>>()?;
    let names: Vec<String> = paths.iter().map(|p| p.display().to_string()).collect();
    let labelled: Vec<(&str, &TrajectorySet)> =
        names.iter().map(String::as_str).zip(sets.iter()).collect();
    let set = with_practice(demos, &labelled).map_err(|e| anyhow::anyhow!("--practice {e}"))?;
    Ok((set, sets.iter().map(PracticeRecord::of).collect()))
}

/// ` + 41 practice episodes` when there are any, else nothing.
fn practice_note(practice: &[PracticeRecord]) -> String {
    match practice.iter().map(|p| p.episodes).sum::<usize>() {
        0 => String::new(),
        n => format!(" + {n} practice episodes"),
    }
}

/// The set a policy was trained on, rebuilt from its demonstrations file:
/// the first `n_demos` episodes (a `--demos N` run), the practice files it
/// records (given in `practice`, in the same order), augmented as the
/// policy records. Refuses any other file, by content hash.
pub fn policy_training_set(
    policy: &TrainedPolicy,
    policy_path: &Path,
    data_path: &Path,
    practice: &[std::path::PathBuf],
) -> Result<TrajectorySet> {
    let set = expert_episodes(policy, data_path)?;
    let m = &policy.meta;
    if practice.len() != m.practice.len() {
        bail!(
            "{} was trained with {} practice file(s); pass them with --practice, in order (got {})",
            policy_path.display(),
            m.practice.len(),
            practice.len()
        );
    }
    let (set, records) = add_practice(&set, practice)?;
    for ((path, got), want) in practice.iter().zip(&records).zip(&m.practice) {
        if got != want {
            bail!(
                "--practice {}: not the practice {} was trained on (content hash {}…, the policy records {}…)",
                path.display(),
                policy_path.display(),
                &got.data_hash[..12],
                want.data_hash.get(..12).unwrap_or("?")
            );
        }
    }
    let set = augmented(&set, &m.augmentation)
        .map_err(|e| anyhow::anyhow!("{}: {e}", policy_path.display()))?;
    if set.content_hash() != m.data_hash {
        bail!(
            "{}: not the demonstrations {} was trained on (content hash {}…{}, the policy records {}…); pass the file it was trained on",
            data_path.display(),
            policy_path.display(),
            &set.content_hash()[..12],
            augment_note(&m.augmentation, set.episodes.len()),
            m.data_hash.get(..12).unwrap_or("?")
        );
    }
    Ok(set)
}

/// The expert's episodes a policy was trained on: the first `n_demos` of
/// `data_path` (not checked; [`policy_training_set`] checks the whole set).
fn expert_episodes(policy: &TrainedPolicy, data_path: &Path) -> Result<TrajectorySet> {
    let mut set = load_set(data_path, "demos")?;
    set.episodes.truncate(policy.meta.n_demos);
    Ok(set)
}

/// The episodes a state tube covers: the expert's demonstrations and their
/// augmentation, not the policy's practice. NDAP falls back when the block
/// leaves the *demonstrations'* states (issue 16); practice episodes start
/// at MPPI's hand-overs, and a tube around them let the block wander
/// further before a fallback and succeeded less (docs/results.md,
/// "Practice from NDAP's hand-overs").
fn tube_source(demos: &TrajectorySet, augment: &[Augmentation]) -> Result<TrajectorySet> {
    augmented(demos, augment).map_err(|e| anyhow::anyhow!("--augment: {e}"))
}

/// Default width of the demonstrations' state tube (scaled mm): NDAP's
/// fallback fires only this far from every demo state (docs/planner.md).
pub const DEFAULT_TUBE_MARGIN_MM: f64 = 30.0;

/// The state tube of a demonstration set, as the policy file stores it.
pub fn state_tube_json(set: &TrajectorySet, margin_mm: f64) -> Result<String> {
    Ok(serde_json::to_string(&StateTube::from_demos(
        set, margin_mm,
    )?)?)
}

pub struct TubeArgs<'a> {
    pub policy: &'a Path,
    pub data: &'a Path,
    pub practice: &'a [std::path::PathBuf],
    pub margin: TubeMargin,
}

/// How wide `ndap train tube` makes the tube.
pub enum TubeMargin {
    /// This many scaled mm.
    Mm(f64),
    /// The `share`-quantile of the distances of `episodes`' block states
    /// to the demonstrations' paths.
    Fit {
        episodes: std::path::PathBuf,
        share: f64,
    },
}

/// `--margin-share`'s default: the tube holds 99 % of the block states of
/// the policy's own successful episodes (docs/results.md, "Falling back
/// sooner": on push-t this gives the hand-set margin's success, on
/// insert-t too narrow a tube).
pub const DEFAULT_MARGIN_SHARE: f64 = 0.99;

/// `ndap train tube`: stores the state tube of the demonstrations a policy
/// was trained on in its file (for files trained before the tube existed).
/// Refuses demonstrations other than the policy's own (by content hash).
pub fn tube(a: &TubeArgs) -> Result<()> {
    let mut policy = TrainedPolicy::load(a.policy)?;
    // Checks that these are the policy's data and practice files.
    policy_training_set(&policy, a.policy, a.data, a.practice)?;
    let set = tube_source(
        &expert_episodes(&policy, a.data)?,
        &policy.meta.augmentation,
    )?;
    let margin_mm = match &a.margin {
        TubeMargin::Mm(mm) => *mm,
        TubeMargin::Fit { episodes, share } => fitted_margin(&set, episodes, *share)?,
    };
    let tube = StateTube::from_demos(&set, margin_mm)?;
    policy.meta.state_tube = Some(serde_json::to_string(&tube)?);
    policy.save(a.policy)?;
    println!(
        "wrote {}: state tube of {} demos{} ({} poses), margin {:.1} mm",
        a.policy.display(),
        policy.meta.n_demos,
        augment_note(&policy.meta.augmentation, set.episodes.len()),
        tube.len(),
        margin_mm
    );
    Ok(())
}

/// The margin holding `share` of the block states of `episodes` (a
/// practice file), with the distances' spread printed.
fn fitted_margin(set: &TrajectorySet, episodes: &Path, share: f64) -> Result<f64> {
    if !(0.0..=1.0).contains(&share) {
        bail!("--margin-share {share}: must be in 0..=1");
    }
    let run = load_set(episodes, PRACTICE_KIND)?;
    let core = StateTube::from_demos(set, 0.0)?;
    let poses: Vec<_> = run
        .episodes
        .iter()
        .flat_map(|e| e.states.iter().map(|s| TaskState::from_row(s).block))
        .collect();
    let distances = core.distances_of(&poses);
    let q = |p: f64| distances.quantile(p).unwrap_or(f64::NAN);
    println!(
        "{}: {} block states of {} episodes; distance to the demonstrations' paths p50 {:.1}, p90 {:.1}, p95 {:.1}, p99 {:.1}, max {:.1} scaled mm",
        episodes.display(),
        poses.len(),
        run.episodes.len(),
        q(0.5),
        q(0.9),
        q(0.95),
        q(0.99),
        q(1.0)
    );
    let m = q(share);
    if !(0.0..=200.0).contains(&m) {
        bail!(
            "{}: the fitted margin {m:.1} mm is outside 0..=200 (are these the policy's episodes?)",
            episodes.display()
        );
    }
    Ok(m)
}

pub struct DistillArgs<'a> {
    pub teacher: &'a Path,
    pub data: &'a Path,
    pub practice: &'a [std::path::PathBuf],
    pub out2: &'a Path,
    pub out1: &'a Path,
    pub steps_per_round: Option<usize>,
    pub batch: Option<usize>,
    pub seed: u64,
    pub tiny: bool,
    pub engine: EngineArgs,
}

/// Progressive rounds from the teacher's DDIM sampler down to one step;
/// writes the 2-step and the 1-step students.
pub fn distill(a: &DistillArgs) -> Result<()> {
    let teacher = TrainedPolicy::load(a.teacher)?;
    // The teacher's own training set (its augmentation included), so the
    // students learn on the states the teacher was fitted to.
    let set = policy_training_set(&teacher, a.teacher, a.data, a.practice)?;
    let mut opts = if a.tiny {
        DistillOptions::tiny()
    } else {
        DistillOptions::default()
    };
    opts.target_nfe = 1;
    opts.optim.seed = a.seed;
    if let Some(s) = a.steps_per_round {
        opts.optim.length = TrainLength::Steps(s);
        // The first round re-parameterises the ε-teacher as a v-student on
        // the teacher's own timesteps; it has the most to learn, so twice
        // a halving round's steps.
        opts.reparam_length = TrainLength::Steps(2 * s);
    }
    if let Some(b) = a.batch {
        opts.optim.batch_size = b;
    }
    // With --checkpoint, each round's student is also written next to it
    // (`<checkpoint>.roundN.safetensors`), which --resume reads back.
    let run = a.engine.run()?;
    let mut rounds = distill_rounds_on(&teacher, &opts, &set, true, run.as_ref())?;
    let region = teacher.meta.support_region.clone();
    let tube = teacher.meta.state_tube.clone();
    let mut wrote = 0;
    for student in rounds.iter_mut() {
        student.meta.support_region = region.clone();
        student.meta.state_tube = tube.clone();
        let out = match student.meta.sampler.nfe() {
            2 => a.out2,
            1 => a.out1,
            _ => continue,
        };
        student
            .save(out)
            .with_context(|| format!("cannot write {}", out.display()))?;
        wrote += 1;
        println!(
            "wrote {}: {}-step student {:?}",
            out.display(),
            student.meta.sampler.nfe(),
            student.meta.sampler.timesteps
        );
    }
    if wrote != 2 {
        bail!("distillation did not produce both a 2-step and a 1-step student");
    }
    Ok(())
}

pub struct DynamicsArgs<'a> {
    pub data: &'a [PathBuf],
    pub held_out: Option<&'a Path>,
    pub out: &'a Path,
    pub steps: Option<usize>,
    pub batch: Option<usize>,
    pub hidden: Option<Vec<usize>>,
    pub rollout_steps: Option<usize>,
    pub seed: u64,
    pub tiny: bool,
    pub engine: EngineArgs,
}

/// The dynamics MLP on random interactions; reports the 1- and 10-step
/// open-loop errors on held-out episodes next to zero motion.
pub fn dynamics(a: &DynamicsArgs) -> Result<()> {
    use ndap_models::dynamics::eval::evaluate;
    use ndap_models::dynamics::train::{TrainOptions as DynOptions, train_dynamics_on};
    let set = load_sets(a.data, "interactions")?;
    let mut opts = DynOptions::default();
    if a.tiny {
        opts.hidden = vec![32, 32];
        opts.steps = 60;
        opts.batch = 32;
        opts.warmup_steps = 5;
    }
    if let Some(s) = a.steps {
        opts.steps = s;
    }
    if let Some(b) = a.batch {
        opts.batch = b;
    }
    if let Some(h) = &a.hidden {
        opts.hidden = h.clone();
    }
    if let Some(r) = a.rollout_steps {
        opts.rollout_steps = r;
    }
    opts.seed = a.seed;
    if a.engine.checkpoint.is_some() {
        bail!("--checkpoint: the dynamics trainer does not checkpoint (a run takes minutes)");
    }
    let run = a.engine.run()?;
    println!(
        "train dynamics: {} episodes, {} steps of data, MLP {:?}, {} steps at batch {}, {}-step rollout loss, {}",
        set.episodes.len(),
        set.total_actions(),
        opts.hidden,
        opts.steps,
        opts.batch,
        opts.rollout_steps,
        run.as_ref().map_or("candle".to_string(), |r| format!(
            "engine: {} threads, {} kernels",
            r.threads,
            r.isa.name()
        ))
    );
    let (model, summary) = train_dynamics_on(&opts, &set, true, run.as_ref())?;
    model.save(a.out)?;
    println!(
        "wrote {}: final train loss {:.4}, validation rollout loss {:.4} (zero motion {:.4}), {:.0} s",
        a.out.display(),
        summary.final_train_loss,
        summary.val_loss,
        summary.val_baseline_loss,
        summary.seconds
    );
    if let Some(h) = a.held_out {
        let held = load_set(h, "interactions")?;
        println!("held-out episodes: {}", h.display());
        evaluate(&model, &held).print_table();
    }
    Ok(())
}
