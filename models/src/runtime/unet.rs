//! The conditional 1-D U-Net of [`crate::nn::unet`] on preallocated buffers,
//! batch 1, single-threaded, allocation-free after construction.
//!
//! Activations are time-major `[T][C]` (see [`super::act`]); every layer
//! writes into a buffer owned here. The structure mirrors
//! `ConditionalUnet1d::forward` step by step; weights are looked up by the
//! candle variable names listed in [`UnetConfig::param_shapes`].
//!
//! Two changes of evaluation order, both exact in real arithmetic: the FiLM
//! encoders of all residual blocks are one stacked matrix-vector product
//! (they all read the same `Mish(cond)`), and GroupNorm → Mish → FiLM /
//! residual-add run as one pass per buffer.

use std::collections::HashMap;
use std::path::Path;

use super::act::Act;
use super::conv_transpose1d::ConvTranspose1d;
use super::conv1d::Conv1d;
use super::embedding::SinusoidalEmbedding;
use super::error::RuntimeError;
use super::group_norm::{GnScratch, GroupNormParams, Then, group_norm_mish};
use super::linear::Linear;
use super::mish::mish_in_place;
use super::upsample::upsample_nearest2x;
use crate::kernels::{Isa, edge_tile_note};
use crate::nn::unet::{GROUP_NORM_EPS, UnetConfig, UpsampleKind};

/// Weights looked up by name, checked against the config's expected shapes.
struct Weights<'a, F: Fn(&str) -> Option<(Vec<usize>, Vec<f32>)>> {
    /// The kernels the layers are packed for.
    isa: Isa,
    get: &'a F,
    shapes: HashMap<String, Vec<usize>>,
}

impl<F: Fn(&str) -> Option<(Vec<usize>, Vec<f32>)>> Weights<'_, F> {
    fn take(&self, name: &str) -> Result<Vec<f32>, RuntimeError> {
        let expected = self
            .shapes
            .get(name)
            .unwrap_or_else(|| panic!("internal: `{name}` is not in UnetConfig::param_shapes"))
            .clone();
        let (shape, data) = (self.get)(name).ok_or_else(|| RuntimeError::Missing {
            name: name.into(),
            expected: expected.clone(),
        })?;
        if shape != expected {
            return Err(RuntimeError::Shape {
                name: name.into(),
                got: shape,
                expected,
            });
        }
        let want: usize = expected.iter().product();
        if data.len() != want {
            return Err(RuntimeError::Length {
                name: name.into(),
                shape,
                got: data.len(),
                want,
            });
        }
        Ok(data)
    }

    #[allow(clippy::too_many_arguments)]
    fn conv(
        &self,
        p: &str,
        c_in: usize,
        c_out: usize,
        k: usize,
        stride: usize,
        pad: usize,
        t_in: usize,
    ) -> Result<Conv1d, RuntimeError> {
        let w = self.take(&format!("{p}.weight"))?;
        let b = self.take(&format!("{p}.bias"))?;
        Ok(Conv1d::new(
            self.isa, c_in, c_out, k, stride, pad, t_in, &w, &b,
        ))
    }

    fn norm(&self, p: &str, groups: usize) -> Result<GroupNormParams, RuntimeError> {
        Ok(GroupNormParams {
            groups,
            eps: GROUP_NORM_EPS as f32,
            gamma: self.take(&format!("{p}.weight"))?,
            beta: self.take(&format!("{p}.bias"))?,
        })
    }

    fn linear(&self, p: &str, d_in: usize, d_out: usize) -> Result<Linear, RuntimeError> {
        let w = self.take(&format!("{p}.weight"))?;
        let b = self.take(&format!("{p}.bias"))?;
        Ok(Linear::new(self.isa, d_in, d_out, &w, &b))
    }
}

/// conv → GroupNorm → Mish.
#[derive(Debug)]
struct BlockRt {
    conv: Conv1d,
    norm: GroupNormParams,
}

/// ConditionalResidualBlock1D. Its FiLM rows live in the stacked encoder at
/// `film_off` (scale: `c_out` values, then bias: `c_out`).
#[derive(Debug)]
struct ResRt {
    t: usize,
    c_out: usize,
    b0: BlockRt,
    b1: BlockRt,
    residual: Option<Conv1d>,
    film_off: usize,
}

/// Scratch shared by all residual blocks.
struct ResScratch<'a> {
    h: &'a mut Act,
    tmp: &'a mut [f32],
    gn: &'a mut GnScratch,
    film: &'a [f32],
}

