//! `kernels::gemm` at the training and MPPI shapes against matrixmultiply
//! and the single-core roof, every kernel path this CPU runs.
//!
//! `cargo bench -p ndap-models --bench kernels_gemm`

fn main() {
    let report = ndap_models::bench_gemm::bench_gemm(ndap_models::bench_gemm::SHAPES);
    report.print_table();
}
