//! The random-interaction pusher: the task-agnostic agent whose episodes
//! train the dynamics model (`ndap collect interactions` runs it as a
//! [`Planner`]).
//!
//! A model only learns the pushes it has seen, so the agent is built to
//! make contact often and from everywhere: it repeatedly picks a random
//! point on the T's outline and a push direction into the block (within
//! `max_push_angle_rad` of the inward normal), walks to a stand-off point
//! behind it, and pushes through for a random distance at a random speed.
//! Now and then (`random_move_prob`) it instead moves to a uniformly random
//! point on the table, which also covers pushes nobody aimed and motion
//! without contact. Contact points live in the block's frame, so the
//! approach follows a block that is still moving.
//!
//! Every target is at most `max_step_mm` from the previous one (the servo
//! follows it within the 100 ms tick) and on the table
//! ([`crate::mppi::ACTION_MIN_MM`]..=[`crate::mppi::ACTION_MAX_MM`]).
//!
//! Deterministic: through the [`Planner`] interface every episode draws
//! its randomness from (the pusher's seed, the episode's first state), so
//! an episode's pushes do not depend on which episodes the same pusher ran
//! before; a collector that hands episodes to worker threads in whatever
//! order they come gets the same data every time.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::mppi::{ACTION_MAX_MM, ACTION_MIN_MM};
use crate::obs::{TaskState, action_to_m};
use crate::planner::{ActionChunk, PlanError, PlanInput, PlanMode, PlanOutcome, Planner};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RandomPusherOptions {
    /// Largest target step per tick, mm.
    pub max_step_mm: f32,
    /// Slowest push speed, mm per tick (the fastest is `max_step_mm`).
    pub min_push_step_mm: f32,
    /// Push-through distance past first contact, mm (uniform in the range).
    pub push_distance_mm: [f32; 2],
    /// Largest angle between the push and the inward normal, rad.
    pub max_push_angle_rad: f32,
    /// Extra gap between the pusher's edge and the contact point before a
    /// push starts, mm.
    pub standoff_mm: f32,
    /// Chance that the next move is a uniform random move instead of a push.
    pub random_move_prob: f32,
    /// Ticks allowed to reach a push's start before giving it up.
    pub approach_timeout: u32,
}

impl Default for RandomPusherOptions {
    fn default() -> Self {
        Self {
            max_step_mm: 25.0,
            min_push_step_mm: 6.0,
            push_distance_mm: [15.0, 90.0],
            max_push_angle_rad: 0.7,
            standoff_mm: 10.0,
            random_move_prob: 0.15,
            approach_timeout: 40,
        }
    }
}

/// The T's outline in the body frame (mm), counter-clockwise: bar then stem.
const OUTLINE: [[f32; 2]; 8] = [
    [-60.0, 0.0],
    [60.0, 0.0],
    [60.0, 30.0],
    [15.0, 30.0],
    [15.0, 120.0],
    [-15.0, 120.0],
    [-15.0, 30.0],
    [-60.0, 30.0],
];
const PUSHER_RADIUS_MM: f32 = (ndap_rt::task::pusht::PUSHER_RADIUS * 1e3) as f32;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// Choose what to do next.
    Idle,
    /// Walk to `start` (block frame) and then push along `dir` (block frame).
    Approach {
        start: [f32; 2],
        dir: [f32; 2],
        distance: f32,
        speed: f32,
        ticks: u32,
    },
    /// Push along `dir` (table frame) for `remaining` mm.
    Push {
        dir: [f32; 2],
        remaining: f32,
        speed: f32,
    },
    /// Move to `goal` (table frame).
    Wander {
        goal: [f32; 2],
        speed: f32,
        ticks: u32,
    },
}

pub struct RandomPusher {
    opts: RandomPusherOptions,
    seed: u64,
    rng: ChaCha8Rng,
    /// Reseed from the next `step`'s state (set by `reset`).
    reseed_on_step: bool,
    phase: Phase,
    /// The previous target, mm (`None` at the start of an episode).
    prev: Option<[f32; 2]>,
}

/// SplitMix64's finaliser: mixes a seed with an episode's first state.
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

fn rotate(c: f32, s: f32, v: [f32; 2]) -> [f32; 2] {
    [c * v[0] - s * v[1], s * v[0] + c * v[1]]
}

