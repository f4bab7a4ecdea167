//! Shared by the ndap-tools integration tests (`lockstep.rs`,
//! `mcap_export.rs`): a scripted planner that needs no weights.

// Each test crate includes this module and may use a subset.
#![allow(dead_code)]

use ndap_models::planner::{ActionChunk, PlanError, PlanInput, PlanMode, PlanOutcome, Planner};

/// Sweeps the pusher along a square, 8 steps per chunk, replanning every
/// 8 ticks like the diffusion policy (no weights to load: the tests are
/// about the rig and the recording, not the policy).
pub struct Square {
    pub chunks: u32,
}

impl Planner for Square {
    fn name(&self) -> &'static str {
        "square"
    }
    fn reset(&mut self) {
        self.chunks = 0;
    }
    fn mode(&self) -> PlanMode {
        PlanMode::Scripted
    }
    fn step(
        &mut self,
        input: &PlanInput,
        chunk: &mut ActionChunk,
    ) -> Result<PlanOutcome, PlanError> {
        if !input.tick.is_multiple_of(8) {
            return Ok(PlanOutcome::Keep);
        }
        // 150 mm per 0.8 s chunk: a speed the arm follows at limit_scale 0.5.
        let corners = [[0.1, 0.1], [0.25, 0.1], [0.25, 0.25], [0.1, 0.25]];
        let from = input.state.pusher_xy;
        let to = corners[(self.chunks % 4) as usize];
        self.chunks += 1;
        chunk.len = 8;
        for i in 0..8 {
            let f = (i + 1) as f64 / 8.0;
            chunk.targets_m[i] = [
                from[0] + f * (to[0] - from[0]),
                from[1] + f * (to[1] - from[1]),
            ];
        }
        Ok(PlanOutcome::NewChunk)
    }
}

/// [`Square`] reporting itself as MPPI: for what the rig does by mode (a
/// per-mode chunk delay).
pub struct AsMppi(pub Square);

impl Planner for AsMppi {
    fn name(&self) -> &'static str {
        "square-as-mppi"
    }
    fn reset(&mut self) {
        self.0.reset();
    }
    fn mode(&self) -> PlanMode {
        PlanMode::Mppi
    }
    fn step(
        &mut self,
        input: &PlanInput,
        chunk: &mut ActionChunk,
    ) -> Result<PlanOutcome, PlanError> {
        self.0.step(input, chunk)
    }
}
