//! The conditional 1-D U-Net of [`crate::nn::unet`] as a fixed list of ops
//! over preallocated time-major buffers, with a hand-written backward.
//!
//! [`Net::new`] walks the same structure as `ConditionalUnet1d::new`
//! (parameters looked up by candle's names, so a name or shape mismatch is
//! a panic at build time, never a silent difference) and records one [`Op`]
//! per layer. Every buffer is `[B·T][C]` with `T` its per-sample length
//! (1 for per-sample vectors such as the conditioning); convolutions are
//! GEMMs over all `B·T` rows at once: im2col into a shared scratch, one
//! product with the weight for the forward, one for the input gradient and
//! one for the weight gradient (the columns are rebuilt in the backward
//! instead of being kept, so memory stays near the activations' own).
//!
//! [`Workspace`] holds every activation and activation gradient for a
//! batch of up to `max_batch` samples; after it is built no call here
//! allocates.

use crate::kernels::Isa;
use crate::kernels::gemm::{GemmScratch, gemm};
use crate::nn::unet::{GROUP_NORM_EPS, UnetConfig, sinusoidal_freqs};

use super::EngineError;
use super::ops::{self, ChannelScratch, ConvGeom};
use super::params::ParamLayout;

type BufId = usize;

/// One activation buffer: `rows` per sample, `c` channels.
#[derive(Debug, Clone, Copy)]
struct BufSpec {
    rows: usize,
    c: usize,
    /// Whether the backward needs this buffer's gradient.
    grad: bool,
}

/// A parameter's place in the flat vector.
#[derive(Debug, Clone, Copy)]
struct P {
    off: usize,
    len: usize,
}

impl P {
    fn of<'a>(&self, flat: &'a [f32]) -> &'a [f32] {
        &flat[self.off..self.off + self.len]
    }
}

#[derive(Debug, Clone)]
enum Op {
    /// Conv1d (a linear layer is the `k = 1` case on one-row buffers);
    /// weight `[Cout][K][Cin]`.
    Conv {
        w: P,
        b: P,
        g: ConvGeom,
        c_out: usize,
        x: BufId,
        y: BufId,
    },
    /// GroupNorm then Mish; `yn` keeps GroupNorm's output, `stats` the
    /// per-sample group mean and 1/σ.
    GnMish {
        gamma: P,
        beta: P,
        groups: usize,
        x: BufId,
        yn: BufId,
        y: BufId,
        stats: BufId,
    },
    Mish {
        x: BufId,
        y: BufId,
    },
    /// `film` is `[B][2C]`: scale then bias.
    Film {
        x: BufId,
        film: BufId,
        y: BufId,
    },
    Add {
        a: BufId,
        b: BufId,
        y: BufId,
    },
    /// Channel concatenation `[a, b]`.
    Concat {
        a: BufId,
        b: BufId,
        y: BufId,
    },
}

/// The network's op list and buffer shapes for one [`UnetConfig`].
#[derive(Debug, Clone)]
pub struct Net {
    cfg: UnetConfig,
    layout: ParamLayout,
    bufs: Vec<BufSpec>,
    ops: Vec<Op>,
    freqs: Vec<f32>,
    sample: BufId,
    step_emb: BufId,
    global_cond: BufId,
    output: BufId,
    /// Widest im2col row block per sample, widest channel count.
    cols_per_sample: usize,
    max_c: usize,
}

struct Builder<'a> {
    cfg: &'a UnetConfig,
    layout: &'a ParamLayout,
    bufs: Vec<BufSpec>,
    ops: Vec<Op>,
    cols_per_sample: usize,
}

