//! Kinematics: FK against hand-computed poses, the Jacobian against finite
//! differences, and reachability of the whole table with the default mount,
//! both by cold solves from the ready pose and by tracking continuous paths.

use nalgebra::{Matrix3, Vector3};
use ndap_rt::kinematics::limits::*;
use ndap_rt::kinematics::panda7::{self, Joints, Panda7Ik, Panda7IkConfig, Panda7Mount};
use ndap_rt::kinematics::{Gantry2, JointLimits, Kinematics, MAX_DOF, TableFrame};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

/// Acceptance thresholds from the brief.
const POS_TOL_M: f64 = 0.5e-3;
const TILT_TOL_RAD: f64 = 0.5 * PI / 180.0;
/// Joints must stay at least this far inside the position limits.
const JOINT_MARGIN_RAD: f64 = 0.05;

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

/// u(φ) = (sin φ, 0, cos φ): a unit vector in the base x–z plane, φ measured
/// from +z toward +x.
fn u(phi: f64) -> Vector3<f64> {
    Vector3::new(phi.sin(), 0.0, phi.cos())
}

/// Hand-derived FK for q1 = q3 = q5 = 0 (the arm in its x–z plane), written
/// from the DH table by composing the planar link directions, independently
/// of the matrix code: joint 2 turns about +y, joints 4 and 6 about −y.
fn planar_flange(q2: f64, q4: f64, q6: f64) -> (Vector3<f64>, Vector3<f64>) {
    let p = Vector3::new(0.0, 0.0, 0.333) + 0.316 * u(q2) + 0.0825 * u(q2 + FRAC_PI_2)
        - 0.0825 * u(q2 - q4 + FRAC_PI_2)
        + 0.384 * u(q2 - q4)
        + 0.088 * u(q2 - q4 - q6 + FRAC_PI_2)
        - 0.107 * u(q2 - q4 - q6);
    let z_axis = -u(q2 - q4 - q6);
    (p, z_axis)
}

#[test]
fn fk_zero_pose() {
    let f = panda7::fk_flange(&[0.0; 7]);
    let p = f.translation.vector;
    // Straight up: 0.333 + 0.316 + 0.384 − 0.107 high, offset 0.088 along x
    // (the ±0.0825 elbow offsets cancel), flange pointing down.
    assert!(
        (p - Vector3::new(0.088, 0.0, 0.926)).norm() < 1e-12,
        "{p:?}"
    );
    let r_expected = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
    assert!(
        (f.rotation.matrix() - r_expected).norm() < 1e-12,
        "{}",
        f.rotation.matrix()
    );
}

