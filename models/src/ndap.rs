//! NDAP: MPPI on the learned dynamics brings the object into the support
//! region R; the few-step diffusion policy finishes the task inside it.
//!
//! Each 10 Hz tick the block's distance to R decides the mode, with
//! hysteresis so a block on R's boundary does not flip the mode every tick:
//! the policy takes over once the block is within `margin` of R's hull, and
//! MPPI takes back over only when the block has left by more than
//! `margin + hysteresis_mm` (the policy pushed it out). Each hand-over
//! resets the incoming planner: the policy starts a fresh observation
//! history and chunk, MPPI drops the warm start it had from before.

use crate::mppi::MppiPlanner;
use crate::planner::{ActionChunk, PlanError, PlanInput, PlanMode, PlanOutcome, Planner};
use crate::policy::planner::DiffusionPlanner;
use crate::region::SupportRegion;

/// Default hysteresis band outside R, scaled mm (1° ≙ 1 mm).
pub const DEFAULT_HYSTERESIS_MM: f64 = 10.0;

pub struct NdapPlanner {
    policy: DiffusionPlanner,
    mppi: MppiPlanner,
    region: SupportRegion,
    hysteresis_mm: f64,
    mode: PlanMode,
    /// Ticks since the current mode began: each planner sees its own tick
    /// count from 0.
    mode_tick: u64,
    switches: u64,
}

impl NdapPlanner {
    /// `mppi` must already target `region.center()` (s_R).
    pub fn new(
        policy: DiffusionPlanner,
        mppi: MppiPlanner,
        region: SupportRegion,
        hysteresis_mm: f64,
    ) -> Self {
        Self {
            policy,
            mppi,
            region,
            hysteresis_mm,
            mode: PlanMode::Mppi,
            mode_tick: 0,
            switches: 0,
        }
    }

    pub fn region(&self) -> &SupportRegion {
        &self.region
    }

    /// Mode changes since the last reset.
    pub fn switches(&self) -> u64 {
        self.switches
    }

    fn switch_to(&mut self, mode: PlanMode) {
        self.mode = mode;
        self.mode_tick = 0;
        self.switches += 1;
        match mode {
            PlanMode::Policy => self.policy.reset(),
            _ => self.mppi.reset(),
        }
    }
}

impl Planner for NdapPlanner {
    fn name(&self) -> &'static str {
        "ndap"
    }

    fn reset(&mut self) {
        self.policy.reset();
        self.mppi.reset();
        self.mode = PlanMode::Mppi;
        self.mode_tick = 0;
        self.switches = 0;
    }

    fn mode(&self) -> PlanMode {
        self.mode
    }

    fn step(
        &mut self,
        input: &PlanInput,
        chunk: &mut ActionChunk,
    ) -> Result<PlanOutcome, PlanError> {
        if !input.state.is_finite() {
            return Err(PlanError::BadInput);
        }
        let d = self.region.distance_mm(&input.state.block);
        let inside = d <= self.region.margin_mm;
        let left = d > self.region.margin_mm + self.hysteresis_mm;
        if input.tick == 0 {
            // A new episode starts in whichever mode its state calls for.
            self.mode = if inside {
                PlanMode::Policy
            } else {
                PlanMode::Mppi
            };
            self.mode_tick = 0;
        } else if self.mode == PlanMode::Mppi && inside {
            self.switch_to(PlanMode::Policy);
        } else if self.mode == PlanMode::Policy && left {
            self.switch_to(PlanMode::Mppi);
        }
        let sub = PlanInput {
            state: input.state,
            tick: self.mode_tick,
        };
        self.mode_tick += 1;
        match self.mode {
            PlanMode::Policy => self.policy.step(&sub, chunk),
            _ => self.mppi.step(&sub, chunk),
        }
    }
}