impl Builder<'_> {
    fn buf(&mut self, rows: usize, c: usize, grad: bool) -> BufId {
        self.bufs.push(BufSpec { rows, c, grad });
        self.bufs.len() - 1
    }

    fn p(&self, name: &str) -> (P, &[usize]) {
        let s = self.layout.slot(name);
        (
            P {
                off: s.offset,
                len: s.len,
            },
            &s.shape,
        )
    }

    /// conv `prefix.{weight,bias}` over `x`; returns the output buffer.
    fn conv(&mut self, prefix: &str, x: BufId, pad: usize, stride: usize, up: bool) -> BufId {
        let (w, shape) = self.p(&format!("{prefix}.weight"));
        let (c_out, c_in, k) = (shape[0], shape[1], shape.get(2).copied().unwrap_or(1));
        let (b, _) = self.p(&format!("{prefix}.bias"));
        let xs = self.bufs[x];
        assert_eq!(xs.c, c_in, "{prefix}: input channels");
        let g = ConvGeom {
            c_in,
            k,
            pad,
            stride,
            upsample: up,
            t_in: xs.rows,
        };
        self.cols_per_sample = self.cols_per_sample.max(g.t_out() * k * c_in);
        let y = self.buf(g.t_out(), c_out, true);
        self.ops.push(Op::Conv {
            w,
            b,
            g,
            c_out,
            x,
            y,
        });
        y
    }

    fn gn_mish(&mut self, prefix: &str, x: BufId) -> BufId {
        let (gamma, _) = self.p(&format!("{prefix}.weight"));
        let (beta, _) = self.p(&format!("{prefix}.bias"));
        let xs = self.bufs[x];
        let groups = self.cfg.n_groups;
        let yn = self.buf(xs.rows, xs.c, false);
        let y = self.buf(xs.rows, xs.c, true);
        let stats = self.buf(1, 2 * groups, false);
        self.ops.push(Op::GnMish {
            gamma,
            beta,
            groups,
            x,
            yn,
            y,
            stats,
        });
        y
    }

    /// Conv1dBlock: conv(k, pad k/2) → GroupNorm → Mish.
    fn conv_block(&mut self, prefix: &str, x: BufId) -> BufId {
        let k = self.cfg.kernel_size;
        let c = self.conv(&format!("{prefix}.block.0"), x, k / 2, 1, false);
        self.gn_mish(&format!("{prefix}.block.1"), c)
    }

    fn mish(&mut self, x: BufId) -> BufId {
        let s = self.bufs[x];
        let y = self.buf(s.rows, s.c, true);
        self.ops.push(Op::Mish { x, y });
        y
    }

    fn add(&mut self, a: BufId, b: BufId) -> BufId {
        let s = self.bufs[a];
        let y = self.buf(s.rows, s.c, true);
        self.ops.push(Op::Add { a, b, y });
        y
    }

    fn concat(&mut self, a: BufId, b: BufId) -> BufId {
        let (sa, sb) = (self.bufs[a], self.bufs[b]);
        assert_eq!(sa.rows, sb.rows, "concat lengths");
        let y = self.buf(sa.rows, sa.c + sb.c, true);
        self.ops.push(Op::Concat { a, b, y });
        y
    }

    /// DP's conditional residual block (FiLM scale and bias from `cond_act`).
    fn res(&mut self, prefix: &str, x: BufId, cond_act: BufId) -> BufId {
        let h = self.conv_block(&format!("{prefix}.blocks.0"), x);
        let film = self.conv(&format!("{prefix}.cond_encoder.1"), cond_act, 0, 1, false);
        let hs = self.bufs[h];
        let f = self.buf(hs.rows, hs.c, true);
        self.ops.push(Op::Film { x: h, film, y: f });
        let h1 = self.conv_block(&format!("{prefix}.blocks.1"), f);
        let residual = if self.bufs[x].c != hs.c {
            self.conv(&format!("{prefix}.residual_conv"), x, 0, 1, false)
        } else {
            x
        };
        self.add(h1, residual)
    }
}

