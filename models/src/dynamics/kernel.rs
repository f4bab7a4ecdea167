//! An allocation-free linear layer, `y = act(x · Wᵀ + b)`, for the batched
//! dynamics forward pass.
//!
//! # Why not `runtime::gemm`
//! `matrixmultiply::sgemm` (behind `runtime::gemm::sgemm_bt`) allocates its
//! packing buffer on **every call** (`make_packing_buffer` → `Alloc::new`,
//! matrixmultiply 0.3.11 `src/gemm.rs`); only the small mask buffer is
//! thread-local. One rollout step is three gemms, so an MPPI replan would
//! allocate 72 times. The real-time rules forbid that, so the weights are
//! packed here once, at construction, and the product runs on caller-owned
//! buffers. `runtime::gemm` is still available as a backend
//! ([`super::runtime::Backend::Matrixmultiply`]) for comparison.
//!
//! # Layout
//! `W` (`[out × in]`) is packed into panels of [`NR`] = 16 outputs, one
//! 64-byte-aligned row of 16 weights per input: `panel[p][k][j] =
//! W[16p + j][k]`, zero past `out`. The micro-kernel keeps an 8 × 32 block
//! of `y` in 16 AVX-512 registers, streams two panels and broadcasts `x`
//! straight from its rows (no packing of `x`: it changes every call and a
//! block of 8 rows is only 8 KiB). Outputs are written in whole panels, so
//! `y`'s row stride must be at least `out` rounded up to 16; the padding
//! columns come out as `act(0)` = 0, and the next layer never reads them.
//! Without AVX-512 the same loop nest runs as portable code (AVX2/FMA when
//! the CPU has them), which the compiler vectorises.

/// Outputs per panel (one AVX-512 register of f32).
pub const NR: usize = 16;
/// Rows of `x` per micro-tile.
const MR: usize = 8;

/// 16 floats on a cache line, so a panel row is one aligned load.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C, align(64))]
pub struct Lane(pub [f32; NR]);

/// `out` rounded up to whole panels: the row stride `y` needs.
pub const fn padded(out: usize) -> usize {
    out.div_ceil(NR) * NR
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Isa {
    #[cfg(target_arch = "x86_64")]
    Avx512,
    #[cfg(target_arch = "x86_64")]
    Avx2Fma,
    Portable,
}

impl Isa {
    fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return Isa::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return Isa::Avx2Fma;
            }
        }
        Isa::Portable
    }
}

/// A linear layer packed for [`PackedLinear::forward`].
#[derive(Clone, Debug)]
pub struct PackedLinear {
    in_dim: usize,
    out_dim: usize,
    panels: usize,
    /// `[panels][in_dim]` lanes.
    w: Vec<Lane>,
    /// `[panels]` lanes of bias, zero past `out_dim`.
    b: Vec<Lane>,
    isa: Isa,
}

impl PackedLinear {
    /// Packs `weight` (`[out × in]`, row-major) and `bias` (`[out]`).
    ///
    /// # Panics
    /// If the slices do not have those lengths.
    pub fn new(in_dim: usize, out_dim: usize, weight: &[f32], bias: &[f32]) -> Self {
        assert!(weight.len() == in_dim * out_dim && bias.len() == out_dim);
        let panels = out_dim.div_ceil(NR);
        let mut w = vec![Lane::default(); panels * in_dim];
        let mut b = vec![Lane::default(); panels];
        for o in 0..out_dim {
            let (p, j) = (o / NR, o % NR);
            for k in 0..in_dim {
                w[p * in_dim + k].0[j] = weight[o * in_dim + k];
            }
            b[p].0[j] = bias[o];
        }
        Self {
            in_dim,
            out_dim,
            panels,
            w,
            b,
            isa: Isa::detect(),
        }
    }

    pub fn in_dim(&self) -> usize {
        self.in_dim
    }

    pub fn out_dim(&self) -> usize {
        self.out_dim
    }

