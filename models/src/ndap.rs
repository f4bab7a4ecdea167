//! NDAP: MPPI on the learned dynamics brings the object into the support
//! region R; the few-step diffusion policy finishes the task from there.
//!
//! The hand-off is one-way within an episode. MPPI drives while the block
//! has not yet been inside R (within `margin` of the hull of the demos'
//! initial poses); the first tick it is inside, the policy takes over and
//! keeps control for the rest of the episode. It must: R holds the demos'
//! *initial* poses, and every successful trajectory leaves R on its way to
//! the goal (58 scaled-mm from R's hull on push-t), so a rule that handed
//! the block back to MPPI whenever it left R would take the task away from
//! the policy exactly when it is succeeding. (The earlier rule did that
//! with a 10 mm hysteresis band; no policy could finish under it.)
//!
//! The only legitimate way back would be a failure of the policy's premise:
//! the block leaving the demonstrations' state tube. That fallback needs
//! the tube stored with the policy and is not in this module yet; see
//! `docs/planner.md`. A hand-over resets the policy, so it starts with a
//! fresh observation history and chunk.

use crate::mppi::MppiPlanner;
use crate::planner::{ActionChunk, PlanError, PlanInput, PlanMode, PlanOutcome, Planner};
use crate::policy::planner::DiffusionPlanner;
use crate::region::SupportRegion;

/// The hand-off decision, apart from the planners it switches between so it
/// can be tested on scripted trajectories.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Handoff {
    /// The policy has had the block this episode.
    policy_has_it: bool,
    /// MPPI → policy hand-overs since the last reset.
    handoffs: u64,
}

impl Handoff {
    /// A new episode: MPPI until the block is inside R.
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// The mode for this tick, given whether the block is inside R now.
    /// `true` in the second value: the policy takes over on this tick.
    pub fn decide(&mut self, inside_region: bool) -> (PlanMode, bool) {
        let takes_over = !self.policy_has_it && inside_region;
        if takes_over {
            self.policy_has_it = true;
            self.handoffs += 1;
        }
        let mode = if self.policy_has_it {
            PlanMode::Policy
        } else {
            PlanMode::Mppi
        };
        (mode, takes_over)
    }

    pub fn handoffs(&self) -> u64 {
        self.handoffs
    }
}

pub struct NdapPlanner {
    policy: DiffusionPlanner,
    mppi: MppiPlanner,
    region: SupportRegion,
    handoff: Handoff,
    mode: PlanMode,
    /// Ticks since the current mode began: each planner sees its own tick
    /// count from 0.
    mode_tick: u64,
}

impl NdapPlanner {
    /// `mppi` must already target `region.center()` (s_R).
    pub fn new(policy: DiffusionPlanner, mppi: MppiPlanner, region: SupportRegion) -> Self {
        Self {
            policy,
            mppi,
            region,
            handoff: Handoff::default(),
            mode: PlanMode::Mppi,
            mode_tick: 0,
        }
    }

    pub fn region(&self) -> &SupportRegion {
        &self.region
    }

    /// Mode changes since the last reset (MPPI → policy hand-overs; an
    /// episode has at most one).
    pub fn switches(&self) -> u64 {
        self.handoff.handoffs()
    }

    /// MPPI drives again until the block is inside R.
    fn restart_handoff(&mut self) {
        self.handoff.reset();
        self.mode = PlanMode::Mppi;
        self.mode_tick = 0;
    }
}

impl Planner for NdapPlanner {
    fn name(&self) -> &'static str {
        "ndap"
    }

    fn reset(&mut self) {
        self.policy.reset();
        self.mppi.reset();
        self.restart_handoff();
    }

    fn begin_episode(&mut self, episode_seed: u64) {
        // Each planner resets itself onto the episode's noise stream.
        self.policy.begin_episode(episode_seed);
        self.mppi.begin_episode(episode_seed);
        self.restart_handoff();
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
        if input.tick == 0 {
            // A new episode (also when the daemon restarts RUN).
            self.restart_handoff();
        }
        let inside = self.region.contains(&input.state.block, 0.0);
        let (mode, takes_over) = self.handoff.decide(inside);
        if takes_over {
            // The policy sees tick 0: it starts a fresh observation history
            // and samples at once, on the noise stream it already has (a
            // reset here would re-seed it and lose the episode's stream).
            self.mode_tick = 0;
        }
        self.mode = mode;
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Modes over a scripted sequence of "inside R" flags.
    fn modes(inside: &[bool]) -> (Vec<PlanMode>, u64) {
        let mut h = Handoff::default();
        let m = inside.iter().map(|&i| h.decide(i).0).collect();
        (m, h.handoffs())
    }

    #[test]
    fn the_policy_keeps_the_block_after_it_leaves_r_toward_the_goal() {
        use PlanMode::{Mppi, Policy};
        // MPPI pushes the block into R (tick 3); the policy then pushes it
        // out of R toward the goal and never gives it back.
        let (m, n) = modes(&[false, false, false, true, true, false, false, false, false]);
        assert_eq!(
            m,
            [
                Mppi, Mppi, Mppi, Policy, Policy, Policy, Policy, Policy, Policy
            ]
        );
        assert_eq!(n, 1);
        // A block that starts inside R is the policy's from tick 0.
        let (m, n) = modes(&[true, false, false]);
        assert_eq!(m, [Policy, Policy, Policy]);
        assert_eq!(n, 1);
        // Never inside: MPPI throughout, no hand-over.
        assert_eq!(modes(&[false; 5]), (vec![Mppi; 5], 0));
    }

    #[test]
    fn a_reset_starts_the_next_episode_with_mppi() {
        let mut h = Handoff::default();
        assert_eq!(h.decide(true), (PlanMode::Policy, true));
        assert_eq!(h.decide(false), (PlanMode::Policy, false));
        h.reset();
        assert_eq!(h.decide(false), (PlanMode::Mppi, false));
        assert_eq!(h.handoffs(), 0);
    }
}
