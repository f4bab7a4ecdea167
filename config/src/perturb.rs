//! `--perturb SPEC`: per-episode physics drawn from ranges, for robustness
//! evaluation (`ndap eval`) and domain randomisation (`ndap collect`).
//!
//! A spec is a comma-separated list of `key=value` (fixed) or `key=lo:hi`
//! (uniform in [lo, hi]), e.g. `friction=0.1,com_mm=0:5,inertia=0.9:1.1`.
//! Each key sets one or two `[sim]` fields ([`KNOBS`]) and is refused
//! outside the range config validation allows for them.
//!
//! Every episode draws its values from its own seed, each knob on its own
//! ChaCha stream: the same seed gives the same world, and adding a knob to a
//! spec does not change the values another knob draws.

use crate::physics::{
    COM_OFFSET_MM_RANGE, DAMPING_PER_S_RANGE, FRICTION_RANGE, INERTIA_SCALE_RANGE,
    PUSHER_RADIUS_MM_RANGE,
};
use crate::{Config, FieldProblem, SimConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt;
use std::ops::RangeInclusive;

/// One key of a spec: what it sets and where it may go.
pub struct Knob {
    pub key: &'static str,
    /// The config field(s) it sets, for messages and docs.
    pub sets: &'static str,
    pub range: RangeInclusive<f64>,
    apply: fn(&mut SimConfig, f64),
}

/// Every key a spec may use. The index of a knob here is its random
/// stream, so entries are only ever appended.
pub const KNOBS: [Knob; 9] = [
    Knob {
        key: "friction",
        sets: "sim.physics.pusher_friction and sim.physics.wall_friction",
        range: FRICTION_RANGE,
        apply: |s, v| {
            s.physics.pusher_friction = v;
            s.physics.wall_friction = v;
        },
    },
    Knob {
        key: "pusher_friction",
        sets: "sim.physics.pusher_friction",
        range: FRICTION_RANGE,
        apply: |s, v| s.physics.pusher_friction = v,
    },
    Knob {
        key: "wall_friction",
        sets: "sim.physics.wall_friction",
        range: FRICTION_RANGE,
        apply: |s, v| s.physics.wall_friction = v,
    },
    Knob {
        key: "com_mm",
        sets: "sim.physics.com_offset_y_mm (along the stem)",
        range: COM_OFFSET_MM_RANGE,
        apply: |s, v| s.physics.com_offset_y_mm = v,
    },
    Knob {
        key: "com_x_mm",
        sets: "sim.physics.com_offset_x_mm (across the T)",
        range: COM_OFFSET_MM_RANGE,
        apply: |s, v| s.physics.com_offset_x_mm = v,
    },
    Knob {
        key: "inertia",
        sets: "sim.physics.inertia_scale",
        range: INERTIA_SCALE_RANGE,
        apply: |s, v| s.physics.inertia_scale = v,
    },
    Knob {
        key: "radius_mm",
        sets: "sim.physics.pusher_radius_mm",
        range: PUSHER_RADIUS_MM_RANGE,
        apply: |s, v| s.physics.pusher_radius_mm = v,
    },
    Knob {
        key: "damping",
        sets: "sim.physics.damping_per_s (and wipe_velocity = false)",
        range: DAMPING_PER_S_RANGE,
        apply: |s, v| {
            s.physics.wipe_velocity = false;
            s.physics.damping_per_s = v;
        },
    },
    Knob {
        key: "servo_hz",
        sets: "sim.servo_bandwidth_hz",
        range: 1.0..=1000.0,
        apply: |s, v| s.servo_bandwidth_hz = v,
    },
];

/// Bins per ranged knob in the success-by-bucket report.
pub const BUCKETS: usize = 3;

/// A refused spec, naming the key and what would be valid.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PerturbError {
    #[error(
        "--perturb: empty spec; expected key=value or key=lo:hi, keys: {}",
        valid_keys()
    )]
    Empty,
    #[error(
        "--perturb: `{item}` is not key=value or key=lo:hi; keys: {}",
        valid_keys()
    )]
    Malformed { item: String },
    #[error("--perturb: unknown key `{key}`; valid keys: {}", valid_keys())]
    UnknownKey { key: String },
    #[error("--perturb: `{key}` given twice")]
    Duplicate { key: String },
    #[error("--perturb: {key} = {value:?} is not a number")]
    NotANumber { key: String, value: String },
    #[error("--perturb: {key} = {value}: must be in {lo}..={hi} (it sets {sets})")]
    OutOfRange {
        key: String,
        value: f64,
        lo: f64,
        hi: f64,
        sets: &'static str,
    },
    #[error("--perturb: {key} = {lo}:{hi}: the range's low end is above its high end")]
    Reversed { key: String, lo: f64, hi: f64 },
    #[error("--perturb: with this config, {0}")]
    InvalidForConfig(FieldProblem),
}

