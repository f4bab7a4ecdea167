//! ndap-models: the learned parts of ndap.
//!
//! - [`data`]: trajectory sets (demonstrations and random interactions) on disk.
//! - [`dart`]: noise injected into the expert's executed actions (DART), so
//!   few demonstrations still hold recovery states.
//! - [`obs`]: the observation and action layout the models share.
//! - [`augment`]: demonstration sets augmented by the task's symmetries.
//! - [`practice`]: self-practice, a policy's own successful episodes added
//!   to its training set.
//! - [`interaction`]: the random-interaction pusher whose episodes train
//!   the dynamics model.
//! - [`planner`]: the interface the planner task (in ndapd, or in lockstep
//!   evaluation) drives at 10 Hz (the chunk and the task state themselves
//!   are `ndap_rt::plan`'s, the contract with the servo loop).
//! - [`runtime`]: allocation-free inference kernels on preallocated buffers.
//! - [`kernels`]: the one kernel set (GEMM and its packing, per-ISA
//!   micro-kernels) behind inference, MPPI rollouts and training.
//! - [`engine`]: the training engine: the U-Net's forward and a hand-written
//!   backward on preallocated buffers, data parallel over the cores.
//! - [`region`] and [`tube`]: where the few-shot policy can be trusted (the
//!   hull of the demos' starts, and every state the demos visited).
//! - [`nn`], [`policy`], [`dynamics`], [`mppi`]: the diffusion policy, the
//!   neural dynamics model and the MPPI planner (candle for training,
//!   [`runtime`] for inference).
//! - [`ndap`]: NDAP itself, MPPI into the support region, then the policy.
//! - [`bench_gemm`], [`bench_inference`]: `ndap bench` of the kernels and of
//!   the U-Net's inference.
//! - `progress`: how the training loops show their progress.
//!
//! It sits in the dependency order config ← rt-core ← models ← daemon.

pub mod augment;
pub mod bench_gemm;
pub mod bench_inference;
pub mod dart;
pub mod data;
pub mod dynamics;
pub mod engine;
mod file_meta;
pub mod interaction;
pub mod kernels;
pub mod mppi;
pub mod ndap;
pub mod nn;
pub mod obs;
pub mod planner;
pub mod policy;
pub mod practice;
mod progress;
pub mod region;
pub mod runtime;
pub mod tube;
