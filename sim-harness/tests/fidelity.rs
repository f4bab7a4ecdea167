//! The configured default physics still matches gym-pusht (issue 21):
//! replaying the checked-in reference rollouts
//! (`sim-harness/fidelity/*.json`, recorded from gym-pusht 0.1.8; see
//! docs/sim-fidelity.md) with the physics the shipped configs' `[sim]` and
//! `[sim.physics]` select (that it is `PhysicsParams::default()` is
//! `tests/perturbed_physics.rs`) keeps the block within the documented
//! agreement. Only regenerating the JSON needs Python and gym-pusht; these
//! tests need only the files, so they run everywhere.
//!
//! The bounds are the fidelity target of docs/sim-fidelity.md (every
//! trajectory within 5 mm and 3° at 1 s) and a margin over the measured
//! medians (0.20–0.22 mm, 0.06–0.08° at 1 s; 0.35–0.36 mm at 3 s), so a
//! change to the defaults that loses the tuning fails here. The same replay
//! with the true mass properties (`reference_quirks = false`, median
//! 4.1–4.3 mm) shows the bounds tell the two apart.

use ndap_config::{Config, SHIPPED_GANTRY2_TOML};
use ndap_sim::fidelity::{CHECKPOINTS_S, Reference, median};
use ndap_sim::physics::{PhysicsParams, PushTWorld};

const FILES: [&str; 2] = ["reference_rollouts.json", "reference_rollouts_heldout.json"];

/// Every trajectory at 1 s (docs/sim-fidelity.md, the target).
const MAX_POS_1S_MM: f64 = 5.0;
const MAX_ANGLE_1S_DEG: f64 = 3.0;
/// Medians: measured 0.22 and 0.20 mm, 0.08 and 0.06°, 0.35 and 0.36 mm.
const MEDIAN_POS_1S_MM: f64 = 0.5;
const MEDIAN_ANGLE_1S_DEG: f64 = 0.2;
const MEDIAN_POS_3S_MM: f64 = 1.0;

fn reference(file: &str) -> Reference {
    let path = format!("{}/fidelity/{file}", env!("CARGO_MANIFEST_DIR"));
    Reference::load(&path).unwrap_or_else(|e| panic!("{e:#}"))
}

/// Errors (seed, mm, degrees) at each of [`CHECKPOINTS_S`], trajectories
/// squeezed by then left out (ndap's wall holds where the reference's block
/// sinks through it: docs/sim-fidelity.md, "Method" 4).
fn errors(params: &PhysicsParams, r: &Reference) -> [Vec<(u64, f64, f64)>; 2] {
    let mut out: [Vec<(u64, f64, f64)>; 2] = Default::default();
    for t in &r.trajectories {
        let errs = r.replay(params, t, |w: &mut PushTWorld, target| w.step(target));
        for (i, e) in errs.into_iter().enumerate() {
            let squeezed = t.squeeze_time(r.dt).is_some_and(|s| s <= CHECKPOINTS_S[i]);
            if let (Some((pos, angle)), false) = (e, squeezed) {
                out[i].push((t.seed, pos, angle));
            }
        }
    }
    out
}

fn medians(errors: &[(u64, f64, f64)]) -> (f64, f64) {
    let mut pos: Vec<f64> = errors.iter().map(|e| e.1).collect();
    let mut ang: Vec<f64> = errors.iter().map(|e| e.2).collect();
    (median(&mut pos), median(&mut ang))
}

/// The physics `Simulator::new` runs for each shipped config.
fn shipped_physics() -> Vec<(&'static str, PhysicsParams)> {
    let gantry = Config::from_toml_str(SHIPPED_GANTRY2_TOML, "config/gantry2.toml").unwrap();
    vec![
        (
            "config/ndap.toml",
            PhysicsParams::default().with_sim_config(&Config::shipped_default().sim),
        ),
        (
            "config/gantry2.toml",
            PhysicsParams::default().with_sim_config(&gantry.sim),
        ),
    ]
}

#[test]
fn default_physics_matches_the_gym_pusht_rollouts() {
    for file in FILES {
        let r = reference(file);
        assert_eq!(r.trajectories.len(), 30, "{file}");
        for (name, params) in shipped_physics() {
            let [at_1s, at_3s] = errors(&params, &r);
            assert_eq!(at_1s.len(), 30, "{file}, {name}: none is squeezed by 1 s");
            for &(seed, pos, angle) in &at_1s {
                assert!(
                    pos <= MAX_POS_1S_MM && angle <= MAX_ANGLE_1S_DEG,
                    "{file}, {name}: seed {seed} is {pos:.2} mm and {angle:.2}° off at 1 s \
                     (the target: {MAX_POS_1S_MM} mm, {MAX_ANGLE_1S_DEG}°)"
                );
            }
            let (pos, angle) = medians(&at_1s);
            assert!(
                pos <= MEDIAN_POS_1S_MM && angle <= MEDIAN_ANGLE_1S_DEG,
                "{file}, {name}: median {pos:.2} mm and {angle:.2}° at 1 s \
                 (docs/sim-fidelity.md: 0.20–0.22 mm, 0.06–0.08°)"
            );
            let (pos, _) = medians(&at_3s);
            assert!(
                pos <= MEDIAN_POS_3S_MM,
                "{file}, {name}: median {pos:.2} mm at 3 s (docs/sim-fidelity.md: 0.35–0.36 mm)"
            );
        }
    }
}

#[test]
fn the_true_mass_properties_miss_the_reference() {
    let params = PhysicsParams {
        reference_quirks: false,
        ..PhysicsParams::default()
    };
    for file in FILES {
        let [at_1s, _] = errors(&params, &reference(file));
        let (pos, _) = medians(&at_1s);
        assert!(
            pos > 2.0 * MEDIAN_POS_1S_MM,
            "{file}: median {pos:.2} mm at 1 s without the reference's quirks \
             (docs/sim-fidelity.md: 4.1–4.3 mm)"
        );
    }
}

#[test]
fn a_missing_reference_file_names_the_file_and_how_to_make_it() {
    let msg = format!(
        "{:#}",
        Reference::load("/nonexistent/rollouts.json").err().unwrap()
    );
    assert!(
        msg.contains("/nonexistent/rollouts.json") && msg.contains("reference_rollouts.py"),
        "{msg}"
    );
}
