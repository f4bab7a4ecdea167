//! The allocation-free runtime against the candle model: same numbers
//! (≤ 1e-4 relative), the SE(2) equivariance the features promise, and zero
//! allocations per batched forward pass.

#[path = "dynamics_common/mod.rs"]
mod common;

use ndap_models::dynamics::{
    Backend, BatchDynamics, DynamicsModel, DynamicsRuntime, DynamicsWeights, Normaliser,
};
use ndap_models::kernels::Isa;
use ndap_rt::alloc_count::{CountingAllocator, thread_allocations};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

/// States from real (toy-physics) episodes and random targets near the
/// pusher, so the features cover contact and free motion.
fn batch(n: usize, seed: u64) -> (Vec<[f32; 5]>, Vec<[f32; 2]>, Normaliser) {
    let data = common::collect(seed, 6, 60);
    let norm = Normaliser::fit(&data, &[0, 1, 2, 3, 4, 5]).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let all: Vec<[f32; 5]> = data
        .episodes
        .iter()
        .flat_map(|e| e.states.clone())
        .collect();
    let states: Vec<[f32; 5]> = (0..n).map(|i| all[(i * 7) % all.len()]).collect();
    let actions = states
        .iter()
        .map(|s| {
            [
                s[3] + rng.random_range(-25.0..25.0),
                s[4] + rng.random_range(-25.0..25.0),
            ]
        })
        .collect();
    (states, actions, norm)
}

/// max |got − want| / max |want|, per column, worst column.
fn rel_err<const N: usize>(got: &[[f32; N]], want: &[[f32; N]]) -> f64 {
    (0..N)
        .map(|j| {
            let scale = want
                .iter()
                .map(|r| f64::from(r[j]).abs())
                .fold(1e-6, f64::max);
            let diff = got
                .iter()
                .zip(want)
                .map(|(g, w)| f64::from(g[j] - w[j]).abs())
                .fold(0.0, f64::max);
            diff / scale
        })
        .fold(0.0, f64::max)
}

#[test]
fn the_runtime_matches_candle_within_1e_4_on_both_backends_and_every_path() {
    // 300 rows: not a multiple of any tile height (4, 6, 8); 37 and 50
    // wide: not multiples of any panel width (8, 16, 32); 256: the shipped
    // size.
    for hidden in [vec![256, 256], vec![37, 50, 19]] {
        let (states, actions, norm) = batch(300, 3);
        let w = DynamicsWeights::random_init(&hidden, norm, 5);
        let model = DynamicsModel::from_weights(&w, &candle_core::Device::Cpu).unwrap();
        let want = model.step_rows(&states, &actions).unwrap();
        let runtimes = Isa::available()
            .into_iter()
            .map(|isa| {
                (
                    format!("packed {isa}"),
                    DynamicsRuntime::with_isa(&w, 300, isa),
                )
            })
            .chain([(
                "matrixmultiply".to_string(),
                DynamicsRuntime::with_backend(&w, 300, Backend::Matrixmultiply),
            )]);
        for (backend, mut rt) in runtimes {
            let mut got = vec![[0.0; 5]; 300];
            rt.step_batch(&states, &actions, &mut got);
            // The next state is dominated by the current one; compare the
            // motion (residual) too, where the network's numbers show.
            let motion = |next: &[[f32; 5]]| -> Vec<[f32; 5]> {
                next.iter()
                    .zip(&states)
                    .map(|(n, s)| core::array::from_fn(|j| n[j] - s[j]))
                    .collect()
            };
            let e_state = rel_err(&got, &want);
            let e_motion = rel_err(&motion(&got), &motion(&want));
            assert!(e_state <= 1e-4, "{hidden:?} {backend}: state {e_state}");
            assert!(e_motion <= 1e-4, "{hidden:?} {backend}: motion {e_motion}");
            // A smaller batch through the same buffers gives the same rows.
            let mut few = vec![[0.0; 5]; 7];
            rt.step_batch(&states[..7], &actions[..7], &mut few);
            assert_eq!(&few[..], &got[..7]);
        }
    }
}

