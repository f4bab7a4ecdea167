//! The candle sampler must not keep an autograd graph across its steps:
//! with trainable weights (a VarMap's variables) every op records its
//! inputs, and a DDPM-100 sample at batch 464 once grew to 23 GB. This
//! test tracks the bytes alive on the heap during a 100-step sample.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicI64, Ordering};

use candle_core::{Device, Tensor};
use ndap_models::nn::unet::UnetConfig;
use ndap_models::policy::init::new_unet;
use ndap_models::policy::noise::GaussianRng;
use ndap_models::policy::reference::sample;
use ndap_models::policy::{NoiseSchedule, SamplerSpec, ScheduleSpec};

struct Live;
static LIVE: AtomicI64 = AtomicI64::new(0);
static PEAK: AtomicI64 = AtomicI64::new(0);

fn grew(by: i64) {
    let now = LIVE.fetch_add(by, Ordering::SeqCst) + by;
    PEAK.fetch_max(now, Ordering::SeqCst);
}

// SAFETY: forwards to the system allocator; only tracks live bytes.
unsafe impl GlobalAlloc for Live {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        grew(l.size() as i64);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        grew(-(l.size() as i64));
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        grew(l.size() as i64);
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        grew(n as i64 - l.size() as i64);
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Live = Live;

#[test]
fn a_hundred_step_ddpm_sample_keeps_no_graph_alive() {
    let cfg = UnetConfig {
        down_dims: vec![16, 32],
        step_embed_dim: 16,
        ..UnetConfig::default()
    };
    let (net, _weights) = new_unet(&cfg, 0).unwrap();
    let schedule = NoiseSchedule::new(&ScheduleSpec::default());
    let spec = SamplerSpec::ddpm(100);
    let b = 8;
    let cond = Tensor::zeros(
        (b, cfg.global_cond_dim),
        candle_core::DType::F32,
        &Device::Cpu,
    )
    .unwrap();
    let mut rng = GaussianRng::new(1);
    // One forward's worth of memory, measured: the budget's unit.
    let before = LIVE.load(Ordering::SeqCst);
    PEAK.store(before, Ordering::SeqCst);
    let one = sample(&net, &schedule, &SamplerSpec::ddim(100, 1), &cond, &mut rng).unwrap();
    let one_step_peak = PEAK.load(Ordering::SeqCst) - before;
    drop(one);

    let before = LIVE.load(Ordering::SeqCst);
    PEAK.store(before, Ordering::SeqCst);
    let z = sample(&net, &schedule, &spec, &cond, &mut rng).unwrap();
    let peak = PEAK.load(Ordering::SeqCst) - before;
    let held = LIVE.load(Ordering::SeqCst) - before;
    assert_eq!(z.dims(), &[b, cfg.horizon, cfg.action_dim]);
    eprintln!("one step peak {one_step_peak} B; 100 steps: peak {peak} B, held {held} B");
    // With the graph kept, the held bytes grow with every step (≈ 100×
    // one step's activations); without it, a sample holds its own data.
    assert!(
        held < one_step_peak,
        "the sample holds {held} B (one step peaks at {one_step_peak} B)"
    );
    assert!(
        peak < 4 * one_step_peak,
        "peak {peak} B over 100 steps, one step peaks at {one_step_peak} B"
    );
}
