//! Diffusion Policy's `ConditionalUnet1D` (Chi et al., `conditional_unet1d.py`)
//! in candle, sized for a CPU and state input.
//!
//! Data flow (channels × time, `T = horizon`, `L = down_dims.len()`):
//!
//! ```text
//! t ─ sinusoidal(d) ─ Linear(d→4d) ─ Mish ─ Linear(4d→d) ─┐
//! global_cond ────────────────────────────────────────────┴ concat = cond (d + G)
//! x [action_dim × T]
//!   down level i: Res(in→out) → Res(out→out) → push skip → Downsample (stride-2 conv k3)
//!                 (no downsample on the last level, as DP)
//!   mid:          Res(C→C) → Res(C→C)
//!   up level j (levels L-1 … 1): concat(x, pop skip) → Res(2·out→in) → Res(in→in)
//!                 → nearest ×2 → conv k3
//!   final:        Conv1dBlock(C0→C0) → conv 1×1 (C0→action_dim)
//! Res(a→b): Conv1dBlock(a→b) → FiLM(scale, bias from Mish(cond)) → Conv1dBlock(b→b)
//!           + (1×1 conv a→b if a≠b else identity)
//! Conv1dBlock: conv1d(k, pad k/2) → GroupNorm(n_groups) → Mish
//! ```
//!
//! As in DP, the skip of the first down level is pushed but never popped (the
//! up path has `L-1` levels), and the horizon must divide by `2^(L-1)`.
//! DP's ConvTranspose1d upsampler is replaced by nearest ×2 + conv k3 because
//! candle's ConvTranspose1d has no backward pass. Networks trained elsewhere
//! (LeRobot, DP) keep theirs: [`UpsampleKind::ConvTranspose`] selects
//! `ConvTranspose1d(c, c, 4, stride 2, pad 1)`, for inference only.
//!
//! # Variable names
//!
//! The names follow the PyTorch module paths of DP's implementation, so they
//! read the same as a DP checkpoint (shapes differ only at the upsampler).
//! [`UnetConfig::param_shapes`] lists every one with its shape, in the order
//! the model creates them; the runtime loads exactly that list.
//!
//! | name | shape |
//! |---|---|
//! | `diffusion_step_encoder.1.{weight,bias}` | `[4d, d]`, `[4d]` |
//! | `diffusion_step_encoder.3.{weight,bias}` | `[d, 4d]`, `[d]` |
//! | `down_modules.{i}.{0,1}.<res>` | residual blocks of level i |
//! | `down_modules.{i}.2.conv.{weight,bias}` | `[c, c, 3]`, `[c]` (not on the last level) |
//! | `mid_modules.{0,1}.<res>` | |
//! | `up_modules.{j}.{0,1}.<res>` | |
//! | `up_modules.{j}.2.conv.{weight,bias}` | `[c, c, 3]`, `[c]` (nearest ×2 + conv) |
//! | `up_modules.{j}.2.conv_transpose.{weight,bias}` | `[c, c, 4]` (PyTorch's `[in, out, k]`), `[c]` (ConvTranspose1d) |
//! | `final_conv.0.block.0.{weight,bias}` | `[C0, C0, k]`, `[C0]` |
//! | `final_conv.0.block.1.{weight,bias}` | GroupNorm `[C0]`, `[C0]` |
//! | `final_conv.1.{weight,bias}` | `[action_dim, C0, 1]`, `[action_dim]` |
//!
//! with `<res>` for a residual block `a → b`:
//! `blocks.{0,1}.block.0.{weight,bias}` (conv `[b, a|b, k]`, `[b]`),
//! `blocks.{0,1}.block.1.{weight,bias}` (GroupNorm `[b]`, `[b]`),
//! `cond_encoder.1.{weight,bias}` (`[2b, cond]`, `[2b]`; rows `0..b` are the
//! FiLM scale, `b..2b` the bias), and `residual_conv.{weight,bias}`
//! (`[b, a, 1]`, `[b]`, only when `a ≠ b`).

use candle_core::{D, DType, Module, Result, Tensor};
use candle_nn::{Conv1dConfig, GroupNorm, Linear, VarBuilder};

use super::conv1d::{Conv1d, conv1d};

use super::mish::mish;

