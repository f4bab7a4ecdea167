//! Insert-T: the slot fixture is solid, a misaligned T cannot be pushed into
//! it, an aligned one seats, and the privileged expert (whose lookahead
//! rolls out the fixture too) solves episodes from the task's region in
//! closed loop on the gantry2 stack.

use ndap_config::{Config, ResetDistribution, SHIPPED_GANTRY2_TOML, TaskConfig, TaskName};
use ndap_rt::task::Pose2;
use ndap_rt::task::insertt::{overlap_area, seated};
use ndap_rt::task::pusht::{GOAL_POSE, MM};
use ndap_sim::expert::closed_loop::GantryLoop;
use ndap_sim::expert::{Expert, ExpertParams};
use ndap_sim::physics::{PhysicsParams, PushTWorld};

fn insert_t_config() -> Config {
    let mut c = Config::from_toml_str(SHIPPED_GANTRY2_TOML, "config/gantry2.toml").unwrap();
    c.task = TaskConfig::defaults_for(TaskName::InsertT);
    c.task.reset = ResetDistribution::Region;
    c
}

/// Pushes a T that starts 130 mm short of the goal along the slot's axis
/// (clear of the fixture) and `lateral_mm` off it, straight along the axis
/// at 40 mm/s with the pusher on the bar's middle, until an aligned T would
/// be 2 mm past the face; returns the largest overlap with the fixture (m²)
/// and the end pose.
fn push_along_the_axis(fixture: bool, lateral_mm: f64) -> (f64, Pose2) {
    let physics = PhysicsParams {
        slot_fixture: fixture,
        ..PhysicsParams::default()
    };
    let mut world = PushTWorld::new(&physics);
    let start = GOAL_POSE.compose(&Pose2::new(lateral_mm * MM, -130.0 * MM, 0.0));
    assert_eq!(overlap_area(&start), 0.0);
    // Behind the bar (block y < 0, 1 mm of gap), on its middle.
    let behind = |along: f64| GOAL_POSE.transform_point([lateral_mm * MM, -146.0 * MM + along]);
    world.reset(start, behind(0.0));
    let mut worst: f64 = 0.0;
    for tick in 1..=3350 {
        world.step(behind(tick as f64 * 0.04 * MM));
        worst = worst.max(overlap_area(&world.block_pose()));
    }
    (worst, world.block_pose())
}

/// Contact softness lets a block pressed against the fixture sink in by a
/// fraction of a millimetre: this bounds it (0.3 mm along an 80 mm face).
const CONTACT_OVERLAP: f64 = 25e-6;

#[test]
fn an_aligned_t_seats_and_stops_at_the_face() {
    for lateral in [0.0, 3.0] {
        let (overlap, end) = push_along_the_axis(true, lateral);
        assert!(seated(&end), "{lateral} mm off: not seated: {end:?}");
        assert!(
            overlap < CONTACT_OVERLAP,
            "overlap {:.2} mm²",
            overlap * 1e6
        );
    }
}

#[test]
fn a_misaligned_t_is_stopped_by_the_jaw() {
    // 40 mm off the axis: the stem meets a jaw's face, not the pocket.
    let (overlap, end) = push_along_the_axis(true, 40.0);
    assert!(!seated(&end));
    assert!(
        overlap < CONTACT_OVERLAP,
        "overlap {:.2} mm²",
        overlap * 1e6
    );
    // Without the fixture the same push drives the block through where the
    // jaw would be: the test above really measures the fixture.
    let (free_overlap, _) = push_along_the_axis(false, 40.0);
    assert!(free_overlap > 1e-3, "overlap {:.2} mm²", free_overlap * 1e6);
}

#[test]
fn the_expert_seats_the_t_from_the_region() {
    let c = insert_t_config();
    let physics = PhysicsParams {
        tick_dt: 1.0 / f64::from(c.sim.rate_hz),
        reference_quirks: c.sim.reference_quirks,
        slot_fixture: true,
        ..PhysicsParams::default()
    };
    let mut lp = GantryLoop::new(&c).unwrap();
    for seed in 0..3 {
        let mut e = Expert::new(ExpertParams::default(), &physics, seed);
        let o = lp.run_episode(&mut e, seed, true).unwrap();
        let last = o.trace.last().unwrap();
        assert!(
            seated(&last.block),
            "seed {seed}: not seated after {:.1} s: {:?}",
            o.time,
            last.block
        );
        assert!(
            o.trace
                .iter()
                .all(|t| overlap_area(&t.block) < CONTACT_OVERLAP)
        );
    }
}