#[test]
fn predictions_move_rigidly_with_the_scene() {
    let (states, actions, norm) = batch(64, 4);
    let w = DynamicsWeights::random_init(&[64, 64], norm, 2);
    let mut rt = DynamicsRuntime::new(&w, 64);
    let mut base = vec![[0.0; 5]; 64];
    rt.step_batch(&states, &actions, &mut base);
    let (phi, t) = (2.1f32, [-40.0f32, 75.0]);
    let (sn, c) = phi.sin_cos();
    let mv = |x: f32, y: f32| [c * x - sn * y + t[0], sn * x + c * y + t[1]];
    let move_state = |s: &[f32; 5]| {
        let b = mv(s[0], s[1]);
        let p = mv(s[3], s[4]);
        [b[0], b[1], s[2] + phi, p[0], p[1]]
    };
    let s2: Vec<[f32; 5]> = states.iter().map(move_state).collect();
    let a2: Vec<[f32; 2]> = actions.iter().map(|a| mv(a[0], a[1])).collect();
    let mut moved = vec![[0.0; 5]; 64];
    rt.step_batch(&s2, &a2, &mut moved);
    for (m, b) in moved.iter().zip(&base) {
        let want = move_state(b);
        for j in 0..5 {
            assert!((m[j] - want[j]).abs() < 2e-2, "{m:?} vs {want:?}");
        }
    }
}

#[test]
fn the_packed_runtime_never_allocates_per_call_on_every_path() {
    let (states, actions, norm) = batch(256, 6);
    let w = DynamicsWeights::random_init(&[256, 256], norm, 1);
    for isa in Isa::available() {
        let mut rt = DynamicsRuntime::with_isa(&w, 256, isa);
        assert_eq!(rt.isa(), isa);
        let mut next = vec![[0.0; 5]; 256];
        let mut res = vec![[0.0; 5]; 256];
        rt.step_batch(&states, &actions, &mut next);
        let before = thread_allocations();
        for i in 0..50 {
            let n = 256 - i;
            rt.step_batch(&states[..n], &actions[..n], &mut next[..n]);
            rt.residuals(&states[..n], &actions[..n], &mut res[..n]);
        }
        assert_eq!(
            thread_allocations() - before,
            0,
            "{isa}: allocations in 100 calls"
        );
        assert!(next.iter().flatten().all(|v| v.is_finite()));
    }
}

#[test]
fn matrixmultiply_allocates_on_every_call_which_is_why_the_packed_kernel_exists() {
    // If this starts failing, matrixmultiply stopped allocating its packing
    // buffer per call and `runtime::gemm` could serve the real-time path.
    let (states, actions, norm) = batch(64, 7);
    let w = DynamicsWeights::random_init(&[64, 64], norm, 1);
    let mut rt = DynamicsRuntime::with_backend(&w, 64, Backend::Matrixmultiply);
    let mut next = vec![[0.0; 5]; 64];
    rt.step_batch(&states, &actions, &mut next);
    let before = thread_allocations();
    rt.step_batch(&states, &actions, &mut next);
    assert_eq!(thread_allocations() - before, 3, "one per layer");
}

#[test]
fn a_nan_inside_the_network_reaches_the_output_for_mppi_to_see() {
    // ReLU as max(x, 0) would turn a NaN activation into 0 and hide a
    // broken network; the runtime's activation keeps it.
    let (states, actions, norm) = batch(16, 8);
    let mut w = DynamicsWeights::random_init(&[32, 32], norm, 3);
    w.layers[0].weight[0] = f32::NAN;
    for backend in [Backend::Packed, Backend::Matrixmultiply] {
        let mut rt = DynamicsRuntime::with_backend(&w, 16, backend);
        let mut res = vec![[0.0; 5]; 16];
        rt.residuals(&states, &actions, &mut res);
        assert!(
            res.iter().all(|r| r[3].is_nan() && r[4].is_nan()),
            "{backend:?}: {res:?}"
        );
    }
}