impl Net {
    /// The op list for `cfg` (validated).
    pub fn new(cfg: &UnetConfig) -> Result<Self, EngineError> {
        cfg.validate().map_err(|e| EngineError::shape("unet", e))?;
        if cfg.upsample != crate::nn::unet::UpsampleKind::NearestConv {
            // The engine has no transposed-convolution backward pass; such
            // networks come from elsewhere (`ndap import lerobot`) and only run.
            return Err(EngineError::shape(
                "unet.upsample",
                format!(
                    "{:?} cannot be trained here (only nearest_conv)",
                    cfg.upsample
                ),
            ));
        }
        let layout = ParamLayout::new(cfg);
        let mut b = Builder {
            cfg,
            layout: &layout,
            bufs: Vec::new(),
            ops: Vec::new(),
            cols_per_sample: 0,
        };
        let d = cfg.step_embed_dim;
        let sample = b.buf(cfg.horizon, cfg.action_dim, false);
        let step_emb = b.buf(1, d, false);
        let global_cond = b.buf(1, cfg.global_cond_dim, false);
        let h = b.conv("diffusion_step_encoder.1", step_emb, 0, 1, false);
        let h = b.mish(h);
        let emb = b.conv("diffusion_step_encoder.3", h, 0, 1, false);
        let cond = b.concat(emb, global_cond);
        let cond_act = b.mish(cond);

        let levels = cfg.level_dims();
        let mut x = sample;
        let mut skips = Vec::new();
        for i in 0..levels.len() {
            x = b.res(&format!("down_modules.{i}.0"), x, cond_act);
            x = b.res(&format!("down_modules.{i}.1"), x, cond_act);
            skips.push(x);
            if i + 1 < levels.len() {
                x = b.conv(&format!("down_modules.{i}.2.conv"), x, 1, 2, false);
            }
        }
        x = b.res("mid_modules.0", x, cond_act);
        x = b.res("mid_modules.1", x, cond_act);
        for j in 0..levels.len() - 1 {
            let skip = skips.pop().expect("one skip per down level");
            x = b.concat(x, skip);
            x = b.res(&format!("up_modules.{j}.0"), x, cond_act);
            x = b.res(&format!("up_modules.{j}.1"), x, cond_act);
            x = b.conv(&format!("up_modules.{j}.2.conv"), x, 1, 1, true);
        }
        x = b.conv_block("final_conv.0", x);
        let output = b.conv("final_conv.1", x, 0, 1, false);
        assert_eq!(b.bufs[output].rows, cfg.horizon, "output length");

        let max_c = b.bufs.iter().map(|s| s.c).max().unwrap_or(1);
        let (bufs, ops, cols_per_sample) = (b.bufs, b.ops, b.cols_per_sample);
        Ok(Self {
            cfg: cfg.clone(),
            layout,
            bufs,
            ops,
            freqs: sinusoidal_freqs(d),
            sample,
            step_emb,
            global_cond,
            output,
            cols_per_sample,
            max_c,
        })
    }

    pub fn config(&self) -> &UnetConfig {
        &self.cfg
    }

    pub fn layout(&self) -> &ParamLayout {
        &self.layout
    }

    /// Floats per sample of the network's output (`horizon · action_dim`).
    pub fn sample_len(&self) -> usize {
        self.cfg.horizon * self.cfg.action_dim
    }

    /// Multiply-adds ×2 of one sample's forward pass (GEMMs only).
    pub fn forward_flops_per_sample(&self) -> f64 {
        self.ops
            .iter()
            .map(|op| match op {
                Op::Conv { g, c_out, .. } => 2.0 * (g.t_out() * g.k * g.c_in * c_out) as f64,
                _ => 0.0,
            })
            .sum()
    }

