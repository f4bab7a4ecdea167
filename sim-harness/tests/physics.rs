//! Behaviour of the Push-T physics world: pushes move the block the way they
//! should, nothing moves without contact (quasi-static), walls hold, and the
//! simulation is bit-for-bit deterministic, across `reset` and `Clone` too.

use ndap_rt::task::Pose2;
use ndap_rt::task::pusht::{MM, PUSHER_RADIUS, distance_to_block};
use ndap_sim::physics::{PhysicsParams, PushTWorld};

const TICK: f64 = 1e-3;

/// Drives the pusher in a straight line from its current position to `to`
/// at `speed` (m/s), then holds it for `hold_s` seconds.
fn push_line(world: &mut PushTWorld, to: [f64; 2], speed: f64, hold_s: f64) {
    let from = world.pusher_xy();
    let len = (to[0] - from[0]).hypot(to[1] - from[1]);
    let n = (len / (speed * TICK)).ceil().max(1.0) as usize;
    for i in 1..=n {
        let f = i as f64 / n as f64;
        world.step([
            from[0] + f * (to[0] - from[0]),
            from[1] + f * (to[1] - from[1]),
        ]);
    }
    for _ in 0..(hold_s / TICK).round() as usize {
        world.step(to);
    }
}

/// A world with the block at `block` (stem up when θ = 0) and the pusher at `pusher`.
fn world_at(block: Pose2, pusher: [f64; 2]) -> PushTWorld {
    let mut w = PushTWorld::new(&PhysicsParams::default());
    w.reset(block, pusher);
    w
}

#[test]
fn centred_push_translates_the_block_along_the_push() {
    // Block at θ = 0: the bar's outer edge is the line y = 0.200 for
    // x ∈ [0.196, 0.316]. The pusher starts 5 mm below it, on the symmetry
    // axis, and pushes straight up by 50 mm at 0.1 m/s.
    let start = Pose2::new(0.256, 0.200, 0.0);
    let mut w = world_at(start, [0.256, 0.200 - PUSHER_RADIUS - 0.005]);
    push_line(&mut w, [0.256, 0.200 - PUSHER_RADIUS + 0.045], 0.1, 0.2);
    let end = w.block_pose();
    // 50 mm of pusher travel minus the 5 mm gap: the block moves 45 mm up.
    assert!(
        (end.y - start.y - 0.045).abs() < 0.5 * MM,
        "dy = {}",
        end.y - start.y
    );
    assert!(
        (end.x - start.x).abs() < 0.1 * MM,
        "dx = {}",
        end.x - start.x
    );
    assert!((end.theta - start.theta).abs() < 1e-3, "dθ = {}", end.theta);
    // The pusher ends in contact with the bar, not inside it.
    let d = distance_to_block(&end, w.pusher_xy());
    assert!(
        (d - PUSHER_RADIUS).abs() < 0.3 * MM,
        "pusher-block distance {d}"
    );
}

#[test]
fn off_centre_push_rotates_the_block_the_right_way() {
    // Pushing the bar upwards 40 mm right of the centre of gravity gives a
    // positive (counter-clockwise) torque, and the block still moves up.
    let start = Pose2::new(0.256, 0.200, 0.0);
    let mut w = world_at(start, [0.296, 0.200 - PUSHER_RADIUS - 0.003]);
    push_line(&mut w, [0.296, 0.250], 0.1, 0.1);
    let end = w.block_pose();
    assert!(end.theta > 0.05, "θ = {}", end.theta);
    assert!(end.y > start.y + 0.02, "dy = {}", end.y - start.y);
}

/// The block's centre of gravity (reference: body (0, 45) mm) in the table frame.
fn cog(p: &Pose2) -> [f64; 2] {
    p.transform_point([0.0, 0.045])
}

/// Pushes the bar's outer face (normal −y) up by 30 mm while the pusher also
/// slides 10 mm along +x, with the contact point moving symmetrically about
/// the centre of gravity. Returns (start, end) poses.
fn sliding_push(params: &PhysicsParams) -> (Pose2, Pose2) {
    let start = Pose2::new(0.256, 0.200, 0.0);
    let mut w = PushTWorld::new(params);
    w.reset(start, [0.251, 0.200 - PUSHER_RADIUS - 0.002]);
    let start = w.block_pose();
    push_line(&mut w, [0.261, 0.200 - PUSHER_RADIUS + 0.028], 0.1, 0.1);
    (start, w.block_pose())
}

