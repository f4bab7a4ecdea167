//! Closed-loop evaluation of the push-t expert on the gantry2 simulator.
//!
//! `cargo run --release -p ndap-sim --example expert_eval -- [--n N] [--seed S] [--only region|full]`
//!
//! Runs N seeded episodes from the few-shot region R (`[task.region]` of
//! `config/gantry2.toml`) and N from the full reset distribution, and prints
//! the success rate, the mean time to success and the expert's decision time.
//! `--region x,y,θ,hx,hy,hθ` (mm, deg) replaces the region; `--trace S`
//! prints episode S decision by decision; `--set name=value` overrides an
//! [`ExpertParams`] field; `-v` prints every episode.

use ndap_config::{Config, ResetDistribution, SHIPPED_GANTRY2_TOML};
use ndap_sim::expert::closed_loop::{EpisodeOutcome, GantryLoop};
use ndap_sim::expert::{Expert, ExpertParams};
use ndap_sim::physics::PhysicsParams;
use std::time::Instant;

struct Args {
    n: u64,
    seed: u64,
    only: Option<String>,
    verbose: bool,
    trace: Option<u64>,
    region: Option<[f64; 6]>,
    set: Vec<(String, String)>,
}

fn parse() -> Args {
    let mut a = Args {
        n: 30,
        seed: 0,
        only: None,
        verbose: false,
        trace: None,
        region: None,
        set: Vec::new(),
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        match k.as_str() {
            "--n" => a.n = it.next().and_then(|v| v.parse().ok()).expect("--n N"),
            "--seed" => a.seed = it.next().and_then(|v| v.parse().ok()).expect("--seed S"),
            "--only" => a.only = it.next(),
            "-v" => a.verbose = true,
            "--region" => {
                let v: Vec<f64> = it
                    .next()
                    .expect("--region x,y,theta,hx,hy,htheta")
                    .split(',')
                    .map(|x| x.parse().expect("--region: numbers"))
                    .collect();
                a.region = Some(
                    v.try_into()
                        .expect("--region: six numbers (mm, mm, deg, mm, mm, deg)"),
                );
            }
            "--trace" => a.trace = it.next().and_then(|v| v.parse().ok()),
            "--set" => {
                let kv = it.next().expect("--set name=value");
                let (k, v) = kv.split_once('=').expect("--set name=value");
                a.set.push((k.to_string(), v.to_string()));
            }
            other => panic!("unknown argument {other:?}"),
        }
    }
    a
}

fn apply(p: &mut ExpertParams, name: &str, v: &str) {
    let f: f64 = v.parse().expect("number");
    match name {
        "clearance" => p.clearance = f,
        "travel_step" => p.travel_step = f,
        "push_step" => p.push_step = f,
        "contact_spacing" => p.contact_spacing = f,
        "push_angles" => p.push_angles = f as usize,
        "push_angle_deg" => p.push_angle = f.to_radians(),
        "continue_angles" => p.continue_angles = f as usize,
        "continue_angle_deg" => p.continue_angle = f.to_radians(),
        "max_push" => p.max_push = f,
        "min_time" => p.min_time = f,
        "travel_overhead" => p.travel_overhead = f,
        "rotation_radius" => p.rotation_radius = f,
        "error_floor" => p.error_floor = f,
        "success_coverage" => p.success_coverage = f,
        "rollout_step" => p.rollout_step = f,
        "jitter" => p.jitter = f,
        "replan_every_decision" => p.replan_every_decision = f != 0.0,
        _ => panic!("unknown expert parameter {name:?}"),
    }
}