    /// Runs the forward pass of `batch` samples: `sample` `[B][T][A]`,
    /// `timestep` `[B]`, `global_cond` `[B][G]`; the prediction is
    /// [`Workspace::output`]. Every activation the backward needs stays in
    /// `ws`.
    pub fn forward(
        &self,
        ws: &mut Workspace,
        params: &[f32],
        sample: &[f32],
        timestep: &[f32],
        global_cond: &[f32],
    ) -> Result<(), EngineError> {
        let batch = timestep.len();
        self.check(ws, params.len(), batch)?;
        let want = |field: &str, got: usize, per: usize| {
            if got == batch * per {
                Ok(())
            } else {
                Err(EngineError::shape(
                    field,
                    format!("{got} values for batch {batch}, expected {}", batch * per),
                ))
            }
        };
        want("sample", sample.len(), self.sample_len())?;
        want("global_cond", global_cond.len(), self.cfg.global_cond_dim)?;
        ws.batch = batch;
        ws.vals[self.sample][..sample.len()].copy_from_slice(sample);
        ws.vals[self.global_cond][..global_cond.len()].copy_from_slice(global_cond);
        let emb = &mut ws.vals[self.step_emb][..batch * self.cfg.step_embed_dim];
        ops::sinusoidal(timestep, &self.freqs, emb);
        dispatch_simd(ws.isa, || self.forward_ops(ws, params));
        Ok(())
    }

    /// Backpropagates `ws`'s gradient of the output (set by the loss, see
    /// [`Workspace::output_and_grad`]) through the last forward pass;
    /// `grads` (engine layout, zeroed by the caller) accumulates every
    /// parameter's gradient.
    pub fn backward(
        &self,
        ws: &mut Workspace,
        params: &[f32],
        grads: &mut [f32],
    ) -> Result<(), EngineError> {
        self.check(ws, params.len(), ws.batch)?;
        if grads.len() != params.len() {
            return Err(EngineError::shape(
                "grads",
                format!("{} values, expected {}", grads.len(), params.len()),
            ));
        }
        dispatch_simd(ws.isa, || self.backward_ops(ws, params, grads));
        Ok(())
    }

    fn check(&self, ws: &Workspace, n_params: usize, batch: usize) -> Result<(), EngineError> {
        if ws.shape_key != self.shape_key() {
            return Err(EngineError::shape(
                "unet",
                "the workspace was built for another network shape".into(),
            ));
        }
        if n_params != self.layout.total {
            return Err(EngineError::shape(
                "params",
                format!("{n_params} values, the network has {}", self.layout.total),
            ));
        }
        if batch == 0 || batch > ws.max_batch {
            return Err(EngineError::shape(
                "batch_size",
                format!(
                    "{batch} is outside 1..={} (the workspace's batch)",
                    ws.max_batch
                ),
            ));
        }
        Ok(())
    }

    fn shape_key(&self) -> (usize, usize, usize) {
        (self.bufs.len(), self.layout.total, self.cols_per_sample)
    }

