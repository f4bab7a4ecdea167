//! The dynamics model's rollout loss on the training engine: the forward
//! of [`super::model::DynamicsModel::step`] over `rollout_steps` steps fed
//! its own predictions, the keypoint loss of the trainer (`train.rs`), and a
//! hand-written backward through every step (backpropagation through
//! time), on the kernels' GEMM ([`crate::kernels::gemm`]) in a workspace
//! sized once. It plugs into the engine's worker pool
//! ([`crate::engine::pool::ShardedLoss`]), so a step splits the batch over
//! the cores and allocates nothing.
//!
//! candle's autodiff of the same loss stays the reference: the gradient is
//! checked against it parameter by parameter (`engine_parity.rs`).
//!
//! Per step and row the forward keeps what the backward needs: θ's (cos,
//! sin), the pusher and the target relative to the block (table frame),
//! the contact gate, the normalised features, every layer's activation and
//! the raw residual. The gate is a constant mask (as in candle, where it is
//! detached): no gradient flows through it.

use std::ops::Range;

use super::features::{FEAT_DIM, OUT_DIM, decode_cs, features_cs, may_touch};
use super::file::DynamicsWeights;
use crate::engine::EngineError;
use crate::engine::pool::ShardedLoss;
use crate::kernels::{GemmScratch, Isa, gemm};
use crate::obs::{ACTION_DIM, STATE_DIM};
use ndap_rt::task::pusht::KEYPOINTS9_LOCAL_MM;

/// Per-row geometry of one step: cos θ, sin θ, pusher − block (x, y),
/// target − block (x, y), the gate (1 or 0).
const GEOM: usize = 7;

/// The MLP's widths and where each layer's weight (`[out × in]`,
/// row-major, as in [`DynamicsWeights`]) and bias sit in the flat vector.
#[derive(Debug, Clone, PartialEq)]
pub struct MlpLayout {
    /// `[FEAT_DIM, hidden…, OUT_DIM]`.
    pub dims: Vec<usize>,
    /// Start of layer `l`'s weight; its bias follows it.
    starts: Vec<usize>,
    pub total: usize,
}

impl MlpLayout {
    pub fn new(hidden: &[usize]) -> Self {
        let dims: Vec<usize> = std::iter::once(FEAT_DIM)
            .chain(hidden.iter().copied())
            .chain(std::iter::once(OUT_DIM))
            .collect();
        let mut starts = Vec::with_capacity(dims.len() - 1);
        let mut at = 0;
        for w in dims.windows(2) {
            starts.push(at);
            at += w[1] * w[0] + w[1];
        }
        Self {
            dims,
            starts,
            total: at,
        }
    }

    pub fn layers(&self) -> usize {
        self.dims.len() - 1
    }

    pub fn weight(&self, l: usize) -> Range<usize> {
        let s = self.starts[l];
        s..s + self.dims[l + 1] * self.dims[l]
    }

    pub fn bias(&self, l: usize) -> Range<usize> {
        let s = self.weight(l).end;
        s..s + self.dims[l + 1]
    }

    /// The layout of `w`'s network.
    pub fn of(w: &DynamicsWeights) -> Self {
        let hidden: Vec<usize> = w.layers[..w.layers.len() - 1]
            .iter()
            .map(|l| l.out_dim)
            .collect();
        Self::new(&hidden)
    }

    /// `w`'s weights as one flat vector.
    pub fn flatten(&self, w: &DynamicsWeights) -> Result<Vec<f32>, EngineError> {
        if Self::of(w) != *self || w.layers[0].in_dim != FEAT_DIM {
            return Err(EngineError::shape(
                "hidden",
                format!("the model's layers do not have the widths {:?}", self.dims),
            ));
        }
        let mut flat = Vec::with_capacity(self.total);
        for l in &w.layers {
            flat.extend_from_slice(&l.weight);
            flat.extend_from_slice(&l.bias);
        }
        Ok(flat)
    }

