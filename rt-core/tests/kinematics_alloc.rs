//! Proves that IK solves never allocate. A separate test binary, because the
//! counting allocator has to be *the* global allocator of the process.

use ndap_rt::alloc_count::{CountingAllocator, thread_allocations};
use ndap_rt::kinematics::panda7::{self, Panda7Ik};
use ndap_rt::kinematics::{Kinematics, MAX_DOF};

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

/// A moving target over the table: a Lissajous figure, 0.5 mm per cycle or
/// so, like the set-points the servo loop interpolates from an action chunk.
fn target(k: usize) -> [f64; 2] {
    let t = k as f64 * 1e-3;
    [
        0.256 + 0.24 * (1.3 * t).sin(),
        0.256 + 0.24 * (0.7 * t).cos(),
    ]
}

#[test]
fn panda7_ik_makes_zero_allocations() {
    let mut ik = Panda7Ik::default();
    let mut q = ik.mount().q_ready;
    let mut out = [0.0; 7];
    // Warm-up: anything lazily initialised (thread locals, the test harness'
    // own bookkeeping) happens here, outside the measured window.
    let _ = ik.solve(&q, target(0), &mut out);
    q = out;

    // The counter is live (a broken counter would make this test vacuous).
    let probe = thread_allocations();
    drop(std::hint::black_box(vec![1u8; 16]));
    assert!(
        thread_allocations() > probe,
        "counting allocator not installed"
    );

    let before = thread_allocations();
    let mut iterations = 0u64;
    for k in 1..20_000 {
        let r = ik.solve(&q, target(k), &mut out);
        assert!(r.is_ok());
        iterations += u64::from(r.iterations);
        q = out;
    }
    // Cold solves across the table and the FK/Jacobian entry points too.
    let ready = ik.mount().q_ready;
    for xy in [[0.0, 0.0], [0.512, 0.512], [0.0, 0.512], [0.512, 0.0]] {
        let _ = ik.solve(&ready, xy, &mut out);
        let _ = panda7::jacobian(&out);
        let _ = panda7::fk_frames(&out);
        let _ = ik.mount().ee_xy_table(&out);
    }
    // Invalid input takes the early-return path.
    let _ = ik.solve(&[f64::NAN; 7], [0.1, 0.1], &mut out);
    let after = thread_allocations();
    assert_eq!(after - before, 0, "IK allocated {} times", after - before);
    assert!(iterations > 0);
}

#[test]
fn kinematics_enum_makes_zero_allocations() {
    for profile in [
        ndap_config::RobotProfile::Panda7,
        ndap_config::RobotProfile::Gantry2,
    ] {
        let mut k = Kinematics::for_profile(profile);
        let mut q = k.ready();
        let mut out = [0.0; MAX_DOF];
        let _ = k.solve(&q, target(0), &mut out);
        let before = thread_allocations();
        for i in 1..5_000 {
            let r = k.solve(&q, target(i), &mut out);
            assert!(r.is_ok());
            let _ = k.ee_xy_table(&out);
            let _ = k.limits();
            q = out;
        }
        let after = thread_allocations();
        assert_eq!(
            after - before,
            0,
            "{profile:?}: {} allocations",
            after - before
        );
    }
}