    #[inline(always)]
    fn forward_ops(&self, ws: &mut Workspace, params: &[f32]) {
        let batch = ws.batch;
        let n = |s: &BufSpec| batch * s.rows * s.c;
        for op in &self.ops {
            match *op {
                Op::Conv {
                    w,
                    b,
                    g,
                    c_out,
                    x,
                    y,
                } => {
                    let mut yv = std::mem::take(&mut ws.vals[y]);
                    let m = batch * g.t_out();
                    let yv_live = &mut yv[..m * c_out];
                    ops::fill_rows(yv_live, b.of(params));
                    let xv = &ws.vals[x][..n(&self.bufs[x])];
                    let kc = g.k * g.c_in;
                    let a: &[f32] = if plain(&g) {
                        xv
                    } else {
                        ops::im2col(&g, batch, xv, &mut ws.cols[..m * kc]);
                        &ws.cols[..m * kc]
                    };
                    gemm(
                        ws.isa,
                        m,
                        c_out,
                        kc,
                        1.0,
                        a,
                        kc,
                        1,
                        w.of(params),
                        1,
                        kc,
                        1.0,
                        yv_live,
                        c_out,
                        &mut ws.gemm,
                    );
                    ws.vals[y] = yv;
                }
                Op::GnMish {
                    gamma,
                    beta,
                    groups,
                    x,
                    yn,
                    y,
                    stats,
                } => {
                    let s = self.bufs[x];
                    let len = n(&s);
                    let mut ynv = std::mem::take(&mut ws.vals[yn]);
                    let mut yv = std::mem::take(&mut ws.vals[y]);
                    let mut st = std::mem::take(&mut ws.vals[stats]);
                    ops::group_norm_mish_fwd(
                        &ws.vals[x][..len],
                        s.rows,
                        gamma.of(params),
                        beta.of(params),
                        groups,
                        GROUP_NORM_EPS as f32,
                        &mut ynv[..len],
                        &mut yv[..len],
                        &mut st[..batch * 2 * groups],
                        &mut ws.chan,
                    );
                    ws.vals[yn] = ynv;
                    ws.vals[y] = yv;
                    ws.vals[stats] = st;
                }
                Op::Mish { x, y } => {
                    let len = n(&self.bufs[x]);
                    let mut yv = std::mem::take(&mut ws.vals[y]);
                    ops::mish_fwd(&ws.vals[x][..len], &mut yv[..len]);
                    ws.vals[y] = yv;
                }
                Op::Film { x, film, y } => {
                    let s = self.bufs[x];
                    let len = n(&s);
                    let mut yv = std::mem::take(&mut ws.vals[y]);
                    ops::film_fwd(
                        &ws.vals[x][..len],
                        s.rows,
                        s.c,
                        &ws.vals[film][..batch * 2 * s.c],
                        &mut yv[..len],
                    );
                    ws.vals[y] = yv;
                }
                Op::Add { a, b, y } => {
                    let len = n(&self.bufs[a]);
                    let mut yv = std::mem::take(&mut ws.vals[y]);
                    ops::add(&ws.vals[a][..len], &ws.vals[b][..len], &mut yv[..len]);
                    ws.vals[y] = yv;
                }
                Op::Concat { a, b, y } => {
                    let (sa, sb) = (self.bufs[a], self.bufs[b]);
                    let mut yv = std::mem::take(&mut ws.vals[y]);
                    ops::concat_rows(
                        &ws.vals[a][..n(&sa)],
                        sa.c,
                        &ws.vals[b][..n(&sb)],
                        sb.c,
                        &mut yv[..n(&sa) + n(&sb)],
                    );
                    ws.vals[y] = yv;
                }
            }
        }
    }

