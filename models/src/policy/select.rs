//! Choosing among the policy's own samples with a dynamics model: the
//! "neural dynamics augmented" half of NDAP applied inside R.
//!
//! A diffusion policy trained on ten demonstrations gets the block near
//! the goal from most of R, then loses it: a chunk that travels too close
//! to the placed block knocks it away, or a push that was right a few
//! millimetres ago overshoots (docs/results.md, "Where the policy loses
//! the block"). Every one of those chunks is a sample the policy could
//! also have drawn differently. [`ChunkSelector`] rolls N sampled chunks
//! through a dynamics model from the current state and keeps the one whose
//! rollout ends with the block nearest the goal (mean keypoint distance,
//! the MPPI pose term). It never invents an action: the chosen chunk is
//! one of the policy's samples, so the policy's style and its travel
//! around the block are kept, and where no sample moves the block (travel)
//! the first sample, the plain policy's, is used.
//!
//! All buffers are allocated in [`ChunkSelector::new`]; [`ChunkSelector::choose`]
//! allocates nothing (the dynamics' own `step_batch` contract).

use ndap_rt::task::pusht::GOAL_POSE;

use crate::dynamics::BatchDynamics;
use crate::mppi::cost::{COST_UNIT_MM, CostModel, CostTarget, CostWeights};
use crate::obs::{ACTION_DIM, STATE_DIM};

/// A sample replaces the first (the plain policy's) only if its rollout
/// ends at least this much nearer the goal (mean keypoint distance, mm):
/// below it the difference is the model's noise, not a better push.
pub const SELECT_MARGIN_MM: f32 = 0.5;

/// The largest number of candidates (`planner.policy_candidates`).
pub const MAX_CANDIDATES: usize = 64;

pub struct ChunkSelector {
    dynamics: Box<dyn BatchDynamics>,
    candidates: usize,
    cost: CostModel<'static>,
    states: Vec<[f32; STATE_DIM]>,
    next: Vec<[f32; STATE_DIM]>,
    actions: Vec<[f32; ACTION_DIM]>,
    costs: Vec<f32>,
    choices: u64,
    replaced: u64,
}

/// Counters of the selections so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SelectStats {
    /// Replans that compared candidates.
    pub choices: u64,
    /// Of those, how many kept another sample than the first.
    pub replaced: u64,
}

impl ChunkSelector {
    /// Chooses among `candidates` samples (2..=[`MAX_CANDIDATES`]) with
    /// `dynamics`, which must take a batch of that size.
    pub fn new(dynamics: Box<dyn BatchDynamics>, candidates: usize) -> Result<Self, String> {
        if !(2..=MAX_CANDIDATES).contains(&candidates) {
            return Err(format!(
                "{candidates} candidates: must be in 2..={MAX_CANDIDATES} (1 means no selection)"
            ));
        }
        if dynamics.capacity() < candidates {
            return Err(format!(
                "the dynamics model takes batches of {}, fewer than the {candidates} candidates",
                dynamics.capacity()
            ));
        }
        let goal = [
            (GOAL_POSE.x * 1e3) as f32,
            (GOAL_POSE.y * 1e3) as f32,
            GOAL_POSE.theta as f32,
        ];
        // Only the pose term is used; the weights are MPPI's business.
        let weights = CostWeights {
            pose: 1.0,
            approach: 0.0,
            smooth: 0.0,
            center: 0.0,
            behind: 0.0,
        };
        Ok(Self {
            dynamics,
            candidates,
            cost: CostModel::new(CostTarget::Pose(goal), weights),
            states: vec![[0.0; STATE_DIM]; candidates],
            next: vec![[0.0; STATE_DIM]; candidates],
            actions: vec![[0.0; ACTION_DIM]; candidates],
            costs: vec![0.0; candidates],
            choices: 0,
            replaced: 0,
        })
    }

    pub fn candidates(&self) -> usize {
        self.candidates
    }

    pub fn stats(&self) -> SelectStats {
        SelectStats {
            choices: self.choices,
            replaced: self.replaced,
        }
    }