fn on_table(p: [f32; 2]) -> bool {
    p.iter()
        .all(|v| (ACTION_MIN_MM..=ACTION_MAX_MM).contains(v))
}

/// A step of at most `len` from `from` toward `to`; true when it arrives.
fn toward(from: [f32; 2], to: [f32; 2], len: f32) -> ([f32; 2], bool) {
    let (dx, dy) = (to[0] - from[0], to[1] - from[1]);
    let d = dx.hypot(dy);
    if d <= len {
        (to, true)
    } else {
        ([from[0] + dx * len / d, from[1] + dy * len / d], false)
    }
}

impl RandomPusher {
    pub fn new(opts: RandomPusherOptions, seed: u64) -> Self {
        Self {
            opts,
            seed,
            rng: ChaCha8Rng::seed_from_u64(seed),
            reseed_on_step: true,
            phase: Phase::Idle,
            prev: None,
        }
    }

    /// Restarts the random stream from `seed` (for [`Self::next_target`]
    /// callers; the [`Planner`] path reseeds per episode by itself).
    pub fn reseed(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.reset_phase();
    }

    /// The episode's stream: the seed mixed with the first state's bits.
    fn seed_episode(&mut self, first: &[f32; 5]) {
        let mut h = mix(self.seed);
        for v in first {
            h = mix(h ^ u64::from(v.to_bits()));
        }
        self.rng = ChaCha8Rng::seed_from_u64(h);
        self.reset_phase();
    }

    fn reset_phase(&mut self) {
        self.phase = Phase::Idle;
        self.prev = None;
    }

    /// A random point on the outline, its outward normal, and a push
    /// direction into the block (all block frame, mm).
    fn pick_contact(&mut self) -> ([f32; 2], [f32; 2]) {
        let lens: [f32; 8] = core::array::from_fn(|i| {
            let (a, b) = (OUTLINE[i], OUTLINE[(i + 1) % 8]);
            (b[0] - a[0]).hypot(b[1] - a[1])
        });
        let mut u = self.rng.random_range(0.0..lens.iter().sum::<f32>());
        let mut edge = 7;
        for (i, l) in lens.iter().enumerate() {
            if u < *l {
                edge = i;
                break;
            }
            u -= l;
        }
        let (a, b) = (OUTLINE[edge], OUTLINE[(edge + 1) % 8]);
        let t = (u / lens[edge]).clamp(0.0, 1.0);
        let point = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
        // Counter-clockwise outline: the outward normal is the edge turned
        // clockwise.
        let normal = [(b[1] - a[1]) / lens[edge], -(b[0] - a[0]) / lens[edge]];
        let ang = self
            .rng
            .random_range(-self.opts.max_push_angle_rad..=self.opts.max_push_angle_rad);
        let (s, c) = ang.sin_cos();
        (point, rotate(c, s, [-normal[0], -normal[1]]))
    }

    fn speed(&mut self) -> f32 {
        let (lo, hi) = (self.opts.min_push_step_mm, self.opts.max_step_mm);
        if lo < hi {
            self.rng.random_range(lo..=hi)
        } else {
            hi
        }
    }

    /// Chooses the next phase given the block pose.
    fn choose(&mut self, block: [f32; 3]) -> Phase {
        if self.rng.random::<f32>() < self.opts.random_move_prob {
            let goal = [
                self.rng.random_range(ACTION_MIN_MM..=ACTION_MAX_MM),
                self.rng.random_range(ACTION_MIN_MM..=ACTION_MAX_MM),
            ];
            let speed = self.speed();
            return Phase::Wander {
                goal,
                speed,
                ticks: 0,
            };
        }
        // A few tries for a push whose start is on the table.
        let (s, c) = block[2].sin_cos();
        for _ in 0..8 {
            let (point, dir) = self.pick_contact();
            let back = PUSHER_RADIUS_MM + self.opts.standoff_mm;
            let start = [point[0] - dir[0] * back, point[1] - dir[1] * back];
            let w = rotate(c, s, start);
            if on_table([w[0] + block[0], w[1] + block[1]]) {
                let [lo, hi] = self.opts.push_distance_mm;
                let distance = back
                    + if lo < hi {
                        self.rng.random_range(lo..=hi)
                    } else {
                        hi
                    };
                let speed = self.speed();
                return Phase::Approach {
                    start,
                    dir,
                    distance,
                    speed,
                    ticks: 0,
                };
            }
        }
        let speed = self.speed();
        Phase::Wander {
            goal: [256.0, 256.0],
            speed,
            ticks: 0,
        }
    }

