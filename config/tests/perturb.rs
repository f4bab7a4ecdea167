//! `--perturb` specs: parsing, the errors an operator sees, seeded draws.

use ndap_config::Config;
use ndap_config::perturb::{PerturbError, PerturbSpec};

fn err(spec: &str) -> String {
    PerturbSpec::parse(spec).unwrap_err().to_string()
}

#[test]
fn fixed_values_and_ranges_parse() {
    let s = PerturbSpec::parse("friction=0.1, com_mm=0:5,inertia=0.9:1.1,radius_mm=14:16").unwrap();
    assert_eq!(
        s.to_string(),
        "friction=0.1,com_mm=0:5,inertia=0.9:1.1,radius_mm=14:16"
    );
    assert_eq!(
        s.ranged_keys().collect::<Vec<_>>(),
        ["com_mm", "inertia", "radius_mm"]
    );
    let d = s.draw(7);
    assert_eq!(d.values["friction"], 0.1);
    assert!((0.0..=5.0).contains(&d.values["com_mm"]));
    assert!((0.9..=1.1).contains(&d.values["inertia"]));
    assert!((14.0..=16.0).contains(&d.values["radius_mm"]));
}

#[test]
fn out_of_range_names_the_key_the_field_and_the_range() {
    assert_eq!(
        err("radius_mm=14:25"),
        "--perturb: radius_mm = 25: must be in 5..=20 (it sets sim.physics.pusher_radius_mm)"
    );
    assert!(err("friction=-0.1").starts_with("--perturb: friction = -0.1: must be in 0..=2"));
    assert!(err("inertia=nan").contains("inertia = NaN: must be in 0.25..=4"));
}

#[test]
fn unknown_keys_list_the_valid_ones() {
    let m = err("mass=2");
    assert!(m.starts_with("--perturb: unknown key `mass`; valid keys: friction (0..=2)"));
    for key in ["com_mm", "inertia", "radius_mm", "damping", "servo_hz"] {
        assert!(m.contains(key), "{m}");
    }
}

#[test]
fn malformed_specs_are_refused() {
    assert_eq!(PerturbSpec::parse(" , "), Err(PerturbError::Empty));
    assert!(err("friction").contains("`friction` is not key=value or key=lo:hi"));
    assert_eq!(
        err("inertia=a:1"),
        "--perturb: inertia = \"a\" is not a number"
    );
    assert_eq!(
        err("inertia=1.1:0.9"),
        "--perturb: inertia = 1.1:0.9: the range's low end is above its high end"
    );
    assert_eq!(err("com_mm=1,com_mm=2"), "--perturb: `com_mm` given twice");
}

#[test]
fn draws_are_a_function_of_the_seed_and_independent_per_key() {
    let a = PerturbSpec::parse("com_mm=-5:5,inertia=0.9:1.1").unwrap();
    assert_eq!(a.draw(3), a.draw(3));
    assert_ne!(a.draw(3), a.draw(4));
    // Adding or reordering keys leaves the other keys' draws alone.
    let b = PerturbSpec::parse("inertia=0.9:1.1,radius_mm=14:16,com_mm=-5:5").unwrap();
    for seed in 0..20 {
        assert_eq!(a.draw(seed).values["com_mm"], b.draw(seed).values["com_mm"]);
        assert_eq!(
            a.draw(seed).values["inertia"],
            b.draw(seed).values["inertia"]
        );
    }
    // And the draws cover the range rather than sticking to one end.
    let v: Vec<f64> = (0..200).map(|s| a.draw(s).values["com_mm"]).collect();
    assert!(v.iter().any(|&x| x < -3.0) && v.iter().any(|&x| x > 3.0));
}

#[test]
fn applying_a_draw_sets_the_config_fields() {
    let spec = PerturbSpec::parse("friction=0.3,damping=20,servo_hz=50,com_x_mm=-2").unwrap();
    let mut c = Config::shipped_default();
    spec.draw(0).apply(&mut c.sim);
    let p = &c.sim.physics;
    assert_eq!((p.pusher_friction, p.wall_friction), (0.3, 0.3));
    assert!(!p.wipe_velocity);
    assert_eq!(p.damping_per_s, 20.0);
    assert_eq!(p.com_offset_x_mm, -2.0);
    assert_eq!(c.sim.servo_bandwidth_hz, 50.0);
    assert!(c.validate().is_ok());
}

#[test]
fn rules_across_fields_are_checked_against_the_config() {
    // 1 kHz simulator: the servo bandwidth may be at most 100 Hz.
    let spec = PerturbSpec::parse("servo_hz=50:150").unwrap();
    let e = spec
        .check(&Config::shipped_default())
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("--perturb: with this config, sim.servo_bandwidth_hz = 150"),
        "{e}"
    );
    assert!(e.contains("sim.rate_hz"), "{e}");
    assert!(
        PerturbSpec::parse("servo_hz=54:66")
            .unwrap()
            .check(&Config::shipped_default())
            .is_ok()
    );
}

#[test]
fn buckets_cut_each_range_in_thirds() {
    let s = PerturbSpec::parse("inertia=0.9:1.2,friction=0.1").unwrap();
    assert_eq!(s.bucket("inertia", 0.9), Some((0, "0.9..1".into())));
    assert_eq!(s.bucket("inertia", 1.05), Some((1, "1..1.1".into())));
    assert_eq!(s.bucket("inertia", 1.2), Some((2, "1.1..1.2".into())));
    // Fixed keys and keys not in the spec have no buckets.
    assert_eq!(s.bucket("friction", 0.1), None);
    assert_eq!(s.bucket("com_mm", 0.0), None);
}

#[test]
fn the_bucket_table_counts_success_per_bucket() {
    use ndap_config::perturb::{EpisodeOutcome, Perturbation};
    let spec = PerturbSpec::parse("inertia=0.9:1.2,friction=0.1").unwrap();
    let p = |v: f64| Perturbation {
        values: [("inertia".to_string(), v), ("friction".to_string(), 0.1)]
            .into_iter()
            .collect(),
    };
    let drawn = [p(0.91), p(0.95), p(1.15), p(1.19)];
    let outcomes: Vec<EpisodeOutcome> = drawn
        .iter()
        .zip([true, false, false, false])
        .zip([1.0, 0.5, 0.2, 0.4])
        .map(|((physics, success), max_coverage)| EpisodeOutcome {
            physics,
            success,
            max_coverage,
        })
        .collect();
    let rows = spec.bucket_table(&outcomes);
    // The empty middle bucket and the fixed friction have no row.
    assert_eq!(rows.len(), 2, "{rows:?}");
    assert_eq!(
        (
            rows[0].bucket.as_str(),
            rows[0].episodes,
            rows[0].success_rate
        ),
        ("0.9..1", 2, 0.5)
    );
    assert!((rows[0].mean_max_coverage - 0.75).abs() < 1e-12);
    assert_eq!(
        (
            rows[1].bucket.as_str(),
            rows[1].episodes,
            rows[1].success_rate
        ),
        ("1.1..1.2", 2, 0.0)
    );
}
