//! Loading the configured planner at start-up: the daemon and `ndap eval`
//! build it the same way, and a missing or mismatched model (another task,
//! another planner rate than `planner.rate_hz`) stops start-up with an
//! error that names the config field, the path as written, the file it
//! resolved to and what is wrong, before any thread runs (the daemon never
//! starts half-configured). Relative paths are relative to the config
//! file's directory (`ndap_config`'s `paths.rs`).

use std::path::{Path, PathBuf};

use ndap_config::{Config, MppiTarget, PlannerMethod};
use ndap_models::dynamics::BatchDynamics;
use ndap_models::dynamics::file::{DynamicsSpec, DynamicsWeights};
use ndap_models::dynamics::runtime::DynamicsRuntime;
use ndap_models::mppi::budget::{ReplanBudget, check_fits};
use ndap_models::mppi::{Mppi, MppiPlanner, RegionGoal};
use ndap_models::ndap::{NdapPlanner, Premise};
use ndap_models::planner::Planner;
use ndap_models::policy::file::TrainedPolicy;
use ndap_models::policy::planner::DiffusionPlanner;
use ndap_models::policy::schedule::SamplerSpec;
use ndap_models::policy::select::ChunkSelector;
use ndap_models::region::SupportRegion;
use ndap_models::tube::StateTube;
use ndap_rt::task::pusht::GOAL_POSE;

#[derive(Debug, thiserror::Error)]
pub enum PlannerLoadError {
    #[error(
        "{file}: {detail}\n  (train one with `{}`, or use the shipped models/weights/)",
        file.model.train_command()
    )]
    Weights { file: WeightsFile, detail: String },
    #[error("planner.method = \"{method}\": {detail}")]
    Method {
        method: &'static str,
        detail: String,
    },
}

/// A weights file as the config (or the command line) names it: the field,
/// the path as written, and the file it resolves to, all three in every
/// error about it, so the operator sees which line to fix and which file
/// was looked at.
#[derive(Debug, Clone)]
pub struct WeightsFile {
    pub model: Model,
    pub field: &'static str,
    pub written: String,
    pub resolved: PathBuf,
}

/// Which model a weights file holds (what makes one, in error messages).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Model {
    Policy,
    Dynamics,
}

impl Model {
    fn train_command(self) -> &'static str {
        match self {
            Model::Policy => "ndap train dp",
            Model::Dynamics => "ndap train dynamics",
        }
    }
}

impl std::fmt::Display for WeightsFile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} = {:?} ({})",
            self.field,
            self.written,
            self.resolved.display()
        )
    }
}

impl WeightsFile {
    /// `planner.policy_weights`, resolved against the config's directory.
    pub fn policy(config: &Config) -> Self {
        Self::of(
            config,
            Model::Policy,
            "planner.policy_weights",
            &config.planner.policy_weights,
        )
    }

    /// `planner.dynamics_weights`, resolved against the config's directory.
    pub fn dynamics(config: &Config) -> Self {
        Self::of(
            config,
            Model::Dynamics,
            "planner.dynamics_weights",
            &config.planner.dynamics_weights,
        )
    }

    /// `planner.select_dynamics_weights` (the model the policy's chunk
    /// selector rolls out on), resolved against the config's directory.
    pub fn select_dynamics(config: &Config) -> Self {
        Self::of(
            config,
            Model::Dynamics,
            "planner.select_dynamics_weights",
            &config.planner.select_dynamics_weights,
        )
    }

    /// A path given on the command line as `option` (relative to the
    /// working directory, as a shell user expects).
    pub fn cli(model: Model, option: &'static str, written: &str) -> Self {
        Self {
            model,
            field: option,
            written: written.into(),
            resolved: ndap_config::cli_path(written).into(),
        }
    }

    fn of(config: &Config, model: Model, field: &'static str, written: &str) -> Self {
        Self {
            model,
            field,
            written: written.into(),
            resolved: config.resolve_path(written),
        }
    }