impl ResRt {
    fn forward(&self, isa: Isa, x: &Act, out: &mut Act, s: &mut ResScratch) {
        let (t, c) = (self.t, self.c_out);
        s.h.set_shape(t, c);
        self.b0.conv.forward(x, s.h.interior_mut());
        let film = &s.film[self.film_off..self.film_off + 2 * c];
        let then = Then::Film {
            scale: &film[..c],
            bias: &film[c..],
        };
        group_norm_mish(isa, s.h.interior_mut(), &self.b0.norm, s.gn, then);
        out.set_shape(t, c);
        match &self.residual {
            Some(r) => r.forward(x, out.interior_mut()),
            None => out.interior_mut().copy_from_slice(x.interior()),
        }
        let tmp = &mut s.tmp[..t * c];
        self.b1.conv.forward(s.h, tmp);
        group_norm_mish(
            isa,
            tmp,
            &self.b1.norm,
            s.gn,
            Then::AddInto(out.interior_mut()),
        );
    }
}

#[derive(Debug)]
struct DownRt {
    res0: ResRt,
    res1: ResRt,
    downsample: Option<Conv1d>,
}

/// The up path's ×2 upsampler (see [`UpsampleKind`]).
#[derive(Debug)]
enum UpsampleRt {
    NearestConv(Conv1d),
    ConvTranspose(ConvTranspose1d),
}

impl UpsampleRt {
    fn macs(&self) -> u64 {
        match self {
            Self::NearestConv(c) => c.macs(),
            Self::ConvTranspose(c) => c.macs(),
        }
    }
}

#[derive(Debug)]
struct UpRt {
    res0: ResRt,
    res1: ResRt,
    upsample: UpsampleRt,
}

/// The U-Net on owned buffers. Build once; [`UnetRuntime::forward`] never
/// allocates.
pub struct UnetRuntime {
    cfg: UnetConfig,
    isa: Isa,
    embed: SinusoidalEmbedding,
    step_l1: Linear,
    step_l2: Linear,
    /// Every residual block's `cond_encoder.1`, stacked in network order.
    film_enc: Linear,
    down: Vec<DownRt>,
    mid: [ResRt; 2],
    up: Vec<UpRt>,
    final_block: BlockRt,
    final_conv: Conv1d,
    // Buffers.
    emb: Vec<f32>,
    hidden: Vec<f32>,
    cond: Vec<f32>,
    film: Vec<f32>,
    cur: Act,
    nxt: Act,
    h: Act,
    cat: Act,
    ups: Act,
    skips: Vec<Act>,
    tmp: Vec<f32>,
    gn: GnScratch,
}

impl std::fmt::Debug for UnetRuntime {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("UnetRuntime")
            .field("cfg", &self.cfg)
            .field("isa", &self.isa)
            .finish_non_exhaustive()
    }
}

impl UnetRuntime {
    /// Weights by the candle variable names (from a VarMap's data or a
    /// safetensors file): `get(name)` returns `(shape, row-major values)`.
    pub fn from_tensors(
        cfg: &UnetConfig,
        get: impl Fn(&str) -> Option<(Vec<usize>, Vec<f32>)>,
    ) -> Result<Self, RuntimeError> {
        Self::from_tensors_isa(cfg, get, Isa::detect())
    }