    /// The next target (mm) for the block pose `[x, y, θ]` and the pusher.
    pub fn next_target(&mut self, block: [f32; 3], pusher: [f32; 2]) -> [f32; 2] {
        let from = self.prev.unwrap_or(pusher);
        let max = self.opts.max_step_mm;
        // Approach moves fast (the block is not touched on purpose yet).
        for _ in 0..3 {
            if self.phase == Phase::Idle {
                self.phase = self.choose(block);
            }
            let (s, c) = block[2].sin_cos();
            match &mut self.phase {
                Phase::Idle => unreachable!("chosen above"),
                Phase::Approach {
                    start,
                    dir,
                    distance,
                    speed,
                    ticks,
                } => {
                    *ticks += 1;
                    if *ticks > self.opts.approach_timeout {
                        self.phase = Phase::Idle;
                        continue;
                    }
                    let w = rotate(c, s, *start);
                    let goal = [w[0] + block[0], w[1] + block[1]];
                    let (a, arrived) = toward(from, goal, max);
                    if arrived {
                        // Fix the direction in the table frame from here on:
                        // a push goes straight even as the block turns.
                        let d = rotate(c, s, *dir);
                        self.phase = Phase::Push {
                            dir: d,
                            remaining: *distance,
                            speed: *speed,
                        };
                    }
                    return self.emit(a);
                }
                Phase::Push {
                    dir,
                    remaining,
                    speed,
                } => {
                    let len = speed.min(*remaining);
                    let a = [from[0] + dir[0] * len, from[1] + dir[1] * len];
                    *remaining -= len;
                    if *remaining <= 1e-3 || !on_table(a) {
                        self.phase = Phase::Idle;
                    }
                    return self.emit(a);
                }
                Phase::Wander { goal, speed, ticks } => {
                    *ticks += 1;
                    let (a, arrived) = toward(from, *goal, *speed);
                    if arrived || *ticks > self.opts.approach_timeout {
                        self.phase = Phase::Idle;
                    }
                    return self.emit(a);
                }
            }
        }
        // Three phases gave up in a row: hold.
        self.emit(from)
    }

    fn emit(&mut self, a: [f32; 2]) -> [f32; 2] {
        let a = [
            a[0].clamp(ACTION_MIN_MM, ACTION_MAX_MM),
            a[1].clamp(ACTION_MIN_MM, ACTION_MAX_MM),
        ];
        self.prev = Some(a);
        a
    }
}

