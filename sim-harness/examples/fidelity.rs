//! Fidelity of ndap's Push-T physics against the reference (gym-pusht).
//!
//! ```text
//! cargo run --release -p ndap-sim --example fidelity -- sim-harness/fidelity/reference_rollouts.json
//!     [--set NAME=VALUE]...   override a PhysicsParams field (e.g. ticks_per_step=10)
//!     [--quiet]               summary only, no per-trajectory tables
//!     [--trace SEED]          print ours vs the reference every 100 ms for one trajectory
//! ```
//!
//! The JSON comes from `sim-harness/fidelity/reference_rollouts.py`: for
//! each trajectory, the reference agent (pusher) position after every 10 ms
//! physics substep and the block pose at the same instants. This replays the
//! recorded pusher path as ndap's kinematic pusher, linearly interpolated to
//! our tick (exact: the reference agent moves at constant velocity within a
//! substep), from the same initial block pose, and compares the block pose
//! at 1 s and 3 s, with `reference_quirks` on and off. It also times every
//! `PushTWorld::step` call.
//!
//! A trajectory is marked *squeezed* from the moment the reference block
//! sinks more than [`SQUEEZE_MM`] into a wall: the pusher has jammed the
//! block against the wall, a kinematic-vs-static conflict with no physical
//! solution (pymunk lets the block sink through the 4 mm wall; any other
//! engine resolves it its own way). The summary reports all trajectories and,
//! separately, those not squeezed by the checkpoint.

use anyhow::{Context, Result, bail};
use ndap_rt::alloc_count::{CountingAllocator, thread_allocations};
use ndap_rt::task::Pose2;
use ndap_rt::task::pusht::{MM, TABLE_SIZE, WALL_RADIUS, WALLS};
use ndap_sim::physics::{PhysicsParams, PushTWorld};
use serde_json::Value;
use std::time::Instant;

// Counts heap allocations so the report can say what a step allocates.
#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

/// Wall penetration of the reference block beyond which a trajectory counts
/// as squeezed, mm. The reference's ordinary wall contacts stay within 1 mm.
const SQUEEZE_MM: f64 = 3.0;

const CHECKPOINTS_S: [f64; 2] = [1.0, 3.0];

struct Trajectory {
    seed: u64,
    kind: String,
    /// Agent position per reference substep, m.
    agent: Vec<[f64; 2]>,
    /// Block pose per reference substep (m, rad).
    block: Vec<Pose2>,
}

impl Trajectory {
    /// Time (s) at which the reference block first sinks more than
    /// [`SQUEEZE_MM`] into a wall, if it does.
    fn squeeze_time(&self, dt: f64) -> Option<f64> {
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
}

struct Reference {
    dt: f64,
    trajectories: Vec<Trajectory>,
}

fn load(path: &str) -> Result<Reference> {
    let text = std::fs::read_to_string(path).with_context(|| {
        format!("reading {path}: generate it with sim-harness/fidelity/reference_rollouts.py")
    })?;
    let v: Value = serde_json::from_str(&text).with_context(|| format!("parsing {path}"))?;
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
            bail!("{path}: agent and block series must be equally long (≥ 2)");
        }
        trajectories.push(Trajectory {
            seed: t["seed"].as_u64().unwrap_or(0),
            kind: t["kind"].as_str().unwrap_or("?").to_string(),
            agent,
            block,
        });
    }
    if trajectories.is_empty() {
        bail!("{path} holds no trajectories");
    }
    Ok(Reference { dt, trajectories })
}

/// Pusher target at tick `i` (1-based): the recorded agent path, linearly
/// interpolated between reference substeps.
fn pusher_at(t: &Trajectory, ticks_per_sample: usize, i: usize) -> [f64; 2] {
    let n_samples = t.agent.len() - 1;
    let s = (i / ticks_per_sample).min(n_samples);
    let a = t.agent[s];
    let b = t.agent[(s + 1).min(n_samples)];
    let f = (i % ticks_per_sample) as f64 / ticks_per_sample as f64;
    [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])]
}

