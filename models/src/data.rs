//! Trajectory sets on disk: the demonstrations of `ndap collect demos` and
//! the random interactions of `ndap collect interactions` share one format.
//!
//! A set is one safetensors file, laid out like Diffusion Policy's replay
//! buffer (flat arrays plus episode ends):
//! - `states` `[S, 5]` f32: block x, y (mm), θ (rad), pusher x, y (mm), one
//!   row per 10 Hz tick, *including* each episode's final state;
//! - `actions` `[A, 2]` f32: the pusher target (mm) chosen at each tick;
//! - `episode_ends` `[E]` i64: cumulative action counts (episode `e` owns
//!   actions `ends[e-1]..ends[e]` and states `ends[e-1]+e..ends[e]+e+1`);
//! - `episode_success` `[E]` u8, `episode_max_coverage` `[E]` f32,
//!   `episode_seed` `[E]` i64;
//! - metadata `ndap` (JSON, [`SetMeta`]).

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::obs::{ACTION_DIM, PLANNER_RATE_HZ, STATE_DIM};

#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: not a trajectory set ({what})")]
    Format { path: String, what: String },
}

/// What a set is and where it came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SetMeta {
    /// `demos` or `interactions`.
    pub kind: String,
    /// Task name, e.g. `push-t`.
    pub task: String,
    /// How initial states were drawn (`reference`, or a region spec).
    pub reset: String,
    pub seed: u64,
    pub planner_rate_hz: u32,
    /// Robot profile the data was collected on.
    pub profile: String,
    /// Success rate of the collecting agent over *all* attempted episodes
    /// (a demonstration set keeps only the successful ones).
    pub collector_success_rate: f64,
    pub attempted_episodes: u32,
    /// The command line that made it.
    pub command: String,
    /// DART noise (per-axis standard deviation, mm) on the collector's
    /// executed actions; the recorded actions are the intended ones
    /// ([`crate::dart`]). 0 for sets without noise and for older files.
    #[serde(default)]
    pub dart_noise_mm: f64,
}

impl SetMeta {
    /// The set's planner rate, when it is the one every trainer assumes
    /// ([`PLANNER_RATE_HZ`]: observation history, horizons and the
    /// dynamics' one-tick step are all counted in its ticks). A model
    /// records the rate it returns, so the daemon can refuse a config that
    /// would run it at another.
    pub fn trainable_rate(&self) -> Result<u32, String> {
        if self.planner_rate_hz == PLANNER_RATE_HZ {
            Ok(self.planner_rate_hz)
        } else {
            Err(format!(
                "the {} were collected at planner_rate_hz = {}, but the trainers build {PLANNER_RATE_HZ} Hz models; collect them with planner.rate_hz = {PLANNER_RATE_HZ}",
                self.kind, self.planner_rate_hz
            ))
        }
    }
}

/// One episode: `states.len() == actions.len() + 1`.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    pub states: Vec<[f32; STATE_DIM]>,
    pub actions: Vec<[f32; ACTION_DIM]>,
    pub success: bool,
    pub max_coverage: f32,
    pub seed: u64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct TrajectorySet {
    pub meta: SetMeta,
    pub episodes: Vec<Trajectory>,
}

const META_KEY: &str = "ndap";

impl TrajectorySet {
    pub fn total_actions(&self) -> usize {
        self.episodes.iter().map(|e| e.actions.len()).sum()
    }

    /// SHA-256 of the states and actions (hex): recorded in the weights
    /// trained on this set.
    pub fn content_hash(&self) -> String {
        let mut h = Sha256::new();
        for e in &self.episodes {
            for s in &e.states {
                for v in s {
                    h.update(v.to_le_bytes());
                }
            }
            for a in &e.actions {
                for v in a {
                    h.update(v.to_le_bytes());
                }
            }
        }
        h.finalize().iter().map(|b| format!("{b:02x}")).collect()
    }

