//! Side-by-side benchmark: ndap's allocation-free ruckig shim
//! (`ndap_rt::smoothing::Smoother<7>`) against the `ruckig` crate's own
//! wrapper, for 7-DoF control cycles in one process.
//!
//! Run with `cargo bench -p ndap-rt --bench ruckig_shim`.
//!
//! A "cycle" is what a servo loop does every tick: `update` then
//! `pass_to_input` (the wrapper's pass_to_input is where it copies the state
//! back and allocates a 14 KiB buffer; ours is three array copies). Each cycle
//! is timed on its own with `Instant` into a preallocated Vec, so the
//! percentiles include the tail, not just the mean. Implementations alternate
//! in rounds so that a noisy-neighbour burst on the VM hits both.
//!
//! Two scenarios bracket the real loop:
//! - `tracking`: a new target every 200 cycles, otherwise ruckig samples its
//!   cached trajectory (cheap path, mostly);
//! - `retarget`: the target moves every cycle, so every update is a full
//!   trajectory calculation (worst case, what a streaming set-point costs).
//!
//! Allocations are counted twice: through Rust's global allocator
//! (`CountingAllocator`) and at malloc itself (an interposer, as in
//! `tests/smoothing.rs`), because ruckig's C++ allocates with `operator new`,
//! which Rust's allocator never sees.

use std::hint::black_box;
use std::time::Instant;

use ndap_rt::alloc_count::{CountingAllocator, thread_allocations};
use ndap_rt::smoothing::{Smoother, SmoothingInput, SmoothingOutput, SmoothingStatus};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// Counts malloc-family calls of this thread, C++ included.
#[path = "../tests/support/malloc_probe.rs"]
mod malloc_probe;

const N: usize = 7;
const DT: f64 = 0.001;
const ROUNDS: usize = 10;
const TRACKING_CYCLES_PER_ROUND: usize = 40_000;
const RETARGET_CYCLES_PER_ROUND: usize = 10_000;
const RETARGET_EVERY: usize = 200;

/// Panda-like limits (libfranka's joint velocity/acceleration/jerk orders).
fn limits() -> ([f64; N], [f64; N], [f64; N]) {
    (
        [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61],
        [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0],
        [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0],
    )
}

#[derive(Clone, Copy)]
enum Scenario {
    Tracking,
    Retarget,
}

impl Scenario {
    fn name(self) -> &'static str {
        match self {
            Self::Tracking => "tracking (new target every 200 cycles)",
            Self::Retarget => "retarget (target moves every cycle: full calculation each update)",
        }
    }

    fn cycles_per_round(self) -> usize {
        match self {
            Self::Tracking => TRACKING_CYCLES_PER_ROUND,
            Self::Retarget => RETARGET_CYCLES_PER_ROUND,
        }
    }

    /// The target for cycle `k`, identical for both implementations.
    fn target(self, k: usize, pool: &[[f64; N]]) -> [f64; N] {
        match self {
            Self::Tracking => pool[(k / RETARGET_EVERY) % pool.len()],
            Self::Retarget => {
                // A set-point that streams along a smooth path, as an
                // interpolated action chunk would.
                let base = pool[(k / 2000) % pool.len()];
                let t = k as f64 * DT;
                let mut p = base;
                for (d, x) in p.iter_mut().enumerate() {
                    *x += 0.05 * (2.0 * t + d as f64).sin();
                }
                p
            }
        }
    }
}

/// Timings and allocation counts of one implementation in one scenario.
struct Samples {
    ns: Vec<u64>,
    rust_allocs: u64,
    malloc_calls: u64,
    recalculations: u64,
}

impl Samples {
    fn with_capacity(n: usize) -> Self {
        Self {
            ns: Vec::with_capacity(n),
            rust_allocs: 0,
            malloc_calls: 0,
            recalculations: 0,
        }
    }

    fn percentile(&mut self, q: f64) -> u64 {
        self.ns.sort_unstable();
        let i = ((self.ns.len() as f64 - 1.0) * q).round() as usize;
        self.ns[i]
    }

    fn per_update(&self, count: u64) -> f64 {
        count as f64 / self.ns.len() as f64
    }
}

fn counters() -> (u64, u64) {
    (thread_allocations(), malloc_probe::thread_calls())
}

struct Ours {
    otg: Smoother<N>,
    input: SmoothingInput<N>,
    output: SmoothingOutput<N>,
    k: usize,
}

impl Ours {
    fn new(start: [f64; N]) -> Self {
        let (v, a, j) = limits();
        Self {
            otg: Smoother::new(DT).expect("create shim"),
            input: SmoothingInput::at_rest(start, v, a, j),
            output: SmoothingOutput::default(),
            k: 0,
        }
    }

