//! The dynamics model at inference time: K states and actions in, K next
//! states out, on buffers allocated once in [`DynamicsRuntime::new`].
//!
//! All K samples go through one matrix product per layer, so MPPI's
//! 256-sample batch makes 256-row products that keep the SIMD units busy
//! (one sample at a time would be 256 matrix-vector products, bound by
//! memory). The feature transform and the residual decoding are the same
//! functions training uses ([`super::features`]).

use super::features::{FEAT_DIM, OUT_DIM, decode_cs, features_cs, may_touch};
use super::file::DynamicsWeights;
use super::kernel::{PackedLinear, padded};
use crate::kernels::{Isa, edge_tile_note};
use crate::obs::{ACTION_DIM, STATE_DIM};
use crate::runtime::gemm;

/// A batched one-step model: what MPPI rolls out. The learned model
/// implements it, and so can an analytic model in tests.
pub trait BatchDynamics: Send {
    /// The largest batch [`Self::step_batch`] accepts.
    fn capacity(&self) -> usize;
    /// `next[i]` = the state one 10 Hz step after `states[i]` under
    /// `actions[i]`, for `i < states.len()`. Must not allocate.
    ///
    /// # Panics
    /// If the slices differ in length or exceed the capacity.
    fn step_batch(
        &mut self,
        states: &[[f32; STATE_DIM]],
        actions: &[[f32; ACTION_DIM]],
        next: &mut [[f32; STATE_DIM]],
    );
    /// Floating-point operations per sample step (for throughput reports;
    /// 0 when unknown).
    fn flops_per_sample_step(&self) -> u64 {
        0
    }
}

/// Which matrix product runs the layers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// [`super::kernel::PackedLinear`]: pre-packed weights, no allocation.
    Packed,
    /// `runtime::gemm::sgemm_bt` (matrixmultiply): **allocates one packing
    /// buffer per layer per call**; kept to compare against, never for the
    /// real-time path.
    Matrixmultiply,
}

struct Layer {
    packed: PackedLinear,
    /// `[out × in]` as stored, for the matrixmultiply backend.
    weight: Vec<f32>,
    bias: Vec<f32>,
}

/// The learned dynamics on preallocated buffers.
pub struct DynamicsRuntime {
    layers: Vec<Layer>,
    backend: Backend,
    in_mean: [f32; FEAT_DIM],
    in_inv_std: [f32; FEAT_DIM],
    out_mean: [f32; OUT_DIM],
    out_std: [f32; OUT_DIM],
    capacity: usize,
    /// Normalised features, `capacity × FEAT_STRIDE`.
    feat: Vec<f32>,
    /// Ping-pong activations, `capacity × stride`.
    h: [Vec<f32>; 2],
    /// (cos θ, sin θ) per sample, shared by the features and the decoding.
    trig: Vec<[f32; 2]>,
    /// Per sample: can the pusher touch the block this step (the contact
    /// gate of [`super::features`])?
    touch: Vec<bool>,
    /// Dense input and output rows for [`Backend::Matrixmultiply`] (empty
    /// otherwise).
    mm_scratch: [Vec<f32>; 2],
    flops: u64,
}

/// Row stride of the feature buffer (6 features, padded to 8 floats).
const FEAT_STRIDE: usize = 8;

impl DynamicsRuntime {
    /// Builds the runtime for batches of up to `capacity` samples, on the
    /// allocation-free [`Backend::Packed`] kernels.
    pub fn new(weights: &DynamicsWeights, capacity: usize) -> Self {
        Self::with_backend(weights, capacity, Backend::Packed)
    }

    /// # Panics
    /// If `capacity` is 0 or the weights' shapes are inconsistent (a loaded
    /// file has been checked already).
    pub fn with_backend(weights: &DynamicsWeights, capacity: usize, backend: Backend) -> Self {
        Self::build(weights, capacity, backend, Isa::detect())
    }

    /// [`Backend::Packed`] on `isa`'s kernels (tests and benches force each
    /// path this CPU runs).
    pub fn with_isa(weights: &DynamicsWeights, capacity: usize, isa: Isa) -> Self {
        Self::build(weights, capacity, Backend::Packed, isa)
    }

