//! `[sim.physics]` knobs and `--perturb` draws in the simulated world: each
//! knob changes the physics the way it should, and a perturbed world is
//! reproducible from its episode seed.

use ndap_config::perturb::PerturbSpec;
use ndap_config::{Config, SimConfig};
use ndap_rt::task::Pose2;
use ndap_rt::task::pusht::{MM, PUSHER_RADIUS};
use ndap_sim::Simulator;
use ndap_sim::physics::{PhysicsParams, PushTWorld};

const TICK: f64 = 1e-3;

fn params_for(sim: &SimConfig) -> PhysicsParams {
    PhysicsParams::default().with_sim_config(sim)
}

/// The world of the episode with `seed` under `spec`.
fn perturbed_params(spec: &PerturbSpec, seed: u64) -> PhysicsParams {
    let mut sim = SimConfig::default();
    spec.draw(seed).apply(&mut sim);
    params_for(&sim)
}

/// A fixed pusher script through the block; the block pose bits per tick.
fn scripted_run(params: &PhysicsParams, ticks: usize) -> Vec<[u64; 3]> {
    let mut w = PushTWorld::new(params);
    w.reset(Pose2::new(0.256, 0.220, 0.4), [0.256, 0.150]);
    (0..ticks)
        .map(|i| {
            let t = i as f64 * TICK;
            w.step([0.256 + 0.06 * (1.7 * t).sin(), 0.150 + 0.05 * t]);
            let b = w.block_pose();
            [b.x.to_bits(), b.y.to_bits(), b.theta.to_bits()]
        })
        .collect()
}

/// Pushes straight up from 5 mm below the bar's face at `x`, 50 mm of
/// travel at 0.1 m/s; the block's end pose.
fn push_up_at(params: &PhysicsParams, x: f64) -> Pose2 {
    let mut w = PushTWorld::new(params);
    let start = Pose2::new(0.256, 0.200, 0.0);
    let from = [x, 0.200 - PUSHER_RADIUS - 0.005];
    w.reset(start, from);
    let n = 500;
    for i in 1..=n {
        w.step([from[0], from[1] + 0.050 * i as f64 / n as f64]);
    }
    w.block_pose()
}

#[test]
fn a_perturbed_world_is_reproducible_from_its_seed() {
    let spec =
        PerturbSpec::parse("friction=0:0.2,com_mm=-5:5,inertia=0.8:1.2,radius_mm=13:17").unwrap();
    let a = scripted_run(&perturbed_params(&spec, 11), 2000);
    assert_eq!(a, scripted_run(&perturbed_params(&spec, 11), 2000));
    // Another seed is another world, and both differ from the default one.
    let b = scripted_run(&perturbed_params(&spec, 12), 2000);
    let nominal = scripted_run(&PhysicsParams::default(), 2000);
    assert_ne!(a.last(), b.last());
    assert_ne!(a.last(), nominal.last());
}

#[test]
fn defaults_are_the_gym_pusht_matched_parameters() {
    assert_eq!(params_for(&SimConfig::default()), PhysicsParams::default());
    assert_eq!(
        params_for(&Config::shipped_default().sim),
        PhysicsParams::default()
    );
}

#[test]
fn a_larger_pusher_pushes_the_block_further() {
    let mut sim = SimConfig::default();
    sim.physics.pusher_radius_mm = 18.0;
    // The start is 5 mm from the nominal disk; the 3 mm larger disk closes
    // the gap 3 mm sooner and so pushes 3 mm further.
    let nominal = push_up_at(&PhysicsParams::default(), 0.256).y;
    let large = push_up_at(&params_for(&sim), 0.256).y;
    assert!(
        (large - nominal - 3.0 * MM).abs() < 0.5 * MM,
        "{}",
        (large - nominal) / MM
    );
}