/// GroupNorm epsilon (PyTorch's default, which DP uses).
pub const GROUP_NORM_EPS: f64 = 1e-5;

/// Shape of the network. The defaults suit Push-T from state: 2-D actions,
/// a 16-step horizon and two stacked 20-D observations.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct UnetConfig {
    /// Action dimension (channels of the input and output sequence).
    pub action_dim: usize,
    /// Prediction horizon; must divide by `2^(down_dims.len() - 1)`.
    pub horizon: usize,
    /// Length of the flattened observation conditioning (may be 0).
    pub global_cond_dim: usize,
    /// Channels per U-Net level.
    pub down_dims: Vec<usize>,
    /// Temporal kernel of the residual convolutions (odd, so `pad = k/2`
    /// keeps the length).
    pub kernel_size: usize,
    /// GroupNorm groups; must divide every channel count.
    pub n_groups: usize,
    /// Sinusoidal timestep embedding width `d` (even, ≥ 4); the step MLP
    /// is `d → 4d → d`.
    pub step_embed_dim: usize,
    /// How the up path doubles the time axis. Files written before the
    /// field existed are ndap-trained, hence the default.
    #[serde(default)]
    pub upsample: UpsampleKind,
}

/// The up path's ×2 upsampler.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UpsampleKind {
    /// Nearest ×2 then a k3 convolution: what ndap trains (candle's
    /// ConvTranspose1d has no backward pass).
    #[default]
    NearestConv,
    /// `ConvTranspose1d(c, c, 4, stride 2, padding 1)`, as Diffusion Policy
    /// and LeRobot build it; inference only (imported networks).
    ConvTranspose,
}

/// Kernel, stride and padding of [`UpsampleKind::ConvTranspose`].
pub const CONV_TRANSPOSE_GEOMETRY: (usize, usize, usize) = (4, 2, 1);

impl Default for UnetConfig {
    fn default() -> Self {
        Self {
            action_dim: crate::obs::ACTION_DIM,
            horizon: 16,
            global_cond_dim: crate::obs::OBS_DIM * 2,
            down_dims: vec![64, 128, 256],
            kernel_size: 5,
            n_groups: 8,
            step_embed_dim: 64,
            upsample: UpsampleKind::NearestConv,
        }
    }
}

/// One residual block's channel change, in network order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ResShape {
    pub c_in: usize,
    pub c_out: usize,
}