#[test]
fn fk_libfranka_ready_pose() {
    // libfranka's "ready" pose; with the Franka Hand (0.1034 m) its O_T_EE is
    // the well-known (0.307, 0, 0.487), so the flange is 0.1034 m higher.
    let q = [
        0.0,
        -FRAC_PI_4,
        0.0,
        -3.0 * FRAC_PI_4,
        0.0,
        FRAC_PI_2,
        FRAC_PI_4,
    ];
    let f = panda7::fk_flange(&q);
    let p = f.translation.vector;
    // By hand: x = −0.316·sin45° + 0.0825·sin45° + 0.384 + 0.088,
    //          z = 0.333 + 0.316·cos45° + 0.0825·cos45° + 0.0825 − 0.107.
    let s = FRAC_PI_4.sin();
    let x = -0.316 * s + 0.0825 * s + 0.384 + 0.088;
    let z = 0.333 + 0.316 * s + 0.0825 * s + 0.0825 - 0.107;
    assert!((p - Vector3::new(x, 0.0, z)).norm() < 1e-12, "{p:?}");
    assert!(close(x, 0.3069, 1e-4) && close(z - 0.1034, 0.4869, 1e-4));
    // q2 − q4 − q6 = 0: flange z straight down; q7 = π/4 turns x by 45°.
    let r = f.rotation.matrix();
    assert!((r.column(2) - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
    let x_axis = Vector3::new(s, -s, 0.0);
    assert!((r.column(0) - x_axis).norm() < 1e-12, "{r}");
}

#[test]
fn fk_joint1_rotates_the_whole_arm() {
    let f = panda7::fk_flange(&[FRAC_PI_2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    let p = f.translation.vector;
    assert!(
        (p - Vector3::new(0.0, 0.088, 0.926)).norm() < 1e-12,
        "{p:?}"
    );
}

#[test]
fn fk_matches_hand_derived_planar_chain() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for _ in 0..200 {
        let q2 = rng.random_range(PANDA7_Q_MIN[1]..PANDA7_Q_MAX[1]);
        let q4 = rng.random_range(PANDA7_Q_MIN[3]..PANDA7_Q_MAX[3]);
        let q6 = rng.random_range(PANDA7_Q_MIN[5]..PANDA7_Q_MAX[5]);
        let q7 = rng.random_range(PANDA7_Q_MIN[6]..PANDA7_Q_MAX[6]);
        let q1 = rng.random_range(PANDA7_Q_MIN[0]..PANDA7_Q_MAX[0]);
        let (p, z) = planar_flange(q2, q4, q6);
        // q7 spins the flange about its own axis (position unchanged); q1
        // turns the whole plane about the base z axis.
        let rz = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), q1);
        let f = panda7::fk_flange(&[q1, q2, 0.0, q4, 0.0, q6, q7]);
        assert!((f.translation.vector - rz * p).norm() < 1e-12);
        assert!((f.rotation.matrix().column(2) - rz * z).norm() < 1e-12);
    }
}

#[test]
fn frames_end_at_the_flange() {
    let q = [0.3, -0.5, 0.2, -2.0, 0.1, 1.7, 0.4];
    let frames = panda7::fk_frames(&q);
    // Frame 1 is the base lifted by d1 and turned by q1.
    let p1 = frames.joints[0].translation.vector;
    assert!((p1 - Vector3::new(0.0, 0.0, 0.333)).norm() < 1e-12);
    // The flange is frame 7 moved 0.107 along its z axis.
    let f7 = frames.joints[6];
    let expected = f7.translation.vector + f7.rotation.matrix().column(2) * 0.107;
    assert!((frames.flange.translation.vector - expected).norm() < 1e-12);
    assert!((frames.flange.rotation.matrix() - f7.rotation.matrix()).norm() < 1e-12);
}

#[test]
fn jacobian_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let h = 1e-6;
    for _ in 0..100 {
        let q: Joints = std::array::from_fn(|i| {
            let m = 0.1;
            rng.random_range(PANDA7_Q_MIN[i] + m..PANDA7_Q_MAX[i] - m)
        });
        let j = panda7::jacobian(&q);
        for i in 0..7 {
            let (mut qp, mut qm) = (q, q);
            qp[i] += h;
            qm[i] -= h;
            let (fp, fm) = (panda7::fk_flange(&qp), panda7::fk_flange(&qm));
            let dp = (fp.translation.vector - fm.translation.vector) / (2.0 * h);
            // Angular velocity from the relative rotation R₊R₋ᵀ ≈ exp([ω]×·2h):
            // its skew part is sin-accurate for tiny angles, unlike the
            // acos-based `scaled_axis()`.
            let dr = (fp.rotation * fm.rotation.inverse()).into_inner();
            let skew = (dr - dr.transpose()) * 0.5;
            let w = Vector3::new(skew[(2, 1)], skew[(0, 2)], skew[(1, 0)]) / (2.0 * h);
            let jv = j.fixed_view::<3, 1>(0, i).into_owned();
            let jw = j.fixed_view::<3, 1>(3, i).into_owned();
            assert!(
                (jv - dp).norm() < 1e-7,
                "joint {} linear: {jv:?} vs {dp:?}",
                i + 1
            );
            assert!(
                (jw - w).norm() < 1e-7,
                "joint {} angular: {jw:?} vs {w:?}",
                i + 1
            );
        }
    }
}

