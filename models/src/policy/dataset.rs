//! Training windows from a trajectory set: Diffusion Policy's
//! `SequenceSampler` for low-dim Push-T.
//!
//! A window is a sequence of `horizon` consecutive steps starting at index
//! `i` of an episode with `L` actions, for `i` in
//! `−(n_obs − 1) ..= L − horizon + (n_action − 1)` (DP's `pad_before =
//! n_obs − 1`, `pad_after = n_action − 1`); indices outside `0..L` repeat the
//! episode's first or last step. The network is conditioned on the window's
//! first `n_obs` observations and denoises all `horizon` actions. The
//! "current" tick of a window is `t = i + n_obs − 1`: its observations are
//! `states[t − 1], states[t]`, its actions `actions[t − 1 .. t − 1 + horizon]`,
//! and the planner executes actions `n_obs − 1 ..` of the sequence, i.e.
//! `actions[t ..]`, from the current tick on. (Taking the actions from `t`
//! rather than `t − 1` would make the executed slice one tick late.)

use crate::data::{Trajectory, TrajectorySet};
use crate::obs::{
    ACTION_DIM, OBS_DIM, ObsFrame, STATE_DIM, TaskState, action_to_frame, observation_in,
};

use super::PolicyError;
use super::normalizer::{MinMaxNormalizer, PolicyNormalizer};

/// The horizons of a policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Horizons {
    pub n_obs_steps: usize,
    pub horizon: usize,
    pub n_action_steps: usize,
}

impl Default for Horizons {
    fn default() -> Self {
        Self {
            n_obs_steps: super::N_OBS_STEPS,
            horizon: super::HORIZON,
            n_action_steps: super::N_ACTION_STEPS,
        }
    }
}

impl Horizons {
    /// The first bad field and why, if any.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        if self.n_obs_steps == 0 {
            return Err(("n_obs_steps", "must be at least 1".into()));
        }
        if self.n_action_steps == 0 {
            return Err(("n_action_steps", "must be at least 1".into()));
        }
        if self.n_obs_steps - 1 + self.n_action_steps > self.horizon {
            return Err((
                "n_action_steps",
                format!(
                    "n_obs_steps − 1 + n_action_steps = {} exceeds horizon {}",
                    self.n_obs_steps - 1 + self.n_action_steps,
                    self.horizon
                ),
            ));
        }
        Ok(())
    }
}

/// The per-step observations of an episode (one per action) in `frame`.
pub fn episode_observations(ep: &Trajectory, frame: ObsFrame) -> Vec<[f32; OBS_DIM]> {
    ep.states[..ep.actions.len()]
        .iter()
        .map(|row: &[f32; STATE_DIM]| {
            let mut o = [0.0; OBS_DIM];
            observation_in(frame, &TaskState::from_row(row), &mut o);
            o
        })
        .collect()
}

/// Fits the normalisers over every step's observation and action (the
/// states the windows can use: each episode's final state has no action).
/// In the block and pusher frames an action's numbers depend on the window
/// it is seen from, so the action range is taken over the windows' actions.
pub fn fit_normalizer(
    set: &TrajectorySet,
    h: Horizons,
    frame: ObsFrame,
) -> Result<PolicyNormalizer, PolicyError> {
    let obs: Vec<[f32; OBS_DIM]> = set
        .episodes
        .iter()
        .flat_map(|e| episode_observations(e, frame))
        .collect();
    let obs = MinMaxNormalizer::fit(OBS_DIM, obs.iter().map(|o| &o[..]));
    let action = match frame {
        ObsFrame::Table => MinMaxNormalizer::fit(
            ACTION_DIM,
            set.episodes
                .iter()
                .flat_map(|e| e.actions.iter().map(|a| &a[..])),
        ),
        ObsFrame::Block | ObsFrame::Pusher => {
            let w = Windows::new(set, h, frame)?;
            MinMaxNormalizer::fit(ACTION_DIM, w.actions.chunks_exact(ACTION_DIM))
        }
    };
    Ok(PolicyNormalizer { obs, action })
}

/// Every window of a set, flattened row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Windows {
    pub horizons: Horizons,
    /// The frame of the observations and actions.
    pub frame: ObsFrame,
    /// `[len][n_obs_steps · OBS_DIM]`: the conditioning observations.
    pub cond: Vec<f32>,
    /// `[len][horizon · ACTION_DIM]`: the action sequence.
    pub actions: Vec<f32>,
    /// `(episode, current tick t)` of each window.
    pub origin: Vec<(usize, usize)>,
    /// The state of each window's newest observation: what its actions
    /// are seen from in the block and pusher frames.
    pub seen_from: Vec<TaskState>,
}