impl UnetConfig {
    /// Checks every field; the error names the offending field.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if self.action_dim == 0 {
            return Err("action_dim must be > 0".into());
        }
        if self.down_dims.is_empty() {
            return Err("down_dims must have at least one level".into());
        }
        if self.n_groups == 0 {
            return Err("n_groups must be > 0".into());
        }
        for (i, &c) in self.down_dims.iter().enumerate() {
            if c == 0 || !c.is_multiple_of(self.n_groups) {
                return Err(format!(
                    "down_dims[{i}] = {c} must be a positive multiple of n_groups = {}",
                    self.n_groups
                ));
            }
        }
        let factor = 1usize << (self.down_dims.len() - 1);
        if self.horizon == 0 || !self.horizon.is_multiple_of(factor) {
            return Err(format!(
                "horizon = {} must be a positive multiple of 2^(levels-1) = {factor}",
                self.horizon
            ));
        }
        if self.kernel_size.is_multiple_of(2) {
            return Err(format!("kernel_size = {} must be odd", self.kernel_size));
        }
        if self.step_embed_dim < 4 || !self.step_embed_dim.is_multiple_of(2) {
            return Err(format!(
                "step_embed_dim = {} must be even and >= 4",
                self.step_embed_dim
            ));
        }
        Ok(())
    }

    /// Width of the FiLM conditioning vector: step embedding + observations.
    pub fn cond_dim(&self) -> usize {
        self.step_embed_dim + self.global_cond_dim
    }

    /// `(in, out)` channel pairs of the down levels: `[action_dim] ++ down_dims`
    /// taken pairwise.
    pub fn level_dims(&self) -> Vec<(usize, usize)> {
        let mut all = vec![self.action_dim];
        all.extend_from_slice(&self.down_dims);
        all.windows(2).map(|w| (w[0], w[1])).collect()
    }

    /// Every variable the model owns, `(name, shape)`, in creation order.
    /// The candle model and the runtime both follow this list.
    pub fn param_shapes(&self) -> Vec<(String, Vec<usize>)> {
        let mut out = Vec::new();
        let d = self.step_embed_dim;
        let k = self.kernel_size;
        let cond = self.cond_dim();
        let lin = |p: &str, o: usize, i: usize, out: &mut Vec<(String, Vec<usize>)>| {
            out.push((format!("{p}.weight"), vec![o, i]));
            out.push((format!("{p}.bias"), vec![o]));
        };
        let conv = |p: &str, o: usize, i: usize, k: usize, out: &mut Vec<(String, Vec<usize>)>| {
            out.push((format!("{p}.weight"), vec![o, i, k]));
            out.push((format!("{p}.bias"), vec![o]));
        };
        let norm = |p: &str, c: usize, out: &mut Vec<(String, Vec<usize>)>| {
            out.push((format!("{p}.weight"), vec![c]));
            out.push((format!("{p}.bias"), vec![c]));
        };
        let res = |p: &str, a: usize, b: usize, out: &mut Vec<(String, Vec<usize>)>| {
            conv(&format!("{p}.blocks.0.block.0"), b, a, k, out);
            norm(&format!("{p}.blocks.0.block.1"), b, out);
            conv(&format!("{p}.blocks.1.block.0"), b, b, k, out);
            norm(&format!("{p}.blocks.1.block.1"), b, out);
            out.push((format!("{p}.cond_encoder.1.weight"), vec![2 * b, cond]));
            out.push((format!("{p}.cond_encoder.1.bias"), vec![2 * b]));
            if a != b {
                conv(&format!("{p}.residual_conv"), b, a, 1, out);
            }
        };
        lin("diffusion_step_encoder.1", 4 * d, d, &mut out);
        lin("diffusion_step_encoder.3", d, 4 * d, &mut out);
        let levels = self.level_dims();
        let n = levels.len();
        for (i, &(a, b)) in levels.iter().enumerate() {
            res(&format!("down_modules.{i}.0"), a, b, &mut out);
            res(&format!("down_modules.{i}.1"), b, b, &mut out);
            if i + 1 < n {
                conv(&format!("down_modules.{i}.2.conv"), b, b, 3, &mut out);
            }
        }
        let mid = *self.down_dims.last().expect("validated: non-empty");
        res("mid_modules.0", mid, mid, &mut out);
        res("mid_modules.1", mid, mid, &mut out);
        for (j, &(a, b)) in levels[1..].iter().rev().enumerate() {
            res(&format!("up_modules.{j}.0"), 2 * b, a, &mut out);
            res(&format!("up_modules.{j}.1"), a, a, &mut out);
            match self.upsample {
                UpsampleKind::NearestConv => {
                    conv(&format!("up_modules.{j}.2.conv"), a, a, 3, &mut out);
                }
                // PyTorch stores a transposed convolution as [in, out, k];
                // in == out here, so the same helper writes the shape.
                UpsampleKind::ConvTranspose => conv(
                    &format!("up_modules.{j}.2.conv_transpose"),
                    a,
                    a,
                    CONV_TRANSPOSE_GEOMETRY.0,
                    &mut out,
                ),
            }
        }
        let c0 = self.down_dims[0];
        conv("final_conv.0.block.0", c0, c0, k, &mut out);
        norm("final_conv.0.block.1", c0, &mut out);
        conv("final_conv.1", self.action_dim, c0, 1, &mut out);
        out
    }

    /// Number of scalar parameters (the element count of the model's VarMap).
    pub fn n_params(&self) -> usize {
        self.param_shapes()
            .iter()
            .map(|(_, s)| s.iter().product::<usize>())
            .sum()
    }
}

/// conv1d(k, pad k/2) → GroupNorm → Mish.
#[derive(Debug, Clone)]
struct Conv1dBlock {
    conv: Conv1d,
    norm: GroupNorm,
}

impl Conv1dBlock {
    fn new(vb: VarBuilder, c_in: usize, c_out: usize, k: usize, groups: usize) -> Result<Self> {
        let cfg = Conv1dConfig {
            padding: k / 2,
            ..Default::default()
        };
        let conv = conv1d(c_in, c_out, k, cfg, vb.pp("block.0"))?;
        let norm = candle_nn::group_norm(groups, c_out, GROUP_NORM_EPS, vb.pp("block.1"))?;
        Ok(Self { conv, norm })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        mish(&self.norm.forward(&self.conv.forward(x)?)?)
    }
}

