//! ndap-models: the learned parts of ndap.
//!
//! This crate will hold the few-shot diffusion policy (a conditional 1-D
//! U-Net trained with candle and distilled to ≤ 2 network evaluations), the
//! neural dynamics model, the warm-started MPPI planner on it, the support
//! region R, and the allocation-free inference runtime the planner thread
//! runs them on (see `../shared/DESIGN.md`, "Models").
//!
//! It is empty on purpose today: nothing else in the workspace uses a model
//! yet, and `ndapctl start` is refused with that reason until one exists.
//! It sits in the dependency order config ← rt-core ← models ← daemon.
