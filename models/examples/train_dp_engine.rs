//! Interim driver of the training engine until `ndap train dp` (in the
//! tools crate after the crate split) runs it by default:
//! `cargo run --release -p ndap-models --example train_dp_engine -- DATA OUT EPOCHS [BATCH] [DOWN_DIMS] [THREADS] [CHECKPOINT] [--resume]`
//! e.g. `demos.json policy.safetensors 3000 256 32,64,128 2 run.ckpt`.
//! Writes the same policy file as `ndap train dp` (support region from the
//! demos' starts, 5 mm margin).

use std::path::PathBuf;

use ndap_models::data::TrajectorySet;
use ndap_models::engine::{EngineRun, train_dp_engine};
use ndap_models::obs::TaskState;
use ndap_models::policy::train::{TrainLength, TrainOptions};
use ndap_models::region::SupportRegion;

fn main() {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let arg = |i: usize| a.get(i).filter(|s| !s.starts_with("--")).cloned();
    let (data, out) = (
        PathBuf::from(arg(0).expect("DATA")),
        PathBuf::from(arg(1).expect("OUT")),
    );
    let set = TrajectorySet::load(&data).expect("demonstrations");
    let mut opts = TrainOptions {
        task: set.meta.task.clone(),
        ..TrainOptions::default()
    };
    opts.optim.length = TrainLength::Epochs(arg(2).expect("EPOCHS").parse().expect("epochs"));
    if let Some(b) = arg(3) {
        opts.optim.batch_size = b.parse().expect("batch");
    }
    if let Some(d) = arg(4) {
        opts.unet.down_dims = d.split(',').map(|v| v.parse().expect("dims")).collect();
    }
    let mut run = EngineRun::all_cores();
    if let Some(t) = arg(5) {
        run.threads = t.parse().expect("threads");
    }
    run.checkpoint = arg(6).map(PathBuf::from);
    if a.iter().any(|s| s == "--resume") {
        run.resume = run.checkpoint.clone();
    }
    let poses: Vec<_> = set
        .episodes
        .iter()
        .map(|e| TaskState::from_row(&e.states[0]).block)
        .collect();
    let region = SupportRegion::from_poses(&poses, 5.0).expect("support region");
    println!(
        "train dp (engine, {} threads, {}): {} demos, U-Net {:?} ({} parameters), {:?} at batch {}",
        run.threads,
        run.isa.name(),
        set.episodes.len(),
        opts.unet.down_dims,
        opts.unet.n_params(),
        opts.optim.length,
        opts.optim.batch_size
    );
    let mut policy = train_dp_engine(&opts, &set, &run, true).expect("training");
    policy.meta.support_region = Some(serde_json::to_string(&region).expect("json"));
    policy.save(&out).expect("write the policy");
    let s = &policy.meta.training_summary;
    println!(
        "wrote {}: {} steps in {:.0} s, loss {:.4} -> {:.4}",
        out.display(),
        s.steps,
        s.seconds,
        s.first_loss,
        s.final_loss
    );
}
