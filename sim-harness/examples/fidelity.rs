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

use anyhow::{Context, Result, bail};
use ndap_rt::task::Pose2;
use ndap_rt::task::pusht::MM;
use ndap_sim::physics::{PhysicsParams, PushTWorld};
use serde_json::Value;
use std::time::Instant;

struct Trajectory {
    seed: u64,
    kind: String,
    /// Agent position per reference substep, m.
    agent: Vec<[f64; 2]>,
    /// Block pose per reference substep (m, rad).
    block: Vec<Pose2>,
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
        let agent = pts("agent")?
            .into_iter()
            .map(|p| [p[0] * MM, p[1] * MM])
            .collect();
        let block = pts("block")?
            .into_iter()
            .map(|p| Pose2::new(p[0] * MM, p[1] * MM, p[2]))
            .collect();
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

/// Errors of one replay at the checkpoints: (position mm, angle deg).
struct Errors {
    at: Vec<(f64, f64)>,
}

const CHECKPOINTS_S: [f64; 2] = [1.0, 3.0];

fn replay(params: &PhysicsParams, r: &Reference, t: &Trajectory, times: &mut Vec<u32>) -> Errors {
    let mut world = PushTWorld::new(params);
    world.reset(t.block[0], t.agent[0]);
    let ticks_per_sample = (r.dt / params.tick_dt).round() as usize;
    let n_samples = t.agent.len() - 1;
    let mut at = Vec::new();
    for &cp in &CHECKPOINTS_S {
        let k = (cp / r.dt).round() as usize;
        if k > n_samples {
            continue;
        }
        // Step up to the checkpoint's tick.
        while (world.tick() as usize) < k * ticks_per_sample {
            let target = pusher_at(t, ticks_per_sample, world.tick() as usize + 1);
            let t0 = Instant::now();
            world.step(target);
            times.push(t0.elapsed().as_nanos() as u32);
        }
        let ours = world.block_pose();
        let reference = t.block[k];
        at.push((
            ours.distance(&reference) / MM,
            ours.angle_error(&reference).to_degrees(),
        ));
    }
    Errors { at }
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

fn print_trace(params: &PhysicsParams, r: &Reference, t: &Trajectory) {
    let mut world = PushTWorld::new(params);
    world.reset(t.block[0], t.agent[0]);
    let tps = (r.dt / params.tick_dt).round() as usize;
    println!("seed {} ({}), every 100 ms, mm and degrees", t.seed, t.kind);
    println!("| t (s) | pusher | ref block | ours | pos err | angle err | contact |");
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
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn percentile_ns(v: &mut [u32], p: f64) -> f64 {
    v.sort_unstable();
    let i = ((v.len() as f64 - 1.0) * p).round() as usize;
    f64::from(v[i])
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
            "--trace" => trace = Some(args.next().context("--trace needs SEED")?.parse()?),
            "-h" | "--help" => {
                println!(
                    "usage: fidelity PATH.json [--set NAME=VALUE]... [--quiet]\n\
                     PATH.json from sim-harness/fidelity/reference_rollouts.py"
                );
                return Ok(());
            }
            _ if path.is_none() => path = Some(a),
            _ => bail!("unexpected argument {a:?} (try --help)"),
        }
    }
    let path = path.context("usage: fidelity PATH.json (try --help)")?;
    let r = load(&path)?;
    if let Some(seed) = trace {
        let t = r
            .trajectories
            .iter()
            .find(|t| t.seed == seed)
            .with_context(|| format!("no trajectory with seed {seed}"))?;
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

    // Baseline for scale: the error of a block that never moves.
    let mut still: Vec<Vec<(f64, f64)>> = vec![Vec::new(); CHECKPOINTS_S.len()];
    for t in &r.trajectories {
        for (i, &cp) in CHECKPOINTS_S.iter().enumerate() {
            let k = (cp / r.dt).round() as usize;
            if let Some(b) = t.block.get(k) {
                still[i].push((
                    b.distance(&t.block[0]) / MM,
                    b.angle_error(&t.block[0]).to_degrees(),
                ));
            }
        }
    }

    let mut times = Vec::with_capacity(200_000);
    let mut summary = Vec::new();
    for quirks in [true, false] {
        let p = PhysicsParams {
            reference_quirks: quirks,
            ..params
        };
        let errs: Vec<Errors> = r
            .trajectories
            .iter()
            .map(|t| replay(&p, &r, t, &mut times))
            .collect();
        if !quiet {
            println!("### reference_quirks = {quirks}\n");
            println!(
                "| seed | kind | pos 1 s (mm) | angle 1 s (°) | pos 3 s (mm) | angle 3 s (°) | ref. moved 3 s (mm) |"
            );
            println!("|---:|---|---:|---:|---:|---:|---:|");
            for (t, e) in r.trajectories.iter().zip(&errs) {
                let cell = |i: usize| {
                    e.at.get(i)
                        .map(|(p, a)| format!("{p:.2} | {a:.2}"))
                        .unwrap_or_else(|| "– | –".into())
                };
                let k3 = (3.0 / r.dt).round() as usize;
                let moved3 = t
                    .block
                    .get(k3)
                    .map(|b| format!("{:.1}", b.distance(&t.block[0]) / MM))
                    .unwrap_or_else(|| "–".into());
                println!(
                    "| {} | {} | {} | {} | {} |",
                    t.seed,
                    t.kind,
                    cell(0),
                    cell(1),
                    moved3
                );
            }
            println!();
        }
        summary.push((format!("ndap, reference_quirks = {quirks}"), errs));
    }

    println!("### Summary over {} trajectories\n", r.trajectories.len());
    println!(
        "| model | median pos 1 s (mm) | max pos 1 s (mm) | median angle 1 s (°) | max angle 1 s (°) | median pos 3 s (mm) | max pos 3 s (mm) | median angle 3 s (°) | max angle 3 s (°) |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    let row = |name: &str, cols: &[Vec<(f64, f64)>]| {
        let mut cells = Vec::new();
        for c in cols {
            let mut pos: Vec<f64> = c.iter().map(|e| e.0).collect();
            let mut ang: Vec<f64> = c.iter().map(|e| e.1).collect();
            let maxp = pos.iter().cloned().fold(0.0, f64::max);
            let maxa = ang.iter().cloned().fold(0.0, f64::max);
            cells.push(format!(
                "{:.2} | {:.2} | {:.2} | {:.2}",
                median(&mut pos),
                maxp,
                median(&mut ang),
                maxa
            ));
        }
        println!("| {name} | {} |", cells.join(" | "));
    };
    for (name, errs) in &summary {
        let cols: Vec<Vec<(f64, f64)>> = (0..CHECKPOINTS_S.len())
            .map(|i| errs.iter().filter_map(|e| e.at.get(i).copied()).collect())
            .collect();
        row(name, &cols);
    }
    row("baseline: block never moves", &still);

    let n = times.len();
    let med = percentile_ns(&mut times, 0.5);
    let p99 = percentile_ns(&mut times, 0.99);
    let max = f64::from(*times.last().unwrap_or(&0));
    println!(
        "\nPushTWorld::step timing over {n} calls: median {:.1} µs, p99 {:.1} µs, max {:.1} µs",
        med / 1e3,
        p99 / 1e3,
        max / 1e3
    );
    Ok(())
}
