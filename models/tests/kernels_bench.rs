//! The kernel benchmarks' reports add up (tiny shapes, in the test suite);
//! the full runs are `--ignored` (timing is a benchmark's job, never a
//! test's assertion):
//!
//! `cargo test --release -p ndap-models --test kernels_bench -- --ignored --nocapture --test-threads 1`

use std::path::Path;

use ndap_models::bench_gemm::{SHAPES, Shape, bench_gemm};
use ndap_models::bench_inference::bench_unet;
use ndap_models::kernels::Isa;
use ndap_models::policy::TrainedPolicy;

#[test]
fn the_gemm_report_lists_every_path_chosen_first() {
    let tiny = Shape {
        what: "tiny",
        m: 7,
        k: 5,
        n: 9,
        a_transposed: true,
    };
    let r = bench_gemm(&[tiny]);
    let s = &r.shapes[0];
    let names: Vec<&str> = s.paths.iter().map(|p| p.isa.as_str()).collect();
    assert_eq!(names.len(), Isa::available().len());
    assert_eq!(names[0], Isa::detect().name());
    assert!(s.paths.iter().all(|p| p.gflops > 0.0) && s.matrixmultiply_gflops > 0.0);
    assert!((s.fraction_of_roof - s.paths[0].gflops / r.roof_gflops).abs() < 1e-12);
}

#[test]
#[ignore = "benchmark: run with --ignored --nocapture"]
fn bench_gemm_at_the_training_and_mppi_shapes() {
    bench_gemm(SHAPES).print_table();
}

#[test]
#[ignore = "benchmark: run with --ignored --nocapture"]
fn bench_inference_of_the_shipped_student() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/pusht_fewshot.safetensors");
    let policy = TrainedPolicy::load(&path).unwrap();
    let nfe = policy.meta.sampler.nfe();
    let r = bench_unet(&policy.meta.unet, &policy.weights, nfe, 300).unwrap();
    r.print_table();
}