/// DP's ConditionalResidualBlock1D with `cond_predict_scale = True`.
#[derive(Debug, Clone)]
struct ResBlock {
    block0: Conv1dBlock,
    block1: Conv1dBlock,
    cond_encoder: Linear,
    residual: Option<Conv1d>,
    c_out: usize,
}

impl ResBlock {
    fn new(vb: VarBuilder, cfg: &UnetConfig, s: ResShape) -> Result<Self> {
        let (k, g) = (cfg.kernel_size, cfg.n_groups);
        let block0 = Conv1dBlock::new(vb.pp("blocks.0"), s.c_in, s.c_out, k, g)?;
        let block1 = Conv1dBlock::new(vb.pp("blocks.1"), s.c_out, s.c_out, k, g)?;
        let cond_encoder = candle_nn::linear(cfg.cond_dim(), 2 * s.c_out, vb.pp("cond_encoder.1"))?;
        let residual = if s.c_in != s.c_out {
            Some(conv1d(
                s.c_in,
                s.c_out,
                1,
                Conv1dConfig::default(),
                vb.pp("residual_conv"),
            )?)
        } else {
            None
        };
        Ok(Self {
            block0,
            block1,
            cond_encoder,
            residual,
            c_out: s.c_out,
        })
    }

    /// `x` `[B, c_in, T]`, `cond_act` = Mish(cond) `[B, cond_dim]` (shared by
    /// every block, so computed once).
    fn forward(&self, x: &Tensor, cond_act: &Tensor) -> Result<Tensor> {
        let h = self.block0.forward(x)?;
        let film = self.cond_encoder.forward(cond_act)?.unsqueeze(2)?; // [B, 2c, 1]
        let scale = film.narrow(1, 0, self.c_out)?;
        let bias = film.narrow(1, self.c_out, self.c_out)?;
        let h = h.broadcast_mul(&scale)?.broadcast_add(&bias)?;
        let h = self.block1.forward(&h)?;
        match &self.residual {
            Some(r) => h + r.forward(x)?,
            None => h + x,
        }
    }
}

#[derive(Debug, Clone)]
struct DownLevel {
    res0: ResBlock,
    res1: ResBlock,
    downsample: Option<Conv1d>,
}

#[derive(Debug, Clone)]
enum Upsampler {
    NearestConv(Conv1d),
    ConvTranspose(candle_nn::ConvTranspose1d),
}

#[derive(Debug, Clone)]
struct UpLevel {
    res0: ResBlock,
    res1: ResBlock,
    upsample: Upsampler,
}

/// The conditional 1-D U-Net (see the module docs for the structure and the
/// variable names).
#[derive(Debug, Clone)]
pub struct ConditionalUnet1d {
    cfg: UnetConfig,
    /// `exp(−i · ln(10⁴)/(h−1))`, `i < h = d/2`, as a `[1, h]` row.
    freqs: Tensor,
    step_l1: Linear,
    step_l2: Linear,
    down: Vec<DownLevel>,
    mid: [ResBlock; 2],
    up: Vec<UpLevel>,
    final_block: Conv1dBlock,
    final_conv: Conv1d,
}

/// Sinusoidal frequencies of DP's `SinusoidalPosEmb`: `exp(−i·ln(10⁴)/(h−1))`.
pub fn sinusoidal_freqs(dim: usize) -> Vec<f32> {
    let half = dim / 2;
    let scale = (10_000f64).ln() / (half as f64 - 1.0);
    (0..half)
        .map(|i| (-(i as f64) * scale).exp() as f32)
        .collect()
}