    #[inline(always)]
    fn backward_ops(&self, ws: &mut Workspace, params: &[f32], grads: &mut [f32]) {
        let batch = ws.batch;
        let n = |s: &BufSpec| batch * s.rows * s.c;
        // Every activation gradient but the output's accumulates from zero
        // (a buffer read by several ops sums their contributions).
        for (id, (g, s)) in ws.grads.iter_mut().zip(&self.bufs).enumerate() {
            if s.grad && id != self.output {
                g[..batch * s.rows * s.c].fill(0.0);
            }
        }
        for op in self.ops.iter().rev() {
            match *op {
                Op::Conv {
                    w,
                    b,
                    g,
                    c_out,
                    x,
                    y,
                } => {
                    let m = batch * g.t_out();
                    let kc = g.k * g.c_in;
                    let dy = &ws.grads[y][..m * c_out];
                    ops::col_sums_into(dy, c_out, &mut grads[b.off..b.off + b.len]);
                    let xs = self.bufs[x];
                    let xv = &ws.vals[x][..n(&xs)];
                    let a: &[f32] = if plain(&g) {
                        xv
                    } else {
                        ops::im2col(&g, batch, xv, &mut ws.cols[..m * kc]);
                        &ws.cols[..m * kc]
                    };
                    // dW[Cout][K·Cin] += dYᵀ · columns, over all B·T rows.
                    gemm(
                        ws.isa,
                        c_out,
                        kc,
                        m,
                        1.0,
                        dy,
                        1,
                        c_out,
                        a,
                        kc,
                        1,
                        1.0,
                        &mut grads[w.off..w.off + w.len],
                        kc,
                        &mut ws.gemm,
                    );
                    if !xs.grad {
                        continue;
                    }
                    let mut dx = std::mem::take(&mut ws.grads[x]);
                    let dy = &ws.grads[y][..m * c_out];
                    if plain(&g) {
                        gemm(
                            ws.isa,
                            m,
                            kc,
                            c_out,
                            1.0,
                            dy,
                            c_out,
                            1,
                            w.of(params),
                            kc,
                            1,
                            1.0,
                            &mut dx[..n(&xs)],
                            kc,
                            &mut ws.gemm,
                        );
                    } else {
                        let dcols = &mut ws.dcols[..m * kc];
                        gemm(
                            ws.isa,
                            m,
                            kc,
                            c_out,
                            1.0,
                            dy,
                            c_out,
                            1,
                            w.of(params),
                            kc,
                            1,
                            0.0,
                            dcols,
                            kc,
                            &mut ws.gemm,
                        );
                        ops::col2im_add(&g, batch, dcols, &mut dx[..n(&xs)]);
                    }
                    ws.grads[x] = dx;
                }
                Op::GnMish {
                    gamma,
                    beta,
                    groups,
                    x,
                    yn,
                    y,
                    stats,
                } => {
                    let s = self.bufs[x];
                    let len = n(&s);
                    let mut dx = std::mem::take(&mut ws.grads[x]);
                    let (dg, db) = grads_pair(grads, gamma, beta);
                    ops::group_norm_mish_bwd(
                        &ws.vals[x][..len],
                        &ws.vals[yn][..len],
                        s.rows,
                        gamma.of(params),
                        groups,
                        &ws.vals[stats][..batch * 2 * groups],
                        &mut ws.grads[y][..len],
                        &mut dx[..len],
                        dg,
                        db,
                        &mut ws.chan,
                    );
                    ws.grads[x] = dx;
                }
                Op::Mish { x, y } => {
                    let len = n(&self.bufs[x]);
                    let mut dx = std::mem::take(&mut ws.grads[x]);
                    ops::mish_bwd(&ws.vals[x][..len], &ws.grads[y][..len], &mut dx[..len]);
                    ws.grads[x] = dx;
                }
                Op::Film { x, film, y } => {
                    let s = self.bufs[x];
                    let len = n(&s);
                    let mut dx = std::mem::take(&mut ws.grads[x]);
                    let mut df = std::mem::take(&mut ws.grads[film]);
                    ops::film_bwd(
                        &ws.vals[x][..len],
                        s.rows,
                        s.c,
                        &ws.vals[film][..batch * 2 * s.c],
                        &ws.grads[y][..len],
                        &mut dx[..len],
                        &mut df[..batch * 2 * s.c],
                    );
                    ws.grads[x] = dx;
                    ws.grads[film] = df;
                }
                Op::Add { a, b, y } => {
                    let len = n(&self.bufs[a]);
                    for src in [a, b] {
                        if self.bufs[src].grad {
                            let mut d = std::mem::take(&mut ws.grads[src]);
                            ops::add_into(&mut d[..len], &ws.grads[y][..len]);
                            ws.grads[src] = d;
                        }
                    }
                }
                Op::Concat { a, b, y } => {
                    let (sa, sb) = (self.bufs[a], self.bufs[b]);
                    let mut da = std::mem::take(&mut ws.grads[a]);
                    let mut db = std::mem::take(&mut ws.grads[b]);
                    // A buffer without a gradient (the observations) gets a
                    // throw-away one of zero width.
                    let cb = if sb.grad { sb.c } else { 0 };
                    let dy = &ws.grads[y][..n(&sa) + n(&sb)];
                    if cb == sb.c {
                        ops::concat_rows_bwd(dy, sa.c, &mut da[..n(&sa)], cb, &mut db[..n(&sb)]);
                    } else {
                        concat_first_bwd(dy, sa.c, sb.c, &mut da[..n(&sa)]);
                    }
                    ws.grads[a] = da;
                    ws.grads[b] = db;
                }
            }
        }
    }
}

