//! NDAP: MPPI on the learned dynamics brings the object into the support
//! region R; the few-step diffusion policy finishes the task from there.
//!
//! The mode follows [`handoff`]: MPPI until the block is in R, then the
//! policy for the rest of the episode, unless the block stays outside the
//! demonstrations' state tube ([`crate::tube`]) for longer than the allowed
//! time. Each hand-over resets the incoming planner: the policy starts a
//! fresh observation history and chunk, MPPI drops the warm start it had
//! from before (its plan is stale by then).
//!
//! The rule is documented for users in `docs/planner.md`.

pub mod handoff;

pub use handoff::{BlockWhere, DEFAULT_EXIT_TICKS, HandoffRule, Transition};

use ndap_rt::task::Pose2;

use crate::mppi::MppiPlanner;
use crate::planner::{
    ActionChunk, HandoffCounts, PlanError, PlanInput, PlanMode, PlanOutcome, Planner, splitmix,
};
use crate::policy::planner::DiffusionPlanner;
use crate::region::SupportRegion;
use crate::tube::StateTube;

/// Where the policy can be trusted: R to start in, the tube to stay in.
#[derive(Debug, Clone)]
pub struct Premise {
    pub region: SupportRegion,
    pub tube: StateTube,
}

impl Premise {
    /// Where `block` is relative to R and the tube. Does not allocate.
    pub fn locate(&self, block: &Pose2) -> BlockWhere {
        let in_region = self.region.contains(block, 0.0);
        BlockWhere {
            in_region,
            // R counts as part of the tube (the hull's inside may lie
            // between demo paths); skip the scan when it is known.
            in_tube: in_region || self.tube.contains(block),
        }
    }
}

pub struct NdapPlanner {
    policy: DiffusionPlanner,
    mppi: MppiPlanner,
    premise: Premise,
    rule: HandoffRule,
    /// Ticks since the current mode began: each planner sees its own tick
    /// count from 0.
    mode_tick: u64,
    /// The episode's seed and its hand-overs so far: each hand-over
    /// restarts the incoming planner on a stream of its own.
    episode_seed: u64,
    restarts: u64,
}

impl NdapPlanner {
    /// `mppi` must already plan into `premise.region` (its centre s_R as
    /// the target). `exit_ticks`: how long the block may stay outside the
    /// tube before MPPI takes back over.
    pub fn new(
        policy: DiffusionPlanner,
        mppi: MppiPlanner,
        premise: Premise,
        exit_ticks: u32,
    ) -> Self {
        Self {
            policy,
            mppi,
            premise,
            rule: HandoffRule::new(exit_ticks),
            mode_tick: 0,
            episode_seed: 0,
            restarts: 0,
        }
    }

    /// The seed of the next (re)start of the policy or MPPI in this episode.
    fn next_seed(&mut self) -> u64 {
        self.restarts += 1;
        splitmix(self.episode_seed ^ self.restarts.wrapping_mul(0x9e37_79b9))
    }

    pub fn region(&self) -> &SupportRegion {
        &self.premise.region
    }

    pub fn tube(&self) -> &StateTube {
        &self.premise.tube
    }

    /// Hand-offs and fallbacks since the planner was built.
    pub fn counts(&self) -> HandoffCounts {
        self.rule.counts()
    }
}