impl ConditionalUnet1d {
    /// Creates (or loads, with a VarBuilder over existing tensors) every
    /// variable under the names documented in the module docs.
    pub fn new(vb: VarBuilder, cfg: &UnetConfig) -> Result<Self> {
        cfg.validate()
            .map_err(|e| candle_core::Error::Msg(format!("UnetConfig: {e}")))?;
        let d = cfg.step_embed_dim;
        let freqs =
            Tensor::from_vec(sinusoidal_freqs(d), (1, d / 2), vb.device())?.to_dtype(vb.dtype())?;
        let step_l1 = candle_nn::linear(d, 4 * d, vb.pp("diffusion_step_encoder.1"))?;
        let step_l2 = candle_nn::linear(4 * d, d, vb.pp("diffusion_step_encoder.3"))?;
        let levels = cfg.level_dims();
        let n = levels.len();
        let res = |p: String, c_in, c_out| ResBlock::new(vb.pp(p), cfg, ResShape { c_in, c_out });
        let stride2 = Conv1dConfig {
            padding: 1,
            stride: 2,
            ..Default::default()
        };
        let same3 = Conv1dConfig {
            padding: 1,
            ..Default::default()
        };
        let mut down = Vec::with_capacity(n);
        for (i, &(a, b)) in levels.iter().enumerate() {
            down.push(DownLevel {
                res0: res(format!("down_modules.{i}.0"), a, b)?,
                res1: res(format!("down_modules.{i}.1"), b, b)?,
                downsample: if i + 1 < n {
                    Some(conv1d(
                        b,
                        b,
                        3,
                        stride2,
                        vb.pp(format!("down_modules.{i}.2.conv")),
                    )?)
                } else {
                    None
                },
            });
        }
        let c_mid = *cfg.down_dims.last().expect("validated: non-empty");
        let mid = [
            res("mid_modules.0".into(), c_mid, c_mid)?,
            res("mid_modules.1".into(), c_mid, c_mid)?,
        ];
        let mut up = Vec::with_capacity(n.saturating_sub(1));
        for (j, &(a, b)) in levels[1..].iter().rev().enumerate() {
            up.push(UpLevel {
                res0: res(format!("up_modules.{j}.0"), 2 * b, a)?,
                res1: res(format!("up_modules.{j}.1"), a, a)?,
                upsample: match cfg.upsample {
                    UpsampleKind::NearestConv => Upsampler::NearestConv(conv1d(
                        a,
                        a,
                        3,
                        same3,
                        vb.pp(format!("up_modules.{j}.2.conv")),
                    )?),
                    UpsampleKind::ConvTranspose => {
                        let (k, stride, padding) = CONV_TRANSPOSE_GEOMETRY;
                        let tc = candle_nn::ConvTranspose1dConfig {
                            padding,
                            stride,
                            ..Default::default()
                        };
                        Upsampler::ConvTranspose(candle_nn::conv_transpose1d(
                            a,
                            a,
                            k,
                            tc,
                            vb.pp(format!("up_modules.{j}.2.conv_transpose")),
                        )?)
                    }
                },
            });
        }
        let c0 = cfg.down_dims[0];
        let final_block =
            Conv1dBlock::new(vb.pp("final_conv.0"), c0, c0, cfg.kernel_size, cfg.n_groups)?;
        let final_conv = conv1d(
            c0,
            cfg.action_dim,
            1,
            Conv1dConfig::default(),
            vb.pp("final_conv.1"),
        )?;
        Ok(Self {
            cfg: cfg.clone(),
            freqs,
            step_l1,
            step_l2,
            down,
            mid,
            up,
            final_block,
            final_conv,
        })
    }

    pub fn config(&self) -> &UnetConfig {
        &self.cfg
    }

