//! The real-time rule for the runtime U-Net: once constructed, forwards make
//! zero heap allocations (no warm-up forward is needed beyond the one the
//! constructor runs itself), on every kernel path this CPU runs.

use ndap_models::nn::UnetConfig;
use ndap_models::nn::unet::new_f32_cpu;
use ndap_models::runtime::{Isa, UnetRuntime};
use ndap_rt::alloc_count::{CountingAllocator, thread_allocations};

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

#[test]
fn one_hundred_forwards_allocate_nothing() {
    for cfg in [
        UnetConfig::default(),
        UnetConfig {
            down_dims: vec![32, 64],
            horizon: 8,
            ..UnetConfig::default()
        },
    ] {
        let vm = candle_nn::VarMap::new();
        let _model = new_f32_cpu(&cfg, &vm).unwrap();
        for isa in Isa::available() {
            let mut rt = UnetRuntime::from_varmap_isa(&cfg, &vm, isa).unwrap();
            assert_eq!(rt.isa(), isa);
            let n = cfg.horizon * cfg.action_dim;
            let mut x: Vec<f32> = (0..n).map(|i| (i as f32 * 0.37).sin()).collect();
            let c: Vec<f32> = (0..cfg.global_cond_dim)
                .map(|i| (i as f32 * 0.11).cos())
                .collect();
            let mut out = vec![0.0; n];

            let before = thread_allocations();
            for k in 0..100 {
                // Feed the output back so each call does different work.
                rt.forward(&x, (k % 100) as f32, &c, &mut out);
                x.copy_from_slice(&out);
            }
            let allocs = thread_allocations() - before;
            assert!(out.iter().all(|v| v.is_finite()));
            assert_eq!(
                allocs, 0,
                "{isa}: {allocs} allocations in 100 forwards ({cfg:?})"
            );
        }

        // The counter does see allocations on this thread (the test can fail).
        let before = thread_allocations();
        drop(std::hint::black_box(vec![0u8; 64]));
        assert_eq!(thread_allocations() - before, 1);
    }
}