    /// As [`Self::from_tensors`] with a chosen kernel flavour (tests use
    /// [`Isa::PORTABLE`] to check the fallback path on an AVX-512 machine).
    pub fn from_tensors_isa(
        cfg: &UnetConfig,
        get: impl Fn(&str) -> Option<(Vec<usize>, Vec<f32>)>,
        isa: Isa,
    ) -> Result<Self, RuntimeError> {
        cfg.validate().map_err(RuntimeError::Config)?;
        if let Some(note) = edge_tile_note(isa, "U-Net down_dims", &cfg.down_dims) {
            eprintln!("{note}");
        }
        let w = Weights {
            isa,
            get: &get,
            shapes: cfg.param_shapes().into_iter().collect(),
        };
        let (k, g, d) = (cfg.kernel_size, cfg.n_groups, cfg.step_embed_dim);
        let cond_dim = cfg.cond_dim();
        // Conv padding rows every buffer carries: the widest kernel's half
        // (≥ 1 for the k=3 down/up-sampling convs).
        let pad = (k / 2).max(1);

        let mut film_rows: Vec<(String, usize)> = Vec::new(); // (prefix, c_out)
        let mut film_off = 0usize;
        let mut res =
            |p: String, t: usize, c_in: usize, c_out: usize| -> Result<ResRt, RuntimeError> {
                let b0 = BlockRt {
                    conv: w.conv(
                        &format!("{p}.blocks.0.block.0"),
                        c_in,
                        c_out,
                        k,
                        1,
                        k / 2,
                        t,
                    )?,
                    norm: w.norm(&format!("{p}.blocks.0.block.1"), g)?,
                };
                let b1 = BlockRt {
                    conv: w.conv(
                        &format!("{p}.blocks.1.block.0"),
                        c_out,
                        c_out,
                        k,
                        1,
                        k / 2,
                        t,
                    )?,
                    norm: w.norm(&format!("{p}.blocks.1.block.1"), g)?,
                };
                let residual = if c_in != c_out {
                    Some(w.conv(&format!("{p}.residual_conv"), c_in, c_out, 1, 1, 0, t)?)
                } else {
                    None
                };
                let r = ResRt {
                    t,
                    c_out,
                    b0,
                    b1,
                    residual,
                    film_off,
                };
                film_rows.push((p, c_out));
                film_off += 2 * c_out;
                Ok(r)
            };

        let levels = cfg.level_dims();
        let n = levels.len();
        let mut t = cfg.horizon;
        let mut down = Vec::with_capacity(n);
        let mut skip_shapes = Vec::with_capacity(n);
        for (i, &(a, b)) in levels.iter().enumerate() {
            let res0 = res(format!("down_modules.{i}.0"), t, a, b)?;
            let res1 = res(format!("down_modules.{i}.1"), t, b, b)?;
            skip_shapes.push((t, b));
            let downsample = if i + 1 < n {
                let c = w.conv(&format!("down_modules.{i}.2.conv"), b, b, 3, 2, 1, t)?;
                t = c.t_out();
                Some(c)
            } else {
                None
            };
            down.push(DownRt {
                res0,
                res1,
                downsample,
            });
        }
        let c_mid = *cfg.down_dims.last().expect("validated");
        let mid = [
            res("mid_modules.0".into(), t, c_mid, c_mid)?,
            res("mid_modules.1".into(), t, c_mid, c_mid)?,
        ];
        let mut up = Vec::with_capacity(n.saturating_sub(1));
        for (j, &(a, b)) in levels[1..].iter().rev().enumerate() {
            let res0 = res(format!("up_modules.{j}.0"), t, 2 * b, a)?;
            let res1 = res(format!("up_modules.{j}.1"), t, a, a)?;
            let upsample = match cfg.upsample {
                UpsampleKind::NearestConv => UpsampleRt::NearestConv(w.conv(
                    &format!("up_modules.{j}.2.conv"),
                    a,
                    a,
                    3,
                    1,
                    1,
                    2 * t,
                )?),
                UpsampleKind::ConvTranspose => {
                    let p = format!("up_modules.{j}.2.conv_transpose");
                    let wt = w.take(&format!("{p}.weight"))?;
                    let b = w.take(&format!("{p}.bias"))?;
                    UpsampleRt::ConvTranspose(ConvTranspose1d::new(isa, a, a, t, &wt, &b))
                }
            };
            t *= 2;
            up.push(UpRt {
                res0,
                res1,
                upsample,
            });
        }
        debug_assert_eq!(t, cfg.horizon);
        let c0 = cfg.down_dims[0];
        let final_block = BlockRt {
            conv: w.conv("final_conv.0.block.0", c0, c0, k, 1, k / 2, t)?,
            norm: w.norm("final_conv.0.block.1", g)?,
        };
        let final_conv = w.conv("final_conv.1", c0, cfg.action_dim, 1, 1, 0, t)?;

        // Stack the FiLM encoders: rows of block i at its film_off.
        let mut fw = Vec::with_capacity(film_off * cond_dim);
        let mut fb = Vec::with_capacity(film_off);
        for (p, _) in &film_rows {
            fw.extend(w.take(&format!("{p}.cond_encoder.1.weight"))?);
            fb.extend(w.take(&format!("{p}.cond_encoder.1.bias"))?);
        }
        let film_enc = Linear::new(isa, cond_dim, film_off, &fw, &fb);

        let step_l1 = w.linear("diffusion_step_encoder.1", d, 4 * d)?;
        let step_l2 = w.linear("diffusion_step_encoder.3", 4 * d, d)?;

        // Capacity for the largest view any buffer takes.
        let max_c = cfg.down_dims.iter().max().copied().unwrap_or(0) * 2;
        let cap = Act::size_for(pad, cfg.horizon, max_c.max(cfg.action_dim));
        let skips = skip_shapes
            .iter()
            .map(|&(t, c)| Act::new(pad, Act::size_for(pad, t, c)))
            .collect();
        let mut rt = Self {
            cfg: cfg.clone(),
            isa,
            embed: SinusoidalEmbedding::new(d),
            step_l1,
            step_l2,
            film_enc,
            down,
            mid,
            up,
            final_block,
            final_conv,
            emb: vec![0.0; d],
            hidden: vec![0.0; 4 * d],
            cond: vec![0.0; cond_dim],
            film: vec![0.0; film_off],
            cur: Act::new(pad, cap),
            nxt: Act::new(pad, cap),
            h: Act::new(pad, cap),
            cat: Act::new(pad, cap),
            ups: Act::new(pad, cap),
            skips,
            tmp: vec![0.0; cfg.horizon * max_c],
            gn: GnScratch::new(max_c),
        };
        // One forward at construction touches every buffer once, so the
        // first real-time call does not take page faults on fresh pages.
        // (Nothing here allocates lazily: the kernels keep no thread-local
        // state, unlike `gemm::sgemm`'s packing buffers.)
        let sample = vec![0.0; cfg.horizon * cfg.action_dim];
        let gc = vec![0.0; cfg.global_cond_dim];
        let mut out = vec![0.0; sample.len()];
        rt.forward(&sample, 0.0, &gc, &mut out);
        Ok(rt)
    }