    fn err(&self, detail: impl Into<String>) -> PlannerLoadError {
        PlannerLoadError::Weights {
            file: self.clone(),
            detail: detail.into(),
        }
    }

    /// The resolved path, once it is known to be a file: a missing file is
    /// its own error, before any loader's I/O message.
    fn existing(&self) -> Result<&Path, PlannerLoadError> {
        if self.resolved.is_file() {
            Ok(&self.resolved)
        } else if Path::new(&self.written).is_relative() {
            Err(self.err(
                "no such file (a relative path is relative to the directory of the config file that names it; ndap's built-in default config stands for ./config/ndap.toml)",
            ))
        } else {
            Err(self.err("no such file"))
        }
    }

    /// Refuses a model trained at another planner rate than the config's:
    /// its observation history, horizons and steps are counted in the
    /// training data's ticks, so at another rate it would run silently wrong.
    fn check_rate(&self, model_hz: u32, config: &Config) -> Result<(), PlannerLoadError> {
        let config_hz = config.planner.rate_hz;
        if model_hz == config_hz {
            return Ok(());
        }
        Err(self.err(format!(
            "the model was trained for a {model_hz} Hz planner, but planner.rate_hz = {config_hz}; set planner.rate_hz = {model_hz}"
        )))
    }
}

/// The diffusion policy of `file`, checked against the config's task and
/// planner rate, run by the sampler its file names, or by `sampler` (a
/// teacher's file can be run by DDPM or by DDIM with any step count).
fn load_policy(
    file: &WeightsFile,
    config: &Config,
    seed: u64,
    sampler: Option<&SamplerChoice>,
) -> Result<DiffusionPlanner, PlannerLoadError> {
    let mut policy = TrainedPolicy::load(file.existing()?).map_err(|e| file.err(e.to_string()))?;
    let task = config.task.name.name();
    if policy.meta.task != task {
        return Err(file.err(format!(
            "trained for task {:?}, but task.name is {task:?}; train one with `ndap collect demos --task {task}` and `ndap train dp`",
            policy.meta.task
        )));
    }
    file.check_rate(policy.meta.planner_rate_hz, config)?;
    if let Some(choice) = sampler {
        let steps = policy.meta.schedule.train_steps;
        let spec = match *choice {
            SamplerChoice::Ddpm => SamplerSpec::ddpm(steps),
            SamplerChoice::Ddim(n) => SamplerSpec::ddim(steps, n),
        };
        policy = policy
            .with_sampler(spec)
            .map_err(|e| file.err(e.to_string()))?;
    }
    DiffusionPlanner::new(&policy, seed).map_err(|e| file.err(e.to_string()))
}

/// Another sampler for a teacher's network.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SamplerChoice {
    Ddpm,
    Ddim(usize),
}

impl std::str::FromStr for SamplerChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "ddpm" => Ok(SamplerChoice::Ddpm),
            _ => s
                .strip_prefix("ddim")
                .and_then(|n| n.parse().ok())
                .filter(|&n| n > 0)
                .map(SamplerChoice::Ddim)
                .ok_or_else(|| format!("sampler {s:?}: expected ddpm or ddimN (e.g. ddim8)")),
        }
    }
}

/// The planner `config.planner` asks for.
pub fn load_planner(config: &Config) -> Result<Box<dyn Planner>, PlannerLoadError> {
    load_planner_with(config, None)
}

/// As [`load_planner`], with the policy run by `sampler` instead of its own.
pub fn load_planner_with(
    config: &Config,
    sampler: Option<&SamplerChoice>,
) -> Result<Box<dyn Planner>, PlannerLoadError> {
    load_planner_on(config, sampler, None)
}

/// Builds the dynamics a chunk selector rolls out on, for a batch of the
/// given size (the oracle, in `ndap eval --dynamics oracle`).
pub type SelectDynamics<'a> = &'a dyn Fn(usize) -> Box<dyn BatchDynamics>;

