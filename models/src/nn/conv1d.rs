//! A 1-D convolution for training, built from ops whose gradients are right.
//!
//! candle 0.11.1's CPU `conv1d` computes wrong weight gradients whenever the
//! batch is larger than one: its backward pass convolves with a
//! non-contiguous (transposed) kernel, and the kernel copy it makes for that
//! case is then not the one it multiplies with (upstream PR #3836, open; the
//! conv2d twin was fixed in #3736). Training with it does not learn. This
//! layer unfolds the padded input into `[B, Cin·K, L]` (K shifted slices)
//! and multiplies by the weight viewed as `[Cout, Cin·K]`: a matmul and
//! slicing, whose backward passes are correct. Stride 2 keeps every second
//! output column. The parameters are named and shaped like
//! `candle_nn::Conv1d`'s (`weight` `[Cout, Cin, K]`, `bias` `[Cout]`), so
//! files and the inference runtime are unchanged.

use candle_core::{Module, Result, Tensor};
use candle_nn::{Conv1dConfig, VarBuilder};

#[derive(Debug, Clone)]
pub struct Conv1d {
    weight: Tensor,
    bias: Tensor,
    padding: usize,
    stride: usize,
}

/// As `candle_nn::conv1d` (same names, shapes and initialisation hints);
/// supports stride 1 and 2, dilation 1, one group.
pub fn conv1d(
    in_channels: usize,
    out_channels: usize,
    kernel: usize,
    cfg: Conv1dConfig,
    vb: VarBuilder,
) -> Result<Conv1d> {
    if cfg.dilation != 1 || cfg.groups != 1 || !(1..=2).contains(&cfg.stride) {
        candle_core::bail!(
            "conv1d: only stride 1 or 2, dilation 1 and one group are supported, got {cfg:?}"
        );
    }
    let weight = vb.get_with_hints(
        (out_channels, in_channels, kernel),
        "weight",
        candle_nn::init::DEFAULT_KAIMING_NORMAL,
    )?;
    let bound = 1.0 / (in_channels as f64).sqrt();
    let bias = vb.get_with_hints(
        out_channels,
        "bias",
        candle_nn::Init::Uniform {
            lo: -bound,
            up: bound,
        },
    )?;
    Ok(Conv1d {
        weight,
        bias,
        padding: cfg.padding,
        stride: cfg.stride,
    })
}

impl Module for Conv1d {
    /// `x` `[B, Cin, L]` → `[B, Cout, L']`.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (batch, c_in, len) = x.dims3()?;
        let (c_out, _, k) = self.weight.dims3()?;
        let padded = if self.padding > 0 {
            x.pad_with_zeros(2, self.padding, self.padding)?
        } else {
            x.clone()
        };
        let full = len + 2 * self.padding + 1 - k;
        let columns = if k == 1 {
            padded
        } else {
            let shifted = (0..k)
                .map(|j| padded.narrow(2, j, full))
                .collect::<Result<Vec<_>>>()?;
            // [B, Cin, K, L] → [B, Cin·K, L], matching the weight's [Cin][K] order.
            Tensor::stack(&shifted, 2)?.reshape((batch, c_in * k, full))?
        };
        let y = self
            .weight
            .reshape((c_out, c_in * k))?
            .broadcast_matmul(&columns)?;
        let y = if self.stride == 2 {
            let kept = full.div_ceil(2);
            let even = if full % 2 == 1 {
                y.pad_with_zeros(2, 0, 1)?
            } else {
                y
            };
            even.reshape((batch, c_out, kept, 2))?
                .narrow(3, 0, 1)?
                .squeeze(3)?
        } else {
            y
        };
        y.broadcast_add(&self.bias.reshape((1, c_out, 1))?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};
    use candle_nn::VarMap;

    fn seeded(shape: (usize, usize, usize), seed: u64) -> Tensor {
        let n = shape.0 * shape.1 * shape.2;
        let v: Vec<f32> = (0..n)
            .map(|i| ((i as u64 * 2654435761 + seed * 97) % 1000) as f32 / 500.0 - 1.0)
            .collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    /// Forward equals candle's conv1d (whose forward is right), at both strides.
    #[test]
    fn forward_matches_candle() {
        for stride in [1, 2] {
            let vm = VarMap::new();
            let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
            let cfg = Conv1dConfig {
                padding: 2,
                stride,
                ..Default::default()
            };
            let ours = conv1d(3, 4, 5, cfg, vb.pp("c")).unwrap();
            let x = seeded((2, 3, 16), 1);
            let want = x.conv1d(&ours.weight, 2, stride, 1, 1).unwrap();
            let want = want
                .broadcast_add(&ours.bias.reshape((1, 4, 1)).unwrap())
                .unwrap();
            let got = ours.forward(&x).unwrap();
            assert_eq!(got.dims(), want.dims());
            let d = (got - want).unwrap().abs().unwrap().max_all().unwrap();
            assert!(d.to_scalar::<f32>().unwrap() < 1e-5, "stride {stride}");
        }
    }

    /// The weight gradient at batch 4 agrees with central finite
    /// differences (candle's own conv1d fails exactly this check).
    #[test]
    fn weight_gradient_matches_finite_differences() {
        let x = seeded((4, 3, 8), 2);
        let target = seeded((4, 2, 4), 3);
        let w = Var::from_tensor(&seeded((2, 3, 3), 4)).unwrap();
        let b = Var::from_tensor(&Tensor::zeros(2, DType::F32, &Device::Cpu).unwrap()).unwrap();
        let layer = Conv1d {
            weight: w.as_tensor().clone(),
            bias: b.as_tensor().clone(),
            padding: 1,
            stride: 2,
        };
        let loss = |l: &Conv1d| -> Tensor {
            (l.forward(&x).unwrap() - &target)
                .unwrap()
                .sqr()
                .unwrap()
                .sum_all()
                .unwrap()
        };
        let grads = loss(&layer).backward().unwrap();
        let g: Vec<f32> = grads
            .get(w.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let w0: Vec<f32> = w.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
        let eps = 1e-2f32;
        for i in 0..w0.len() {
            let at = |delta: f32| {
                let mut v = w0.clone();
                v[i] += delta;
                let l = Conv1d {
                    weight: Tensor::from_vec(v, (2, 3, 3), &Device::Cpu).unwrap(),
                    ..layer.clone()
                };
                loss(&l).to_scalar::<f32>().unwrap()
            };
            let fd = (at(eps) - at(-eps)) / (2.0 * eps);
            assert!(
                (fd - g[i]).abs() <= 1e-2 * (1.0 + fd.abs()),
                "w[{i}]: autograd {} vs fd {fd}",
                g[i]
            );
        }
    }
}