fn valid_keys() -> String {
    KNOBS
        .iter()
        .map(|k| format!("{} ({}..={})", k.key, k.range.start(), k.range.end()))
        .collect::<Vec<_>>()
        .join(", ")
}

/// One key of a parsed spec.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Entry {
    knob: usize,
    lo: f64,
    hi: f64,
}

/// A parsed `--perturb` spec.
#[derive(Debug, Clone, PartialEq)]
pub struct PerturbSpec {
    entries: Vec<Entry>,
}

/// The values one episode drew, by key (what the eval JSON records).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Perturbation {
    pub values: BTreeMap<String, f64>,
}

impl PerturbSpec {
    /// Parses `key=value` / `key=lo:hi` items separated by commas.
    pub fn parse(text: &str) -> Result<Self, PerturbError> {
        let mut entries: Vec<Entry> = Vec::new();
        for item in text.split(',').map(str::trim).filter(|i| !i.is_empty()) {
            let (key, value) = item
                .split_once('=')
                .ok_or_else(|| PerturbError::Malformed {
                    item: item.to_string(),
                })?;
            let key = key.trim();
            let knob = KNOBS
                .iter()
                .position(|k| k.key == key)
                .ok_or_else(|| PerturbError::UnknownKey { key: key.into() })?;
            if entries.iter().any(|e| e.knob == knob) {
                return Err(PerturbError::Duplicate { key: key.into() });
            }
            let number = |v: &str| {
                v.trim()
                    .parse::<f64>()
                    .map_err(|_| PerturbError::NotANumber {
                        key: key.into(),
                        value: v.trim().into(),
                    })
            };
            let (lo, hi) = match value.split_once(':') {
                Some((a, b)) => (number(a)?, number(b)?),
                None => {
                    let v = number(value)?;
                    (v, v)
                }
            };
            let range = &KNOBS[knob].range;
            for v in [lo, hi] {
                // `contains` is false for NaN, so NaN is refused too.
                if !range.contains(&v) {
                    return Err(PerturbError::OutOfRange {
                        key: key.into(),
                        value: v,
                        lo: *range.start(),
                        hi: *range.end(),
                        sets: KNOBS[knob].sets,
                    });
                }
            }
            if lo > hi {
                return Err(PerturbError::Reversed {
                    key: key.into(),
                    lo,
                    hi,
                });
            }
            entries.push(Entry { knob, lo, hi });
        }
        if entries.is_empty() {
            return Err(PerturbError::Empty);
        }
        Ok(Self { entries })
    }

    /// Checks that every value the spec can draw gives a valid `config`
    /// (rules that involve other fields, e.g. `servo_hz` ≤ `sim.rate_hz`/10).
    /// Every knob's valid set is an interval, so both ends suffice.
    pub fn check(&self, config: &Config) -> Result<(), PerturbError> {
        for end in [0, 1] {
            let mut c = config.clone();
            for e in &self.entries {
                (KNOBS[e.knob].apply)(&mut c.sim, if end == 0 { e.lo } else { e.hi });
            }
            if let Err(problems) = c.validate() {
                return Err(PerturbError::InvalidForConfig(problems[0].clone()));
            }
        }
        Ok(())
    }

