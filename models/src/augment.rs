//! Data augmentation of demonstration sets by the task's symmetries.
//!
//! Push-T and Insert-T are symmetric under reflection across the goal's
//! stem axis (`rt-core/src/task/mirror.rs`): a reflected demonstration is a
//! valid demonstration of the same task, reaching the same goal. Adding the
//! reflections doubles what a few-shot policy sees, above all near the
//! goal, where every demonstration ends and where the few-shot policy
//! loses the block (docs/results.md), without asking the expert for any
//! episode beyond the set (issue 15 keeps a few-shot set at ≤ 10 expert
//! episodes; these add none).

use crate::data::{Trajectory, TrajectorySet};
use crate::obs::{ACTION_DIM, STATE_DIM, TaskState, action_from_m, action_to_m};
use ndap_rt::task::mirror::{mirror_point, mirror_pose};

/// One augmentation a policy was trained with (recorded in its file).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Augmentation {
    /// Every episode also reflected across the goal's stem axis.
    Mirror,
}

impl Augmentation {
    pub fn name(self) -> &'static str {
        match self {
            Augmentation::Mirror => "mirror",
        }
    }

    /// By its command-line name.
    pub fn parse(name: &str) -> Result<Self, String> {
        match name {
            "mirror" => Ok(Augmentation::Mirror),
            other => Err(format!("unknown augmentation {other:?}; valid: mirror")),
        }
    }
}

/// Tasks whose scene is symmetric under the goal-axis reflection.
const MIRROR_TASKS: [&str; 2] = ["push-t", "insert-t"];

/// The episode reflected across the goal's stem axis: block poses, pusher
/// positions and the pusher targets (actions). Outcome and coverage are
/// unchanged (coverage is symmetric), and so is the seed, which names the
/// source episode.
pub fn mirror_episode(ep: &Trajectory) -> Trajectory {
    let state = |r: &[f32; STATE_DIM]| {
        let s = TaskState::from_row(r);
        TaskState {
            block: mirror_pose(&s.block),
            pusher_xy: mirror_point(s.pusher_xy),
        }
        .to_row()
    };
    let action = |a: &[f32; ACTION_DIM]| action_from_m(mirror_point(action_to_m(*a)));
    Trajectory {
        states: ep.states.iter().map(state).collect(),
        actions: ep.actions.iter().map(action).collect(),
        ..ep.clone()
    }
}

/// `set` with the augmentations applied, in order: the source episodes
/// first (so `--demos N` subsets stay nested), then the added ones.
/// Refuses a task the augmentation does not hold for.
pub fn augmented(set: &TrajectorySet, augs: &[Augmentation]) -> Result<TrajectorySet, String> {
    let mut out = set.clone();
    for aug in augs {
        match aug {
            Augmentation::Mirror => {
                if !MIRROR_TASKS.contains(&set.meta.task.as_str()) {
                    return Err(format!(
                        "augmentation mirror: task {:?} is not mirror-symmetric (valid: {})",
                        set.meta.task,
                        MIRROR_TASKS.join(", ")
                    ));
                }
                let reflected: Vec<_> = out.episodes.iter().map(mirror_episode).collect();
                out.episodes.extend(reflected);
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::synthetic::synthetic_demos;

    #[test]
    fn mirroring_doubles_the_set_and_keeps_the_source_first() {
        let mut set = synthetic_demos(3, 20, 7);
        set.meta.task = "push-t".into();
        let aug = augmented(&set, &[Augmentation::Mirror]).unwrap();
        assert_eq!(aug.episodes.len(), 6);
        assert_eq!(&aug.episodes[..3], &set.episodes[..]);
        // Reflecting the reflections gives the source back.
        for (m, e) in aug.episodes[3..].iter().zip(&set.episodes) {
            let back = mirror_episode(m);
            for (a, b) in back.states.iter().zip(&e.states) {
                for k in 0..STATE_DIM {
                    assert!((a[k] - b[k]).abs() < 1e-3, "{a:?} vs {b:?}");
                }
            }
            assert_eq!(m.actions.len(), e.actions.len());
            assert_eq!(m.success, e.success);
        }
    }

    #[test]
    fn an_asymmetric_task_is_refused_by_name() {
        let mut set = synthetic_demos(1, 10, 1);
        set.meta.task = "sweep".into();
        let err = augmented(&set, &[Augmentation::Mirror]).unwrap_err();
        assert!(err.contains("sweep") && err.contains("push-t"), "{err}");
        assert!(Augmentation::parse("flip").unwrap_err().contains("mirror"));
    }
}