impl Windows {
    /// Raw (mm) windows of `set`, seen in `frame`. Errors if no episode is
    /// long enough for one window (`horizon − (n_obs_steps − 1) −
    /// (n_action_steps − 1)` actions, 8 with the defaults).
    pub fn new(set: &TrajectorySet, h: Horizons, frame: ObsFrame) -> Result<Self, PolicyError> {
        if let Err((field, what)) = h.validate() {
            return Err(PolicyError::options(field, what));
        }
        let mut w = Windows {
            horizons: h,
            frame,
            cond: Vec::new(),
            actions: Vec::new(),
            origin: Vec::new(),
            seen_from: Vec::new(),
        };
        let pad_before = h.n_obs_steps as i64 - 1;
        let pad_after = h.n_action_steps as i64 - 1;
        for (e, ep) in set.episodes.iter().enumerate() {
            let l = ep.actions.len() as i64;
            if l == 0 || ep.states.len() != ep.actions.len() + 1 {
                continue;
            }
            let obs = episode_observations(ep, frame);
            let clamp = |k: i64| k.clamp(0, l - 1) as usize;
            for start in -pad_before..=(l - h.horizon as i64 + pad_after) {
                for j in 0..h.n_obs_steps as i64 {
                    w.cond.extend_from_slice(&obs[clamp(start + j)]);
                }
                let newest = clamp(start + pad_before);
                let from = TaskState::from_row(&ep.states[newest]);
                for j in 0..h.horizon as i64 {
                    let a = action_to_frame(frame, &from, ep.actions[clamp(start + j)]);
                    w.actions.extend_from_slice(&a);
                }
                w.origin.push((e, (start + pad_before) as usize));
                w.seen_from.push(from);
            }
        }
        if w.origin.is_empty() {
            return Err(PolicyError::Data(format!(
                "{} episodes, none with the {} actions one window needs",
                set.episodes.len(),
                h.horizon + 2 - h.n_obs_steps - h.n_action_steps
            )));
        }
        Ok(w)
    }

    pub fn len(&self) -> usize {
        self.origin.len()
    }

    pub fn is_empty(&self) -> bool {
        self.origin.is_empty()
    }

    pub fn cond_dim(&self) -> usize {
        self.horizons.n_obs_steps * OBS_DIM
    }

    pub fn action_len(&self) -> usize {
        self.horizons.horizon * ACTION_DIM
    }

    /// Maps every window into the normalised box, in place.
    pub fn normalize(&mut self, n: &PolicyNormalizer) {
        n.obs.normalize(&mut self.cond);
        n.action.normalize(&mut self.actions);
    }

    pub fn cond_row(&self, i: usize) -> &[f32] {
        let d = self.cond_dim();
        &self.cond[i * d..(i + 1) * d]
    }