impl Planner for NdapPlanner {
    fn name(&self) -> &'static str {
        "ndap"
    }

    fn reset(&mut self) {
        self.begin_episode(0);
    }

    fn begin_episode(&mut self, episode_seed: u64) {
        self.episode_seed = episode_seed;
        self.restarts = 0;
        // Two streams from one seed, so the policy and MPPI never share one.
        let (p, m) = (self.next_seed(), self.next_seed());
        self.policy.begin_episode(p);
        self.mppi.begin_episode(m);
        self.mode_tick = 0;
    }

    fn mode(&self) -> PlanMode {
        self.rule.mode()
    }

    fn handoff_counts(&self) -> Option<HandoffCounts> {
        Some(self.rule.counts())
    }

    fn step(
        &mut self,
        input: &PlanInput,
        chunk: &mut ActionChunk,
    ) -> Result<PlanOutcome, PlanError> {
        if !input.state.is_finite() {
            return Err(PlanError::BadInput);
        }
        let w = self.premise.locate(&input.state.block);
        if input.tick == 0 {
            // A new episode starts in whichever mode its state calls for.
            self.rule.start(w);
            self.mode_tick = 0;
        } else {
            match self.rule.update(w) {
                Transition::Stay => {}
                Transition::Handoff => {
                    let seed = self.next_seed();
                    self.policy.begin_episode(seed);
                    self.mode_tick = 0;
                }
                Transition::Fallback => {
                    let seed = self.next_seed();
                    self.mppi.begin_episode(seed);
                    self.mode_tick = 0;
                }
            }
        }
        let sub = PlanInput {
            state: input.state,
            tick: self.mode_tick,
        };
        self.mode_tick += 1;
        match self.rule.mode() {
            PlanMode::Policy => self.policy.step(&sub, chunk),
            _ => self.mppi.step(&sub, chunk),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(x_mm: f64, y_mm: f64, deg: f64) -> Pose2 {
        Pose2::new(x_mm * 1e-3, y_mm * 1e-3, deg.to_radians())
    }

    /// `n + 1` poses from `a` to `b`, evenly spaced.
    fn line(a: Pose2, b: Pose2, n: usize) -> Vec<Pose2> {
        (0..=n)
            .map(|i| {
                let f = i as f64 / n as f64;
                Pose2::new(
                    a.x + f * (b.x - a.x),
                    a.y + f * (b.y - a.y),
                    a.theta + f * (b.theta - a.theta),
                )
            })
            .collect()
    }

    const GOAL: (f64, f64, f64) = (256.0, 256.0, 45.0);

    /// R: four demo starts around (200 mm, 300 mm, 0°); the tube: each demo
    /// sliding and turning straight to the goal in 60 ticks.
    fn premise() -> Premise {
        let starts = [
            pose(190.0, 290.0, -10.0),
            pose(210.0, 290.0, 10.0),
            pose(190.0, 310.0, 10.0),
            pose(210.0, 310.0, -10.0),
        ];
        let goal = pose(GOAL.0, GOAL.1, GOAL.2);
        let paths: Vec<Vec<Pose2>> = starts.iter().map(|s| line(*s, goal, 60)).collect();
        Premise {
            region: SupportRegion::from_poses(&starts, 5.0).unwrap(),
            tube: StateTube::from_paths(&paths, 20.0).unwrap(),
        }
    }

    /// Runs the rule over a scripted block trajectory; the mode per tick.
    fn run(rule: &mut HandoffRule, p: &Premise, traj: &[Pose2]) -> Vec<PlanMode> {
        traj.iter()
            .enumerate()
            .map(|(tick, b)| {
                let w = p.locate(b);
                if tick == 0 {
                    rule.start(w);
                } else {
                    rule.update(w);
                }
                rule.mode()
            })
            .collect()
    }

    #[test]
    fn a_block_that_leaves_r_toward_the_goal_stays_with_the_policy() {
        let p = premise();
        // MPPI brings it in from outside R, then the policy pushes it along
        // the demos' way to the goal: 58+ mm out of R by the end.
        let mut traj = line(pose(120.0, 380.0, -40.0), pose(200.0, 300.0, 0.0), 20);
        traj.extend(line(
            pose(200.0, 300.0, 0.0),
            pose(GOAL.0, GOAL.1, GOAL.2),
            60,
        ));
        let goal = pose(GOAL.0, GOAL.1, GOAL.2);
        assert!(
            p.region.distance_mm(&goal) > 50.0,
            "the goal lies far outside R"
        );
        let mut rule = HandoffRule::new(DEFAULT_EXIT_TICKS);
        let modes = run(&mut rule, &p, &traj);
        assert_eq!(modes[0], PlanMode::Mppi);
        let first_policy = modes.iter().position(|m| *m == PlanMode::Policy).unwrap();
        assert!(p.locate(&traj[first_policy]).in_region);
        assert!(!p.locate(&traj[first_policy - 1]).in_region);
        assert!(modes[first_policy..].iter().all(|m| *m == PlanMode::Policy));
        assert_eq!(
            rule.counts(),
            HandoffCounts {
                handoffs: 1,
                fallbacks: 0
            }
        );
    }

    #[test]
    fn a_block_knocked_out_of_the_tube_falls_back_to_mppi_once() {
        let p = premise();
        let exit = 10;
        // Starts inside R (the policy from tick 0), goes 20 ticks along the
        // demos, is knocked to the far corner and lies there 30 ticks, then
        // (MPPI) comes back into R.
        let mut traj = line(pose(200.0, 300.0, 0.0), pose(GOAL.0, GOAL.1, GOAL.2), 60);
        traj.truncate(21);
        let knocked = pose(420.0, 90.0, 120.0);
        assert!(!p.locate(&knocked).in_tube);
        traj.extend(std::iter::repeat_n(knocked, 30));
        traj.extend(line(knocked, pose(200.0, 300.0, 0.0), 40));
        let mut rule = HandoffRule::new(exit);
        let modes = run(&mut rule, &p, &traj);
        assert!(
            modes[..=20 + exit as usize]
                .iter()
                .all(|m| *m == PlanMode::Policy)
        );
        // Out for `exit` ticks is allowed; the next one falls back.
        assert_eq!(modes[21 + exit as usize], PlanMode::Mppi);
        assert_eq!(*modes.last().unwrap(), PlanMode::Policy);
        assert_eq!(
            rule.counts(),
            HandoffCounts {
                handoffs: 1,
                fallbacks: 1
            }
        );
    }

    #[test]
    fn grazing_the_tube_edge_does_not_fall_back() {
        let p = premise();
        let exit = 5;
        let out = pose(420.0, 90.0, 120.0);
        let inside = pose(200.0, 300.0, 0.0);
        // Out for `exit` ticks, back for one, out again for `exit`: the count
        // restarts, so no fallback.
        let mut traj = vec![inside];
        for _ in 0..3 {
            traj.extend(std::iter::repeat_n(out, exit as usize));
            traj.push(inside);
        }
        let mut rule = HandoffRule::new(exit);
        let modes = run(&mut rule, &p, &traj);
        assert!(modes.iter().all(|m| *m == PlanMode::Policy));
        assert_eq!(rule.counts(), HandoffCounts::default());
    }
}