    /// Writes `flat` back into `w`'s layers.
    pub fn unflatten(&self, flat: &[f32], w: &mut DynamicsWeights) {
        for (l, layer) in w.layers.iter_mut().enumerate() {
            layer.weight.copy_from_slice(&flat[self.weight(l)]);
            layer.bias.copy_from_slice(&flat[self.bias(l)]);
        }
    }
}

/// A batch of rollout windows, row-major by window: the first state, then
/// per step the action and the recorded next state.
#[derive(Debug, Clone)]
pub struct RolloutBatch {
    pub len: usize,
    steps: usize,
    s0: Vec<f32>,
    actions: Vec<f32>,
    truth: Vec<f32>,
}

impl RolloutBatch {
    fn new(capacity: usize, steps: usize) -> Self {
        Self {
            len: 0,
            steps,
            s0: vec![0.0; capacity * STATE_DIM],
            actions: vec![0.0; capacity * steps * ACTION_DIM],
            truth: vec![0.0; capacity * steps * STATE_DIM],
        }
    }

    pub fn capacity(&self) -> usize {
        self.s0.len() / STATE_DIM
    }

    /// Row `j`: the window that starts in `states[0]`, takes `actions[k]`
    /// and records `states[k + 1]` (one more state than actions, at least
    /// `rollout_steps` actions).
    pub fn set_row(
        &mut self,
        j: usize,
        states: &[[f32; STATE_DIM]],
        actions: &[[f32; ACTION_DIM]],
    ) {
        let l = self.steps;
        self.s0[j * STATE_DIM..(j + 1) * STATE_DIM].copy_from_slice(&states[0]);
        for k in 0..l {
            let a = (j * l + k) * ACTION_DIM;
            self.actions[a..a + ACTION_DIM].copy_from_slice(&actions[k]);
            let t = (j * l + k) * STATE_DIM;
            self.truth[t..t + STATE_DIM].copy_from_slice(&states[k + 1]);
        }
    }

    fn action(&self, j: usize, k: usize) -> [f32; ACTION_DIM] {
        let a = (j * self.steps + k) * ACTION_DIM;
        [self.actions[a], self.actions[a + 1]]
    }

    fn truth(&self, j: usize, k: usize) -> &[f32] {
        let t = (j * self.steps + k) * STATE_DIM;
        &self.truth[t..t + STATE_DIM]
    }
}

/// The trainer's rollout loss (`train.rs`) as the engine computes it:
/// `mean_k mean_batch [mean_i ‖kp_i(ŝ_k) − kp_i(s_k)‖² + w_p ‖p̂_k − p_k‖²] / σ²`.
#[derive(Debug, Clone)]
pub struct RolloutLoss {
    layout: MlpLayout,
    steps: usize,
    in_mean: [f32; FEAT_DIM],
    in_std: [f32; FEAT_DIM],
    out_mean: [f32; OUT_DIM],
    out_std: [f32; OUT_DIM],
    pusher_weight: f32,
    /// 1 / σ², mm⁻².
    inv_scale: f32,
}

impl RolloutLoss {
    /// The loss of `model`'s network shape and normaliser over
    /// `steps`-step windows, in units of `scale_mm2`.
    pub fn new(
        model: &DynamicsWeights,
        steps: usize,
        pusher_weight: f64,
        scale_mm2: f64,
    ) -> Result<Self, EngineError> {
        let n = &model.meta.normaliser;
        // The normaliser's own check: column counts, finite, positive std.
        n.validate()
            .map_err(|why| EngineError::shape("normaliser", why))?;
        fn row<const N: usize>(v: &[f32]) -> [f32; N] {
            v.try_into().expect("validated column count")
        }
        if steps == 0 {
            return Err(EngineError::shape(
                "rollout_steps",
                "must be at least 1".into(),
            ));
        }
        Ok(Self {
            layout: MlpLayout::of(model),
            steps,
            in_mean: row(&n.in_mean),
            in_std: row(&n.in_std),
            out_mean: row(&n.out_mean),
            out_std: row(&n.out_std),
            pusher_weight: pusher_weight as f32,
            inv_scale: (1.0 / scale_mm2) as f32,
        })
    }

