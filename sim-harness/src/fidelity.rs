//! Replaying gym-pusht's recorded rollouts in [`PushTWorld`]: the
//! comparison behind `docs/sim-fidelity.md`, shared by the `fidelity`
//! example (tables and timing) and `tests/fidelity.rs` (the defaults still
//! match).
//!
//! The reference files (`sim-harness/fidelity/reference_rollouts.json`,
//! `reference_rollouts_heldout.json`) are checked in: generating them needs
//! Python and gym-pusht (`sim-harness/fidelity/reference_rollouts.py`),
//! replaying them needs only this module. For each trajectory they hold the
//! reference agent (pusher) position after every 10 ms physics substep and
//! the block pose at the same instants. A replay drives ndap's kinematic
//! pusher along the recorded path, linearly interpolated to our tick (exact:
//! the reference agent moves at constant velocity within a substep), from
//! the same initial block pose, and compares the block pose at
//! [`CHECKPOINTS_S`].
//!
//! A trajectory is *squeezed* from the moment the reference block sinks more
//! than [`SQUEEZE_MM`] into a wall: the pusher has jammed the block against
//! the wall, a kinematic-vs-static conflict with no physical solution
//! (pymunk lets the block sink through the 4 mm wall; any other engine
//! resolves it its own way).

use crate::physics::{PhysicsParams, PushTWorld};
use anyhow::{Context, Result, bail};
use ndap_rt::task::Pose2;
use ndap_rt::task::pusht::{MM, TABLE_SIZE, WALL_RADIUS, WALLS};
use serde_json::Value;
use std::path::Path;

/// Wall penetration of the reference block beyond which a trajectory counts
/// as squeezed, mm. The reference's ordinary wall contacts stay within 1 mm.
pub const SQUEEZE_MM: f64 = 3.0;

/// Instants at which a replay compares the block poses, s.
pub const CHECKPOINTS_S: [f64; 2] = [1.0, 3.0];

/// One recorded reference rollout.
pub struct Trajectory {
    pub seed: u64,
    /// `straight`, `turn` or `wall` (docs/sim-fidelity.md, "Method").
    pub kind: String,
    /// Agent position per reference substep, m.
    pub agent: Vec<[f64; 2]>,
    /// Block pose per reference substep (m, rad).
    pub block: Vec<Pose2>,
}

impl Trajectory {
    /// Time (s) at which the reference block first sinks more than
    /// [`SQUEEZE_MM`] into a wall, if it does.
    pub fn squeeze_time(&self, dt: f64) -> Option<f64> {
        // The T's convex hull in its body frame (mm): its extreme points.
        const HULL_MM: [[f64; 2]; 6] = [
            [-60.0, 0.0],
            [60.0, 0.0],
            [60.0, 30.0],
            [15.0, 120.0],
            [-15.0, 120.0],
            [-60.0, 30.0],
        ];
        // Inner faces of the reference's walls.
        let lo = WALLS[0][0][0] + WALL_RADIUS;
        let hi = WALLS[2][0][0] - WALL_RADIUS;
        debug_assert!(lo > 0.0 && hi < TABLE_SIZE);
        self.block
            .iter()
            .position(|b| {
                HULL_MM.iter().any(|h| {
                    let p = b.transform_point([h[0] * MM, h[1] * MM]);
                    let pen = (lo - p[0]).max(p[0] - hi).max(lo - p[1]).max(p[1] - hi);
                    pen > SQUEEZE_MM * MM
                })
            })
            .map(|k| k as f64 * dt)
    }

    /// Pusher target at tick `i` (1-based): the recorded agent path,
    /// linearly interpolated between reference substeps.
    pub fn pusher_at(&self, ticks_per_sample: usize, i: usize) -> [f64; 2] {
        let n_samples = self.agent.len() - 1;
        let s = (i / ticks_per_sample).min(n_samples);
        let a = self.agent[s];
        let b = self.agent[(s + 1).min(n_samples)];
        let f = (i % ticks_per_sample) as f64 / ticks_per_sample as f64;
        [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])]
    }
}

/// A reference file: its substep and its trajectories.
pub struct Reference {
    /// Reference physics substep, s.
    pub dt: f64,
    pub trajectories: Vec<Trajectory>,
}

impl Reference {
    /// Reads a file written by `sim-harness/fidelity/reference_rollouts.py`.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let shown = path.display();
        let text = std::fs::read_to_string(path).with_context(|| {
            format!("reading {shown}: generate it with sim-harness/fidelity/reference_rollouts.py")
        })?;
        let v: Value = serde_json::from_str(&text).with_context(|| format!("parsing {shown}"))?;
        let dt = v["dt"].as_f64().context("missing dt")?;
        let mut trajectories = Vec::new();
        for t in v["trajectories"]
            .as_array()
            .context("missing trajectories")?
        {
            let pts = |key: &str| -> Result<Vec<Vec<f64>>> {
                t[key]
                    .as_array()
                    .with_context(|| format!("missing {key}"))?
                    .iter()
                    .map(|p| {
                        p.as_array()
                            .context("bad point")?
                            .iter()
                            .map(|x| x.as_f64().context("bad number"))
                            .collect()
                    })
                    .collect()
            };
            let agent: Vec<[f64; 2]> = pts("agent")?
                .into_iter()
                .map(|p| [p[0] * MM, p[1] * MM])
                .collect();
            let block: Vec<Pose2> = pts("block")?
                .into_iter()
                .map(|p| Pose2::new(p[0] * MM, p[1] * MM, p[2]))
                .collect();
            if agent.len() < 2 || agent.len() != block.len() {
                bail!("{shown}: agent and block series must be equally long (≥ 2)");
            }
            trajectories.push(Trajectory {
                seed: t["seed"].as_u64().unwrap_or(0),
                kind: t["kind"].as_str().unwrap_or("?").to_string(),
                agent,
                block,
            });
        }
        if trajectories.is_empty() {
            bail!("{shown} holds no trajectories");
        }
        Ok(Self { dt, trajectories })
    }

    /// Replays trajectory `t` with `params`, advancing the world through
    /// `step` (the example times each call there), and returns the errors
    /// of ndap's block pose at each of [`CHECKPOINTS_S`]: (position mm,
    /// angle deg), `None` past the end of the recording.
    pub fn replay(
        &self,
        params: &PhysicsParams,
        t: &Trajectory,
        mut step: impl FnMut(&mut PushTWorld, [f64; 2]),
    ) -> Vec<Option<(f64, f64)>> {
        let mut world = PushTWorld::new(params);
        world.reset(t.block[0], t.agent[0]);
        let ticks_per_sample = (self.dt / params.tick_dt).round() as usize;
        CHECKPOINTS_S
            .iter()
            .map(|&cp| {
                let k = (cp / self.dt).round() as usize;
                let reference = t.block.get(k)?;
                while (world.tick() as usize) < k * ticks_per_sample {
                    let target = t.pusher_at(ticks_per_sample, world.tick() as usize + 1);
                    step(&mut world, target);
                }
                let ours = world.block_pose();
                Some((
                    ours.distance(reference) / MM,
                    ours.angle_error(reference).to_degrees(),
                ))
            })
            .collect()
    }
}

/// Median of `v` (sorted in place); NaN when empty.
pub fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}
