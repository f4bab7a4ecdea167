//! After the first step, an engine training step allocates nothing, on
//! one thread and on several: the U-Net's and the dynamics model's. The worker threads allocate too if anything
//! does, so this test counts every thread's allocations: a global counter
//! around the system allocator (the project's `CountingAllocator` counts
//! per thread, which would miss the workers).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use ndap_models::dynamics::engine::RolloutLoss;
use ndap_models::dynamics::{DynamicsWeights, Normaliser};
use ndap_models::engine::optim::AdamW;
use ndap_models::engine::pool::{Pool, ShardedLoss};
use ndap_models::engine::{ParamLayout, Trainer};
use ndap_models::kernels::Isa;
use ndap_models::nn::unet::UnetConfig;
use ndap_models::policy::init::new_unet;
use ndap_models::policy::noise::GaussianRng;
use ndap_models::policy::train::OptimOptions;

struct Counting;
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

// SAFETY: forwards to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// The counter is global: the tests take turns.
static SERIAL: Mutex<()> = Mutex::new(());

#[test]
fn training_steps_allocate_nothing_after_the_first() {
    let _turn = SERIAL.lock().unwrap();
    let cfg = UnetConfig {
        down_dims: vec![16, 32],
        step_embed_dim: 16,
        ..UnetConfig::default()
    };
    let batch = 16;
    let (_, vm) = new_unet(&cfg, 1).unwrap();
    let flat = ParamLayout::new(&cfg).from_varmap(&vm).unwrap();
    let mut g = GaussianRng::new(2);
    let s = cfg.horizon * cfg.action_dim;
    let x = g.vec(batch * s);
    let eps = g.vec(batch * s);
    let cond = g.vec(batch * cfg.global_cond_dim);
    let t: Vec<f32> = (0..batch).map(|i| (i * 7 % 100) as f32).collect();
    for threads in [1, 2] {
        let o = OptimOptions {
            batch_size: batch,
            ..OptimOptions::default()
        };
        let mut trainer = Trainer::new(&cfg, flat.clone(), &o, 50, threads, Isa::detect()).unwrap();
        let step = |tr: &mut Trainer, len: usize| {
            tr.step(|b| {
                b.sample[..len * s].copy_from_slice(&x[..len * s]);
                b.target[..len * s].copy_from_slice(&eps[..len * s]);
                b.cond[..len * cfg.global_cond_dim]
                    .copy_from_slice(&cond[..len * cfg.global_cond_dim]);
                b.timestep[..len].copy_from_slice(&t[..len]);
                b.len = len;
            })
            .unwrap()
        };
        step(&mut trainer, batch);
        let before = ALLOCATIONS.load(Ordering::SeqCst);
        let mut last = 0.0;
        for k in 0..20 {
            // A short batch too (the last of a pass), which must not
            // reallocate either.
            last = step(&mut trainer, if k == 7 { batch - 3 } else { batch });
        }
        let allocs = ALLOCATIONS.load(Ordering::SeqCst) - before;
        assert!(last.is_finite());
        assert_eq!(
            allocs, 0,
            "{allocs} allocations in 20 steps on {threads} threads"
        );
    }
    // The counter does see allocations (the test can fail).
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    drop(std::hint::black_box(vec![0u8; 64]));
    assert_eq!(ALLOCATIONS.load(Ordering::SeqCst) - before, 1);
}

#[test]
fn dynamics_training_steps_allocate_nothing_after_the_first() {
    let _turn = SERIAL.lock().unwrap();
    let w = DynamicsWeights::random_init(&[32, 32], Normaliser::identity(), 1);
    let (l, batch) = (4, 12);
    let job = Arc::new(RolloutLoss::new(&w, l, 1.0, 10.0).unwrap());
    let flat = job.layout().flatten(&w).unwrap();
    // A pusher next to the block, pushing it: the gate is open.
    let states: Vec<[f32; 5]> = (0..=l)
        .map(|k| [200.0 + k as f32, 300.0, 0.1, 180.0 + k as f32, 310.0])
        .collect();
    let actions: Vec<[f32; 2]> = (0..l).map(|k| [182.0 + k as f32, 310.0]).collect();
    for threads in [1, 2] {
        let mut pool = Pool::new(
            Arc::clone(&job),
            flat.clone(),
            batch,
            threads,
            Isa::detect(),
        )
        .unwrap();
        let mut adam = AdamW::new(job.params_len(), [0.9, 0.999], 1e-8, 1e-4);
        let mut step = |pool: &mut Pool<RolloutLoss>, len: usize| {
            pool.with_batch(|b| {
                b.len = len;
                for j in 0..len {
                    b.set_row(j, &states, &actions);
                }
            });
            let loss = pool.compute();
            let (mut p, g) = pool.params_and_grads();
            adam.step(1e-3, &mut p, g);
            loss
        };
        step(&mut pool, batch);
        let before = ALLOCATIONS.load(Ordering::SeqCst);
        let mut last = 0.0;
        for k in 0..10 {
            last = step(&mut pool, if k == 5 { batch - 5 } else { batch });
        }
        let allocs = ALLOCATIONS.load(Ordering::SeqCst) - before;
        assert!(last.is_finite() && last > 0.0, "loss {last}");
        assert_eq!(
            allocs, 0,
            "{allocs} allocations in 10 dynamics steps on {threads} threads"
        );
    }
}