    pub fn layout(&self) -> &MlpLayout {
        &self.layout
    }

    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Where layer `l`'s activations of step `k` start in the workspace.
    fn act_at(&self, ws: &RolloutWorkspace, k: usize, l: usize) -> usize {
        k * ws.step_stride + ws.act_offsets[l]
    }

    /// The loss of row `j`'s predicted state `s` against the recorded `t`,
    /// and its gradient with respect to `s` times `alpha`, added to `g`.
    fn loss_and_grad(&self, s: &[f32], t: &[f32], alpha: f32, g: &mut [f32]) -> f32 {
        let (sn, c) = s[2].sin_cos();
        let (tsn, tc) = t[2].sin_cos();
        let (mut sx, mut sy, mut sth, mut kp) = (0.0f32, 0.0f32, 0.0f32, 0.0f32);
        for k in KEYPOINTS9_LOCAL_MM {
            let (kx, ky) = (k[0] as f32, k[1] as f32);
            let ex = (c * kx - sn * ky + s[0]) - (tc * kx - tsn * ky + t[0]);
            let ey = (sn * kx + c * ky + s[1]) - (tsn * kx + tc * ky + t[1]);
            kp += ex * ex + ey * ey;
            sx += ex;
            sy += ey;
            // ∂kp_x/∂θ = −sin θ kx − cos θ ky, ∂kp_y/∂θ = cos θ kx − sin θ ky.
            sth += ex * (-sn * kx - c * ky) + ey * (c * kx - sn * ky);
        }
        let (dx, dy) = (s[3] - t[3], s[4] - t[4]);
        let w = self.pusher_weight;
        let n = KEYPOINTS9_LOCAL_MM.len() as f32;
        g[0] += alpha * 2.0 * sx / n;
        g[1] += alpha * 2.0 * sy / n;
        g[2] += alpha * 2.0 * sth / n;
        g[3] += alpha * 2.0 * w * dx;
        g[4] += alpha * 2.0 * w * dy;
        (kp / n + w * (dx * dx + dy * dy)) * alpha
    }