/// Errors of one replay at each checkpoint: (position mm, angle deg).
fn replay(
    params: &PhysicsParams,
    r: &Reference,
    t: &Trajectory,
    times: &mut Vec<u32>,
    allocs: &mut u64,
) -> Vec<Option<(f64, f64)>> {
    let mut world = PushTWorld::new(params);
    world.reset(t.block[0], t.agent[0]);
    let ticks_per_sample = (r.dt / params.tick_dt).round() as usize;
    CHECKPOINTS_S
        .iter()
        .map(|&cp| {
            let k = (cp / r.dt).round() as usize;
            let reference = t.block.get(k)?;
            while (world.tick() as usize) < k * ticks_per_sample {
                let target = pusher_at(t, ticks_per_sample, world.tick() as usize + 1);
                let a0 = thread_allocations();
                let t0 = Instant::now();
                world.step(target);
                let dt = t0.elapsed();
                *allocs += thread_allocations() - a0;
                times.push(dt.as_nanos() as u32);
            }
            let ours = world.block_pose();
            Some((
                ours.distance(reference) / MM,
                ours.angle_error(reference).to_degrees(),
            ))
        })
        .collect()
}

fn print_trace(params: &PhysicsParams, r: &Reference, t: &Trajectory) {
    let mut world = PushTWorld::new(params);
    world.reset(t.block[0], t.agent[0]);
    let tps = (r.dt / params.tick_dt).round() as usize;
    println!(
        "seed {} ({}), every 100 ms, mm and degrees\n",
        t.seed, t.kind
    );
    println!("| t (s) | pusher | reference block | ndap block | pos err | angle err | contact |");
    println!("|---:|---|---|---|---:|---:|---|");
    for k in 0..t.agent.len() {
        if k > 0 {
            for i in (k - 1) * tps + 1..=k * tps {
                world.step(pusher_at(t, tps, i));
            }
        }
        if k % 10 == 0 {
            let (o, b, a) = (world.block_pose(), t.block[k], t.agent[k]);
            println!(
                "| {:.1} | ({:.1}, {:.1}) | ({:.1}, {:.1}, {:.1}°) | ({:.1}, {:.1}, {:.1}°) | {:.2} | {:.2} | {} |",
                k as f64 * r.dt,
                a[0] / MM,
                a[1] / MM,
                b.x / MM,
                b.y / MM,
                b.theta.to_degrees(),
                o.x / MM,
                o.y / MM,
                o.theta.to_degrees(),
                o.distance(&b) / MM,
                o.angle_error(&b).to_degrees(),
                world.in_contact()
            );
        }
    }
}