    /// `sample` `[B, horizon, action_dim]`, `timestep` `[B]` (f32, may be
    /// fractional), `global_cond` `[B, global_cond_dim]`
    /// → `[B, horizon, action_dim]` (the noise or sample prediction,
    /// depending on how it was trained).
    pub fn forward(
        &self,
        sample: &Tensor,
        timestep: &Tensor,
        global_cond: &Tensor,
    ) -> Result<Tensor> {
        let cfg = &self.cfg;
        let (b, t, a) = sample.dims3()?;
        if t != cfg.horizon || a != cfg.action_dim {
            candle_core::bail!(
                "ConditionalUnet1d: sample is [{b}, {t}, {a}], expected [B, {}, {}]",
                cfg.horizon,
                cfg.action_dim
            );
        }
        if timestep.dims() != [b] {
            candle_core::bail!(
                "ConditionalUnet1d: timestep is {:?}, expected [{b}]",
                timestep.dims()
            );
        }
        if global_cond.dims() != [b, cfg.global_cond_dim] {
            candle_core::bail!(
                "ConditionalUnet1d: global_cond is {:?}, expected [{b}, {}]",
                global_cond.dims(),
                cfg.global_cond_dim
            );
        }
        // Step embedding: [sin(t·f), cos(t·f)] → Linear → Mish → Linear.
        let arg = timestep.unsqueeze(1)?.broadcast_mul(&self.freqs)?;
        let emb = Tensor::cat(&[arg.sin()?, arg.cos()?], D::Minus1)?;
        let emb = self.step_l2.forward(&mish(&self.step_l1.forward(&emb)?)?)?;
        let cond = if cfg.global_cond_dim > 0 {
            Tensor::cat(&[&emb, global_cond], D::Minus1)?
        } else {
            emb
        };
        // Every FiLM encoder starts with Mish(cond): compute it once.
        let cond_act = mish(&cond)?;

        let mut x = sample.transpose(1, 2)?.contiguous()?; // [B, A, T]
        let mut skips = Vec::with_capacity(self.down.len());
        for lvl in &self.down {
            x = lvl.res0.forward(&x, &cond_act)?;
            x = lvl.res1.forward(&x, &cond_act)?;
            skips.push(x.clone());
            if let Some(ds) = &lvl.downsample {
                x = ds.forward(&x)?;
            }
        }
        for m in &self.mid {
            x = m.forward(&x, &cond_act)?;
        }
        for lvl in &self.up {
            let skip = skips.pop().expect("one skip per down level");
            x = Tensor::cat(&[&x, &skip], 1)?;
            x = lvl.res0.forward(&x, &cond_act)?;
            x = lvl.res1.forward(&x, &cond_act)?;
            x = match &lvl.upsample {
                Upsampler::NearestConv(conv) => {
                    let len = x.dim(2)?;
                    conv.forward(&x.upsample_nearest1d(2 * len)?)?
                }
                Upsampler::ConvTranspose(ct) => ct.forward(&x)?,
            };
        }
        let x = self.final_conv.forward(&self.final_block.forward(&x)?)?;
        x.transpose(1, 2)?.contiguous()
    }
}