    fn run(&mut self, scenario: Scenario, pool: &[[f64; N]], cycles: usize, s: &mut Samples) {
        let before = counters();
        for _ in 0..cycles {
            let target = scenario.target(self.k, pool);
            self.k += 1;
            let t0 = Instant::now();
            self.input.target_position = target;
            let status = self.otg.update(&self.input, &mut self.output);
            self.output.pass_to_input(&mut self.input);
            let dt = t0.elapsed();
            black_box(&self.output);
            assert!(matches!(
                status,
                Ok(SmoothingStatus::Working | SmoothingStatus::Finished)
            ));
            s.recalculations += self.output.new_calculation as u64;
            s.ns.push(dt.as_nanos() as u64);
        }
        let after = counters();
        s.rust_allocs += after.0 - before.0;
        s.malloc_calls += after.1 - before.1;
    }
}

struct Theirs {
    otg: ruckig::Ruckig,
    input: ruckig::InputParameter,
    output: ruckig::OutputParameter,
    k: usize,
}

impl Theirs {
    fn new(start: [f64; N]) -> Self {
        let (v, a, j) = limits();
        let mut input = ruckig::InputParameter::new(N);
        input.current_position = start.to_vec();
        input.target_position = start.to_vec();
        input.max_velocity = v.to_vec();
        input.max_acceleration = a.to_vec();
        input.max_jerk = j.to_vec();
        Self {
            otg: ruckig::Ruckig::new_direct(N, DT),
            input,
            output: ruckig::OutputParameter::new_direct(N),
            k: 0,
        }
    }

    fn run(&mut self, scenario: Scenario, pool: &[[f64; N]], cycles: usize, s: &mut Samples) {
        let before = counters();
        for _ in 0..cycles {
            let target = scenario.target(self.k, pool);
            self.k += 1;
            let t0 = Instant::now();
            // Writing in place keeps the Vec's buffer: the fairest use of
            // the wrapper (assigning a fresh Vec would add an allocation).
            self.input.target_position.copy_from_slice(&target);
            let status = self.otg.update(&mut self.input, &mut self.output);
            self.output.pass_to_input(&mut self.input);
            let dt = t0.elapsed();
            black_box(&self.output.new_position);
            assert!(matches!(
                status,
                ruckig::Result::Working | ruckig::Result::Finished
            ));
            s.recalculations += self.output.new_calculation as u64;
            s.ns.push(dt.as_nanos() as u64);
        }
        let after = counters();
        s.rust_allocs += after.0 - before.0;
        s.malloc_calls += after.1 - before.1;
    }
}

fn bench(scenario: Scenario, pool: &[[f64; N]]) {
    let per_round = scenario.cycles_per_round();
    let total = ROUNDS * per_round;
    let mut ours_s = Samples::with_capacity(total);
    let mut theirs_s = Samples::with_capacity(total);
    let mut ours = Ours::new(pool[0]);
    let mut theirs = Theirs::new(pool[0]);
    // Warm-up (caches, branch predictors, lazily initialised runtime state);
    // discarded.
    let mut scratch = Samples::with_capacity(2 * per_round);
    ours.run(scenario, pool, per_round / 4, &mut scratch);
    theirs.run(scenario, pool, per_round / 4, &mut scratch);

    for _ in 0..ROUNDS {
        ours.run(scenario, pool, per_round, &mut ours_s);
        theirs.run(scenario, pool, per_round, &mut theirs_s);
    }

    let (o50, o99) = (ours_s.percentile(0.5), ours_s.percentile(0.99));
    let (t50, t99) = (theirs_s.percentile(0.5), theirs_s.percentile(0.99));
    println!();
    println!("scenario: {}", scenario.name());
    println!(
        "  {total} timed cycles each; recalculated: shim {:.1}%, crate {:.1}%",
        100.0 * ours_s.per_update(ours_s.recalculations),
        100.0 * theirs_s.per_update(theirs_s.recalculations)
    );
    println!(
        "  {:<22} {:>10} {:>10} {:>18} {:>20}",
        "", "median ns", "p99 ns", "Rust allocs/update", "malloc calls/update"
    );
    for (name, p50, p99, s) in [
        ("ndap shim (Ruckig<7>)", o50, o99, &ours_s),
        ("ruckig crate wrapper", t50, t99, &theirs_s),
    ] {
        println!(
            "  {:<22} {:>10} {:>10} {:>18.2} {:>20.2}",
            name,
            p50,
            p99,
            s.per_update(s.rust_allocs),
            s.per_update(s.malloc_calls)
        );
    }
    println!(
        "  {:<22} {:>9.2}x {:>9.2}x",
        "ratio crate / shim",
        t50 as f64 / o50 as f64,
        t99 as f64 / o99 as f64
    );
}

fn main() {
    // `cargo bench` passes `--bench`; `cargo test --benches` does not, and
    // then a quick smoke run is enough.
    if !std::env::args().any(|a| a == "--bench") {
        println!("ruckig_shim bench: run with `cargo bench -p ndap-rt --bench ruckig_shim`");
        return;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let pool: Vec<[f64; N]> = (0..64)
        .map(|_| {
            let mut p = [0.0; N];
            for x in &mut p {
                *x = rng.random_range(-1.0..1.0);
            }
            p
        })
        .collect();
    println!(
        "ruckig 7-DoF, dt = {} ms, one cycle = update + pass_to_input",
        DT * 1e3
    );
    bench(Scenario::Tracking, &pool);
    bench(Scenario::Retarget, &pool);
}