/// Backward of a concatenation into its first part only.
#[inline(always)]
fn concat_first_bwd(dy: &[f32], ca: usize, cb: usize, da: &mut [f32]) {
    for (row, d) in dy.chunks_exact(ca + cb).zip(da.chunks_exact_mut(ca)) {
        ops::add_into(d, &row[..ca]);
    }
}

/// A 1×1, stride-1 conv reads its input as the GEMM's left side directly.
#[inline(always)]
fn plain(g: &ConvGeom) -> bool {
    g.k == 1 && g.stride == 1 && g.pad == 0 && !g.upsample
}

/// The gradient slices of two parameters (GroupNorm's γ then β, which the
/// builder always lays out one after the other).
fn grads_pair(grads: &mut [f32], a: P, b: P) -> (&mut [f32], &mut [f32]) {
    assert_eq!(a.off + a.len, b.off, "γ and β are adjacent");
    let (ga, gb) = grads[a.off..b.off + b.len].split_at_mut(a.len);
    (ga, gb)
}

/// Runs `f` compiled for the widest vector ISA `isa` allows, so the
/// element-wise kernels (all `#[inline(always)]`) vectorise to it.
#[inline(always)]
fn dispatch_simd(isa: Isa, f: impl FnOnce()) {
    #[cfg(target_arch = "x86_64")]
    {
        use crate::kernels::isa::IsaKind;
        #[target_feature(enable = "avx2,fma")]
        unsafe fn avx2(f: impl FnOnce()) {
            f()
        }
        #[target_feature(enable = "avx512f,avx2,fma")]
        unsafe fn avx512(f: impl FnOnce()) {
            f()
        }
        match isa.kind() {
            // SAFETY: a SIMD `Isa` only comes from run-time detection.
            IsaKind::Avx512 => return unsafe { avx512(f) },
            IsaKind::Avx2Fma => return unsafe { avx2(f) },
            IsaKind::Portable => {}
        }
    }
    f()
}

/// Every buffer one worker needs for batches of up to `max_batch`.
pub struct Workspace {
    max_batch: usize,
    batch: usize,
    shape_key: (usize, usize, usize),
    vals: Vec<Vec<f32>>,
    grads: Vec<Vec<f32>>,
    cols: Vec<f32>,
    dcols: Vec<f32>,
    chan: ChannelScratch,
    gemm: GemmScratch,
    isa: Isa,
    output: BufId,
}

impl Workspace {
    /// Allocates everything `net` needs at batch `max_batch` (the only
    /// allocation the engine makes).
    pub fn new(net: &Net, max_batch: usize, isa: Isa) -> Result<Self, EngineError> {
        if max_batch == 0 {
            return Err(EngineError::shape(
                "batch_size",
                "must be at least 1".into(),
            ));
        }
        let size = |s: &BufSpec| max_batch * s.rows * s.c;
        Ok(Self {
            max_batch,
            batch: 0,
            shape_key: net.shape_key(),
            vals: net.bufs.iter().map(|s| vec![0.0; size(s)]).collect(),
            grads: net
                .bufs
                .iter()
                .map(|s| {
                    if s.grad {
                        vec![0.0; size(s)]
                    } else {
                        Vec::new()
                    }
                })
                .collect(),
            cols: vec![0.0; max_batch * net.cols_per_sample],
            dcols: vec![0.0; max_batch * net.cols_per_sample],
            chan: ChannelScratch::new(net.max_c),
            gemm: GemmScratch::new(),
            isa,
            output: net.output,
        })
    }

    pub fn max_batch(&self) -> usize {
        self.max_batch
    }

    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// The last forward's prediction `[B][T][A]`.
    pub fn output(&self, net: &Net) -> &[f32] {
        &self.vals[self.output][..self.batch * net.sample_len()]
    }

    /// The prediction and the slot the loss writes its gradient into.
    pub fn output_and_grad(&mut self, net: &Net) -> (&[f32], &mut [f32]) {
        let n = self.batch * net.sample_len();
        (
            &self.vals[self.output][..n],
            &mut self.grads[self.output][..n],
        )
    }
}