/// Checks one IK result against the brief's acceptance thresholds, measuring
/// the errors independently of the solver's own report.
fn check_solution(mount: &Panda7Mount, q: &Joints, target: [f64; 2], what: &str) {
    let f = mount.flange_in_table(q);
    let p = f.translation.vector;
    let e = Vector3::new(target[0], target[1], mount.flange_height_m) - p;
    assert!(
        e.norm() < POS_TOL_M,
        "{what}: position error {:.3} mm",
        e.norm() * 1e3
    );
    let z = f.rotation.matrix().column(2).into_owned();
    let tilt = z.dot(&-Vector3::z()).clamp(-1.0, 1.0).acos();
    assert!(
        tilt < TILT_TOL_RAD,
        "{what}: tilt {:.3}°",
        tilt.to_degrees()
    );
    let xy = mount.ee_xy_table(q);
    assert!(close(xy[0], target[0], POS_TOL_M) && close(xy[1], target[1], POS_TOL_M));
    for i in 0..7 {
        let m = (q[i] - PANDA7_Q_MIN[i]).min(PANDA7_Q_MAX[i] - q[i]);
        assert!(
            m >= JOINT_MARGIN_RAD,
            "{what}: joint {} only {m:.3} rad inside its limits (q = {q:?})",
            i + 1
        );
    }
}

/// Height above the table of the lowest joint origin (or the flange) that
/// lies over the table's square, `INFINITY` if none does.
fn lowest_joint_over_table(mount: &Panda7Mount, q: &Joints) -> f64 {
    let frames = panda7::fk_frames(q);
    let base = mount.base_in_table();
    frames
        .joints
        .iter()
        .chain(std::iter::once(&frames.flange))
        .map(|f| (base * f).translation.vector)
        .filter(|p| mount.table.contains([p.x, p.y]))
        .map(|p| p.z)
        .fold(f64::INFINITY, f64::min)
}

fn min_margin(q: &Joints) -> f64 {
    (0..7)
        .map(|i| (q[i] - PANDA7_Q_MIN[i]).min(PANDA7_Q_MAX[i] - q[i]))
        .fold(f64::INFINITY, f64::min)
}

/// Solves a grid over the whole workspace (corners included), each point
/// cold from the ready pose.
fn reachability_grid(mount: Panda7Mount, n: usize) -> f64 {
    let mut ik = Panda7Ik::new(mount, Panda7IkConfig::default());
    let t = mount.table;
    let mut worst = f64::INFINITY;
    let mut lowest = f64::INFINITY;
    let mut max_iters = 0;
    for a in 0..n {
        for b in 0..n {
            let xy = [
                t.size_x_m * a as f64 / (n - 1) as f64,
                t.size_y_m * b as f64 / (n - 1) as f64,
            ];
            let mut q = [0.0; 7];
            let r = ik.solve(&mount.q_ready, xy, &mut q);
            let what = format!("grid point {xy:?} (flange {:.3} m)", mount.flange_height_m);
            assert!(r.is_ok() && !r.target_clamped, "{what}: {r:?}");
            assert_eq!(r.joints_at_limit, 0, "{what}");
            assert!(
                r.pos_err_m <= ik.config().pos_tol_m && r.tilt_err_rad <= ik.config().tilt_tol_rad
            );
            check_solution(&mount, &q, xy, &what);
            worst = worst.min(min_margin(&q));
            lowest = lowest.min(lowest_joint_over_table(&mount, &q));
            max_iters = max_iters.max(r.iterations);
        }
    }
    println!(
        "grid {n}×{n}, flange {:.3} m: min joint margin {worst:.3} rad, max iterations {max_iters}, \
         lowest joint origin over the table {lowest:.3} m",
        mount.flange_height_m
    );
    // Collisions are not modelled, but the arm must not dive toward the
    // table: every joint origin over the table stays 0.15 m above it (the
    // pusher tool is the only thing that goes lower).
    assert!(
        lowest >= 0.15,
        "a joint origin only {lowest:.3} m above the table"
    );
    worst
}