    pub fn save(&self, path: &Path) -> Result<(), DataError> {
        let f32s =
            |rows: Vec<f32>| -> Vec<u8> { rows.iter().flat_map(|v| v.to_le_bytes()).collect() };
        let states: Vec<f32> = self
            .episodes
            .iter()
            .flat_map(|e| e.states.iter().flatten().copied())
            .collect();
        let actions: Vec<f32> = self
            .episodes
            .iter()
            .flat_map(|e| e.actions.iter().flatten().copied())
            .collect();
        let mut ends = Vec::with_capacity(self.episodes.len());
        let mut total = 0i64;
        for e in &self.episodes {
            total += e.actions.len() as i64;
            ends.push(total);
        }
        let n_states = states.len() / STATE_DIM;
        let n_actions = actions.len() / ACTION_DIM;
        let e = self.episodes.len();
        let buffers: Vec<(&str, Dtype, Vec<usize>, Vec<u8>)> = vec![
            (
                "states",
                Dtype::F32,
                vec![n_states, STATE_DIM],
                f32s(states),
            ),
            (
                "actions",
                Dtype::F32,
                vec![n_actions, ACTION_DIM],
                f32s(actions),
            ),
            (
                "episode_ends",
                Dtype::I64,
                vec![e],
                ends.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ),
            (
                "episode_success",
                Dtype::U8,
                vec![e],
                self.episodes.iter().map(|x| u8::from(x.success)).collect(),
            ),
            (
                "episode_max_coverage",
                Dtype::F32,
                vec![e],
                f32s(self.episodes.iter().map(|x| x.max_coverage).collect()),
            ),
            (
                "episode_seed",
                Dtype::I64,
                vec![e],
                self.episodes
                    .iter()
                    .flat_map(|x| (x.seed as i64).to_le_bytes())
                    .collect(),
            ),
        ];
        let views: Vec<(&str, TensorView<'_>)> = buffers
            .iter()
            .map(|(name, dtype, shape, bytes)| {
                (
                    *name,
                    TensorView::new(*dtype, shape.clone(), bytes).expect("shape matches bytes"),
                )
            })
            .collect();
        let meta = HashMap::from([(
            META_KEY.to_string(),
            serde_json::to_string(&self.meta).expect("metadata serialises"),
        )]);
        let io = |source| DataError::Io {
            path: path.display().to_string(),
            source,
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        safetensors::serialize_to_file(views, Some(meta), path).map_err(|e| DataError::Format {
            path: path.display().to_string(),
            what: e.to_string(),
        })
    }

    pub fn load(path: &Path) -> Result<Self, DataError> {
        let p = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| DataError::Io {
            path: p.clone(),
            source,
        })?;
        let bad = |what: String| DataError::Format {
            path: p.clone(),
            what,
        };
        let meta: SetMeta = crate::file_meta::metadata(&bytes, META_KEY).map_err(bad)?;
        if let Err(e) = crate::dart::validate_noise_mm(meta.dart_noise_mm) {
            return Err(bad(format!("metadata field `dart_noise_mm`: {e}")));
        }
        let st = SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
        let get = |name: &str, dtype: Dtype, cols: Option<usize>| -> Result<Vec<u8>, DataError> {
            let t = st
                .tensor(name)
                .map_err(|_| bad(format!("missing tensor `{name}`")))?;
            let shape = t.shape();
            let ok = t.dtype() == dtype
                && match cols {
                    Some(c) => shape.len() == 2 && shape[1] == c,
                    None => shape.len() == 1,
                };
            if !ok {
                return Err(bad(format!(
                    "tensor `{name}` has {:?} {:?}, expected {dtype:?} with {cols:?} columns",
                    t.dtype(),
                    shape
                )));
            }
            Ok(t.data().to_vec())
        };
        let f32s = |b: Vec<u8>| -> Vec<f32> {
            b.chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                .collect()
        };
        let i64s = |b: Vec<u8>| -> Vec<i64> {
            b.chunks_exact(8)
                .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
                .collect()
        };
        let states = f32s(get("states", Dtype::F32, Some(STATE_DIM))?);
        let actions = f32s(get("actions", Dtype::F32, Some(ACTION_DIM))?);
        let ends = i64s(get("episode_ends", Dtype::I64, None)?);
        let success = get("episode_success", Dtype::U8, None)?;
        let cover = f32s(get("episode_max_coverage", Dtype::F32, None)?);
        let seeds = i64s(get("episode_seed", Dtype::I64, None)?);
        let e = ends.len();
        if success.len() != e || cover.len() != e || seeds.len() != e {
            return Err(bad("per-episode arrays differ in length".into()));
        }
        if let Some(k) = states.iter().position(|v| !v.is_finite()) {
            return Err(bad(format!(
                "tensor `states` row {} column {} is {}: every value must be finite",
                k / STATE_DIM,
                k % STATE_DIM,
                states[k]
            )));
        }
        if let Some(k) = actions.iter().position(|v| !v.is_finite()) {
            return Err(bad(format!(
                "tensor `actions` row {} column {} is {}: every value must be finite",
                k / ACTION_DIM,
                k % ACTION_DIM,
                actions[k]
            )));
        }
        let n_actions = actions.len() / ACTION_DIM;
        let n_states = states.len() / STATE_DIM;
        if ends.last().copied().unwrap_or(0) as usize != n_actions || n_states != n_actions + e {
            return Err(bad(format!(
                "{e} episodes, {n_actions} actions and {n_states} states do not fit together"
            )));
        }
        let mut episodes = Vec::with_capacity(e);
        let mut start = 0usize;
        for (i, &end) in ends.iter().enumerate() {
            let end = end as usize;
            if end < start {
                return Err(bad(format!("episode_ends[{i}] decreases")));
            }
            if end == start {
                return Err(bad(format!(
                    "episode {i} (episode_ends[{i}] = {end}) has no actions: every episode needs at least one"
                )));
            }
            let s0 = start + i;
            let row =
                |v: &[f32], k: usize, d: usize| -> Vec<f32> { v[k * d..(k + 1) * d].to_vec() };
            episodes.push(Trajectory {
                states: (s0..=end + i)
                    .map(|k| row(&states, k, STATE_DIM).try_into().unwrap())
                    .collect(),
                actions: (start..end)
                    .map(|k| row(&actions, k, ACTION_DIM).try_into().unwrap())
                    .collect(),
                success: success[i] != 0,
                max_coverage: cover[i],
                seed: seeds[i] as u64,
            });
            start = end;
        }
        Ok(Self { meta, episodes })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn set() -> TrajectorySet {
        let ep = |n: usize, seed: u64| Trajectory {
            states: (0..=n)
                .map(|i| [i as f32, 1.0, 0.5, 2.0, 3.0 + seed as f32])
                .collect(),
            actions: (0..n).map(|i| [i as f32 * 2.0, 7.0]).collect(),
            success: seed.is_multiple_of(2),
            max_coverage: 0.5,
            seed,
        };
        TrajectorySet {
            meta: SetMeta {
                kind: "demos".into(),
                task: "push-t".into(),
                reset: "reference".into(),
                seed: 3,
                planner_rate_hz: 10,
                profile: "panda7".into(),
                collector_success_rate: 1.0,
                attempted_episodes: 2,
                command: "test".into(),
                dart_noise_mm: 0.0,
            },
            episodes: vec![ep(4, 0), ep(2, 1), ep(5, 2)],
        }
    }

    #[test]
    fn a_set_round_trips_through_its_file() {
        let dir = std::env::temp_dir().join(format!("ndap-data-{}", std::process::id()));
        let path = dir.join("set.safetensors");
        let s = set();
        s.save(&path).unwrap();
        let back = TrajectorySet::load(&path).unwrap();
        assert_eq!(back, s);
        assert_eq!(back.content_hash(), s.content_hash());
        std::fs::write(&path, b"garbage").unwrap();
        let err = TrajectorySet::load(&path).unwrap_err().to_string();
        assert!(err.contains("set.safetensors"), "{err}");
        std::fs::remove_dir_all(dir).ok();
    }

    #[test]
    fn nan_empty_episodes_and_bad_noise_are_refused_naming_file_and_field() {
        let dir = std::env::temp_dir().join(format!("ndap-data-bad-{}", std::process::id()));
        let path = dir.join("bad.safetensors");
        let load_err = |s: &TrajectorySet| {
            s.save(&path).unwrap();
            TrajectorySet::load(&path).unwrap_err().to_string()
        };
        let mut nan = set();
        nan.episodes[1].states[1][2] = f32::NAN;
        let e = load_err(&nan);
        assert!(
            e.contains("bad.safetensors") && e.contains("`states` row 6 column 2"),
            "{e}"
        );
        let mut inf = set();
        inf.episodes[0].actions[3][0] = f32::INFINITY;
        let e = load_err(&inf);
        assert!(e.contains("`actions` row 3 column 0"), "{e}");
        let mut empty = set();
        empty.episodes[1].actions.clear();
        empty.episodes[1].states.truncate(1);
        let e = load_err(&empty);
        assert!(e.contains("episode 1") && e.contains("no actions"), "{e}");
        let mut noisy = set();
        noisy.meta.dart_noise_mm = 99.0;
        let e = load_err(&noisy);
        assert!(e.contains("dart_noise_mm") && e.contains("0..=30"), "{e}");
        noisy.meta.dart_noise_mm = 6.0;
        noisy.save(&path).unwrap();
        assert_eq!(TrajectorySet::load(&path).unwrap().meta.dart_noise_mm, 6.0);
        std::fs::remove_dir_all(dir).ok();
    }
}