fn median(v: &mut [f64]) -> f64 {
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

fn percentile_ns(sorted: &[u32], p: f64) -> f64 {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    f64::from(sorted[i])
}

/// One summary row: per checkpoint, median/max of position and angle error.
fn summary_row(name: &str, cols: &[Vec<(f64, f64)>]) {
    let mut cells = Vec::new();
    for c in cols {
        let mut pos: Vec<f64> = c.iter().map(|e| e.0).collect();
        let mut ang: Vec<f64> = c.iter().map(|e| e.1).collect();
        let maxp = pos.iter().copied().fold(0.0, f64::max);
        let maxa = ang.iter().copied().fold(0.0, f64::max);
        cells.push(format!(
            "{} | {:.2} | {:.2} | {:.2} | {:.2}",
            c.len(),
            median(&mut pos),
            maxp,
            median(&mut ang),
            maxa
        ));
    }
    println!("| {name} | {} |", cells.join(" | "));
}

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let mut path = None;
    let mut params = PhysicsParams::default();
    let mut quiet = false;
    let mut trace: Option<u64> = None;
    while let Some(a) = args.next() {
        match a.as_str() {
            "--set" => {
                let kv = args.next().context("--set needs NAME=VALUE")?;
                let (k, v) = kv.split_once('=').context("--set needs NAME=VALUE")?;
                params.set(k, v).map_err(anyhow::Error::msg)?;
            }
            "--quiet" => quiet = true,
            "--trace" => {
                trace = Some(
                    args.next()
                        .context("--trace needs SEED")?
                        .parse()
                        .context("--trace needs an integer SEED")?,
                )
            }
            "-h" | "--help" => {
                println!(
                    "usage: fidelity PATH.json [--set NAME=VALUE]... [--quiet] [--trace SEED]\n\
                     PATH.json comes from sim-harness/fidelity/reference_rollouts.py"
                );
                return Ok(());
            }
            _ if path.is_none() => path = Some(a),
            _ => bail!("unexpected argument {a:?} (try --help)"),
        }
    }
    params.validate().context(
        "check the --set values (see PhysicsParams in sim-harness/src/physics/params.rs)",
    )?;
    let path = path.context("usage: fidelity PATH.json (try --help)")?;
    let r = load(&path)?;
    if let Some(seed) = trace {
        let t = r
            .trajectories
            .iter()
            .find(|t| t.seed == seed)
            .with_context(|| format!("no trajectory with seed {seed} in {path}"))?;
        print_trace(&params, &r, t);
        return Ok(());
    }
    println!(
        "reference: {path}, {} trajectories, substep {} s; ndap tick {} s, rapier every {} tick(s)",
        r.trajectories.len(),
        r.dt,
        params.tick_dt,
        params.ticks_per_step
    );
    println!("params: {params:?}\n");

    let squeeze: Vec<Option<f64>> = r
        .trajectories
        .iter()
        .map(|t| t.squeeze_time(r.dt))
        .collect();
    // Included at checkpoint i unless squeezed at or before it.
    let clean = |ti: usize, i: usize| squeeze[ti].is_none_or(|s| s > CHECKPOINTS_S[i]);

    // Baseline for scale: the error of a block that never moves.
    let still: Vec<Vec<Option<(f64, f64)>>> = r
        .trajectories
        .iter()
        .map(|t| {
            CHECKPOINTS_S
                .iter()
                .map(|&cp| {
                    let b = t.block.get((cp / r.dt).round() as usize)?;
                    Some((
                        b.distance(&t.block[0]) / MM,
                        b.angle_error(&t.block[0]).to_degrees(),
                    ))
                })
                .collect()
        })
        .collect();

    let mut times = Vec::with_capacity(400_000);
    let mut allocs = 0u64;
    // Per model: its name and, per trajectory, the errors at each checkpoint.
    type ModelErrors = (String, Vec<Vec<Option<(f64, f64)>>>);
    let mut models: Vec<ModelErrors> = Vec::new();
    for quirks in [true, false] {
        let p = PhysicsParams {
            reference_quirks: quirks,
            ..params
        };
        let errs: Vec<_> = r
            .trajectories
            .iter()
            .map(|t| replay(&p, &r, t, &mut times, &mut allocs))
            .collect();
        if !quiet {
            println!("### reference_quirks = {quirks}\n");
            println!(
                "| seed | kind | pos 1 s (mm) | angle 1 s (°) | pos 3 s (mm) | angle 3 s (°) | reference moved by 3 s (mm) | squeezed at |"
            );
            println!("|---:|---|---:|---:|---:|---:|---:|---|");
            for (ti, (t, e)) in r.trajectories.iter().zip(&errs).enumerate() {
                let cell = |i: usize| match e.get(i).copied().flatten() {
                    Some((p, a)) => format!("{p:.2} | {a:.2}"),
                    None => "– | –".into(),
                };
                let moved = still[ti]
                    .last()
                    .copied()
                    .flatten()
                    .map(|m| format!("{:.1}", m.0))
                    .unwrap_or_else(|| "–".into());
                let sq = squeeze[ti].map(|s| format!("{s:.2} s")).unwrap_or_default();
                println!(
                    "| {} | {} | {} | {} | {moved} | {sq} |",
                    t.seed,
                    t.kind,
                    cell(0),
                    cell(1)
                );
            }
            println!();
        }
        models.push((format!("ndap, reference_quirks = {quirks}"), errs));
    }
    models.push(("baseline: block never moves".into(), still));

    println!("### Summary\n");
    println!(
        "n: trajectories counted; errors of the block pose (body origin) against gym-pusht.\n"
    );
    println!(
        "| model | n | median pos 1 s (mm) | max pos 1 s (mm) | median angle 1 s (°) | max angle 1 s (°) | n | median pos 3 s (mm) | max pos 3 s (mm) | median angle 3 s (°) | max angle 3 s (°) |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for only_clean in [false, true] {
        for (name, errs) in &models {
            let cols: Vec<Vec<(f64, f64)>> = (0..CHECKPOINTS_S.len())
                .map(|i| {
                    errs.iter()
                        .enumerate()
                        .filter(|(ti, _)| !only_clean || clean(*ti, i))
                        .filter_map(|(_, e)| e.get(i).copied().flatten())
                        .collect()
                })
                .collect();
            let label = if only_clean {
                format!("{name}, not squeezed")
            } else {
                format!("{name}, all")
            };
            summary_row(&label, &cols);
        }
    }

    times.sort_unstable();
    if !times.is_empty() {
        println!(
            "\nPushTWorld::step timing over {} calls: median {:.2} µs, p99 {:.2} µs, max {:.1} µs",
            times.len(),
            percentile_ns(&times, 0.5) / 1e3,
            percentile_ns(&times, 0.99) / 1e3,
            percentile_ns(&times, 1.0) / 1e3
        );
        println!(
            "heap allocations inside PushTWorld::step: {allocs} in {} calls ({:.3} per call)",
            times.len(),
            allocs as f64 / times.len() as f64
        );
    }
    Ok(())
}