#[test]
fn whole_table_is_reachable_from_ready() {
    let m = Panda7Mount::default();
    // The corners are on the grid (both ends of each axis are included).
    let margin = reachability_grid(m, 9);
    assert!(
        margin > 0.2,
        "default mount keeps > 0.2 rad from every limit, got {margin}"
    );
    reachability_grid(m, 33);
}

#[test]
fn whole_table_is_reachable_over_the_configurable_pusher_heights() {
    // The config allows the pusher 0–100 mm above the table.
    for h in [0.0, 0.05, 0.1] {
        reachability_grid(Panda7Mount::default().with_pusher_height_m(h), 17);
    }
}

/// Tracks `path` like the servo loop does: every point seeded with the
/// previous solution, default solver settings. Returns (max iterations, max
/// per-step joint change).
fn track(ik: &mut Panda7Ik, q0: Joints, path: &[[f64; 2]], what: &str) -> (u32, f64) {
    let mount = *ik.mount();
    let mut q = q0;
    let (mut max_iters, mut max_dq) = (0u32, 0.0f64);
    for (k, &xy) in path.iter().enumerate() {
        let mut out = [0.0; 7];
        let r = ik.solve(&q, xy, &mut out);
        let w = format!("{what}, step {k} at {xy:?}");
        assert!(r.is_ok() && r.joints_at_limit == 0, "{w}: {r:?}");
        check_solution(&mount, &out, xy, &w);
        max_iters = max_iters.max(r.iterations);
        for i in 0..7 {
            max_dq = max_dq.max((out[i] - q[i]).abs());
        }
        q = out;
    }
    (max_iters, max_dq)
}

/// A straight segment sampled every `step` metres (end included).
fn segment(path: &mut Vec<[f64; 2]>, a: [f64; 2], b: [f64; 2], step: f64) {
    let len = (b[0] - a[0]).hypot(b[1] - a[1]);
    let n = (len / step).ceil().max(1.0) as usize;
    for k in 1..=n {
        let s = k as f64 / n as f64;
        path.push([a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1])]);
    }
}