/// Convenience for callers that only need the model in f32 on the CPU.
pub fn new_f32_cpu(cfg: &UnetConfig, vm: &candle_nn::VarMap) -> Result<ConditionalUnet1d> {
    let vb = VarBuilder::from_varmap(vm, DType::F32, &candle_core::Device::Cpu);
    ConditionalUnet1d::new(vb, cfg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use candle_nn::{Optimizer, VarMap};

    fn tiny() -> UnetConfig {
        UnetConfig {
            action_dim: 2,
            horizon: 8,
            global_cond_dim: 6,
            down_dims: vec![16, 32],
            kernel_size: 3,
            n_groups: 4,
            step_embed_dim: 8,
            upsample: UpsampleKind::NearestConv,
        }
    }

    fn inputs(cfg: &UnetConfig, b: usize) -> (Tensor, Tensor, Tensor) {
        let dev = Device::Cpu;
        let x = Tensor::randn(0f32, 1.0, (b, cfg.horizon, cfg.action_dim), &dev).unwrap();
        let t = Tensor::new(&[3.0f32, 57.5, 0.0, 99.0][..b], &dev).unwrap();
        let c = Tensor::randn(0f32, 1.0, (b, cfg.global_cond_dim), &dev).unwrap();
        (x, t, c)
    }

    #[test]
    fn default_config_is_valid_and_bad_fields_are_named() {
        UnetConfig::default().validate().unwrap();
        let bad = |c: UnetConfig| c.validate().unwrap_err();
        let d = UnetConfig::default;
        assert!(bad(UnetConfig { horizon: 10, ..d() }).contains("horizon"));
        assert!(
            bad(UnetConfig {
                down_dims: vec![64, 100],
                ..d()
            })
            .contains("down_dims[1]")
        );
        assert!(
            bad(UnetConfig {
                kernel_size: 4,
                ..d()
            })
            .contains("kernel_size")
        );
        assert!(bad(UnetConfig { n_groups: 0, ..d() }).contains("n_groups"));
        assert!(
            bad(UnetConfig {
                action_dim: 0,
                ..d()
            })
            .contains("action_dim")
        );
        let c = UnetConfig {
            step_embed_dim: 7,
            ..d()
        };
        assert!(c.validate().unwrap_err().contains("step_embed_dim"));
    }

    #[test]
    fn output_shape_matches_input_for_default_and_tiny() {
        for cfg in [UnetConfig::default(), tiny()] {
            let vm = VarMap::new();
            let m = new_f32_cpu(&cfg, &vm).unwrap();
            let (x, t, c) = inputs(&cfg, 3);
            let y = m.forward(&x, &t, &c).unwrap();
            assert_eq!(y.dims(), &[3, cfg.horizon, cfg.action_dim]);
            assert!(
                y.flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap()
                    .iter()
                    .all(|v| v.is_finite())
            );
        }
    }

    #[test]
    fn batch_rows_are_independent() {
        // GroupNorm normalises per sample; a batch-mixing bug would show here.
        let cfg = tiny();
        let vm = VarMap::new();
        let m = new_f32_cpu(&cfg, &vm).unwrap();
        let (x, t, c) = inputs(&cfg, 3);
        let y = m.forward(&x, &t, &c).unwrap();
        let y1 = m
            .forward(
                &x.narrow(0, 1, 1).unwrap(),
                &t.narrow(0, 1, 1).unwrap(),
                &c.narrow(0, 1, 1).unwrap(),
            )
            .unwrap();
        let d = (y.narrow(0, 1, 1).unwrap() - y1)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap();
        assert!(d.to_scalar::<f32>().unwrap() < 1e-5);
    }

    #[test]
    fn n_params_and_names_match_the_varmap() {
        for cfg in [UnetConfig::default(), tiny()] {
            let vm = VarMap::new();
            let _m = new_f32_cpu(&cfg, &vm).unwrap();
            let data = vm.data().lock().unwrap();
            let total: usize = data.values().map(|v| v.elem_count()).sum();
            assert_eq!(total, cfg.n_params());
            let specs = cfg.param_shapes();
            assert_eq!(specs.len(), data.len());
            for (name, shape) in specs {
                let v = data
                    .get(&name)
                    .unwrap_or_else(|| panic!("{name} missing from VarMap"));
                assert_eq!(v.dims(), shape.as_slice(), "{name}");
            }
        }
    }

    #[test]
    fn one_adamw_step_lowers_the_loss_and_every_var_gets_a_gradient() {
        let cfg = tiny();
        let vm = VarMap::new();
        let m = new_f32_cpu(&cfg, &vm).unwrap();
        let (x, t, c) = inputs(&cfg, 4);
        let target = Tensor::randn(0f32, 1.0, x.dims(), &Device::Cpu).unwrap();
        let loss = |m: &ConditionalUnet1d| {
            (m.forward(&x, &t, &c).unwrap() - &target)
                .unwrap()
                .sqr()
                .unwrap()
                .mean_all()
                .unwrap()
        };
        let l0 = loss(&m);
        let grads = l0.backward().unwrap();
        for (name, v) in vm.data().lock().unwrap().iter() {
            let g = grads
                .get(v.as_tensor())
                .unwrap_or_else(|| panic!("no gradient for {name}"));
            let n = g
                .sqr()
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            assert!(n.is_finite(), "{name}");
        }
        let params = candle_nn::ParamsAdamW {
            lr: 1e-3,
            ..Default::default()
        };
        let mut opt = candle_nn::AdamW::new(vm.all_vars(), params).unwrap();
        opt.step(&grads).unwrap();
        let l1 = loss(&m);
        let (l0, l1) = (
            l0.to_scalar::<f32>().unwrap(),
            l1.to_scalar::<f32>().unwrap(),
        );
        assert!(l1 < l0, "loss {l0} -> {l1}");
    }

    #[test]
    fn timestep_and_cond_change_the_output() {
        let cfg = tiny();
        let vm = VarMap::new();
        let m = new_f32_cpu(&cfg, &vm).unwrap();
        let (x, t, c) = inputs(&cfg, 2);
        let y = m.forward(&x, &t, &c).unwrap();
        let t2 = (&t + 10.0).unwrap();
        let c2 = (&c + 1.0).unwrap();
        for y2 in [
            m.forward(&x, &t2, &c).unwrap(),
            m.forward(&x, &t, &c2).unwrap(),
        ] {
            let d = (&y - y2)
                .unwrap()
                .abs()
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            assert!(d > 1e-4, "{d}");
        }
    }
}