    pub fn action_row(&self, i: usize) -> &[f32] {
        let d = self.action_len();
        &self.actions[i * d..(i + 1) * d]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::SetMeta;

    fn set_of(lens: &[usize]) -> TrajectorySet {
        let ep = |n: usize, e: usize| Trajectory {
            // The pusher x encodes (episode, step) so windows can be read back.
            states: (0..=n)
                .map(|i| [200.0, 250.0, 0.3, (100 * e + i) as f32, 40.0])
                .collect(),
            actions: (0..n).map(|i| [(100 * e + i) as f32, -1.0]).collect(),
            success: true,
            max_coverage: 1.0,
            seed: e as u64,
        };
        TrajectorySet {
            meta: SetMeta {
                kind: "demos".into(),
                task: "push-t".into(),
                reset: "test".into(),
                seed: 0,
                planner_rate_hz: 10,
                profile: "gantry2".into(),
                collector_success_rate: 1.0,
                attempted_episodes: lens.len() as u32,
                command: "test".into(),
                dart_noise_mm: 0.0,
            },
            episodes: lens.iter().enumerate().map(|(e, &n)| ep(n, e)).collect(),
        }
    }

    #[test]
    fn windows_pad_like_the_sequence_sampler() {
        let h = Horizons::default();
        // 20 actions: starts −1 ..= 20 − 16 + 7 = 11, i.e. 13 windows; 5
        // actions: too short for one (needs 8); 8 actions: exactly one.
        let set = set_of(&[20, 5, 8]);
        let w = Windows::new(&set, h, ObsFrame::Table).unwrap();
        assert_eq!(w.len(), 13 + 1);
        let pusher_x = |row: &[f32], k: usize| row[k * OBS_DIM + 18];
        let act_x = |row: &[f32]| -> Vec<f32> { row.chunks(2).map(|a| a[0]).collect() };

        // First window (t = 0): the obs before the start repeats obs 0, and
        // so does the action before the start.
        assert_eq!(w.origin[0], (0, 0));
        let c = w.cond_row(0);
        assert_eq!((pusher_x(c, 0), pusher_x(c, 1)), (0.0, 0.0));
        let a = act_x(w.action_row(0));
        assert_eq!(&a[..3], &[0.0, 0.0, 1.0]);
        assert_eq!(a[h.n_obs_steps - 1], 0.0, "the executed slice starts at t");

        // A middle window (t = 5): obs t−1, t; actions t−1 .. t+15.
        let c = w.cond_row(5);
        assert_eq!((pusher_x(c, 0), pusher_x(c, 1)), (4.0, 5.0));
        let a = act_x(w.action_row(5));
        assert_eq!(a, (4..20).map(|v| v as f32).collect::<Vec<_>>());

        // Last window of episode 0 (t = 12): actions 11..19 real, then the
        // last action repeated; the executed slice 12..=19 is all real.
        assert_eq!(w.origin[12], (0, 12));
        let a = act_x(w.action_row(12));
        assert_eq!(&a[..9], &(11..20).map(|v| v as f32).collect::<Vec<_>>()[..]);
        assert!(a[9..].iter().all(|&v| v == 19.0));

        // Episode 2 (8 actions) gives one window, t = 0, padded both ends;
        // its executed slice is the episode's 8 real actions.
        assert_eq!(w.origin[13], (2, 0));
        let a = act_x(w.action_row(13));
        assert_eq!(a[0], 200.0);
        assert_eq!(
            &a[1..9],
            &(200..208).map(|v| v as f32).collect::<Vec<_>>()[..]
        );
        assert_eq!(a[15], 207.0);

        assert!(matches!(
            Windows::new(&set_of(&[3]), h, ObsFrame::Table),
            Err(PolicyError::Data(_))
        ));
    }

    #[test]
    fn windows_in_a_frame_hold_the_same_actions_seen_from_their_newest_state() {
        // Blocks that turn and move along the episode, so every window has
        // its own frame.
        let mut set = set_of(&[20, 9]);
        for ep in &mut set.episodes {
            for (i, s) in ep.states.iter_mut().enumerate() {
                s[0] += 3.0 * i as f32;
                s[2] = 0.2 * i as f32 - 1.0;
            }
        }
        let h = Horizons::default();
        let table = Windows::new(&set, h, ObsFrame::Table).unwrap();
        for frame in [ObsFrame::Block, ObsFrame::Pusher] {
            let seen = Windows::new(&set, h, frame).unwrap();
            assert_eq!(table.origin, seen.origin);
            for i in 0..table.len() {
                let (e, t) = seen.origin[i];
                let ep = &set.episodes[e];
                let newest = TaskState::from_row(&ep.states[t.min(ep.actions.len() - 1)]);
                assert_eq!(seen.seen_from[i], newest);
                for (a, b) in table
                    .action_row(i)
                    .chunks_exact(2)
                    .zip(seen.action_row(i).chunks_exact(2))
                {
                    let back =
                        crate::obs::action_from_frame(frame, &seen.seen_from[i], [b[0], b[1]]);
                    assert!((back[0] - a[0]).abs() < 1e-3 && (back[1] - a[1]).abs() < 1e-3);
                }
            }
            // The normaliser covers the frame's own numbers.
            let n = fit_normalizer(&set, h, frame).unwrap();
            let mut w = seen.clone();
            w.normalize(&n);
            let worst = w
                .cond
                .iter()
                .chain(&w.actions)
                .fold(0.0f32, |m, v| m.max(v.abs()));
            assert!(worst <= 1.0 + 1e-5, "{frame:?}: a normalised value {worst}");
        }
    }

    #[test]
    fn the_normaliser_is_fitted_on_observations_and_actions() {
        let set = set_of(&[20, 9]);
        let n = fit_normalizer(&set, Horizons::default(), ObsFrame::Table).unwrap();
        assert_eq!((n.action.min[0], n.action.max[0]), (0.0, 108.0));
        assert_eq!((n.obs.min[18], n.obs.max[18]), (0.0, 108.0));
        let mut w = Windows::new(&set, Horizons::default(), ObsFrame::Table).unwrap();
        w.normalize(&n);
        assert!(
            w.cond
                .iter()
                .chain(&w.actions)
                .all(|v| (-1.0..=1.0).contains(v))
        );
    }
}