#[test]
fn frictionless_contact_pushes_only_along_the_face_normal() {
    let (start, end) = sliding_push(&PhysicsParams::default());
    let (c0, c1) = (cog(&start), cog(&end));
    // 30 mm of pusher travel in y minus the 2 mm gap.
    assert!(
        (c1[1] - c0[1] - 0.028).abs() < 0.5 * MM,
        "dy = {}",
        c1[1] - c0[1]
    );
    // The 10 mm of sliding in x does not drag the block (friction 0, as in
    // the reference).
    assert!((c1[0] - c0[0]).abs() < 0.5 * MM, "dx = {}", c1[0] - c0[0]);
    assert!(
        end.angle_error(&start) < 0.02,
        "dθ = {}",
        end.theta - start.theta
    );

    // With friction the same motion drags the block along x.
    let rough = PhysicsParams {
        pusher_friction: 1.0,
        ..PhysicsParams::default()
    };
    let (start, end) = sliding_push(&rough);
    let dx = cog(&end)[0] - cog(&start)[0];
    assert!(dx > 2.0 * MM, "friction should drag the block: dx = {dx}");
}

#[test]
fn block_is_quasi_static_without_contact() {
    let mut w = world_at(Pose2::new(0.256, 0.200, 0.3), [0.256, 0.100]);
    // Poses are stored in f32 by rapier: compare with what reset stored.
    let start = w.block_pose();
    // A pusher moving around far from the block: nothing moves, bit for bit.
    push_line(&mut w, [0.400, 0.080], 0.3, 0.0);
    push_line(&mut w, [0.100, 0.060], 0.3, 0.5);
    assert_eq!(w.block_pose(), start);

    // Push it, then pull the pusher away: the block stops the moment contact
    // ends (the reference wipes velocity every substep) and stays put.
    let mut w = world_at(
        Pose2::new(0.256, 0.200, 0.3),
        [0.256, 0.200 - PUSHER_RADIUS - 0.002],
    );
    push_line(&mut w, [0.256, 0.215], 0.3, 0.0);
    push_line(&mut w, [0.256, 0.100], 0.3, 0.0);
    let after = w.block_pose();
    assert!(after.distance(&start) > 0.01, "the push moved the block");
    push_line(&mut w, [0.100, 0.100], 0.3, 1.0);
    assert_eq!(w.block_pose(), after);
    let (v, omega) = w.block_velocity();
    assert_eq!((v, omega), ([0.0, 0.0], 0.0));
}

#[test]
fn without_the_velocity_wipe_the_block_keeps_sliding() {
    // The contrast that shows the wipe is what makes contact quasi-static.
    let params = PhysicsParams {
        wipe_velocity: false,
        ..PhysicsParams::default()
    };
    let start = Pose2::new(0.256, 0.200, 0.0);
    let mut w = PushTWorld::new(&params);
    w.reset(start, [0.256, 0.200 - PUSHER_RADIUS - 0.002]);
    push_line(&mut w, [0.256, 0.215], 0.3, 0.0);
    push_line(&mut w, [0.100, 0.100], 1.0, 0.0);
    let released = w.block_pose();
    push_line(&mut w, [0.100, 0.100], 0.3, 0.3);
    assert!(
        w.block_pose().y > released.y + 0.01,
        "momentum carried it on"
    );
}

/// The T's convex-hull corners (table frame) at `pose`.
fn hull(pose: &Pose2) -> [[f64; 2]; 6] {
    [
        [-0.060, 0.0],
        [0.060, 0.0],
        [0.060, 0.030],
        [0.015, 0.120],
        [-0.015, 0.120],
        [-0.060, 0.030],
    ]
    .map(|p| pose.transform_point(p))
}

#[test]
fn wall_stops_the_block() {
    // θ = −π/2: the stem points to +x and the bar's outer face (the body
    // origin's edge) faces the left wall, whose inner face is at x = 7 mm.
    // Push the stem's tip straight at the wall through the centre of gravity
    // (no torque), on a path that would put the bar 2 mm inside the wall:
    // the wall must hold the block and the pusher give way instead.
    let start = Pose2::new(0.150, 0.256, -core::f64::consts::FRAC_PI_2);
    let tip_x = 0.150 + 0.120;
    let mut w = world_at(start, [tip_x + PUSHER_RADIUS + 0.002, 0.256]);
    let end_x = 0.007 - 0.002 + 0.120 + PUSHER_RADIUS;
    push_line(&mut w, [end_x, 0.256], 0.1, 0.5);
    let end = w.block_pose();
    let min_x = hull(&end)
        .iter()
        .map(|p| p[0])
        .fold(f64::INFINITY, f64::min);
    assert!(
        min_x > 0.007 - 0.5 * MM,
        "block entered the wall: min x {min_x}"
    );
    assert!(
        min_x < 0.007 + 0.5 * MM,
        "block did not reach the wall: min x {min_x}"
    );
    assert!(
        end.angle_error(&start) < 0.01,
        "dθ = {}",
        end.theta - start.theta
    );
}