    /// Forward over every step for rows `rows` of `batch`.
    fn forward(
        &self,
        ws: &mut RolloutWorkspace,
        params: &[f32],
        batch: &RolloutBatch,
        rows: &Range<usize>,
    ) {
        let n = rows.len();
        let dims = &self.layout.dims;
        let last = self.layout.layers() - 1;
        for (jj, j) in rows.clone().enumerate() {
            ws.states[jj * STATE_DIM..(jj + 1) * STATE_DIM]
                .copy_from_slice(&batch.s0[j * STATE_DIM..(j + 1) * STATE_DIM]);
        }
        for k in 0..self.steps {
            let x0 = self.act_at(ws, k, 0);
            for (jj, j) in rows.clone().enumerate() {
                let si = (k * ws.rows + jj) * STATE_DIM;
                let s: [f32; STATE_DIM] = ws.states[si..si + STATE_DIM].try_into().expect("5");
                let a = batch.action(j, k);
                let (sn, c) = s[2].sin_cos();
                let f = features_cs(&s, &a, c, sn);
                let gate = if may_touch(&f) { 1.0 } else { 0.0 };
                let gi = (k * ws.rows + jj) * GEOM;
                ws.geom[gi..gi + GEOM].copy_from_slice(&[
                    c,
                    sn,
                    s[3] - s[0],
                    s[4] - s[1],
                    a[0] - s[0],
                    a[1] - s[1],
                    gate,
                ]);
                let x = &mut ws.acts[x0 + jj * FEAT_DIM..x0 + (jj + 1) * FEAT_DIM];
                for (i, (x, f)) in x.iter_mut().zip(f).enumerate() {
                    *x = (f - self.in_mean[i]) / self.in_std[i];
                }
            }
            for l in 0..=last {
                let (din, dout) = (dims[l], dims[l + 1]);
                let (ia, oa) = (self.act_at(ws, k, l), self.act_at(ws, k, l + 1));
                // The next layer's block follows this one's, so the split
                // gives the input and the output without aliasing.
                let (before, after) = ws.acts.split_at_mut(oa);
                let input = &before[ia..ia + n * din];
                let out = &mut after[..n * dout];
                gemm(
                    ws.isa,
                    n,
                    dout,
                    din,
                    1.0,
                    input,
                    din,
                    1,
                    &params[self.layout.weight(l)],
                    1,
                    din,
                    0.0,
                    out,
                    dout,
                    &mut ws.gemm,
                );
                let bias = &params[self.layout.bias(l)];
                for row in out.chunks_exact_mut(dout) {
                    for (v, b) in row.iter_mut().zip(bias) {
                        *v += b;
                        if l != last && *v < 0.0 {
                            *v = 0.0;
                        }
                    }
                }
            }
            let oa = self.act_at(ws, k, last + 1);
            for jj in 0..n {
                let gi = (k * ws.rows + jj) * GEOM;
                let (c, sn, gate) = (ws.geom[gi], ws.geom[gi + 1], ws.geom[gi + 6]);
                let ri = (k * ws.rows + jj) * OUT_DIM;
                let o = &ws.acts[oa + jj * OUT_DIM..oa + (jj + 1) * OUT_DIM];
                let r: [f32; OUT_DIM] =
                    std::array::from_fn(|i| o[i] * self.out_std[i] + self.out_mean[i]);
                let mut r = r;
                ws.residuals[ri..ri + OUT_DIM].copy_from_slice(&r);
                for v in &mut r[..3] {
                    *v *= gate;
                }
                let si = (k * ws.rows + jj) * STATE_DIM;
                let s: [f32; STATE_DIM] = ws.states[si..si + STATE_DIM].try_into().expect("5");
                let next = decode_cs(&s, &r, c, sn);
                let ni = ((k + 1) * ws.rows + jj) * STATE_DIM;
                ws.states[ni..ni + STATE_DIM].copy_from_slice(&next);
            }
        }
    }

