//! Self-practice: a policy's own successful episodes, added to its
//! training set.
//!
//! A few-shot policy fails mostly in states its ten demonstrations never
//! visited: after its first push the block is near the goal, or knocked
//! somewhere else, from a side no demonstration came from
//! (docs/results.md). Letting the policy practise in the simulator from
//! starts inside its support region and keeping the episodes it *finished*
//! gives it those states with actions that are known to lead to the goal,
//! without asking the expert for anything: no expert episode is added and
//! none is relabelled (issue 15 keeps a few-shot set at ≤ 10 expert
//! episodes; practice episodes are counted apart). It is filtered
//! behaviour cloning on the policy's own rollouts, judged only by the
//! task's success test.
//!
//! A practice file is a [`TrajectorySet`] of kind [`PRACTICE_KIND`]; a
//! policy trained on it records each file's content hash
//! ([`PracticeRecord`]), so `ndap train distill` and `ndap train tube` can
//! rebuild exactly the set it was trained on.

use crate::data::{Trajectory, TrajectorySet};
use crate::planner::PlanMode;
use serde::{Deserialize, Serialize};

/// `SetMeta::kind` of a practice file.
pub const PRACTICE_KIND: &str = "practice";

/// One practice file a policy was trained on.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PracticeRecord {
    /// `TrajectorySet::content_hash` of the file.
    pub data_hash: String,
    pub episodes: usize,
}

impl PracticeRecord {
    pub fn of(set: &TrajectorySet) -> Self {
        Self {
            data_hash: set.content_hash(),
            episodes: set.episodes.len(),
        }
    }
}

/// `demos` followed by every practice set's episodes (demonstrations first,
/// so `--demos N` subsets and the expert's own starts stay where they
/// were). `names` label the practice sets in errors. Refuses a practice
/// set of another kind, task or planner rate than the demonstrations.
pub fn with_practice(
    demos: &TrajectorySet,
    practice: &[(&str, &TrajectorySet)],
) -> Result<TrajectorySet, String> {
    let mut out = demos.clone();
    for (name, p) in practice {
        if p.meta.kind != PRACTICE_KIND {
            return Err(format!(
                "{name}: holds {:?}, expected {PRACTICE_KIND:?} (make one with `ndap collect practice`)",
                p.meta.kind
            ));
        }
        if p.meta.task != demos.meta.task {
            return Err(format!(
                "{name}: practice on task {:?}, the demonstrations are {:?}",
                p.meta.task, demos.meta.task
            ));
        }
        if p.meta.planner_rate_hz != demos.meta.planner_rate_hz {
            return Err(format!(
                "{name}: collected at planner_rate_hz = {}, the demonstrations at {}",
                p.meta.planner_rate_hz, demos.meta.planner_rate_hz
            ));
        }
        if p.episodes.is_empty() {
            return Err(format!("{name}: no episodes"));
        }
        out.episodes.extend(p.episodes.iter().cloned());
    }
    Ok(out)
}

/// The policy's last stretch of an NDAP episode: from the last hand-over
/// (MPPI to the policy) to the end. `modes[i]` is the planner mode
/// that made `episode.actions[i]`. `None` when the episode did not end
/// under the policy, or its stretch is shorter than `min_actions`.
///
/// Why: NDAP hands the policy states no demonstration started from (the
/// block at R's edge and moving, the pusher where MPPI left it). A
/// successful stretch from such a hand-over is practice on exactly the
/// states that decide NDAP, with the policy's own actions (no expert).
pub fn final_policy_segment(
    episode: &Trajectory,
    modes: &[PlanMode],
    min_actions: usize,
) -> Option<Trajectory> {
    if modes.len() != episode.actions.len() || modes.last() != Some(&PlanMode::Policy) {
        return None;
    }
    let start = modes
        .iter()
        .rposition(|m| *m != PlanMode::Policy)
        .map_or(0, |i| i + 1);
    if episode.actions.len() - start < min_actions {
        return None;
    }
    Some(Trajectory {
        states: episode.states[start..].to_vec(),
        actions: episode.actions[start..].to_vec(),
        success: episode.success,
        max_coverage: episode.max_coverage,
        seed: episode.seed,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::synthetic::synthetic_demos;

    #[test]
    fn the_final_policy_segment_starts_at_the_last_hand_over() {
        let e = synthetic_demos(1, 10, 3).episodes.remove(0);
        assert_eq!(e.states.len(), e.actions.len() + 1);
        let (m, p) = (PlanMode::Mppi, PlanMode::Policy);
        let modes = [m, m, p, p, m, m, p, p, p, p];
        let seg = final_policy_segment(&e, &modes, 4).unwrap();
        assert_eq!(seg.actions, e.actions[6..]);
        assert_eq!(seg.states, e.states[6..], "the final state closes it");
        assert!(final_policy_segment(&e, &modes, 5).is_none(), "too short");
        let ends_in_mppi = [p, p, p, p, p, p, p, p, p, m];
        assert!(final_policy_segment(&e, &ends_in_mppi, 1).is_none());
        let all_policy = [p; 10];
        assert_eq!(final_policy_segment(&e, &all_policy, 1).unwrap(), e);
        assert!(
            final_policy_segment(&e, &all_policy[..9], 1).is_none(),
            "misaligned"
        );
    }

    fn practice(n: usize, seed: u64) -> TrajectorySet {
        let mut p = synthetic_demos(n, 20, seed);
        p.meta.kind = PRACTICE_KIND.into();
        p
    }

    #[test]
    fn practice_episodes_follow_the_demonstrations() {
        let demos = synthetic_demos(3, 20, 1);
        let p = practice(2, 2);
        let set = with_practice(&demos, &[("p.safetensors", &p)]).unwrap();
        assert_eq!(set.episodes.len(), 5);
        assert_eq!(&set.episodes[..3], &demos.episodes[..]);
        assert_eq!(&set.episodes[3..], &p.episodes[..]);
        assert_eq!(PracticeRecord::of(&p).episodes, 2);
        assert_eq!(PracticeRecord::of(&p).data_hash, p.content_hash());
    }

    #[test]
    fn a_set_that_is_not_practice_of_the_same_task_is_refused() {
        let demos = synthetic_demos(3, 20, 1);
        let not_practice = synthetic_demos(2, 20, 2);
        let e = with_practice(&demos, &[("d.safetensors", &not_practice)]).unwrap_err();
        assert!(e.contains("d.safetensors") && e.contains("practice"), "{e}");
        let mut other_task = practice(2, 2);
        other_task.meta.task = "insert-t".into();
        let e = with_practice(&demos, &[("p.safetensors", &other_task)]).unwrap_err();
        assert!(e.contains("p.safetensors") && e.contains("task"), "{e}");
        let mut other_rate = practice(2, 2);
        other_rate.meta.planner_rate_hz += 10;
        let e = with_practice(&demos, &[("p.safetensors", &other_rate)]).unwrap_err();
        assert!(e.contains("planner_rate_hz"), "{e}");
    }
}
