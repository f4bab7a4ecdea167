//! The servo cycle's IK step: one incremental solve toward a moving
//! table-frame target, seeded with the previous solution, as the loop calls
//! it every cycle (panda7 damped least squares, gantry2 closed form).
//!
//! `cargo bench -p ndap-rt --bench ik` (the servo-cycle context, on the
//! same machine, is `ndap bench latency`'s stage table).

use criterion::{Criterion, criterion_group, criterion_main};
use ndap_config::{RobotConfig, RobotProfile};
use ndap_rt::kinematics::MAX_DOF;
use ndap_rt::profile::{kinematics_for, settle_ik};
use std::hint::black_box;

/// A circle of radius 150 mm around the table centre, 1 kHz steps at
/// 0.5 rad/s: the target moves about 75 µm per cycle, like a GOTO.
fn target(i: u64) -> [f64; 2] {
    let t = i as f64 * 1e-3;
    [
        0.256 + 0.15 * (0.5 * t).cos(),
        0.256 + 0.15 * (0.5 * t).sin(),
    ]
}

fn ik(c: &mut Criterion) {
    for profile in [RobotProfile::Panda7, RobotProfile::Gantry2] {
        let robot = RobotConfig {
            profile,
            ..RobotConfig::default()
        };
        let mut kin = kinematics_for(&robot);
        let mut q: [f64; MAX_DOF] = settle_ik(&mut kin, target(0)).expect("reachable start");
        let mut i = 0u64;
        c.bench_function(&format!("ik/{}/tracking", profile.name()), |b| {
            b.iter(|| {
                i += 1;
                let mut out = q;
                let r = kin.solve(black_box(&q), black_box(target(i)), &mut out);
                q = out;
                black_box(r)
            })
        });
        // From the ready pose to a far target in one solve: the worst single
        // step the loop can be asked for (it converges over later cycles).
        let ready = kin.ready();
        c.bench_function(&format!("ik/{}/far_jump", profile.name()), |b| {
            b.iter(|| {
                let mut out = ready;
                black_box(kin.solve(black_box(&ready), black_box([0.45, 0.07]), &mut out))
            })
        });
    }
}

criterion_group!(benches, ik);
criterion_main!(benches);