    /// From a candle VarMap holding the model's variables (any float dtype).
    pub fn from_varmap(cfg: &UnetConfig, vm: &candle_nn::VarMap) -> Result<Self, RuntimeError> {
        Self::from_varmap_isa(cfg, vm, Isa::detect())
    }

    /// As [`Self::from_varmap`] on `isa`'s kernels.
    pub fn from_varmap_isa(
        cfg: &UnetConfig,
        vm: &candle_nn::VarMap,
        isa: Isa,
    ) -> Result<Self, RuntimeError> {
        let data = vm.data().lock().map_err(|_| RuntimeError::Read {
            name: "<VarMap>".into(),
            reason: "VarMap mutex poisoned".into(),
        })?;
        let mut host = HashMap::new();
        for (name, _) in cfg.param_shapes() {
            let Some(var) = data.get(&name) else { continue };
            let read = |t: &candle_core::Tensor| -> candle_core::Result<Vec<f32>> {
                t.to_dtype(candle_core::DType::F32)?
                    .flatten_all()?
                    .to_vec1::<f32>()
            };
            let values = read(var.as_tensor()).map_err(|e| RuntimeError::Read {
                name: name.clone(),
                reason: e.to_string(),
            })?;
            host.insert(name, (var.dims().to_vec(), values));
        }
        drop(data);
        Self::from_tensors_isa(cfg, |n| host.get(n).cloned(), isa)
    }

    /// From a safetensors file (e.g. `VarMap::save`) of f32 tensors.
    pub fn from_safetensors_file(cfg: &UnetConfig, path: &Path) -> Result<Self, RuntimeError> {
        let file_err = |reason: String| RuntimeError::File {
            path: path.display().to_string(),
            reason,
        };
        let bytes = std::fs::read(path).map_err(|e| file_err(e.to_string()))?;
        let st =
            safetensors::SafeTensors::deserialize(&bytes).map_err(|e| file_err(e.to_string()))?;
        let mut host = HashMap::new();
        for (name, _) in cfg.param_shapes() {
            let Ok(view) = st.tensor(&name) else { continue };
            if view.dtype() != safetensors::Dtype::F32 {
                return Err(file_err(format!(
                    "tensor `{name}` is {:?}, expected F32",
                    view.dtype()
                )));
            }
            let values: Vec<f32> = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            host.insert(name, (view.shape().to_vec(), values));
        }
        Self::from_tensors(cfg, |n| host.get(n).cloned())
    }

    pub fn config(&self) -> &UnetConfig {
        &self.cfg
    }

    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// Floating-point operations of one forward, counted from the layer
    /// shapes as 2·MACs of every convolution and linear layer (the
    /// element-wise work — norms, Mish, FiLM — is not counted).
    pub fn flops_per_forward(&self) -> u64 {
        let res = |r: &ResRt| {
            r.b0.conv.macs() + r.b1.conv.macs() + r.residual.as_ref().map_or(0, Conv1d::macs)
        };
        let mut macs = self.step_l1.macs() + self.step_l2.macs() + self.film_enc.macs();
        for d in &self.down {
            macs += res(&d.res0) + res(&d.res1) + d.downsample.as_ref().map_or(0, Conv1d::macs);
        }
        macs += self.mid.iter().map(res).sum::<u64>();
        for u in &self.up {
            macs += res(&u.res0) + res(&u.res1) + u.upsample.macs();
        }
        macs += self.final_block.conv.macs() + self.final_conv.macs();
        2 * macs
    }