/// As [`load_planner_with`], with the policy's chunk selector
/// (`planner.policy_candidates` > 1) rolling out on `select_on` instead of
/// the learned model of `planner.select_dynamics_weights`.
pub fn load_planner_on(
    config: &Config,
    sampler: Option<&SamplerChoice>,
    select_on: Option<SelectDynamics>,
) -> Result<Box<dyn Planner>, PlannerLoadError> {
    let p = &config.planner;
    match p.method {
        PlannerMethod::Dp => Ok(Box::new(configured_policy(config, sampler, select_on)?)),
        PlannerMethod::Mppi => Ok(Box::new(mppi_planner(config, load_mppi(config)?)?)),
        PlannerMethod::Ndap => {
            let policy = configured_policy(config, sampler, select_on)?;
            let premise = load_premise(&WeightsFile::policy(config))?;
            let mppi = region_mppi(config, load_mppi(config)?, premise.region.clone())?;
            Ok(Box::new(NdapPlanner::new(
                policy,
                mppi,
                premise,
                p.fallback_ticks,
            )))
        }
    }
}

/// The configured policy (`planner.policy_weights`), sampling every
/// `planner.policy_replan_steps` ticks, `planner.policy_candidates` chunks
/// at a time.
fn configured_policy(
    config: &Config,
    sampler: Option<&SamplerChoice>,
    select_on: Option<SelectDynamics>,
) -> Result<DiffusionPlanner, PlannerLoadError> {
    let p = &config.planner;
    let file = WeightsFile::policy(config);
    let mut policy = load_policy(&file, config, 0, sampler)?;
    if p.policy_replan_steps != 0 {
        policy
            .set_replan_steps(p.policy_replan_steps as usize)
            .map_err(|detail| file.err(format!("planner.policy_replan_steps: {detail}")))?;
    }
    let n = p.policy_candidates as usize;
    if n > 1 {
        let dynamics = match select_on {
            Some(make) => make(n),
            None => Box::new(load_dynamics_from(
                &WeightsFile::select_dynamics(config),
                config,
                n,
            )?),
        };
        let selector = ChunkSelector::new(dynamics, n)
            .map_err(|detail| file.err(format!("planner.policy_candidates: {detail}")))?;
        policy.set_selector(selector);
    }
    Ok(policy)
}

/// `method = "mppi"` over `mppi`: toward the goal or into R, as
/// `planner.mppi_target` says.
pub fn mppi_planner<D: BatchDynamics>(
    config: &Config,
    mppi: Mppi<D>,
) -> Result<MppiPlanner<D>, PlannerLoadError> {
    let p = &config.planner;
    match p.mppi_target {
        MppiTarget::Goal => MppiPlanner::new(mppi, GOAL_POSE, MPPI_CHUNK_STEPS)
            .map_err(|e| method_err(p.method, e.to_string())),
        MppiTarget::Region => region_mppi(config, mppi, load_region(&WeightsFile::policy(config))?),
    }
}

/// MPPI planning into `region` (refused when R has fewer points than its
/// dimension).
fn region_mppi<D: BatchDynamics>(
    config: &Config,
    mppi: Mppi<D>,
    region: SupportRegion,
) -> Result<MppiPlanner<D>, PlannerLoadError> {
    let goal = RegionGoal::new(region)
        .map_err(|e| WeightsFile::policy(config).err(format!("field `support_region`: {e}")))?;
    MppiPlanner::into_region(mppi, goal, MPPI_CHUNK_STEPS)
        .map_err(|e| method_err(config.planner.method, e.to_string()))
}

/// Times a few replans of the configured MPPI and refuses a setting whose
/// replan does not fit the planner period (see `ndap_models::mppi::budget`).
/// Only for methods that run MPPI; `None` for `dp`.
pub fn check_mppi_budget(config: &Config) -> Result<Option<ReplanBudget>, PlannerLoadError> {
    if config.planner.method == PlannerMethod::Dp {
        return Ok(None);
    }
    let mut planner = mppi_planner(config, load_mppi(config)?)?;
    let period = 1.0 / f64::from(config.planner.rate_hz.max(1));
    check_fits(&mut planner, period)
        .map(Some)
        .map_err(|e| method_err(config.planner.method, e.to_string()))
}