    /// Which instruction set the kernel uses (for reports).
    pub fn isa_name(&self) -> &'static str {
        match self.isa {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => "avx512f",
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2Fma => "avx2+fma",
            Isa::Portable => "portable",
        }
    }

    /// `y[i][..padded(out)] = act(x[i][..in] · Wᵀ + b)` for rows `i < m`;
    /// `x` has row stride `ldx ≥ in`, `y` row stride `ldy ≥ padded(out)`.
    /// `relu` selects the activation (identity otherwise). Never allocates.
    ///
    /// # Panics
    /// If a stride is too small or a buffer too short for `m` rows.
    pub fn forward(&self, m: usize, x: &[f32], ldx: usize, y: &mut [f32], ldy: usize, relu: bool) {
        if m == 0 {
            return;
        }
        let width = self.panels * NR;
        assert!(ldx >= self.in_dim && ldy >= width);
        assert!(x.len() >= (m - 1) * ldx + self.in_dim);
        assert!(y.len() >= (m - 1) * ldy + width);
        let job = Job {
            k: self.in_dim,
            x: x.as_ptr(),
            ldx,
            y: y.as_mut_ptr(),
            ldy,
            relu,
        };
        // SAFETY: the asserts above bound every row the tiles read
        // (`r < m`, columns `< in_dim ≤ ldx`) and write (columns
        // `< panels·NR ≤ ldy`); the panel pointers stay inside `w` and `b`.
        // The SIMD paths only run when `detect` found their features.
        unsafe {
            match self.isa {
                #[cfg(target_arch = "x86_64")]
                Isa::Avx512 => self.run_avx512(m, &job),
                #[cfg(target_arch = "x86_64")]
                Isa::Avx2Fma => self.run_avx2(m, &job),
                Isa::Portable => self.run_portable(m, &job),
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn run_avx512(&self, m: usize, job: &Job) {
        // SAFETY: forwarded from `forward`.
        unsafe { self.drive::<avx512::Tile>(m, job) }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn run_avx2(&self, m: usize, job: &Job) {
        // SAFETY: forwarded from `forward`; the portable tile is inlined
        // here and so compiled for AVX2/FMA.
        unsafe { self.drive::<portable::Tile>(m, job) }
    }

    unsafe fn run_portable(&self, m: usize, job: &Job) {
        // SAFETY: forwarded from `forward`.
        unsafe { self.drive::<portable::Tile>(m, job) }
    }

    /// The loop nest: pairs of panels outermost (their weights, 2 × in × 64
    /// bytes, stay in L1 while every row block streams past), then blocks of
    /// [`MR`] rows.
    #[inline(always)]
    unsafe fn drive<T: TileKernel>(&self, m: usize, job: &Job) {
        let mut p = 0;
        while p < self.panels {
            let two = p + 1 < self.panels;
            let w = self.w[p * self.in_dim..].as_ptr();
            let b = self.b[p..].as_ptr();
            let mut r0 = 0;
            while r0 < m {
                let rows = (m - r0).min(MR);
                // SAFETY: rows r0..r0+rows < m and panel columns p·NR.. are
                // inside the buffers (checked by `forward`).
                unsafe {
                    T::tile(
                        rows,
                        two,
                        job,
                        job.x.add(r0 * job.ldx),
                        w,
                        self.in_dim,
                        b,
                        job.y.add(r0 * job.ldy + p * NR),
                    );
                }
                r0 += rows;
            }
            p += if two { 2 } else { 1 };
        }
    }
}

/// What one `forward` call works on.
struct Job {
    k: usize,
    x: *const f32,
    ldx: usize,
    y: *mut f32,
    ldy: usize,
    relu: bool,
}

/// One micro-tile, statically dispatched so it inlines into the caller's
/// target-feature context: `(rows ≤ MR, two panels?, job, x rows, panel
/// weights, in_dim (panel stride in lanes), bias lanes, y tile)`.
trait TileKernel {
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile(
        rows: usize,
        two: bool,
        job: &Job,
        x: *const f32,
        w: *const Lane,
        k_stride: usize,
        b: *const Lane,
        y: *mut f32,
    );
}

/// Expands `rows`/`two` into the const-generic tile `$tile::<R, P>`.
macro_rules! dispatch {
    ($tile:ident, $rows:expr, $two:expr, $($arg:expr),*) => {
        match ($rows, $two) {
            (8, true) => $tile::<8, 2>($($arg),*),
            (8, false) => $tile::<8, 1>($($arg),*),
            (7, true) => $tile::<7, 2>($($arg),*),
            (7, false) => $tile::<7, 1>($($arg),*),
            (6, true) => $tile::<6, 2>($($arg),*),
            (6, false) => $tile::<6, 1>($($arg),*),
            (5, true) => $tile::<5, 2>($($arg),*),
            (5, false) => $tile::<5, 1>($($arg),*),
            (4, true) => $tile::<4, 2>($($arg),*),
            (4, false) => $tile::<4, 1>($($arg),*),
            (3, true) => $tile::<3, 2>($($arg),*),
            (3, false) => $tile::<3, 1>($($arg),*),
            (2, true) => $tile::<2, 2>($($arg),*),
            (2, false) => $tile::<2, 1>($($arg),*),
            (1, true) => $tile::<1, 2>($($arg),*),
            (1, false) => $tile::<1, 1>($($arg),*),
            _ => unreachable!("tiles have 1..=8 rows"),
        }
    };
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::{Job, Lane, NR, TileKernel};
    use std::arch::x86_64::*;

    pub(super) struct Tile;

    impl TileKernel for Tile {
        /// # Safety
        /// AVX-512F must be available and the pointers valid (see `forward`).
        #[inline(always)]
        unsafe fn tile(
            rows: usize,
            two: bool,
            job: &Job,
            x: *const f32,
            w: *const Lane,
            k_stride: usize,
            b: *const Lane,
            y: *mut f32,
        ) {
            // SAFETY: forwarded.
            unsafe { dispatch!(tile, rows, two, job, x, w, k_stride, b, y) }
        }
    }

    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile<const R: usize, const P: usize>(
        job: &Job,
        x: *const f32,
        w: *const Lane,
        k_stride: usize,
        b: *const Lane,
        y: *mut f32,
    ) {
        // SAFETY: every pointer offset stays within the rows/panels the
        // caller checked; `Lane` is 64-byte aligned, so the panel loads are
        // aligned loads.
        unsafe {
            let mut acc = [[_mm512_setzero_ps(); P]; R];
            for p in 0..P {
                let bias = _mm512_load_ps((*b.add(p)).0.as_ptr());
                for row in acc.iter_mut() {
                    row[p] = bias;
                }
            }
            for k in 0..job.k {
                let mut wv = [_mm512_setzero_ps(); P];
                for (p, v) in wv.iter_mut().enumerate() {
                    *v = _mm512_load_ps((*w.add(p * k_stride + k)).0.as_ptr());
                }
                for (r, row) in acc.iter_mut().enumerate() {
                    let a = _mm512_set1_ps(*x.add(r * job.ldx + k));
                    for p in 0..P {
                        row[p] = _mm512_fmadd_ps(a, wv[p], row[p]);
                    }
                }
            }
            let zero = _mm512_setzero_ps();
            for (r, row) in acc.iter().enumerate() {
                for (p, &v) in row.iter().enumerate() {
                    // max(0, v), operands in this order: vmaxps returns its
                    // second operand when one is NaN, so a NaN survives the
                    // activation and MPPI can see it.
                    let v = if job.relu { _mm512_max_ps(zero, v) } else { v };
                    _mm512_storeu_ps(y.add(r * job.ldy + p * NR), v);
                }
            }
        }
    }
}

mod portable {
    use super::{Job, Lane, NR, TileKernel};

    pub(super) struct Tile;

    impl TileKernel for Tile {
        /// # Safety
        /// The pointers must be valid (see `forward`).
        #[inline(always)]
        unsafe fn tile(
            rows: usize,
            two: bool,
            job: &Job,
            x: *const f32,
            w: *const Lane,
            k_stride: usize,
            b: *const Lane,
            y: *mut f32,
        ) {
            // SAFETY: forwarded.
            unsafe { dispatch!(tile, rows, two, job, x, w, k_stride, b, y) }
        }
    }

    /// The same tile in plain Rust over `[f32; 16]` accumulators, which the
    /// compiler turns into vector code for whatever the caller enabled.
    #[inline(always)]
    unsafe fn tile<const R: usize, const P: usize>(
        job: &Job,
        x: *const f32,
        w: *const Lane,
        k_stride: usize,
        b: *const Lane,
        y: *mut f32,
    ) {
        // SAFETY: as in the AVX-512 tile.
        unsafe {
            let mut acc = [[[0.0f32; NR]; P]; R];
            for row in acc.iter_mut() {
                for (p, lane) in row.iter_mut().enumerate() {
                    *lane = (*b.add(p)).0;
                }
            }
            for k in 0..job.k {
                for (r, row) in acc.iter_mut().enumerate() {
                    let a = *x.add(r * job.ldx + k);
                    for (p, lane) in row.iter_mut().enumerate() {
                        let wv = &(*w.add(p * k_stride + k)).0;
                        for j in 0..NR {
                            lane[j] = a.mul_add(wv[j], lane[j]);
                        }
                    }
                }
            }
            for (r, row) in acc.iter().enumerate() {
                for (p, lane) in row.iter().enumerate() {
                    let dst = y.add(r * job.ldy + p * NR);
                    for (j, &v) in lane.iter().enumerate() {
                        // Not `f32::max`, which would turn NaN into 0.
                        *dst.add(j) = if job.relu && v < 0.0 { 0.0 } else { v };
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reference(m: usize, n_in: usize, n_out: usize, x: &[f32], w: &[f32], b: &[f32]) -> Vec<f32> {
        let mut y = vec![0.0; m * n_out];
        for i in 0..m {
            for o in 0..n_out {
                let s: f64 = (0..n_in)
                    .map(|k| f64::from(x[i * n_in + k]) * f64::from(w[o * n_in + k]))
                    .sum();
                y[i * n_out + o] = (s + f64::from(b[o])) as f32;
            }
        }
        y
    }

    fn check(m: usize, n_in: usize, n_out: usize, relu: bool, isa: Isa) {
        let x: Vec<f32> = (0..m * n_in).map(|i| (i as f32 * 0.37).sin()).collect();
        let w: Vec<f32> = (0..n_out * n_in)
            .map(|i| (i as f32 * 0.11).cos() * 0.3)
            .collect();
        let b: Vec<f32> = (0..n_out).map(|i| i as f32 * 0.01 - 0.2).collect();
        let mut layer = PackedLinear::new(n_in, n_out, &w, &b);
        layer.isa = isa;
        let ldy = padded(n_out) + 16;
        let mut y = vec![f32::NAN; m * ldy];
        layer.forward(m, &x, n_in, &mut y, ldy, relu);
        let want = reference(m, n_in, n_out, &x, &w, &b);
        for i in 0..m {
            for o in 0..padded(n_out) {
                let got = y[i * ldy + o];
                let want = if o < n_out {
                    let v = want[i * n_out + o];
                    if relu && v < 0.0 { 0.0 } else { v }
                } else {
                    0.0 // padding: act(0 + 0)
                };
                assert!(
                    (got - want).abs() <= 1e-4 * (1.0 + want.abs()),
                    "{isa:?} m={m} in={n_in} out={n_out} [{i},{o}]: {got} vs {want}"
                );
            }
            // Past the padded width, untouched.
            assert!(y[i * ldy + padded(n_out)].is_nan());
        }
    }

    #[test]
    fn matches_a_reference_product_on_every_path_and_tail() {
        let mut isas = vec![Isa::Portable];
        let native = Isa::detect();
        if native != Isa::Portable {
            isas.push(native);
        }
        #[cfg(target_arch = "x86_64")]
        if native == Isa::Avx512 && std::arch::is_x86_feature_detected!("avx2") {
            isas.push(Isa::Avx2Fma);
        }
        for isa in isas {
            for (m, n_in, n_out) in [
                (1, 6, 5),
                (13, 6, 40),
                (8, 33, 32),
                (21, 64, 48),
                (64, 256, 256),
            ] {
                check(m, n_in, n_out, false, isa);
                check(m, n_in, n_out, true, isa);
            }
        }
    }
}