#[test]
fn random_pushing_never_leaves_the_table() {
    // A seeded random walk of the pusher over most of the table for 20 s:
    // the block bumps into walls and corners but stays inside them.
    let mut w = world_at(Pose2::new(0.256, 0.256, 0.7), [0.1, 0.1]);
    let mut state: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut rand = move || {
        // xorshift64*: deterministic and dependency-free.
        state ^= state >> 12;
        state ^= state << 25;
        state ^= state >> 27;
        (state.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut worst: f64 = 0.0;
    for _ in 0..80 {
        // Targets keep the pusher ≥ 48 mm from the wall faces (as in the
        // fidelity data), alternating with passes through the block.
        let b = w.block_pose();
        let target = if rand() < 0.5 {
            [0.055 + 0.402 * rand(), 0.055 + 0.402 * rand()]
        } else {
            let c = b.transform_point([0.0, 0.045]);
            [c[0].clamp(0.055, 0.457), c[1].clamp(0.055, 0.457)]
        };
        push_line(&mut w, target, 0.05 + 0.25 * rand(), 0.0);
        for p in hull(&w.block_pose()) {
            let pen = (0.007 - p[0])
                .max(p[0] - 0.504)
                .max(0.007 - p[1])
                .max(p[1] - 0.504);
            worst = worst.max(pen);
        }
    }
    assert!(
        worst < 2.0 * MM,
        "block sank {:.2} mm into a wall",
        worst / MM
    );
}

/// Runs a fixed pusher script and returns the block pose bits at every tick.
fn scripted_run(w: &mut PushTWorld, ticks: usize) -> Vec<[u64; 3]> {
    let mut out = Vec::with_capacity(ticks);
    for i in 0..ticks {
        let t = i as f64 * TICK;
        // Approach from below and sweep sideways through the block.
        let p = [0.256 + 0.06 * (1.7 * t).sin(), 0.150 + 0.05 * t];
        w.step(p);
        let b = w.block_pose();
        out.push([b.x.to_bits(), b.y.to_bits(), b.theta.to_bits()]);
    }
    out
}

#[test]
fn deterministic_bit_for_bit() {
    let start = Pose2::new(0.256, 0.220, 0.4);
    let mut a = world_at(start, [0.256, 0.150]);
    let mut b = world_at(start, [0.256, 0.150]);
    let ra = scripted_run(&mut a, 3000);
    let rb = scripted_run(&mut b, 3000);
    assert_eq!(ra, rb);
    // The script did move the block (otherwise the test proves little).
    let last = a.block_pose();
    assert!(
        last.distance(&start) > 0.02,
        "block moved {}",
        last.distance(&start)
    );

    // A world that ran another episode first, then was reset, replays the
    // same episode identically.
    let mut c = world_at(Pose2::new(0.1, 0.4, -1.0), [0.3, 0.3]);
    scripted_run(&mut c, 500);
    c.reset(start, [0.256, 0.150]);
    assert_eq!(scripted_run(&mut c, 3000), ra);
}

#[test]
fn clone_continues_identically() {
    let start = Pose2::new(0.256, 0.220, 0.4);
    let mut a = world_at(start, [0.256, 0.150]);
    // Run into contact so the clone carries live contacts and warm starts.
    let ra_head = scripted_run(&mut a, 1500);
    assert!(a.block_pose().distance(&start) > 0.005);
    let mut b = a.clone();
    // Continue both with the same script (continuing in time).
    let tail = |w: &mut PushTWorld| {
        let mut out = Vec::new();
        for i in 1500..3000 {
            let t = i as f64 * TICK;
            w.step([0.256 + 0.06 * (1.7 * t).sin(), 0.150 + 0.05 * t]);
            let p = w.block_pose();
            out.push([p.x.to_bits(), p.y.to_bits(), p.theta.to_bits()]);
        }
        out
    };
    let ta = tail(&mut a);
    let tb = tail(&mut b);
    assert_eq!(ta, tb);
    // And the clone's future equals an uninterrupted run's.
    let mut fresh = world_at(start, [0.256, 0.150]);
    let full = scripted_run(&mut fresh, 3000);
    assert_eq!(&full[..1500], &ra_head[..]);
    assert_eq!(&full[1500..], &tb[..]);
}

#[test]
fn reset_places_block_and_pusher() {
    let mut w = PushTWorld::new(&PhysicsParams::default());
    assert_eq!(w.block_pose().x as f32, 0.256);
    w.reset(Pose2::new(0.1, 0.2, 2.5), [0.4, 0.45]);
    let p = w.block_pose();
    assert!((p.x - 0.1).abs() < 1e-7 && (p.y - 0.2).abs() < 1e-7 && (p.theta - 2.5).abs() < 1e-12);
    let q = w.pusher_xy();
    assert!((q[0] - 0.4).abs() < 1e-7 && (q[1] - 0.45).abs() < 1e-7);
    assert_eq!(w.tick(), 0);
}

#[test]
fn substepping_runs_rapier_every_nth_tick() {
    let params = PhysicsParams {
        ticks_per_step: 10,
        ..PhysicsParams::default()
    };
    let start = Pose2::new(0.256, 0.200, 0.0);
    let mut w = PushTWorld::new(&params);
    w.reset(start, [0.256, 0.200 - PUSHER_RADIUS - 0.001]);
    // The pusher only moves in the physics world on every 10th tick.
    for _ in 0..9 {
        w.step([0.256, 0.190]);
    }
    assert!((w.pusher_xy()[1] - (0.200 - PUSHER_RADIUS - 0.001)).abs() < 1e-7);
    w.step([0.256, 0.190]);
    assert!((w.pusher_xy()[1] - 0.190).abs() < 1e-7);
    // Same push as the 1 kHz test, same outcome within a millimetre.
    push_line(&mut w, [0.256, 0.200 - PUSHER_RADIUS + 0.045], 0.1, 0.2);
    let dy = w.block_pose().y - start.y;
    assert!((dy - 0.045).abs() < 1.0 * MM, "dy = {dy}");
}

#[test]
fn invalid_parameters_are_rejected_with_the_field_name() {
    let bad = PhysicsParams {
        tick_dt: 0.0,
        ..PhysicsParams::default()
    };
    let e = PushTWorld::try_new(&bad)
        .err()
        .expect("tick_dt = 0 must be rejected");
    assert_eq!(e.field, "tick_dt");
    assert!(e.to_string().contains("tick_dt"), "{e}");
    let bad = PhysicsParams {
        pusher_friction: f64::NAN,
        ..PhysicsParams::default()
    };
    assert_eq!(bad.validate().unwrap_err().field, "pusher_friction");
    assert!(PhysicsParams::default().validate().is_ok());
    let mut p = PhysicsParams::default();
    assert!(p.set("ticks_per_step", "10").is_ok());
    assert_eq!(p.ticks_per_step, 10);
    assert!(p.set("no_such_knob", "1").is_err());
    assert!(p.set("reference_quirks", "maybe").is_err());
}

#[test]
fn a_push_and_its_mirror_image_end_in_mirrored_poses() {
    // The policy's mirror augmentation (models/src/augment.rs) assumes the
    // physics is symmetric across the goal's stem axis
    // (rt-core/src/task/mirror.rs). An off-centre push that turns the block
    // and its reflection must end in reflected poses.
    use ndap_rt::task::mirror::{mirror_point, mirror_pose};
    // Block at θ = 0 (bar's outer edge on y = 0.200, x ∈ [0.196, 0.316]);
    // the pusher pushes up 30 mm left of the symmetry axis, then sideways.
    let start = Pose2::new(0.256, 0.200, 0.0);
    let pusher = [0.226, 0.200 - PUSHER_RADIUS - 0.005];
    let path = [[0.226, 0.240], [0.236, 0.260]];
    let mut a = world_at(start, pusher);
    let mut b = world_at(mirror_pose(&start), mirror_point(pusher));
    for to in path {
        push_line(&mut a, to, 0.1, 0.1);
        push_line(&mut b, mirror_point(to), 0.1, 0.1);
    }
    let (ea, eb) = (a.block_pose(), b.block_pose());
    assert!(
        (ea.x - start.x).hypot(ea.y - start.y) > 20.0 * MM && (ea.theta - start.theta).abs() > 0.1,
        "the push must move and turn the block: {start:?} -> {ea:?}"
    );
    let want = mirror_pose(&ea);
    let d_mm = (eb.x - want.x).hypot(eb.y - want.y) / MM;
    let d_deg = (eb.theta - want.theta).to_degrees().abs();
    assert!(
        d_mm < 0.05 && d_deg < 0.05,
        "mirror image ended {d_mm:.3} mm / {d_deg:.3}° from the mirrored pose ({eb:?} vs {want:?})"
    );
}