#[test]
fn tracks_continuous_paths_over_the_whole_table() {
    let mount = Panda7Mount::default();
    let t = mount.table;
    // 0.5 mm per 1 ms servo cycle = 0.5 m/s, faster than any Push-T motion.
    let step = 0.5e-3;
    let mut ik = Panda7Ik::new(mount, Panda7IkConfig::default());

    // From the ready pose (table centre) out to a corner, then a boustrophedon
    // raster over the table, edges included, 32 mm between lines.
    let mut path = vec![t.centre()];
    segment(&mut path, t.centre(), [0.0, 0.0], step);
    let lines = 16;
    for l in 0..=lines {
        let y = t.size_y_m * l as f64 / lines as f64;
        let (x0, x1) = if l % 2 == 0 {
            (0.0, t.size_x_m)
        } else {
            (t.size_x_m, 0.0)
        };
        let from = *path.last().unwrap();
        segment(&mut path, from, [x0, y], step);
        segment(&mut path, [x0, y], [x1, y], step);
    }
    // The perimeter and both diagonals, the longest straight pushes.
    for corner in [
        [0.0, 0.512],
        [0.0, 0.0],
        [0.512, 0.0],
        [0.512, 0.512],
        [0.0, 0.0],
    ] {
        let from = *path.last().unwrap();
        segment(&mut path, from, corner, step);
    }
    segment(&mut path, [0.0, 0.0], [0.0, 0.512], step);
    segment(&mut path, [0.0, 0.512], [0.512, 0.0], step);
    let (iters, dq) = track(&mut ik, mount.q_ready, &path, "raster");
    println!(
        "raster + perimeter + diagonals: {} points, max {iters} iterations, max joint step {dq:.4} rad",
        path.len()
    );
    // Continuity: no configuration flips while tracking (a 0.5 mm step needs
    // a few mrad; a flip would be a large jump).
    assert!(dq < 0.05, "joint jump {dq} rad between servo cycles");

    // A circle inscribed in the table, twice round, and a small fast one.
    let mut circle: Vec<[f64; 2]> = vec![];
    let c = t.centre();
    for (radius, turns) in [(0.25, 2.0), (0.03, 3.0)] {
        if let Some(&from) = circle.last() {
            segment(&mut circle, from, [c[0] + radius, c[1]], step);
        }
        let n = (2.0 * PI * radius * turns / step) as usize;
        for k in 0..=n {
            let a = 2.0 * PI * turns * k as f64 / n as f64;
            circle.push([c[0] + radius * a.cos(), c[1] + radius * a.sin()]);
        }
    }
    let mut q0 = [0.0; 7];
    assert!(ik.solve(&mount.q_ready, circle[0], &mut q0).is_ok());
    let (iters, dq) = track(&mut ik, q0, &circle, "circle");
    println!(
        "circles: {} points, max {iters} iterations, max joint step {dq:.4} rad",
        circle.len()
    );
    assert!(dq < 0.05);
}

#[test]
fn returning_to_a_point_gives_a_nearby_posture() {
    // Tracking is path dependent (the yaw and the nullspace are free), but
    // the posture term must keep it from drifting: after a full raster the
    // solution at the centre is close to the ready pose.
    let mount = Panda7Mount::default();
    let mut ik = Panda7Ik::new(mount, Panda7IkConfig::default());
    let mut q = mount.q_ready;
    let mut path = vec![];
    segment(&mut path, mount.table.centre(), [0.0, 0.512], 1e-3);
    segment(&mut path, [0.0, 0.512], [0.512, 0.0], 1e-3);
    segment(&mut path, [0.512, 0.0], mount.table.centre(), 1e-3);
    for &xy in &path {
        let mut out = [0.0; 7];
        assert!(ik.solve(&q, xy, &mut out).is_ok());
        q = out;
    }
    // Let the nullspace settle while the target stands still (one servo
    // second).
    for _ in 0..1000 {
        let mut out = [0.0; 7];
        assert!(ik.solve(&q, mount.table.centre(), &mut out).is_ok());
        q = out;
    }
    for (i, (a, b)) in q.iter().zip(&mount.q_ready).enumerate() {
        assert!((a - b).abs() < 0.02, "joint {}: {a} vs {b}", i + 1);
    }
}