fn main() -> anyhow::Result<()> {
    let args = parse();
    let mut params = ExpertParams::default();
    for (k, v) in &args.set {
        apply(&mut params, k, v);
    }
    let mut base = Config::from_toml_str(SHIPPED_GANTRY2_TOML, "config/gantry2.toml")?;
    if let Some([x, y, t, hx, hy, ht]) = args.region {
        base.task.region = ndap_config::RegionConfig {
            x_mm: x,
            y_mm: y,
            theta_deg: t,
            half_width_x_mm: hx,
            half_width_y_mm: hy,
            half_width_theta_deg: ht,
        };
    }
    for (name, reset) in [
        ("region", ResetDistribution::Region),
        ("full", ResetDistribution::Reference),
    ] {
        if args.only.as_deref().is_some_and(|o| o != name) {
            continue;
        }
        let mut config = base.clone();
        config.task.reset = reset;
        let physics = PhysicsParams {
            tick_dt: 1.0 / f64::from(config.sim.rate_hz),
            ..PhysicsParams::default()
        }
        .with_sim_config(&config.sim);
        let mut lp = GantryLoop::new(&config)?;
        if let Some(seed) = args.trace {
            let mut expert = Expert::new(params, &physics, seed);
            let o = lp.run_episode(&mut expert, seed, true)?;
            let err = ndap_sim::expert::cost::PoseError::new(
                ndap_rt::task::pusht::GOAL_POSE,
                params.rotation_radius,
            );
            for (i, t) in o.trace.iter().enumerate() {
                println!(
                    "{:5.1} block ({:6.1} {:6.1} {:7.1}°) pusher ({:6.1} {:6.1}) target ({:6.1} {:6.1}) E {:6.1} mm cov {:.3} {:?}",
                    i as f64 * 0.1,
                    t.block.x * 1e3,
                    t.block.y * 1e3,
                    t.block.theta.to_degrees(),
                    t.pusher[0] * 1e3,
                    t.pusher[1] * 1e3,
                    t.target[0] * 1e3,
                    t.target[1] * 1e3,
                    err.of(&t.block) * 1e3,
                    t.coverage,
                    t.phase
                );
            }
            println!("success {} at {:.1} s", o.success, o.time);
            continue;
        }
        let wall = Instant::now();
        let mut outcomes: Vec<EpisodeOutcome> = Vec::new();
        for i in 0..args.n {
            let seed = args.seed + i;
            let mut expert = Expert::new(params, &physics, seed);
            let o = lp.run_episode(&mut expert, seed, true)?;
            if args.verbose {
                let st = expert.stats();
                println!(
                    "{name} seed {seed:4}: {} t {:5.1} s  coverage {:.3} (max {:.3})  plans {:3}  rollouts {:6}  mean {:.2} ms  worst {:.1} ms",
                    if o.success { "ok  " } else { "FAIL" },
                    o.time,
                    o.final_coverage,
                    o.max_coverage,
                    st.plans,
                    st.rollouts,
                    1e3 * o.decide_seconds / o.decisions as f64,
                    1e3 * o.worst_decide_seconds,
                );
            }
            outcomes.push(o);
        }
        let n = outcomes.len() as f64;
        let ok: Vec<&EpisodeOutcome> = outcomes.iter().filter(|o| o.success).collect();
        let decisions: u64 = outcomes.iter().map(|o| o.decisions).sum();
        let decide: f64 = outcomes.iter().map(|o| o.decide_seconds).sum();
        let worst = outcomes
            .iter()
            .map(|o| o.worst_decide_seconds)
            .fold(0.0, f64::max);
        let mut times: Vec<f64> = outcomes
            .iter()
            .flat_map(|o| o.trace.iter().map(|t| t.decide_seconds))
            .collect();
        times.sort_by(f64::total_cmp);
        let pct = |q: f64| 1e3 * times[((times.len() - 1) as f64 * q).round() as usize];
        let mean_time = ok.iter().map(|o| o.time).sum::<f64>() / ok.len().max(1) as f64;
        let failed: Vec<u64> = outcomes
            .iter()
            .filter(|o| !o.success)
            .map(|o| o.seed)
            .collect();
        println!(
            "{name:6}: success {}/{} = {:.3}  mean time to success {:.2} s  decision mean {:.2} ms worst {:.1} ms  (wall {:.1} s) failed seeds {:?}",
            ok.len(),
            outcomes.len(),
            ok.len() as f64 / n,
            mean_time,
            1e3 * decide / decisions as f64,
            1e3 * worst,
            wall.elapsed().as_secs_f64(),
            failed
        );
        let times_to_success: Vec<f64> = ok.iter().map(|o| o.time).collect();
        let max_time = times_to_success.iter().copied().fold(0.0, f64::max);
        println!(
            "        decision time p50 {:.3} ms  p90 {:.2} ms  p99 {:.1} ms  ({} decisions);  slowest success {:.1} s",
            pct(0.5),
            pct(0.9),
            pct(0.99),
            times.len(),
            max_time
        );
    }
    Ok(())
}
