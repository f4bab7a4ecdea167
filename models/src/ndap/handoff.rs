//! When NDAP hands the block from MPPI to the policy, and when back.
//!
//! R is the hull of the demonstrations' *initial* poses, and every
//! successful episode leaves it on its way to the goal. So the rule is
//! one-way in normal operation:
//!
//! 1. MPPI drives until the block is inside R (within R's margin); then
//!    the policy takes over (a **hand-off**).
//! 2. The policy keeps control for the rest of the episode, whether or not
//!    the block is still in R.
//! 3. The only way back is a real failure of the policy's premise: the
//!    block is outside both R and the demonstrations' state tube
//!    ([`crate::tube`]) for more than `exit_ticks` consecutive ticks
//!    (a **fallback**). MPPI then drives it back into R and rule 1 applies
//!    again.
//!
//! A block that merely grazes the tube's edge (a tick or two out, then
//! back) does not count: the out-of-tube count restarts whenever the block
//! is back in the tube.

use crate::planner::{HandoffCounts, PlanMode};

/// Default allowed time outside the tube: 5 ticks, 0.5 s at 10 Hz, the
/// default of `planner.fallback_ticks` (config/src/schema.rs; a daemon test
/// keeps the two equal). With the shipped policies' tubes (10 mm on
/// push-t, 30 on insert-t) this recovers a knocked-away block soonest
/// without taking good pushes from the policy: docs/results.md, "Falling
/// back sooner".
pub const DEFAULT_EXIT_TICKS: u32 = 5;

/// Where the block is this tick, as the rule needs it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BlockWhere {
    /// Within R's margin of R's hull.
    pub in_region: bool,
    /// Within the tube's margin of a demonstration's path.
    pub in_tube: bool,
}

/// What a tick's update did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transition {
    Stay,
    /// MPPI → policy.
    Handoff,
    /// Policy → MPPI.
    Fallback,
}

/// The hand-off state machine: no allocation, no floating point.
#[derive(Debug, Clone)]
pub struct HandoffRule {
    exit_ticks: u32,
    mode: PlanMode,
    /// Consecutive policy ticks with the block outside R and the tube.
    outside: u32,
    counts: HandoffCounts,
}

impl HandoffRule {
    pub fn new(exit_ticks: u32) -> Self {
        Self {
            exit_ticks,
            mode: PlanMode::Mppi,
            outside: 0,
            counts: HandoffCounts::default(),
        }
    }

    pub fn mode(&self) -> PlanMode {
        self.mode
    }

    pub fn exit_ticks(&self) -> u32 {
        self.exit_ticks
    }

    /// Hand-offs and fallbacks since the rule was built.
    pub fn counts(&self) -> HandoffCounts {
        self.counts
    }

    /// A new episode: it starts with the policy if the block is already in
    /// R, with MPPI otherwise (no transition is counted).
    pub fn start(&mut self, w: BlockWhere) -> PlanMode {
        self.mode = if w.in_region {
            PlanMode::Policy
        } else {
            PlanMode::Mppi
        };
        self.outside = 0;
        self.mode
    }

    /// One tick after the first.
    pub fn update(&mut self, w: BlockWhere) -> Transition {
        match self.mode {
            PlanMode::Policy => {
                if w.in_region || w.in_tube {
                    self.outside = 0;
                    return Transition::Stay;
                }
                self.outside += 1;
                if self.outside <= self.exit_ticks {
                    return Transition::Stay;
                }
                self.mode = PlanMode::Mppi;
                self.outside = 0;
                self.counts.fallbacks += 1;
                Transition::Fallback
            }
            _ if w.in_region => {
                self.mode = PlanMode::Policy;
                self.counts.handoffs += 1;
                Transition::Handoff
            }
            _ => Transition::Stay,
        }
    }
}