    fn build(weights: &DynamicsWeights, capacity: usize, backend: Backend, isa: Isa) -> Self {
        assert!(capacity > 0, "capacity must be positive");
        let n = &weights.meta.normaliser;
        let arr = |v: &[f32]| -> [f32; FEAT_DIM] { v.try_into().expect("FEAT_DIM columns") };
        let out = |v: &[f32]| -> [f32; OUT_DIM] { v.try_into().expect("OUT_DIM columns") };
        let layers: Vec<Layer> = weights
            .layers
            .iter()
            .map(|l| Layer {
                packed: PackedLinear::with_isa(isa, l.in_dim, l.out_dim, &l.weight, &l.bias),
                weight: l.weight.clone(),
                bias: l.bias.clone(),
            })
            .collect();
        assert!(
            layers
                .first()
                .is_some_and(|l| l.packed.in_dim() == FEAT_DIM)
                && layers.last().is_some_and(|l| l.packed.out_dim() == OUT_DIM)
        );
        if backend == Backend::Packed {
            let hidden: Vec<usize> = layers[..layers.len() - 1]
                .iter()
                .map(|l| l.packed.out_dim())
                .collect();
            if let Some(note) = edge_tile_note(isa, "dynamics MLP hidden layers", &hidden) {
                eprintln!("{note}");
            }
        }
        let stride = layers
            .iter()
            .map(|l| padded(l.packed.out_dim()))
            .max()
            .unwrap_or(0);
        let flops = 2 * weights.macs_per_sample() as u64;
        let widest = |f: fn(&Layer) -> usize| layers.iter().map(f).max().unwrap_or(0);
        let mm_scratch = match backend {
            Backend::Packed => [Vec::new(), Vec::new()],
            Backend::Matrixmultiply => [
                vec![0.0; capacity * widest(|l| l.packed.in_dim())],
                vec![0.0; capacity * widest(|l| l.packed.out_dim())],
            ],
        };
        let mut rt = Self {
            layers,
            backend,
            in_mean: arr(&n.in_mean),
            in_inv_std: arr(&n.in_std).map(|s| 1.0 / s),
            out_mean: out(&n.out_mean),
            out_std: out(&n.out_std),
            capacity,
            feat: vec![0.0; capacity * FEAT_STRIDE],
            h: [vec![0.0; capacity * stride], vec![0.0; capacity * stride]],
            trig: vec![[1.0, 0.0]; capacity],
            touch: vec![true; capacity],
            mm_scratch,
            flops,
        };
        rt.warm_up();
        rt
    }

    pub fn backend(&self) -> Backend {
        self.backend
    }

    /// The kernel's instruction set (for reports).
    pub fn isa_name(&self) -> &'static str {
        self.isa().name()
    }

    /// The kernels the packed backend runs on.
    pub fn isa(&self) -> Isa {
        self.layers[0].packed.isa()
    }

    /// Runs one full batch, so anything lazily set up on first use happens
    /// now rather than on the real-time path. The packed kernels have no
    /// such state; matrixmultiply's thread-local mask buffer does (per
    /// thread, so call this again from the thread that will run the model).
    pub fn warm_up(&mut self) {
        let s = [[256.0, 256.0, 0.0, 200.0, 256.0]; 1];
        let a = [[210.0, 256.0]; 1];
        let mut out = [[0.0; STATE_DIM]; 1];
        self.step_batch(&s, &a, &mut out);
    }

    /// The model's residuals (block frame, denormalised, contact gate
    /// applied; see [`super::features`]) for each (state, action), without
    /// applying them. Never allocates with [`Backend::Packed`].
    pub fn residuals(
        &mut self,
        states: &[[f32; STATE_DIM]],
        actions: &[[f32; ACTION_DIM]],
        out: &mut [[f32; OUT_DIM]],
    ) {
        let stride = self.stride();
        let (out_std, out_mean) = (self.out_std, self.out_mean);
        self.forward(states, actions);
        let y = &self.h[(self.layers.len() - 1) % 2];
        for (i, r) in out.iter_mut().enumerate().take(states.len()) {
            *r = denormalise(&y[i * stride..], &out_std, &out_mean, self.touch[i]);
        }
    }

    fn stride(&self) -> usize {
        self.h[0].len() / self.capacity
    }

    /// Features → network outputs (normalised residuals, row stride
    /// [`Self::stride`]) in `h[last layer % 2]`; also fills `trig` and
    /// `touch` for the decoding.
    fn forward(&mut self, states: &[[f32; STATE_DIM]], actions: &[[f32; ACTION_DIM]]) {
        let m = states.len();
        assert!(
            m == actions.len() && m <= self.capacity,
            "batch of {m} states / {} actions, capacity {}",
            actions.len(),
            self.capacity
        );
        for i in 0..m {
            let (sn, c) = states[i][2].sin_cos();
            self.trig[i] = [c, sn];
            let f = features_cs(&states[i], &actions[i], c, sn);
            self.touch[i] = may_touch(&f);
            let row = &mut self.feat[i * FEAT_STRIDE..i * FEAT_STRIDE + FEAT_DIM];
            for j in 0..FEAT_DIM {
                row[j] = (f[j] - self.in_mean[j]) * self.in_inv_std[j];
            }
        }
        let stride = self.stride();
        let last = self.layers.len() - 1;
        let [h0, h1] = &mut self.h;
        for (li, layer) in self.layers.iter().enumerate() {
            // Layer 0 reads the features; then the two activation buffers
            // alternate, so layer i writes h[i % 2].
            let (src, ld_src, dst): (&[f32], usize, &mut [f32]) = match li {
                0 => (&self.feat, FEAT_STRIDE, &mut h0[..]),
                _ if li % 2 == 1 => (&h0[..], stride, &mut h1[..]),
                _ => (&h1[..], stride, &mut h0[..]),
            };
            let relu = li != last;
            match self.backend {
                Backend::Packed => layer.packed.forward(m, src, ld_src, dst, stride, relu),
                Backend::Matrixmultiply => {
                    let [x, y] = &mut self.mm_scratch;
                    mm_layer(layer, m, src, ld_src, dst, stride, relu, x, y);
                }
            }
        }
    }
}