impl Planner for RandomPusher {
    fn name(&self) -> &'static str {
        "random"
    }

    /// A new episode: forget the current push; the next step reseeds from
    /// the episode's first state.
    fn reset(&mut self) {
        self.reset_phase();
        self.reseed_on_step = true;
    }

    fn mode(&self) -> PlanMode {
        PlanMode::Scripted
    }

    fn step(
        &mut self,
        input: &PlanInput,
        chunk: &mut ActionChunk,
    ) -> Result<PlanOutcome, PlanError> {
        if !input.state.is_finite() {
            return Err(PlanError::BadInput);
        }
        let r = TaskState::to_row(&input.state);
        if self.reseed_on_step || input.tick == 0 {
            self.seed_episode(&r);
            self.reseed_on_step = false;
        }
        let a = self.next_target([r[0], r[1], r[2]], [r[3], r[4]]);
        chunk.targets_m[0] = action_to_m(a);
        chunk.len = 1;
        Ok(PlanOutcome::NewChunk)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Drives the pusher against a block that drifts on its own (no
    /// physics needed for the bounds and determinism).
    fn run(seed: u64, ticks: usize) -> Vec<[f32; 2]> {
        let mut p = RandomPusher::new(RandomPusherOptions::default(), seed);
        let mut pusher = [100.0f32, 100.0];
        (0..ticks)
            .map(|t| {
                let f = t as f32 * 0.01;
                let block = [
                    256.0 + 150.0 * f.sin(),
                    256.0 + 150.0 * (0.7 * f).cos(),
                    3.0 * f,
                ];
                let a = p.next_target(block, pusher);
                pusher = [0.8 * a[0] + 0.2 * pusher[0], 0.8 * a[1] + 0.2 * pusher[1]];
                a
            })
            .collect()
    }

    #[test]
    fn targets_are_bounded_and_deterministic() {
        let a = run(3, 3000);
        let mut prev = [100.0f32, 100.0];
        for (t, x) in a.iter().enumerate() {
            assert!(on_table(*x), "tick {t}: {x:?} off the table");
            let step = (x[0] - prev[0]).hypot(x[1] - prev[1]);
            assert!(step <= 25.0 + 1e-3, "tick {t}: step {step}");
            prev = *x;
        }
        assert_eq!(a, run(3, 3000));
        assert_ne!(a, run(4, 3000));
        // It moves: not stuck holding.
        let moving = a.windows(2).filter(|w| w[0] != w[1]).count();
        assert!(moving > 2500, "{moving} moving ticks of 3000");
    }

    /// One episode through the Planner interface, the block held still and
    /// the pusher following its targets exactly.
    fn episode(p: &mut RandomPusher, first: [f32; 5]) -> Vec<[f64; 2]> {
        p.reset();
        let mut s = first;
        let mut chunk = ActionChunk::default();
        (0..60)
            .map(|tick| {
                let input = PlanInput {
                    state: TaskState::from_row(&s),
                    tick,
                };
                assert_eq!(p.step(&input, &mut chunk), Ok(PlanOutcome::NewChunk));
                assert_eq!(chunk.len, 1);
                let t = chunk.targets()[0];
                s[3] = (t[0] * 1e3) as f32;
                s[4] = (t[1] * 1e3) as f32;
                t
            })
            .collect()
    }

    #[test]
    fn an_episode_depends_only_on_the_seed_and_its_first_state() {
        let (s1, s2) = (
            [250.0, 260.0, 0.4, 100.0, 90.0],
            [300.0, 200.0, -1.0, 400.0, 400.0],
        );
        let mut a = RandomPusher::new(RandomPusherOptions::default(), 5);
        let first = episode(&mut a, s1);
        // Another episode before it on the same pusher changes nothing.
        let mut b = RandomPusher::new(RandomPusherOptions::default(), 5);
        let other = episode(&mut b, s2);
        assert_eq!(episode(&mut b, s1), first);
        assert_ne!(other[..10], first[..10]);
        // Another seed, other pushes.
        let mut c = RandomPusher::new(RandomPusherOptions::default(), 6);
        assert_ne!(episode(&mut c, s1), first);
        let bad = PlanInput {
            state: TaskState::from_row(&[f32::NAN, 0.0, 0.0, 0.0, 0.0]),
            tick: 3,
        };
        assert_eq!(
            c.step(&bad, &mut ActionChunk::default()),
            Err(PlanError::BadInput)
        );
    }

    #[test]
    fn contact_points_lie_on_the_outline_and_pushes_point_inward() {
        let mut p = RandomPusher::new(RandomPusherOptions::default(), 9);
        for _ in 0..500 {
            let (pt, dir) = p.pick_contact();
            // Next to a convex corner an angled push may clip the corner
            // and leave again; the check is for the faces.
            if OUTLINE
                .iter()
                .any(|v| (v[0] - pt[0]).hypot(v[1] - pt[1]) < 3.0)
            {
                continue;
            }
            let bar = pt[1].abs() < 1e-3
                || (pt[1] - 30.0).abs() < 1e-3
                || (pt[0].abs() - 60.0).abs() < 1e-3;
            let stem = (pt[0].abs() - 15.0).abs() < 1e-3 || (pt[1] - 120.0).abs() < 1e-3;
            assert!(bar || stem, "{pt:?} is not on the outline");
            // A short step along the push from the contact enters the T.
            let q = [pt[0] + 2.0 * dir[0], pt[1] + 2.0 * dir[1]];
            let inside_bar = q[0].abs() <= 60.0 && (0.0..=30.0).contains(&q[1]);
            let inside_stem = q[0].abs() <= 15.0 && (30.0..=120.0).contains(&q[1]);
            assert!(inside_bar || inside_stem, "{pt:?} + {dir:?} does not enter");
        }
    }
}