    /// The values of the episode with `seed`: a pure function of the seed
    /// and the spec.
    pub fn draw(&self, seed: u64) -> Perturbation {
        let values = self
            .entries
            .iter()
            .map(|e| {
                let v = if e.lo == e.hi {
                    e.lo
                } else {
                    let mut rng = ChaCha8Rng::seed_from_u64(seed);
                    // Stream 0 is the initial state's (`ndap_sim::episode`).
                    rng.set_stream(1 + e.knob as u64);
                    rng.random_range(e.lo..=e.hi)
                };
                (KNOBS[e.knob].key.to_string(), v)
            })
            .collect();
        Perturbation { values }
    }

    /// The keys drawn from a range (not fixed), in spec order.
    pub fn ranged_keys(&self) -> impl Iterator<Item = &'static str> + '_ {
        self.entries
            .iter()
            .filter(|e| e.lo < e.hi)
            .map(|e| KNOBS[e.knob].key)
    }

    /// The bucket of `value` for `key`: its range cut into [`BUCKETS`]
    /// equal parts, as (index, "lo..hi" label); `None` for a key not in the
    /// spec or a fixed one.
    pub fn bucket(&self, key: &str, value: f64) -> Option<(usize, String)> {
        let e = self
            .entries
            .iter()
            .find(|e| KNOBS[e.knob].key == key && e.lo < e.hi)?;
        let width = (e.hi - e.lo) / BUCKETS as f64;
        let i = (((value - e.lo) / width).floor().max(0.0) as usize).min(BUCKETS - 1);
        let a = e.lo + width * i as f64;
        Some((i, format!("{}..{}", short(a), short(a + width))))
    }
}

/// Success in one bucket of one knob (the `--perturb` report's rows).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BucketRow {
    pub key: String,
    /// The bucket's range, "lo..hi".
    pub bucket: String,
    pub episodes: usize,
    pub success_rate: f64,
    pub mean_max_coverage: f64,
}

/// One finished episode, as the bucket report needs it.
pub struct EpisodeOutcome<'a> {
    pub physics: &'a Perturbation,
    pub success: bool,
    pub max_coverage: f64,
}

impl PerturbSpec {
    /// Success and mean max coverage per bucket of every ranged knob, knobs
    /// in spec order, buckets low to high; empty buckets are left out.
    pub fn bucket_table(&self, episodes: &[EpisodeOutcome]) -> Vec<BucketRow> {
        let mut rows = Vec::new();
        for key in self.ranged_keys() {
            let mut bins: Vec<(String, usize, usize, f64)> = Vec::new();
            for e in episodes {
                let Some(&v) = e.physics.values.get(key) else {
                    continue;
                };
                let Some((i, label)) = self.bucket(key, v) else {
                    continue;
                };
                if bins.len() <= i {
                    bins.resize(BUCKETS, (String::new(), 0, 0, 0.0));
                }
                let b = &mut bins[i];
                b.0 = label;
                b.1 += 1;
                b.2 += usize::from(e.success);
                b.3 += e.max_coverage;
            }
            rows.extend(
                bins.into_iter()
                    .filter(|b| b.1 > 0)
                    .map(|(label, n, ok, cov)| BucketRow {
                        key: key.to_string(),
                        bucket: label,
                        episodes: n,
                        success_rate: ok as f64 / n as f64,
                        mean_max_coverage: cov / n as f64,
                    }),
            );
        }
        rows
    }
}

/// A bucket edge with at most three decimals and no trailing zeros.
fn short(v: f64) -> String {
    let s = format!("{v:.3}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

impl fmt::Display for PerturbSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let items: Vec<String> = self
            .entries
            .iter()
            .map(|e| {
                let key = KNOBS[e.knob].key;
                if e.lo == e.hi {
                    format!("{key}={}", e.lo)
                } else {
                    format!("{key}={}:{}", e.lo, e.hi)
                }
            })
            .collect();
        f.write_str(&items.join(","))
    }
}

impl Perturbation {
    /// Writes the drawn values into `sim` (its `servo_bandwidth_hz` and
    /// `[sim.physics]`). Keys not in [`KNOBS`] cannot occur: a perturbation
    /// only comes from [`PerturbSpec::draw`] or its own JSON.
    pub fn apply(&self, sim: &mut SimConfig) {
        for (key, &v) in &self.values {
            if let Some(k) = KNOBS.iter().find(|k| k.key == key) {
                (k.apply)(sim, v);
            }
        }
    }
}