/// MPPI hands over this many plan steps per replan, so the pusher keeps
/// following the plan if a replan is late (it replans every tick).
pub const MPPI_CHUNK_STEPS: usize = 4;

fn method_err(method: PlannerMethod, detail: String) -> PlannerLoadError {
    PlannerLoadError::Method {
        method: method.name(),
        detail,
    }
}

/// MPPI over the dynamics model of `planner.dynamics_weights`, sized by `[mppi]`.
pub fn load_mppi(config: &Config) -> Result<Mppi, PlannerLoadError> {
    let runtime = load_dynamics(config, config.mppi.samples as usize)?;
    Mppi::new(&config.mppi, runtime).map_err(|e| WeightsFile::dynamics(config).err(e.to_string()))
}

/// The dynamics model of `planner.dynamics_weights` for batches of
/// `batch`, checked against `planner.rate_hz`.
fn load_dynamics(config: &Config, batch: usize) -> Result<DynamicsRuntime, PlannerLoadError> {
    load_dynamics_from(&WeightsFile::dynamics(config), config, batch)
}

/// The dynamics model of `file` for batches of `batch` states.
fn load_dynamics_from(
    file: &WeightsFile,
    config: &Config,
    batch: usize,
) -> Result<DynamicsRuntime, PlannerLoadError> {
    let weights = DynamicsWeights::load(file.existing()?, &DynamicsSpec::current())
        .map_err(|e| file.err(e.to_string()))?;
    file.check_rate(weights.meta.planner_rate_hz, config)?;
    Ok(DynamicsRuntime::new(&weights, batch))
}

/// The support region stored with the policy in `file`.
pub fn load_region(file: &WeightsFile) -> Result<SupportRegion, PlannerLoadError> {
    Ok(load_premise_parts(file, false)?.0)
}

/// R and the demonstrations' state tube stored with the policy in `file`.
pub fn load_premise(file: &WeightsFile) -> Result<Premise, PlannerLoadError> {
    let (region, tube) = load_premise_parts(file, true)?;
    Ok(Premise {
        region,
        tube: tube.expect("asked for"),
    })
}

fn load_premise_parts(
    file: &WeightsFile,
    with_tube: bool,
) -> Result<(SupportRegion, Option<StateTube>), PlannerLoadError> {
    let err = |detail: String| file.err(detail);
    let policy = TrainedPolicy::load(file.existing()?).map_err(|e| err(e.to_string()))?;
    let json = policy.meta.support_region.as_deref().ok_or_else(|| {
        err("holds no support region (field `support_region`); train the policy with `ndap train dp`, which stores it (an imported one: `ndap import lerobot CKPT --data DEMOS`)".into())
    })?;
    let region =
        SupportRegion::from_json(json).map_err(|e| err(format!("field `support_region`: {e}")))?;
    if !with_tube {
        return Ok((region, None));
    }
    let json = policy.meta.state_tube.as_deref().ok_or_else(|| {
        err(format!(
            "holds no state tube (field `state_tube`, NDAP's fallback test); add it with `ndap train tube --policy {} --data DEMOS` (the demonstrations it was trained on), or retrain with `ndap train dp`",
            file.resolved.display()
        ))
    })?;
    let tube = StateTube::from_json(json).map_err(|e| err(format!("field `state_tube`: {e}")))?;
    Ok((region, Some(tube)))
}

#[cfg(test)]
mod tests {
    /// The config crate cannot name the models' constant; this keeps the
    /// shipped `planner.fallback_ticks` and the hand-off rule's default one
    /// number.
    #[test]
    fn the_configured_fallback_default_is_the_hand_off_rules() {
        assert_eq!(
            ndap_config::PlannerConfig::default().fallback_ticks,
            ndap_models::ndap::DEFAULT_EXIT_TICKS
        );
    }
}
