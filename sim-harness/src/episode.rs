//! Episodes of the push-t and insert-t tasks: seeded resets, coverage and
//! success.

use ndap_config::{RegionConfig, ResetDistribution, TaskConfig, TaskName};
use ndap_rt::task::insertt;
use ndap_rt::task::pusht::{self, PUSHER_RADIUS, RESET_BLOCK_RANGE, RESET_PUSHER_RANGE};
use ndap_rt::task::{Pose2, wrap_angle};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Where an episode starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InitialState {
    pub block: Pose2,
    pub pusher_xy: [f64; 2],
}

/// Clearance kept between the pusher and the block at reset, m, so an
/// episode never starts with the pusher inside the block.
const RESET_CLEARANCE: f64 = 0.005;

/// Draws an initial state from the task's reset distribution.
///
/// `Reference` follows the reference Push-T environment: pusher xy from
/// randint(50, 450) mm, block xy from randint(100, 400) mm (integers, as
/// there), angle uniform in [−π, π). `Region` draws the block uniformly from
/// `[task.region]`. In both, a pusher that would overlap the block is drawn
/// again (the reference does not bother; a real arm cannot start inside the
/// object).
pub fn sample_initial_state(task: &TaskConfig, seed: u64) -> InitialState {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // Insert-T: a block or pusher inside the slot fixture is drawn again
    // (bounded: the simulator refuses a region whose centre is blocked).
    let fixture = task.name == TaskName::InsertT;
    let mut block = draw_block(task, &mut rng);
    for _ in 0..MAX_REDRAWS {
        if !fixture || insertt::overlap_area(&block) == 0.0 {
            break;
        }
        block = draw_block(task, &mut rng);
    }
    let pusher_xy = draw_pusher(&block, fixture, &mut rng);
    InitialState { block, pusher_xy }
}

/// An initial state with the block given (for example drawn from a
/// policy's support region) and the pusher drawn from the task's reset
/// distribution for `seed`, clear of the block (and of Insert-T's fixture).
pub fn initial_state_with_block(task: &TaskConfig, block: Pose2, seed: u64) -> InitialState {
    // Its own stream: the block's draw used the seed's main one.
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ PUSHER_STREAM_SALT);
    let pusher_xy = draw_pusher(&block, task.name == TaskName::InsertT, &mut rng);
    InitialState { block, pusher_xy }
}

const PUSHER_STREAM_SALT: u64 = 0x9E37_79B9_7F4A_7C15;

fn draw_pusher(block: &Pose2, fixture: bool, rng: &mut ChaCha8Rng) -> [f64; 2] {
    loop {
        let lo = (RESET_PUSHER_RANGE[0] * 1000.0) as i64;
        let hi = (RESET_PUSHER_RANGE[1] * 1000.0) as i64;
        let p = [
            rng.random_range(lo..hi) as f64 * 1e-3,
            rng.random_range(lo..hi) as f64 * 1e-3,
        ];
        if pusht::distance_to_block(block, p) > PUSHER_RADIUS + RESET_CLEARANCE
            && !(fixture && insertt::pusher_overlaps(p))
        {
            break p;
        }
    }
}

/// Redraws of a block that lands in Insert-T's fixture before giving up.
const MAX_REDRAWS: usize = 10_000;

fn draw_block(task: &TaskConfig, rng: &mut ChaCha8Rng) -> Pose2 {
    match task.reset {
        ResetDistribution::Reference => {
            let mm = |rng: &mut ChaCha8Rng, r: [f64; 2]| {
                let lo = (r[0] * 1000.0).round() as i64;
                let hi = (r[1] * 1000.0).round() as i64;
                rng.random_range(lo..hi) as f64 * 1e-3
            };
            let x = mm(rng, RESET_BLOCK_RANGE);
            let y = mm(rng, RESET_BLOCK_RANGE);
            let theta = rng.random_range(-core::f64::consts::PI..core::f64::consts::PI);
            Pose2::new(x, y, theta)
        }
        ResetDistribution::Region => sample_region(&task.region, rng),
    }
}

fn sample_region(r: &RegionConfig, rng: &mut ChaCha8Rng) -> Pose2 {
    let u = |rng: &mut ChaCha8Rng, c: f64, h: f64| {
        if h > 0.0 {
            rng.random_range(c - h..=c + h)
        } else {
            c
        }
    };
    Pose2::new(
        u(rng, r.x_mm, r.half_width_x_mm) * 1e-3,
        u(rng, r.y_mm, r.half_width_y_mm) * 1e-3,
        wrap_angle(u(rng, r.theta_deg, r.half_width_theta_deg).to_radians()),
    )
}

/// Progress of the current episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Episode {
    pub index: u32,
    pub ticks: u64,
    pub max_ticks: u64,
    pub coverage: f64,
    pub max_coverage: f64,
    pub success: bool,
    success_coverage: f64,
    task: TaskName,
}

impl Episode {
    pub fn new(index: u32, task: &TaskConfig, tick_dt: f64) -> Self {
        Self {
            index,
            ticks: 0,
            max_ticks: (task.max_seconds / tick_dt).round() as u64,
            coverage: 0.0,
            max_coverage: 0.0,
            success: false,
            success_coverage: task.success_coverage,
            task: task.name,
        }
    }

    /// Records one tick with the block at `block`.
    pub fn observe(&mut self, block: &Pose2) {
        self.coverage = pusht::coverage(block);
        self.max_coverage = self.max_coverage.max(self.coverage);
        // Push-T succeeds on coverage; Insert-T when the T is seated in the
        // slot (coverage is still reported: it measures the approach).
        let done = match self.task {
            TaskName::PushT => self.coverage > self.success_coverage,
            TaskName::InsertT => insertt::seated(block),
        };
        if done {
            self.success = true;
        }
    }

    pub fn advance(&mut self) {
        self.ticks += 1;
    }

    pub fn done(&self) -> bool {
        self.success || self.ticks >= self.max_ticks
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resets_are_seeded_and_inside_the_reference_ranges() {
        let task = TaskConfig::default();
        for seed in 0..200 {
            let a = sample_initial_state(&task, seed);
            assert_eq!(a, sample_initial_state(&task, seed));
            assert!((0.1..0.4).contains(&a.block.x) && (0.1..0.4).contains(&a.block.y));
            assert!((-core::f64::consts::PI..core::f64::consts::PI).contains(&a.block.theta));
            assert!((0.05..0.45).contains(&a.pusher_xy[0]));
            assert!(pusht::distance_to_block(&a.block, a.pusher_xy) > PUSHER_RADIUS);
        }
        assert_ne!(
            sample_initial_state(&task, 1),
            sample_initial_state(&task, 2)
        );
    }

    #[test]
    fn region_resets_stay_in_the_region() {
        let task = TaskConfig {
            reset: ResetDistribution::Region,
            ..TaskConfig::default()
        };
        let r = &task.region;
        for seed in 0..200 {
            let s = sample_initial_state(&task, seed).block;
            assert!((s.x * 1e3 - r.x_mm).abs() <= r.half_width_x_mm + 1e-9);
            assert!((s.y * 1e3 - r.y_mm).abs() <= r.half_width_y_mm + 1e-9);
            assert!(
                wrap_angle(s.theta - r.theta_deg.to_radians())
                    .abs()
                    .to_degrees()
                    <= r.half_width_theta_deg + 1e-9
            );
        }
    }
}
