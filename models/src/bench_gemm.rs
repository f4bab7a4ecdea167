//! `kernels::gemm` at the training engine's and MPPI's shapes, on every
//! kernel path this CPU runs, next to `matrixmultiply` on the same product
//! and the single-core roof (512³ through matrixmultiply), all measured in
//! one call. Numbers and ratios only; nothing is asserted.

use std::time::Instant;

use serde::Serialize;

use crate::kernels::{GemmScratch, Isa, gemm};

/// One product shape: `C[m×n] = A[m×k]·B[k×n]`, `A` stored transposed when
/// `a_transposed` (the weight-gradient layout, `Xᵀ·dY`).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Shape {
    pub what: &'static str,
    pub m: usize,
    pub k: usize,
    pub n: usize,
    pub a_transposed: bool,
}

/// The shapes the engine and MPPI run (M = B·T, K = C_in·5, N = C_out for
/// a convolution; M = samples for MPPI).
pub const SHAPES: &[Shape] = &[
    Shape {
        what: "conv fwd B·T=256 16→32",
        m: 256,
        k: 80,
        n: 32,
        a_transposed: false,
    },
    Shape {
        what: "conv fwd B·T=2048 64→128",
        m: 2048,
        k: 320,
        n: 128,
        a_transposed: false,
    },
    Shape {
        what: "conv fwd B·T=8192 32→64",
        m: 8192,
        k: 160,
        n: 64,
        a_transposed: false,
    },
    Shape {
        what: "conv fwd B·T=1024 128→256",
        m: 1024,
        k: 640,
        n: 256,
        a_transposed: false,
    },
    Shape {
        what: "conv dW (Cin·5)×Cout, K=B·T=4096",
        m: 320,
        k: 4096,
        n: 128,
        a_transposed: true,
    },
    Shape {
        what: "MPPI layer 1, K=256",
        m: 256,
        k: 30,
        n: 128,
        a_transposed: false,
    },
    Shape {
        what: "MPPI hidden, K=256",
        m: 256,
        k: 128,
        n: 128,
        a_transposed: false,
    },
];

#[derive(Debug, Clone, Serialize)]
pub struct PathRate {
    pub isa: String,
    pub gflops: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct ShapeReport {
    pub shape: Shape,
    /// `kernels::gemm` on each path, the chosen (`Isa::detect`) one first.
    pub paths: Vec<PathRate>,
    pub matrixmultiply_gflops: f64,
    /// Chosen path / roof.
    pub fraction_of_roof: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct GemmBenchReport {
    pub roof_gflops: f64,
    pub shapes: Vec<ShapeReport>,
}

impl GemmBenchReport {
    pub fn print_table(&self) {
        println!(
            "kernels::gemm, one thread; roof {:.1} GFLOP/s (512³ sgemm, matrixmultiply, this run)",
            self.roof_gflops
        );
        for r in &self.shapes {
            let s = r.shape;
            let paths: Vec<String> = r
                .paths
                .iter()
                .map(|p| format!("{} {:.1}", p.isa, p.gflops))
                .collect();
            println!(
                "{:<36} {:>5}x{:>4}x{:>4}  {}  matrixmultiply {:.1}  GFLOP/s; chosen = {:.0} % of roof",
                s.what,
                s.m,
                s.k,
                s.n,
                paths.join("  "),
                r.matrixmultiply_gflops,
                100.0 * r.fraction_of_roof
            );
        }
    }
}

/// Best-of-`reps` seconds of `f`, after one warm-up call.
fn best_of(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

pub fn bench_gemm(shapes: &[Shape]) -> GemmBenchReport {
    let roof_gflops = crate::runtime::gemm::single_core_roof_gflops();
    let chosen = Isa::detect();
    let mut isas = vec![chosen];
    isas.extend(Isa::available().into_iter().filter(|&i| i != chosen));
    let mut scratch = GemmScratch::new();
    let shapes = shapes
        .iter()
        .map(|&s| {
            let (m, k, n) = (s.m, s.k, s.n);
            let a: Vec<f32> = (0..m * k).map(|i| (i % 97) as f32 * 0.01).collect();
            let b: Vec<f32> = (0..k * n).map(|i| (i % 89) as f32 * 0.01).collect();
            let mut c = vec![0.0f32; m * n];
            let (rsa, csa) = if s.a_transposed { (1, m) } else { (k, 1) };
            let flop = 2.0 * (m * k * n) as f64;
            // About 0.2 s of work per measurement at 20 GFLOP/s.
            let reps = ((4e9 / flop) as usize).clamp(3, 200);
            let paths: Vec<PathRate> = isas
                .iter()
                .map(|&isa| {
                    let t = best_of(reps, || {
                        gemm(
                            isa,
                            m,
                            n,
                            k,
                            1.0,
                            &a,
                            rsa,
                            csa,
                            &b,
                            n,
                            1,
                            0.0,
                            &mut c,
                            n,
                            &mut scratch,
                        )
                    });
                    PathRate {
                        isa: isa.name().into(),
                        gflops: flop / t / 1e9,
                    }
                })
                .collect();
            let t_mm = best_of(reps, || {
                // SAFETY: the slices hold m·k, k·n and m·n floats, addressed
                // with the strides passed.
                unsafe {
                    matrixmultiply::sgemm(
                        m,
                        k,
                        n,
                        1.0,
                        a.as_ptr(),
                        rsa as isize,
                        csa as isize,
                        b.as_ptr(),
                        n as isize,
                        1,
                        0.0,
                        c.as_mut_ptr(),
                        n as isize,
                        1,
                    )
                }
            });
            std::hint::black_box(&c);
            ShapeReport {
                shape: s,
                fraction_of_roof: paths[0].gflops / roof_gflops,
                paths,
                matrixmultiply_gflops: flop / t_mm / 1e9,
            }
        })
        .collect();
    GemmBenchReport {
        roof_gflops,
        shapes,
    }
}