    /// The candidate to execute. `seqs` holds `candidates` action
    /// sequences of `seq_len` pusher targets each (mm, table frame); each
    /// is rolled out from `state` over its targets `first..seq_len` (the
    /// chunk and the rest of the policy's prediction), and the one whose
    /// last state has the block nearest the goal wins, the first unless
    /// another beats it by [`SELECT_MARGIN_MM`]. A rollout that turns
    /// non-finite never wins.
    ///
    /// # Panics
    /// If `seqs` does not hold `candidates × seq_len × 2` values or
    /// `first >= seq_len`.
    pub fn choose(
        &mut self,
        state: &[f32; STATE_DIM],
        seqs: &[f32],
        seq_len: usize,
        first: usize,
    ) -> usize {
        let n = self.candidates;
        assert_eq!(seqs.len(), n * seq_len * ACTION_DIM);
        assert!(first < seq_len);
        self.states.fill(*state);
        for step in first..seq_len {
            for (k, a) in self.actions.iter_mut().enumerate() {
                let at = (k * seq_len + step) * ACTION_DIM;
                *a = [seqs[at], seqs[at + 1]];
            }
            self.dynamics
                .step_batch(&self.states, &self.actions, &mut self.next);
            self.states.copy_from_slice(&self.next);
        }
        for (c, s) in self.costs.iter_mut().zip(&self.states) {
            let v = self.cost.pose(s);
            *c = if v.is_finite() { v } else { f32::INFINITY };
        }
        let margin = SELECT_MARGIN_MM / COST_UNIT_MM;
        let mut best = 0;
        for k in 1..n {
            if self.costs[k] + margin < self.costs[0] && self.costs[k] < self.costs[best] {
                best = k;
            }
        }
        self.choices += 1;
        if best != 0 {
            self.replaced += 1;
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The block moves with the pusher's target (a stand-in dynamics whose
    /// answer is obvious: the block ends where the last target is).
    struct Carry;
    impl BatchDynamics for Carry {
        fn capacity(&self) -> usize {
            4
        }
        fn step_batch(
            &mut self,
            states: &[[f32; STATE_DIM]],
            actions: &[[f32; ACTION_DIM]],
            next: &mut [[f32; STATE_DIM]],
        ) {
            for ((s, a), n) in states.iter().zip(actions).zip(next.iter_mut()) {
                *n = [a[0], a[1], s[2], a[0], a[1]];
            }
        }
    }

    fn seqs(ends: &[[f32; 2]], len: usize) -> Vec<f32> {
        ends.iter()
            .flat_map(|e| (0..len).flat_map(move |_| [e[0], e[1]]))
            .collect()
    }

    #[test]
    fn the_rollout_nearest_the_goal_wins_and_ties_keep_the_first() {
        let mut s = ChunkSelector::new(Box::new(Carry), 3).unwrap();
        let th = std::f32::consts::FRAC_PI_4;
        let state = [200.0, 200.0, th, 0.0, 0.0];
        // Candidate 2 ends on the goal, 1 farther than 0.
        let c = s.choose(
            &state,
            &seqs(&[[240.0, 256.0], [100.0, 100.0], [256.0, 256.0]], 5),
            5,
            1,
        );
        assert_eq!(c, 2);
        // Within the margin of the first: the first is kept.
        let c = s.choose(
            &state,
            &seqs(&[[256.0, 256.0], [256.2, 256.0], [100.0, 0.0]], 5),
            5,
            1,
        );
        assert_eq!(c, 0);
        // A NaN rollout never wins.
        let c = s.choose(
            &state,
            &seqs(&[[100.0, 100.0], [f32::NAN, 256.0], [100.0, 90.0]], 5),
            5,
            1,
        );
        assert_eq!(c, 0);
        assert_eq!(
            s.stats(),
            SelectStats {
                choices: 3,
                replaced: 1
            }
        );
    }

    #[test]
    fn sizes_outside_the_model_or_the_range_are_refused() {
        assert!(
            ChunkSelector::new(Box::new(Carry), 1)
                .err()
                .unwrap()
                .contains("2..=64")
        );
        assert!(
            ChunkSelector::new(Box::new(Carry), 8)
                .err()
                .unwrap()
                .contains("batches of 4")
        );
    }
}
