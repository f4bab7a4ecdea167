//! The ruckig shim (`ndap_rt::smoothing::Smoother<7>`) under criterion: one
//! servo-cycle update (`update` + `pass_to_input`), 7-DoF, dt = 1 ms, Panda
//! limits, in the two regimes that bracket the real loop.
//!
//! `cargo bench -p ndap-rt --bench ruckig_criterion`. For tails
//! (p99/p99.9), allocation counts and the comparison with the `ruckig`
//! crate's own wrapper, see `--bench ruckig_shim`.

use criterion::{Criterion, criterion_group, criterion_main};
use ndap_rt::smoothing::{Smoother, SmoothingInput, SmoothingOutput};
use std::hint::black_box;

const N: usize = 7;
const DT: f64 = 0.001;
const V: [f64; N] = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61];
const A: [f64; N] = [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0];
const J: [f64; N] = [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0];
const START: [f64; N] = [0.0, -0.4, 0.0, -2.0, 0.0, 1.6, 0.8];

/// A target that moves a little every cycle (`retarget`) or jumps every
/// 200 cycles (`tracking`).
fn target(k: usize, every_cycle: bool) -> [f64; N] {
    let mut p = START;
    let phase = if every_cycle { k } else { k / 200 * 200 } as f64 * DT;
    for (d, x) in p.iter_mut().enumerate() {
        *x += 0.3 * (2.0 * phase + d as f64).sin();
    }
    p
}

fn shim(c: &mut Criterion) {
    for (name, every_cycle) in [("tracking", false), ("retarget", true)] {
        let mut otg = Smoother::<N>::new(DT).expect("create the shim");
        let mut input = SmoothingInput::at_rest(START, V, A, J);
        let mut output = SmoothingOutput::default();
        let mut k = 0usize;
        c.bench_function(&format!("ruckig_shim/7dof/{name}"), |b| {
            b.iter(|| {
                k += 1;
                input.target_position = target(k, every_cycle);
                let status = otg.update(&input, &mut output);
                output.pass_to_input(&mut input);
                black_box(status.is_ok())
            })
        });
    }
}

criterion_group!(benches, shim);
criterion_main!(benches);