#[test]
fn odd_seeds_stay_in_limits_and_cold_solves_recover() {
    let mount = Panda7Mount::default();
    let mut ik = Panda7Ik::new(mount, Panda7IkConfig::default());
    let targets = [[0.0, 0.0], [0.512, 0.512], [0.0, 0.512], [0.256, 0.256]];
    // The zero pose (arm straight up: a singularity, and q4 = 0, q6 = 0 lie
    // outside their limits) and a seed outside every limit. DLS is a local
    // method: from a hyper-extended elbow it can stall against the q4 limit,
    // so it need not converge, but its output must be finite and in limits.
    for seed in [[0.0; 7], [3.0, 2.0, -3.0, 0.5, 3.0, -1.0, 3.0]] {
        for target in targets {
            let mut q = [0.0; 7];
            let r = ik.solve(&seed, target, &mut q);
            assert!(r.input_valid && r.pos_err_m.is_finite(), "{r:?}");
            for i in 0..7 {
                assert!(q[i] >= PANDA7_Q_MIN[i] && q[i] <= PANDA7_Q_MAX[i], "{q:?}");
            }
            // The documented recovery: solve from the ready pose.
            let r = ik.solve_cold(target, &mut q);
            assert!(r.is_ok(), "{r:?}");
            check_solution(&mount, &q, target, "cold solve");
        }
    }
    // libfranka's ready pose, where a real arm usually starts.
    let franka_ready = [
        0.0,
        -FRAC_PI_4,
        0.0,
        -3.0 * FRAC_PI_4,
        0.0,
        FRAC_PI_2,
        FRAC_PI_4,
    ];
    for target in targets {
        let mut q = [0.0; 7];
        let r = ik.solve(&franka_ready, target, &mut q);
        assert!(r.is_ok(), "{target:?}: {r:?}");
        check_solution(&mount, &q, target, "from libfranka ready");
    }
    // Informational: random in-limit seeds.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let n = 500;
    let ok = (0..n)
        .filter(|_| {
            let seed: Joints =
                std::array::from_fn(|i| rng.random_range(PANDA7_Q_MIN[i]..PANDA7_Q_MAX[i]));
            let target = [rng.random_range(0.0..0.512), rng.random_range(0.0..0.512)];
            ik.solve(&seed, target, &mut [0.0; 7]).is_ok()
        })
        .count();
    println!(
        "random in-limit seeds: {ok}/{n} converge within {} iterations",
        ik.config().max_iters
    );
}

#[test]
fn bad_input_is_reported_and_targets_are_clamped() {
    let mut ik = Panda7Ik::default();
    let ready = ik.mount().q_ready;
    let mut out = [9.0; 7];
    let r = ik.solve(&ready, [f64::NAN, 0.1], &mut out);
    assert!(!r.input_valid && !r.is_ok());
    assert_eq!(out, [9.0; 7], "out untouched on invalid input");
    let mut bad_seed = ready;
    bad_seed[3] = f64::INFINITY;
    assert!(!ik.solve(&bad_seed, [0.1, 0.1], &mut out).input_valid);

    // Outside the table: solved for the nearest workspace point, and flagged.
    let mut cfg = *ik.config();
    cfg.max_iters = 200;
    let mut ik = Panda7Ik::new(*ik.mount(), cfg);
    let r = ik.solve(&ready, [-0.3, 0.7], &mut out);
    assert!(r.is_ok() && r.target_clamped, "{r:?}");
    let xy = ik.mount().ee_xy_table(&out);
    assert!(
        close(xy[0], 0.0, 1e-4) && close(xy[1], 0.512, 1e-4),
        "{xy:?}"
    );
}

#[test]
fn iterations_are_bounded() {
    let cfg = Panda7IkConfig {
        max_iters: 3,
        ..Panda7IkConfig::default()
    };
    let mut ik = Panda7Ik::new(Panda7Mount::default(), cfg);
    let mut out = [0.0; 7];
    let r = ik.solve(&ik.mount().q_ready.clone(), [0.0, 0.512], &mut out);
    assert_eq!(r.iterations, 3);
    assert!(!r.converged);
    // Whatever it did is still within limits.
    for i in 0..7 {
        assert!(out[i] > PANDA7_Q_MIN[i] && out[i] < PANDA7_Q_MAX[i]);
    }
}

#[test]
fn mount_geometry_is_consistent() {
    let m = Panda7Mount::default();
    let t = TableFrame::default();
    assert_eq!(m.table, t);
    // The base is off the table: outside the workspace square.
    let [bx, by, _] = m.base_xyz_table_m;
    assert!(!t.contains([bx, by]));
    // Base frame ↔ table frame round trip.
    let p = m.flange_target_base([0.1, 0.4]);
    let back = m.base_in_table() * nalgebra::Point3::from(p);
    assert!((back.coords - Vector3::new(0.1, 0.4, m.flange_height_m)).norm() < 1e-12);
    // The table centre is straight ahead of the base (+x of the base frame).
    let c = m.flange_target_base(t.centre());
    assert!(c.y.abs() < 1e-12 && c.x > 0.0);
    assert!(close(m.flange_height_m, 0.2, 1e-12));
    assert_eq!(panda7::ee_xy_table(&m.q_ready), m.ee_xy_table(&m.q_ready));
}

