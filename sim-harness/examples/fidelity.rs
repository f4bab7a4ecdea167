//! Fidelity of ndap's Push-T physics against the reference (gym-pusht).
//!
//! ```text
//! cargo run --release -p ndap-sim --example fidelity -- sim-harness/fidelity/reference_rollouts.json
//!     [--config PATH]         take the physics from PATH's [sim] and [sim.physics]
//!                             (default: the shipped config/ndap.toml)
//!     [--set NAME=VALUE]...   then override a PhysicsParams field (e.g. ticks_per_step=10)
//!     [--quiet]               summary only, no per-trajectory tables
//!     [--trace SEED]          print ours vs the reference every 100 ms for one trajectory
//! ```
//!
//! The JSON comes from `sim-harness/fidelity/reference_rollouts.py` (checked
//! in; only regenerating it needs Python and gym-pusht). The replay is
//! [`ndap_sim::fidelity`]: the recorded pusher path drives ndap's kinematic
//! pusher from the same initial block pose, and the block poses are compared
//! at 1 s and 3 s, with `reference_quirks` on and off. The example also
//! times every `PushTWorld::step` call. The summary reports all trajectories
//! and, separately, those not squeezed (the reference block jammed into a
//! wall) by the checkpoint. `tests/fidelity.rs` asserts the defaults' match.

use anyhow::{Context, Result, bail};
use ndap_config::Config;
use ndap_rt::alloc_count::{CountingAllocator, thread_allocations};
use ndap_rt::task::pusht::MM;
use ndap_sim::fidelity::{CHECKPOINTS_S, Reference, Trajectory, median};
use ndap_sim::physics::{PhysicsParams, PushTWorld};
use std::time::Instant;

// Counts heap allocations so the report can say what a step allocates.
#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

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
                world.step(t.pusher_at(tps, i));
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
    let mut config_path: Option<String> = None;
    let mut sets: Vec<String> = Vec::new();
    let mut quiet = false;
    let mut trace: Option<u64> = None;
    while let Some(a) = args.next() {
        match a.as_str() {
            "--config" => config_path = Some(args.next().context("--config needs PATH")?),
            "--set" => sets.push(args.next().context("--set needs NAME=VALUE")?),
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
                    "usage: fidelity PATH.json [--config PATH] [--set NAME=VALUE]... [--quiet] [--trace SEED]\n\
                     PATH.json comes from sim-harness/fidelity/reference_rollouts.py;\n\
                     the physics is the config's [sim] (default: the shipped config/ndap.toml)"
                );
                return Ok(());
            }
            _ if path.is_none() => path = Some(a),
            _ => bail!("unexpected argument {a:?} (try --help)"),
        }
    }
    // The physics a simulator with this config runs (`Simulator::new`).
    let (config, config_name) = match &config_path {
        Some(p) => (Config::load(p)?, p.as_str()),
        None => (Config::shipped_default(), "config/ndap.toml (shipped)"),
    };
    let mut params = PhysicsParams::default().with_sim_config(&config.sim);
    for kv in &sets {
        let (k, v) = kv.split_once('=').context("--set needs NAME=VALUE")?;
        params.set(k, v).map_err(anyhow::Error::msg)?;
    }
    params.validate().context(
        "check the --set values (see PhysicsParams in sim-harness/src/physics/params.rs)",
    )?;
    let path = path.context("usage: fidelity PATH.json (try --help)")?;
    let r = Reference::load(&path)?;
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
    println!(
        "physics: [sim] of {config_name}, {} --set override(s)",
        sets.len()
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
            .map(|t| {
                r.replay(&p, t, |world, target| {
                    let a0 = thread_allocations();
                    let t0 = Instant::now();
                    world.step(target);
                    let dt = t0.elapsed();
                    allocs += thread_allocations() - a0;
                    times.push(dt.as_nanos() as u32);
                })
            })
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