#[test]
fn a_shifted_centre_of_mass_turns_a_centred_push() {
    // A push on the symmetry axis does not turn the nominal block; with the
    // centre of mass 10 mm to the right, the push passes left of it and the
    // block turns clockwise (negative θ).
    let nominal = push_up_at(&PhysicsParams::default(), 0.256);
    assert!(nominal.theta.abs() < 1e-3, "θ = {}", nominal.theta);
    let mut sim = SimConfig::default();
    sim.physics.com_offset_x_mm = 10.0;
    let shifted = push_up_at(&params_for(&sim), 0.256);
    assert!(shifted.theta < -0.05, "θ = {}", shifted.theta);
}

#[test]
fn a_lighter_moment_of_inertia_turns_more() {
    let turn = |scale: f64| {
        let mut sim = SimConfig::default();
        sim.physics.inertia_scale = scale;
        push_up_at(&params_for(&sim), 0.296).theta
    };
    let (light, nominal, heavy) = (turn(0.5), turn(1.0), turn(2.0));
    assert!(
        light > nominal && nominal > heavy && heavy > 0.0,
        "{light} {nominal} {heavy}"
    );
}

#[test]
fn table_damping_slows_a_block_that_keeps_its_momentum() {
    // Flick the block up, pull the pusher away, let it coast for 0.3 s.
    let coast = |damping: f64| {
        let mut sim = SimConfig::default();
        sim.physics.wipe_velocity = false;
        sim.physics.damping_per_s = damping;
        let mut w = PushTWorld::new(&params_for(&sim));
        w.reset(
            Pose2::new(0.256, 0.200, 0.0),
            [0.256, 0.200 - PUSHER_RADIUS - 0.002],
        );
        for i in 1..=50 {
            w.step([
                0.256,
                0.200 - PUSHER_RADIUS - 0.002 + 0.017 * i as f64 / 50.0,
            ]);
        }
        let released = w.block_pose().y;
        for _ in 0..300 {
            w.step([0.100, 0.100]);
        }
        w.block_pose().y - released
    };
    let (free, damped) = (coast(0.0), coast(50.0));
    assert!(free > 0.01, "free coast {free}");
    assert!(damped < 0.5 * free && damped > 0.0, "{damped} vs {free}");
}

#[test]
fn out_of_range_world_parameters_are_refused_with_the_field_named() {
    let bad = PhysicsParams {
        pusher_radius: 0.0,
        ..PhysicsParams::default()
    };
    let e = PushTWorld::try_new(&bad).err().unwrap();
    assert_eq!(e.field, "pusher_radius");
    let bad = PhysicsParams {
        inertia_scale: f64::NAN,
        ..PhysicsParams::default()
    };
    assert_eq!(
        PushTWorld::try_new(&bad).err().unwrap().field,
        "inertia_scale"
    );
}

#[test]
fn the_simulator_takes_a_perturbed_world_at_its_next_reset() {
    let config = Config::shipped_default();
    let mut sim = Simulator::new(&config).unwrap();
    let spec = PerturbSpec::parse("radius_mm=14:16,servo_hz=54:66").unwrap();
    spec.check(&config).unwrap();
    let mut s = config.sim.clone();
    let drawn = spec.draw(5);
    drawn.apply(&mut s);
    sim.set_physics(&s).unwrap();
    sim.reset_seeded(5).unwrap();
    let r = sim.world().params().pusher_radius;
    assert_eq!(r, drawn.values["radius_mm"] * 1e-3);
    assert_ne!(r, PUSHER_RADIUS);

    // A servo bandwidth the discrete servo cannot follow is refused and
    // leaves the simulator's physics as it was.
    s.servo_bandwidth_hz = 150.0;
    s.physics.pusher_radius_mm = 19.0;
    let e = sim.set_physics(&s).unwrap_err().to_string();
    assert!(e.contains("sim.servo_bandwidth_hz = 150"), "{e}");
    sim.reset_seeded(6).unwrap();
    assert_eq!(sim.world().params().pusher_radius, r);
}
