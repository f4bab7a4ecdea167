//! Training throughput of the engine against candle on the shipped U-Net
//! (the library side of `ndap bench train`):
//! `cargo run --release -p ndap-models --example engine_bench -- [batches] [threads] [engine_steps] [candle_steps]`
//! with comma-separated lists, e.g. `32,256 1,2 10 2`. Prints JSON.

use ndap_models::engine::bench::{TrainBenchOptions, bench_train};
use ndap_models::kernels::Isa;
use ndap_models::nn::unet::UnetConfig;

fn list(s: Option<String>, default: &[usize]) -> Vec<usize> {
    s.map_or_else(
        || default.to_vec(),
        |s| s.split(',').map(|v| v.parse().expect("a number")).collect(),
    )
}

fn main() {
    let mut args = std::env::args().skip(1);
    let batches = list(args.next(), &[32, 256]);
    let threads = list(args.next(), &[1, 2]);
    let engine_steps = list(args.next(), &[10])[0];
    let candle_steps = list(args.next(), &[2])[0];
    let o = TrainBenchOptions {
        unet: UnetConfig {
            down_dims: vec![32, 64, 128],
            ..UnetConfig::default()
        },
        batches,
        threads,
        engine_steps,
        candle_steps,
        isa: Isa::detect(),
    };
    let r = bench_train(&o).expect("bench");
    println!("{}", serde_json::to_string_pretty(&r).expect("json"));
}