    /// Batch 1: `sample` `[horizon·action_dim]` row-major `[t][a]`,
    /// `timestep`, `cond` `[global_cond_dim]` → `out` (same layout as
    /// `sample`).
    ///
    /// # Panics
    /// If a slice length does not match the config.
    pub fn forward(&mut self, sample: &[f32], timestep: f32, cond: &[f32], out: &mut [f32]) {
        let cfg = &self.cfg;
        let (ta, d) = (cfg.horizon * cfg.action_dim, cfg.step_embed_dim);
        assert_eq!(sample.len(), ta, "UnetRuntime::forward: sample length");
        assert_eq!(out.len(), ta, "UnetRuntime::forward: out length");
        assert_eq!(
            cond.len(),
            cfg.global_cond_dim,
            "UnetRuntime::forward: cond length"
        );
        let isa = self.isa;

        // Conditioning: step MLP, concat, Mish (shared by every FiLM), FiLM.
        self.embed.write(timestep, &mut self.emb);
        self.step_l1.forward(&self.emb, &mut self.hidden);
        mish_in_place(&mut self.hidden);
        self.step_l2.forward(&self.hidden, &mut self.cond[..d]);
        self.cond[d..].copy_from_slice(cond);
        mish_in_place(&mut self.cond);
        self.film_enc.forward(&self.cond, &mut self.film);

        let mut s = ResScratch {
            h: &mut self.h,
            tmp: &mut self.tmp,
            gn: &mut self.gn,
            film: &self.film,
        };
        let (cur, nxt) = (&mut self.cur, &mut self.nxt);
        cur.set_shape(cfg.horizon, cfg.action_dim);
        cur.interior_mut().copy_from_slice(sample);

        for (lvl, skip) in self.down.iter().zip(self.skips.iter_mut()) {
            lvl.res0.forward(isa, cur, nxt, &mut s);
            lvl.res1.forward(isa, nxt, skip, &mut s);
            if let Some(ds) = &lvl.downsample {
                cur.set_shape(ds.t_out(), ds.c_out());
                ds.forward(skip, cur.interior_mut());
            }
        }
        let last = self.skips.last().expect("at least one level");
        self.mid[0].forward(isa, last, nxt, &mut s);
        self.mid[1].forward(isa, nxt, cur, &mut s);

        // Up path: skips are consumed from the deepest level up; the first
        // level's skip is never used (as in DP).
        let cat = &mut self.cat;
        let ups = &mut self.ups;
        for (lvl, skip) in self.up.iter().zip(self.skips.iter().rev()) {
            let (t, c1, c2) = (cur.t(), cur.c(), skip.c());
            cat.set_shape(t, c1 + c2);
            let rows = cat.interior_mut().chunks_exact_mut(c1 + c2);
            for ((dst, a), b) in rows
                .zip(cur.interior().chunks_exact(c1))
                .zip(skip.interior().chunks_exact(c2))
            {
                dst[..c1].copy_from_slice(a);
                dst[c1..].copy_from_slice(b);
            }
            lvl.res0.forward(isa, cat, nxt, &mut s);
            lvl.res1.forward(isa, nxt, cur, &mut s);
            let c = cur.c();
            ups.set_shape(2 * t, c);
            match &lvl.upsample {
                UpsampleRt::NearestConv(conv) => {
                    upsample_nearest2x(cur.interior(), c, ups.interior_mut());
                    cur.set_shape(2 * t, c);
                    conv.forward(ups, cur.interior_mut());
                }
                UpsampleRt::ConvTranspose(ct) => {
                    ct.forward(cur, ups.interior_mut());
                    // Both buffers have the same capacity and padding:
                    // swapping them moves no data and allocates nothing.
                    std::mem::swap(cur, ups);
                }
            }
        }

        let h = &mut *s.h;
        h.set_shape(cfg.horizon, cfg.down_dims[0]);
        self.final_block.conv.forward(cur, h.interior_mut());
        group_norm_mish(
            isa,
            h.interior_mut(),
            &self.final_block.norm,
            s.gn,
            Then::Nothing,
        );
        self.final_conv.forward(h, out);
    }
}
