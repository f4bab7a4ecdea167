//! The dynamics MLP in candle: training and the numerical reference the
//! runtime is checked against. Every op here allocates (candle), so this
//! never runs on the real-time path; [`super::runtime`] does.

use candle_core::{D, DType, Device, Result, Tensor, Var};

use super::features::{CONTACT_GATE_MM, GATE_CENTRE_MM};
use super::file::{DynamicsMeta, DynamicsWeights, Linear};

pub struct DynamicsModel {
    /// `(weight [out × in], bias [out])` per layer.
    layers: Vec<(Var, Var)>,
    in_mean: Tensor,
    in_std: Tensor,
    out_mean: Tensor,
    out_std: Tensor,
    meta: DynamicsMeta,
    device: Device,
}

/// Column `i` of a `[B, n]` tensor, as `[B, 1]`.
fn col(t: &Tensor, i: usize) -> Result<Tensor> {
    t.narrow(1, i, 1)
}

/// 1 where the pusher's path from `p` along `d` (block frame, `[B, 1]`
/// columns) comes within the gate radius of the T's centre, else 0.
fn contact_mask(px: &Tensor, py: &Tensor, dx: &Tensor, dy: &Tensor) -> Result<Tensor> {
    let (px, py, dx, dy) = (px.detach(), py.detach(), dx.detach(), dy.detach());
    let cx = px.affine(-1.0, f64::from(GATE_CENTRE_MM[0]))?;
    let cy = py.affine(-1.0, f64::from(GATE_CENTRE_MM[1]))?;
    let dd = (dx.sqr()? + dy.sqr()?)?;
    let dot = ((&cx * &dx)? + (&cy * &dy)?)?;
    // dd = 0 (no motion): u = 0 via the clamp of 0 / tiny.
    let u = (dot / dd.affine(1.0, 1e-12)?)?.clamp(0f32, 1f32)?;
    let ex = (cx - (&u * &dx)?)?;
    let ey = (cy - (&u * &dy)?)?;
    let d2 = (ex.sqr()? + ey.sqr()?)?;
    let g2 = f64::from(CONTACT_GATE_MM * CONTACT_GATE_MM);
    d2.le(g2)?.to_dtype(DType::F32)
}

impl DynamicsModel {
    pub fn from_weights(w: &DynamicsWeights, device: &Device) -> Result<Self> {
        let row = |v: &[f32]| Tensor::from_slice(v, (1, v.len()), device);
        let layers = w
            .layers
            .iter()
            .map(|l| {
                let wt = Tensor::from_slice(&l.weight, (l.out_dim, l.in_dim), device)?;
                let bt = Tensor::from_slice(&l.bias, l.out_dim, device)?;
                Ok((Var::from_tensor(&wt)?, Var::from_tensor(&bt)?))
            })
            .collect::<Result<Vec<_>>>()?;
        let n = &w.meta.normaliser;
        Ok(Self {
            layers,
            in_mean: row(&n.in_mean)?,
            in_std: row(&n.in_std)?,
            out_mean: row(&n.out_mean)?,
            out_std: row(&n.out_std)?,
            meta: w.meta.clone(),
            device: device.clone(),
        })
    }