    /// Backward through every step, after [`Self::forward`]; returns the
    /// rows' share of the batch loss and writes their gradient.
    fn backward(
        &self,
        ws: &mut RolloutWorkspace,
        params: &[f32],
        batch: &RolloutBatch,
        rows: &Range<usize>,
        grads: &mut [f32],
    ) -> f64 {
        let n = rows.len();
        let dims = &self.layout.dims;
        let last = self.layout.layers() - 1;
        let alpha = self.inv_scale / (self.steps * batch.len) as f32;
        let mut loss = 0.0f64;
        ws.g.fill(0.0);
        for k in (0..self.steps).rev() {
            // The loss at the state this step predicted.
            for (jj, j) in rows.clone().enumerate() {
                let ni = ((k + 1) * ws.rows + jj) * STATE_DIM;
                let g = &mut ws.g[jj * STATE_DIM..(jj + 1) * STATE_DIM];
                let l =
                    self.loss_and_grad(&ws.states[ni..ni + STATE_DIM], batch.truth(j, k), alpha, g);
                loss += f64::from(l);
            }
            // Through the decode (block frame → table), the gate and the
            // output scaling, to the network's output.
            for jj in 0..n {
                let gi = (k * ws.rows + jj) * GEOM;
                let (c, sn, gate) = (ws.geom[gi], ws.geom[gi + 1], ws.geom[gi + 6]);
                let ri = (k * ws.rows + jj) * OUT_DIM;
                let raw = &ws.residuals[ri..ri + OUT_DIM];
                let r = [raw[0] * gate, raw[1] * gate, raw[2] * gate, raw[3], raw[4]];
                let g = &ws.g[jj * STATE_DIM..(jj + 1) * STATE_DIM];
                let dr = [
                    g[0] * c + g[1] * sn,
                    -g[0] * sn + g[1] * c,
                    g[2],
                    g[3] * c + g[4] * sn,
                    -g[3] * sn + g[4] * c,
                ];
                ws.dcs[jj * 2] = g[0] * r[0] + g[1] * r[1] + g[3] * r[3] + g[4] * r[4];
                ws.dcs[jj * 2 + 1] = -g[0] * r[1] + g[1] * r[0] - g[3] * r[4] + g[4] * r[3];
                let d = &mut ws.d_out[jj * OUT_DIM..(jj + 1) * OUT_DIM];
                for (i, (d, dr)) in d.iter_mut().zip(dr).enumerate() {
                    let gated = if i < 3 { dr * gate } else { dr };
                    *d = gated * self.out_std[i];
                }
            }
            // Through the layers, last to first; `d_out` holds the
            // gradient of layer l's output on entry, of its input on exit.
            for l in (0..=last).rev() {
                let (din, dout) = (dims[l], dims[l + 1]);
                let ia = self.act_at(ws, k, l);
                let oa = self.act_at(ws, k, l + 1);
                if l != last {
                    // ReLU: the output is 0 exactly where the input was ≤ 0.
                    for (d, &a) in ws.d_out[..n * dout]
                        .iter_mut()
                        .zip(&ws.acts[oa..oa + n * dout])
                    {
                        if a <= 0.0 {
                            *d = 0.0;
                        }
                    }
                }
                let dz = &ws.d_out[..n * dout];
                let input = &ws.acts[ia..ia + n * din];
                // dW += dzᵀ · input   ([dout × din], accumulated over steps).
                gemm(
                    ws.isa,
                    dout,
                    din,
                    n,
                    1.0,
                    dz,
                    1,
                    dout,
                    input,
                    din,
                    1,
                    1.0,
                    &mut grads[self.layout.weight(l)],
                    din,
                    &mut ws.gemm,
                );
                let db = &mut grads[self.layout.bias(l)];
                for row in dz.chunks_exact(dout) {
                    for (b, &d) in db.iter_mut().zip(row) {
                        *b += d;
                    }
                }
                // d input = dz · W   ([n × din]).
                gemm(
                    ws.isa,
                    n,
                    din,
                    dout,
                    1.0,
                    dz,
                    dout,
                    1,
                    &params[self.layout.weight(l)],
                    din,
                    1,
                    0.0,
                    &mut ws.d_in[..n * din],
                    din,
                    &mut ws.gemm,
                );
                std::mem::swap(&mut ws.d_out, &mut ws.d_in);
            }
            // Through the normalisation and the features to the state.
            for jj in 0..n {
                let gi = (k * ws.rows + jj) * GEOM;
                let geo = &ws.geom[gi..gi + GEOM];
                let (c, sn) = (geo[0], geo[1]);
                let (vx, vy, wx, wy) = (geo[2], geo[3], geo[4], geo[5]);
                let dx = &ws.d_out[jj * FEAT_DIM..(jj + 1) * FEAT_DIM];
                let df: [f32; FEAT_DIM] = std::array::from_fn(|i| dx[i] / self.in_std[i]);
                // f = [p, t, t − p] in the block frame.
                let (dplx, dply) = (df[0] - df[4], df[1] - df[5]);
                let (dtlx, dtly) = (df[2] + df[4], df[3] + df[5]);
                // p = R(−θ)(pusher − block), t = R(−θ)(target − block).
                let (dvx, dvy) = (dplx * c - dply * sn, dplx * sn + dply * c);
                let (dwx, dwy) = (dtlx * c - dtly * sn, dtlx * sn + dtly * c);
                let dc = ws.dcs[jj * 2] + dplx * vx + dply * vy + dtlx * wx + dtly * wy;
                let dsn = ws.dcs[jj * 2 + 1] + dplx * vy - dply * vx + dtlx * wy - dtly * wx;
                let g = &mut ws.g[jj * STATE_DIM..(jj + 1) * STATE_DIM];
                // The decode's identity part is already in g.
                g[0] += -dvx - dwx;
                g[1] += -dvy - dwy;
                g[2] += -sn * dc + c * dsn;
                g[3] += dvx;
                g[4] += dvy;
            }
        }
        loss
    }
}

