//! Data augmentation of demonstration sets by the task's symmetries, and
//! the one transform that takes data away: trimming pauses.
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
    /// Every pause (block and pusher at rest, [`pause_runs`]) longer than
    /// [`PAUSE_KEEP_STEPS`] planner steps cut to that length.
    TrimPauses,
}

impl Augmentation {
    pub fn name(self) -> &'static str {
        match self {
            Augmentation::Mirror => "mirror",
            Augmentation::TrimPauses => "trim-pauses",
        }
    }

    /// By its command-line name.
    pub fn parse(name: &str) -> Result<Self, String> {
        match name {
            "mirror" => Ok(Augmentation::Mirror),
            "trim-pauses" => Ok(Augmentation::TrimPauses),
            other => Err(format!(
                "unknown augmentation {other:?}; valid: mirror, trim-pauses"
            )),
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
            Augmentation::TrimPauses => {
                for ep in &mut out.episodes {
                    *ep = trim_pauses(ep, PAUSE_KEEP_STEPS);
                }
            }
        }
    }
    Ok(out)
}

/// A pause: the block within this distance (mm) of where the pause began...
pub const PAUSE_BLOCK_MM: f32 = 1.0;
/// ...and within this angle (rad, 1°)...
pub const PAUSE_BLOCK_RAD: f32 = 0.017_453_292;
/// ...and the pusher within this distance (mm) of where it was. A pusher
/// that dithers in place without touching the block is pausing; one that
/// travels around the block to push from another side is not.
pub const PAUSE_PUSHER_MM: f32 = 20.0;
/// How much of a pause [`Augmentation::TrimPauses`] keeps: 3 planner steps
/// (0.3 s at 10 Hz), a moment to settle.
pub const PAUSE_KEEP_STEPS: usize = 3;

/// Whether `s` is still at rest relative to `anchor`, the state a pause
/// began in (the test of [`pause_runs`]).
pub fn at_rest(anchor: &[f32; STATE_DIM], s: &[f32; STATE_DIM]) -> bool {
    (s[0] - anchor[0]).hypot(s[1] - anchor[1]) <= PAUSE_BLOCK_MM
        && (s[2] - anchor[2]).abs() <= PAUSE_BLOCK_RAD
        && (s[3] - anchor[3]).hypot(s[4] - anchor[4]) <= PAUSE_PUSHER_MM
}

/// For each state of `states`, how many steps it is into the pause it
/// belongs to (0: it starts one, or moves): a state is in a pause while it
/// is [`at_rest`] relative to the pause's first state.
pub fn pause_runs(states: &[[f32; STATE_DIM]]) -> Vec<usize> {
    let mut out = Vec::with_capacity(states.len());
    let mut anchor = match states.first() {
        Some(s) => *s,
        None => return out,
    };
    let mut run = 0;
    for s in states {
        if at_rest(&anchor, s) {
            out.push(run);
            run += 1;
        } else {
            anchor = *s;
            out.push(0);
            run = 1;
        }
    }
    out
}

/// The episode with every pause cut to its first `keep` steps: the steps
/// (state and the action taken in it) deeper into a pause are dropped, the
/// final state is always kept.
///
/// Why: a policy that learns a pause at some state learns a fixed point.
/// NDAP's push-t policy ended most of its near misses hovering 40–60 mm
/// from an almost placed block for 10–20 s, until the episode ran out
/// (docs/results.md, "Pauses"); its practice episodes, successes that
/// paused on the way, and two of its demonstrations hold such pauses.
pub fn trim_pauses(ep: &Trajectory, keep: usize) -> Trajectory {
    let runs = pause_runs(&ep.states);
    let n = ep.actions.len();
    let mut states = Vec::with_capacity(ep.states.len());
    let mut actions = Vec::with_capacity(n);
    for ((run, s), a) in runs.iter().zip(&ep.states).zip(&ep.actions) {
        if *run <= keep {
            states.push(*s);
            actions.push(*a);
        }
    }
    states.push(ep.states[n]);
    Trajectory {
        states,
        actions,
        ..ep.clone()
    }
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

    /// A state row: block at (x, y) mm, θ rad, pusher at (px, py) mm.
    fn row(x: f32, y: f32, th: f32, px: f32, py: f32) -> [f32; STATE_DIM] {
        [x, y, th, px, py]
    }

    #[test]
    fn a_long_pause_is_cut_and_moving_steps_are_kept() {
        // 4 moving steps, a 10-step pause (the pusher dithering 5 mm), 3
        // moving steps; 17 actions, 18 states.
        // Block and pusher both sliding 5 mm a step from (x, px).
        let sliding = |x: f32, px: f32| {
            (0..4).map(move |i| row(x + 5.0 * i as f32, 200.0, 0.1, px + 5.0 * i as f32, 200.0))
        };
        let mut states: Vec<_> = sliding(100.0, 60.0).collect();
        for i in 0..10 {
            let d = if i % 2 == 0 { 5.0 } else { 0.0 };
            states.push(row(120.0, 200.0, 0.1, 80.0 + d, 200.0));
        }
        states.extend(sliding(125.0, 85.0));
        let actions: Vec<[f32; ACTION_DIM]> = (0..17).map(|i| [i as f32, 0.0]).collect();
        let ep = Trajectory {
            states: states.clone(),
            actions,
            success: true,
            max_coverage: 0.97,
            seed: 3,
        };
        let runs = pause_runs(&ep.states);
        assert_eq!(&runs[4..14], &[0, 1, 2, 3, 4, 5, 6, 7, 8, 9]);
        let t = trim_pauses(&ep, 3);
        // Steps 8..=13 (pause steps 4..=9) go: 6 of 17.
        assert_eq!(t.actions.len(), 11);
        assert_eq!(t.states.len(), 12);
        let kept: Vec<f32> = t.actions.iter().map(|a| a[0]).collect();
        assert_eq!(kept, [0., 1., 2., 3., 4., 5., 6., 7., 14., 15., 16.]);
        assert_eq!(*t.states.last().unwrap(), *states.last().unwrap());
        assert!(t.success && t.seed == 3);
        // A pusher that travels around a resting block is not a pause.
        let travel: Vec<_> = (0..10)
            .map(|i| row(120.0, 200.0, 0.1, 80.0 + 25.0 * i as f32, 200.0))
            .collect();
        assert!(pause_runs(&travel).iter().all(|r| *r == 0));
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