#[test]
fn limit_tables_are_consistent() {
    for i in 0..7 {
        assert!(PANDA7_Q_MIN[i] < PANDA7_Q_MAX[i]);
        assert!(PANDA7_DQ_MAX[i] > 0.0 && PANDA7_DDQ_MAX[i] > 0.0 && PANDA7_DDDQ_MAX[i] > 0.0);
        assert_eq!(JointLimits::PANDA7.q_min[i], PANDA7_Q_MIN[i]);
        assert_eq!(JointLimits::PANDA7.dddq_max[i], PANDA7_DDDQ_MAX[i]);
    }
    assert_eq!(JointLimits::PANDA7.n_joints, 7);
    assert_eq!(JointLimits::GANTRY2.n_joints, 2);
    assert_eq!(JointLimits::GANTRY2.q_max[..2], GANTRY2_Q_MAX);
    assert_eq!(JointLimits::GANTRY2.q_max[2..], [0.0; MAX_DOF - 2]);
    let ready = Panda7Mount::default().q_ready;
    assert!(min_margin(&ready) > 0.3);
}

#[test]
fn kinematics_enum_dispatches_both_profiles() {
    use ndap_config::RobotProfile;
    for profile in [RobotProfile::Panda7, RobotProfile::Gantry2] {
        let mut k = Kinematics::for_profile(profile);
        assert_eq!(k.n_joints(), profile.n_joints());
        assert_eq!(k.limits().n_joints, profile.n_joints());
        let ready = k.ready();
        let c = k.ee_xy_table(&ready);
        assert!(
            close(c[0], 0.256, 1e-5) && close(c[1], 0.256, 1e-5),
            "{profile:?}: {c:?}"
        );
        let mut q = ready;
        for step in 0..200 {
            let target = [0.256 + 0.0005 * step as f64, 0.256 - 0.0003 * step as f64];
            let mut out = [7.0; MAX_DOF];
            let r = k.solve(&q, target, &mut out);
            assert!(r.is_ok(), "{profile:?}: {r:?}");
            assert!(
                out[k.n_joints()..].iter().all(|&v| v == 0.0),
                "unused entries zeroed"
            );
            let xy = k.ee_xy_table(&out);
            assert!(close(xy[0], target[0], POS_TOL_M) && close(xy[1], target[1], POS_TOL_M));
            q = out;
        }
    }
    let g = Gantry2::default();
    assert_eq!(g.fk(&[0.1, 0.2]), [0.1, 0.2]);
}

#[test]
fn pusher_height_from_config_moves_the_flange_and_the_ready_pose() {
    for h_mm in [0.0, 10.0, 55.0, 100.0] {
        let robot = ndap_config::RobotConfig {
            profile: ndap_config::RobotProfile::Panda7,
            pusher_height_mm: h_mm,
            ..ndap_config::RobotConfig::default()
        };
        let Kinematics::Panda7(ik) = Kinematics::from_config(&robot) else {
            panic!("panda7 expected");
        };
        let m = *ik.mount();
        assert!(close(m.flange_height_m, 0.19 + h_mm * 1e-3, 1e-12));
        let f = m.flange_in_table(&m.q_ready);
        let p = f.translation.vector;
        let want = Vector3::new(0.256, 0.256, m.flange_height_m);
        assert!((p - want).norm() < 1e-6, "{h_mm} mm: ready flange at {p:?}");
        assert!((f.rotation.matrix()[(2, 2)] + 1.0).abs() < 1e-9);
        assert_eq!(m.q_ready[6], FRAC_PI_4);
    }
}