    /// The current parameters as a weights container (same metadata).
    pub fn to_weights(&self) -> Result<DynamicsWeights> {
        let layers = self
            .layers
            .iter()
            .map(|(w, b)| {
                let (out_dim, in_dim) = w.dims2()?;
                Ok(Linear {
                    in_dim,
                    out_dim,
                    weight: w.as_tensor().flatten_all()?.to_vec1()?,
                    bias: b.as_tensor().to_vec1()?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(DynamicsWeights {
            meta: self.meta.clone(),
            layers,
        })
    }

    pub fn meta_mut(&mut self) -> &mut DynamicsMeta {
        &mut self.meta
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The trainable parameters, for the optimiser.
    pub fn vars(&self) -> Vec<Var> {
        self.layers
            .iter()
            .flat_map(|(w, b)| [w.clone(), b.clone()])
            .collect()
    }

    /// Normalised features `[B, 6]` → normalised residual `[B, 5]`.
    pub fn forward_normalised(&self, x: &Tensor) -> Result<Tensor> {
        let last = self.layers.len() - 1;
        let mut h = x.clone();
        for (i, (w, b)) in self.layers.iter().enumerate() {
            h = h
                .matmul(&w.as_tensor().t()?)?
                .broadcast_add(b.as_tensor())?;
            if i != last {
                h = h.relu()?;
            }
        }
        Ok(h)
    }

    /// Raw features → raw block-frame residual, normalisation included
    /// (without the contact gate, which [`Self::step`] applies).
    pub fn residuals(&self, feats: &Tensor) -> Result<Tensor> {
        let x = feats
            .broadcast_sub(&self.in_mean)?
            .broadcast_div(&self.in_std)?;
        self.forward_normalised(&x)?
            .broadcast_mul(&self.out_std)?
            .broadcast_add(&self.out_mean)
    }

    /// One differentiable step: states `[B, 5]`, actions `[B, 2]` (mm,
    /// rad) → next states `[B, 5]`. The same transform as
    /// [`super::features::features`] and [`super::features::decode`].
    pub fn step(&self, s: &Tensor, a: &Tensor) -> Result<Tensor> {
        let (bx, by, th) = (col(s, 0)?, col(s, 1)?, col(s, 2)?);
        let (px, py) = (col(s, 3)?, col(s, 4)?);
        let (c, sn) = (th.cos()?, th.sin()?);
        // Table → block frame: (c·vx + s·vy, −s·vx + c·vy).
        let local = |vx: &Tensor, vy: &Tensor| -> Result<(Tensor, Tensor)> {
            Ok((((&c * vx)? + (&sn * vy)?)?, ((&c * vy)? - (&sn * vx)?)?))
        };
        let (plx, ply) = local(&(&px - &bx)?, &(&py - &by)?)?;
        let (tlx, tly) = local(&(col(a, 0)? - &bx)?, &(col(a, 1)? - &by)?)?;
        let step_x = (&tlx - &plx)?;
        let step_y = (&tly - &ply)?;
        let feats = Tensor::cat(&[&plx, &ply, &tlx, &tly, &step_x, &step_y], D::Minus1)?;
        let r = self.residuals(&feats)?;
        // The contact gate (see `features::may_touch`): a constant mask, so
        // no gradient flows through it.
        let gate = contact_mask(&plx, &ply, &step_x, &step_y)?;
        let r = Tensor::cat(
            &[r.narrow(1, 0, 3)?.broadcast_mul(&gate)?, r.narrow(1, 3, 2)?],
            D::Minus1,
        )?;
        // Block frame → table: (c·rx − s·ry, s·rx + c·ry).
        let table = |rx: &Tensor, ry: &Tensor| -> Result<(Tensor, Tensor)> {
            Ok((((&c * rx)? - (&sn * ry)?)?, ((&sn * rx)? + (&c * ry)?)?))
        };
        let (dbx, dby) = table(&col(&r, 0)?, &col(&r, 1)?)?;
        let (dpx, dpy) = table(&col(&r, 3)?, &col(&r, 4)?)?;
        Tensor::cat(
            &[
                (bx + dbx)?,
                (by + dby)?,
                (th + col(&r, 2)?)?,
                (px + dpx)?,
                (py + dpy)?,
            ],
            D::Minus1,
        )
    }

    /// [`Self::step`] on plain rows (for tests and evaluation).
    pub fn step_rows(&self, states: &[[f32; 5]], actions: &[[f32; 2]]) -> Result<Vec<[f32; 5]>> {
        let s = Tensor::from_slice(states.as_flattened(), (states.len(), 5), &self.device)?;
        let a = Tensor::from_slice(actions.as_flattened(), (actions.len(), 2), &self.device)?;
        let next = self.step(&s, &a)?.to_dtype(DType::F32)?.to_vec2::<f32>()?;
        Ok(next
            .into_iter()
            .map(|r| r.try_into().expect("5 columns"))
            .collect())
    }
}