/// One layer through `runtime::gemm::sgemm_bt`, which wants dense rows:
/// compact the input into `x`, put the bias in `y`, multiply-add, then
/// apply the activation while spreading `y` to `dst`'s row stride.
#[allow(clippy::too_many_arguments)]
fn mm_layer(
    layer: &Layer,
    m: usize,
    src: &[f32],
    ld_src: usize,
    dst: &mut [f32],
    stride: usize,
    relu: bool,
    x: &mut [f32],
    y: &mut [f32],
) {
    let (k, n) = (layer.packed.in_dim(), layer.packed.out_dim());
    for i in 0..m {
        x[i * k..(i + 1) * k].copy_from_slice(&src[i * ld_src..i * ld_src + k]);
        y[i * n..(i + 1) * n].copy_from_slice(&layer.bias);
    }
    gemm::sgemm_bt(m, k, n, 1.0, x, &layer.weight, 1.0, y);
    for i in 0..m {
        for j in 0..n {
            let v = y[i * n + j];
            dst[i * stride + j] = if relu && v < 0.0 { 0.0 } else { v };
        }
    }
}

/// A network output row → the residual; the block's part is exactly zero
/// when the gate says no contact is possible.
#[inline(always)]
fn denormalise(
    y: &[f32],
    std: &[f32; OUT_DIM],
    mean: &[f32; OUT_DIM],
    touch: bool,
) -> [f32; OUT_DIM] {
    let mut r = [0.0; OUT_DIM];
    let first = if touch { 0 } else { 3 };
    for j in first..OUT_DIM {
        r[j] = y[j] * std[j] + mean[j];
    }
    r
}

impl BatchDynamics for DynamicsRuntime {
    fn capacity(&self) -> usize {
        self.capacity
    }

    fn step_batch(
        &mut self,
        states: &[[f32; STATE_DIM]],
        actions: &[[f32; ACTION_DIM]],
        next: &mut [[f32; STATE_DIM]],
    ) {
        assert!(next.len() >= states.len());
        let stride = self.stride();
        let (out_std, out_mean) = (self.out_std, self.out_mean);
        self.forward(states, actions);
        // `forward` leaves its result in h[last layer % 2].
        let y = &self.h[(self.layers.len() - 1) % 2];
        for i in 0..states.len() {
            let r = denormalise(&y[i * stride..], &out_std, &out_mean, self.touch[i]);
            let [c, sn] = self.trig[i];
            next[i] = decode_cs(&states[i], &r, c, sn);
        }
    }

    fn flops_per_sample_step(&self) -> u64 {
        self.flops
    }
}