/// One worker's buffers for up to `rows` windows.
pub struct RolloutWorkspace {
    isa: Isa,
    rows: usize,
    /// Start of each layer's activations within a step's block.
    act_offsets: Vec<usize>,
    step_stride: usize,
    /// Per step, per layer: `[rows × width]` (layer 0: the normalised
    /// features; the last: the network's output).
    acts: Vec<f32>,
    /// `[(steps + 1) × rows × 5]`: the predicted states (0: the data's).
    states: Vec<f32>,
    /// `[steps × rows × GEOM]`.
    geom: Vec<f32>,
    /// `[steps × rows × 5]`: the scaled residual before the gate.
    residuals: Vec<f32>,
    /// The gradient with respect to the current step's state, `[rows × 5]`.
    g: Vec<f32>,
    /// The gradient with respect to θ's (cos, sin) through the decode.
    dcs: Vec<f32>,
    d_out: Vec<f32>,
    d_in: Vec<f32>,
    gemm: GemmScratch,
}

impl ShardedLoss for RolloutLoss {
    type Workspace = RolloutWorkspace;
    type Batch = RolloutBatch;

    fn params_len(&self) -> usize {
        self.layout.total
    }

    fn workspace(&self, rows: usize, isa: Isa) -> Result<RolloutWorkspace, EngineError> {
        let dims = &self.layout.dims;
        let mut act_offsets = Vec::with_capacity(dims.len());
        let mut at = 0;
        for &d in dims {
            act_offsets.push(at);
            at += rows * d;
        }
        let widest = dims.iter().copied().max().expect("layers");
        let l = self.steps;
        Ok(RolloutWorkspace {
            isa,
            rows,
            act_offsets,
            step_stride: at,
            acts: vec![0.0; l * at],
            states: vec![0.0; (l + 1) * rows * STATE_DIM],
            geom: vec![0.0; l * rows * GEOM],
            residuals: vec![0.0; l * rows * OUT_DIM],
            g: vec![0.0; rows * STATE_DIM],
            dcs: vec![0.0; rows * 2],
            d_out: vec![0.0; rows * widest],
            d_in: vec![0.0; rows * widest],
            gemm: GemmScratch::new(),
        })
    }

    fn batch(&self, capacity: usize) -> RolloutBatch {
        RolloutBatch::new(capacity, self.steps)
    }

    fn rows(batch: &RolloutBatch) -> usize {
        batch.len
    }

    fn run(
        &self,
        ws: &mut RolloutWorkspace,
        params: &[f32],
        batch: &RolloutBatch,
        rows: Range<usize>,
        grads: &mut [f32],
    ) -> f64 {
        grads.fill(0.0);
        if rows.is_empty() {
            return 0.0;
        }
        assert!(
            rows.len() <= ws.rows && batch.steps == self.steps,
            "the pool sizes workspaces for its shares"
        );
        self.forward(ws, params, batch, &rows);
        self.backward(ws, params, batch, &rows, grads)
    }

    /// The shares are already divided by the batch size and the steps.
    fn loss(&self, sum: f64, _batch: &RolloutBatch) -> f32 {
        sum as f32
    }
}
