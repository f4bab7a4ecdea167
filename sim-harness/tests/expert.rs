//! The push-t expert in closed loop on the gantry2 simulator
//! ([`ndap_sim::expert::closed_loop::GantryLoop`]: the daemon's ruckig
//! smoother between the expert's 10 Hz targets and the emulated arm).
//!
//! Asserts: it solves seeded episodes from the region R and from the full
//! reset distribution within the task's 30 s, without an arm reflex and with
//! targets the stack can follow; it is deterministic for a seed, and the seed
//! matters; bad parameters are refused by name.

use ndap_config::{Config, ResetDistribution, SHIPPED_GANTRY2_TOML};
use ndap_rt::task::Pose2;
use ndap_rt::task::pusht::coverage;
use ndap_sim::expert::closed_loop::{EpisodeOutcome, GantryLoop};
use ndap_sim::expert::geometry::dist;
use ndap_sim::expert::{Expert, ExpertError, ExpertParams};
use ndap_sim::physics::PhysicsParams;

fn config(reset: ResetDistribution) -> Config {
    let mut c = Config::from_toml_str(SHIPPED_GANTRY2_TOML, "config/gantry2.toml").unwrap();
    c.task.reset = reset;
    c
}

fn physics(c: &Config) -> PhysicsParams {
    PhysicsParams {
        tick_dt: 1.0 / f64::from(c.sim.rate_hz),
        reference_quirks: c.sim.reference_quirks,
        ..PhysicsParams::default()
    }
}

fn expert(c: &Config, seed: u64) -> Expert {
    Expert::new(ExpertParams::default(), &physics(c), seed)
}

/// Runs `seeds` and checks each one is solved, with moderate target steps.
fn solves(reset: ResetDistribution, seeds: std::ops::Range<u64>) -> Vec<EpisodeOutcome> {
    let c = config(reset);
    let mut lp = GantryLoop::new(&c).unwrap();
    let mut out = Vec::new();
    for seed in seeds {
        let mut e = expert(&c, seed);
        // `run_episode` fails if the emulated arm reflex-stops.
        let o = lp.run_episode(&mut e, seed, true).unwrap();
        assert!(
            o.success,
            "{reset:?} seed {seed}: not solved, coverage {:.3} (max {:.3}) after {:.1} s",
            o.final_coverage, o.max_coverage, o.time
        );
        assert!(o.time < c.task.max_seconds);
        let last = o.trace.last().unwrap();
        assert!(coverage(&last.block) > c.task.success_coverage);
        for (i, t) in o.trace.iter().enumerate() {
            let step = dist(t.target, t.pusher);
            assert!(
                step <= 0.035,
                "{reset:?} seed {seed} decision {i}: target {:.1} mm from the pusher",
                step * 1e3
            );
        }
        out.push(o);
    }
    out
}

#[test]
fn solves_region_episodes() {
    let outcomes = solves(ResetDistribution::Region, 0..8);
    // The region starts 70 mm and 45° from the goal: a few pushes, not 30 s.
    let mean = outcomes.iter().map(|o| o.time).sum::<f64>() / outcomes.len() as f64;
    assert!(mean < 10.0, "mean time to success {mean:.1} s");
}

#[test]
fn solves_full_distribution_episodes() {
    solves(ResetDistribution::Reference, 100..104);
}

fn targets(o: &EpisodeOutcome) -> Vec<[u64; 2]> {
    o.trace
        .iter()
        .map(|t| [t.target[0].to_bits(), t.target[1].to_bits()])
        .collect()
}

#[test]
fn is_deterministic_for_a_seed_and_the_seed_matters() {
    let c = config(ResetDistribution::Reference);
    let mut lp = GantryLoop::new(&c).unwrap();
    let seed = 7;
    let mut a = expert(&c, seed);
    let first = lp.run_episode(&mut a, seed, true).unwrap();
    // A fresh expert with the same seed, and the same expert after its
    // reset (run_episode resets it), act identically.
    let second = lp.run_episode(&mut expert(&c, seed), seed, true).unwrap();
    let again = lp.run_episode(&mut a, seed, true).unwrap();
    assert!(first.trace.len() > 5);
    assert_eq!(targets(&first), targets(&second));
    assert_eq!(targets(&first), targets(&again));
    assert_eq!(first.time, second.time);

    // The same start with another expert seed: different candidate samples,
    // so a different (still successful) demonstration.
    let start = first.trace[0];
    let other = lp
        .run_from(&mut expert(&c, seed + 1), start.block, start.pusher, true)
        .unwrap();
    let same = lp
        .run_from(&mut expert(&c, seed), start.block, start.pusher, true)
        .unwrap();
    assert!(other.success && same.success);
    assert_eq!(targets(&same), targets(&first));
    assert_ne!(targets(&other), targets(&first));
}

#[test]
fn starts_near_the_goal_are_solved_quickly() {
    let c = config(ResetDistribution::Region);
    let mut lp = GantryLoop::new(&c).unwrap();
    let g = ndap_rt::task::pusht::GOAL_POSE;
    // 4 mm and 2° off the goal: one or two small pushes.
    let near = Pose2::new(g.x + 0.004, g.y - 0.002, g.theta + 2f64.to_radians());
    let o = lp
        .run_from(&mut expert(&c, 1), near, [0.1, 0.45], true)
        .unwrap();
    assert!(o.success && o.time < 5.0, "{:.1} s", o.time);
}

#[test]
fn corrupt_measurements_repeat_the_last_target() {
    let c = config(ResetDistribution::Region);
    let mut e = expert(&c, 3);
    let g = ndap_rt::task::pusht::GOAL_POSE;
    let block = Pose2::new(0.2, 0.3, 0.1);
    let t = e.act(block, [0.1, 0.1], g);
    assert!(t.iter().all(|v| v.is_finite()));
    let bad = Pose2::new(f64::NAN, 0.3, 0.1);
    assert_eq!(e.act(bad, [0.1, 0.1], g), t);
    assert_eq!(e.act(block, [f64::INFINITY, 0.1], g), t);
    assert_eq!(e.phase(), ndap_sim::expert::Phase::Idle);
}

#[test]
fn bad_parameters_are_refused_by_name() {
    let c = config(ResetDistribution::Region);
    let bad = ExpertParams {
        clearance: -0.01,
        ..ExpertParams::default()
    };
    match Expert::try_new(bad, &physics(&c), 0) {
        Err(ExpertError::Params(e)) => {
            assert_eq!(e.field, "clearance");
            assert!(e.to_string().contains("clearance"), "{e}");
        }
        Err(e) => panic!("wrong error {e}"),
        Ok(_) => panic!("a negative clearance was accepted"),
    }
    let bad_physics = PhysicsParams {
        solver_iterations: 0,
        ..physics(&c)
    };
    assert!(matches!(
        Expert::try_new(ExpertParams::default(), &bad_physics, 0),
        Err(ExpertError::Physics(_))
    ));
}
