//! Tests of the allocation-free ruckig shim (`ndap_rt::smoothing`):
//! parity with the `ruckig` crate's own wrapper, zero allocations per update,
//! limits respected, and errors reported instead of NaN output.

use ndap_rt::alloc_count::{CountingAllocator, thread_allocations};
use ndap_rt::smoothing::{
    Dofs, Smoother, SmoothingCall, SmoothingError, SmoothingInput, SmoothingOutput,
    SmoothingStatus, Stage, SupportedDofs,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

// Counts allocations made through Rust's global allocator.
#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// Counts malloc-family calls, C++ included (see the module's docs).
#[path = "support/malloc_probe.rs"]
mod malloc_probe;

const SEED: u64 = 0x5EED_0DA9;

/// Both counters: (Rust global allocator, all malloc-family calls).
fn alloc_counters() -> (u64, u64) {
    (thread_allocations(), malloc_probe::thread_calls())
}

/// A random state and target inside the limits, with limits that span the
/// gantry's and a Panda's orders of magnitude.
fn random_input<const N: usize>(rng: &mut ChaCha8Rng) -> SmoothingInput<N> {
    let mut input = SmoothingInput::at_rest([0.0; N], [1.0; N], [1.0; N], [1.0; N]);
    for d in 0..N {
        let v_max = rng.random_range(0.3..3.0);
        let a_max = rng.random_range(1.0..20.0);
        // Log-uniform jerk from slow to Panda-like (5000 rad/s³).
        let j_max = 10f64.powf(rng.random_range(0.7..3.7));
        input.max_velocity[d] = v_max;
        input.max_acceleration[d] = a_max;
        input.max_jerk[d] = j_max;

        input.current_position[d] = rng.random_range(-2.0..2.0);
        let v0: f64 = rng.random_range(-0.9..0.9) * v_max;
        let mut a0: f64 = rng.random_range(-0.9..0.9) * a_max;
        // Keep the current state one from which staying within the velocity
        // limit is possible at all (ruckig's "inevitably reaches" check).
        let v_at_a_zero = v0 + a0 * a0.abs() / (2.0 * j_max);
        if v_at_a_zero.abs() > v_max {
            a0 = 0.0;
        }
        input.current_velocity[d] = v0;
        input.current_acceleration[d] = a0;

        input.target_position[d] = input.current_position[d] + rng.random_range(-1.5..1.5);
        let (vf, af) = random_target_motion(rng, v_max, a_max, j_max);
        input.target_velocity[d] = vf;
        input.target_acceleration[d] = af;
    }
    input
}

/// Target velocity/acceleration: mostly zero, sometimes moving, always
/// reachable within the limits.
fn random_target_motion(rng: &mut ChaCha8Rng, v_max: f64, a_max: f64, j_max: f64) -> (f64, f64) {
    let vf = if rng.random_bool(0.5) {
        0.0
    } else {
        rng.random_range(-0.8..0.8) * v_max
    };
    let mut af = if rng.random_bool(0.3) {
        rng.random_range(-0.5..0.5) * a_max
    } else {
        0.0
    };
    // Mirror of ruckig's target check: af < 0 must not force v above v_max
    // (and af > 0 not below -v_max) while the acceleration returns to zero.
    if (vf - af * af.abs() / (2.0 * j_max)).abs() > v_max {
        af = 0.0;
    }
    (vf, af)
}

fn random_dt(rng: &mut ChaCha8Rng) -> f64 {
    [0.001, 0.002, 0.004][rng.random_range(0..3)]
}

/// ruckig Result code of one of our update results.
fn code(r: &Result<SmoothingStatus, SmoothingError>) -> i32 {
    match r {
        Ok(SmoothingStatus::Working) => 0,
        Ok(SmoothingStatus::Finished) => 1,
        Err(e) => e
            .ruckig_code()
            .unwrap_or_else(|| panic!("shim-side error {e}")),
    }
}

/// Runs one random trajectory cycle by cycle through our shim and through the
/// `ruckig` crate's wrapper, retargeting once mid-flight (to exercise
/// recalculation from a moving state), and returns (cycles, max |difference|).
fn parity_case<const N: usize>(rng: &mut ChaCha8Rng) -> (usize, f64)
where
    Dofs<N>: SupportedDofs,
{
    let dt = random_dt(rng);
    let mut ours_in: SmoothingInput<N> = random_input(rng);
    let retarget_at = rng.random_range(1..400usize);
    let retarget: SmoothingInput<N> = random_input(rng);

    let mut ours = Smoother::<N>::new(dt).unwrap();
    let mut ours_out = SmoothingOutput::default();

    let mut theirs = ruckig::Ruckig::new_direct(N, dt);
    let mut theirs_in = ruckig::InputParameter::new(N);
    let mut theirs_out = ruckig::OutputParameter::new_direct(N);
    theirs_in.current_position = ours_in.current_position.to_vec();
    theirs_in.current_velocity = ours_in.current_velocity.to_vec();
    theirs_in.current_acceleration = ours_in.current_acceleration.to_vec();
    theirs_in.max_velocity = ours_in.max_velocity.to_vec();
    theirs_in.max_acceleration = ours_in.max_acceleration.to_vec();
    theirs_in.max_jerk = ours_in.max_jerk.to_vec();
    let set_target = |ti: &mut ruckig::InputParameter, oi: &SmoothingInput<N>| {
        ti.target_position = oi.target_position.to_vec();
        ti.target_velocity = oi.target_velocity.to_vec();
        ti.target_acceleration = oi.target_acceleration.to_vec();
    };
    set_target(&mut theirs_in, &ours_in);

    let mut max_diff = 0.0f64;
    let mut finished_for = 0;
    let mut cycle = 0;
    while cycle < 20_000 {
        if cycle == retarget_at {
            ours_in.target_position = retarget.target_position;
            // Only targets that are reachable under *these* limits.
            for d in 0..N {
                let (vf, af) = random_target_motion(
                    rng,
                    ours_in.max_velocity[d],
                    ours_in.max_acceleration[d],
                    ours_in.max_jerk[d],
                );
                ours_in.target_velocity[d] = vf;
                ours_in.target_acceleration[d] = af;
            }
            set_target(&mut theirs_in, &ours_in);
        }
        let r_ours = ours.update(&ours_in, &mut ours_out);
        let r_theirs = theirs.update(&mut theirs_in, &mut theirs_out) as i32;
        assert_eq!(code(&r_ours), r_theirs, "result code at cycle {cycle}");
        if r_ours.is_err() {
            return (cycle, max_diff);
        }
        for d in 0..N {
            for (a, b) in [
                (ours_out.new_position[d], theirs_out.new_position[d]),
                (ours_out.new_velocity[d], theirs_out.new_velocity[d]),
                (ours_out.new_acceleration[d], theirs_out.new_acceleration[d]),
            ] {
                let diff = (a - b).abs();
                assert!(
                    diff <= 1e-9,
                    "cycle {cycle}, dof {d}: ours {a} vs ruckig crate {b} (input {ours_in:?})"
                );
                max_diff = max_diff.max(diff);
            }
        }
        assert!(
            (ours_out.time - theirs_out.time).abs() <= 1e-12,
            "trajectory time at cycle {cycle}"
        );
        assert_eq!(ours_out.new_calculation, theirs_out.new_calculation);
        ours_out.pass_to_input(&mut ours_in);
        theirs_out.pass_to_input(&mut theirs_in);
        cycle += 1;
        // Keep going a few cycles past the end: both extrapolate from the
        // target state, and that path must agree too.
        if r_ours == Ok(SmoothingStatus::Finished) && cycle > retarget_at {
            finished_for += 1;
            if finished_for > 5 {
                break;
            }
        }
    }
    (cycle, max_diff)
}

fn parity<const N: usize>(cases: usize)
where
    Dofs<N>: SupportedDofs,
{
    let mut rng = ChaCha8Rng::seed_from_u64(SEED ^ N as u64);
    let mut cycles = 0;
    let mut max_diff = 0.0f64;
    for _ in 0..cases {
        let (c, d) = parity_case::<N>(&mut rng);
        cycles += c;
        max_diff = max_diff.max(d);
    }
    assert!(cycles > cases * 100, "trajectories too short to mean much");
    println!("{N}-DoF parity: {cases} trajectories, {cycles} cycles, max |diff| = {max_diff:e}");
}

#[test]
fn parity_with_ruckig_crate_7dof() {
    parity::<7>(150);
}

#[test]
fn parity_with_ruckig_crate_2dof() {
    parity::<2>(300);
}

#[test]
fn malloc_probe_works() {
    // The crate's wrapper copies Vec <-> std::vector in C++ on every update;
    // if the probe did not see those, the zero count below would prove nothing.
    let mut otg = ruckig::Ruckig::new_direct(7, 0.001);
    let mut input = ruckig::InputParameter::new(7);
    let mut output = ruckig::OutputParameter::new_direct(7);
    input.max_velocity = vec![1.0; 7];
    input.max_acceleration = vec![2.0; 7];
    input.max_jerk = vec![10.0; 7];
    input.target_position = vec![0.5; 7];
    let _ = otg.update(&mut input, &mut output);
    output.pass_to_input(&mut input);

    let (rust0, malloc0) = alloc_counters();
    let n = 100;
    for _ in 0..n {
        let _ = otg.update(&mut input, &mut output);
        output.pass_to_input(&mut input);
    }
    let (rust1, malloc1) = alloc_counters();
    let rust = rust1 - rust0;
    let all = malloc1 - malloc0;
    println!(
        "ruckig crate wrapper, update + pass_to_input: {:.1} Rust allocations, {:.1} malloc calls per cycle",
        rust as f64 / n as f64,
        all as f64 / n as f64
    );
    assert!(rust > 0);
    // Rust's allocations reach malloc too; the wrapper's C++ ones come on top.
    assert!(all > rust, "malloc probe does not see C++ allocations");
}

#[test]
fn zero_allocations_per_update() {
    let mut rng = ChaCha8Rng::seed_from_u64(SEED);
    // Everything the loop needs is prepared before counting starts.
    let mut s7 = Smoother::<7>::new(0.001).unwrap();
    let mut s2 = Smoother::<2>::new(0.001).unwrap();
    let targets7: Vec<SmoothingInput<7>> = (0..64).map(|_| random_input(&mut rng)).collect();
    let targets2: Vec<SmoothingInput<2>> = (0..64).map(|_| random_input(&mut rng)).collect();
    let mut in7 = targets7[0];
    let mut in2 = targets2[0];
    let mut out7 = SmoothingOutput::default();
    let mut out2 = SmoothingOutput::default();
    let mut bad7 = in7;
    bad7.current_velocity[3] = f64::NAN;
    // Warm up: the first calls may touch lazily initialised runtime state.
    s7.update(&in7, &mut out7).unwrap();
    s2.update(&in2, &mut out2).unwrap();

    let cycles = 12_000;
    let mut recalculations = 0;
    let mut brakes = 0;
    let before = alloc_counters();
    for cycle in 0..cycles {
        // Every 250 cycles a new target (ruckig recalculates), every 1000 a
        // stretch of braking, and now and then a rejected input and a reset.
        if cycle % 250 == 0 {
            let t = &targets7[(cycle / 250) % targets7.len()];
            in7.target_position = t.target_position;
            in7.target_velocity = [0.0; 7];
            in7.target_acceleration = [0.0; 7];
            let t = &targets2[(cycle / 250) % targets2.len()];
            in2.target_position = t.target_position;
            in2.target_velocity = [0.0; 2];
            in2.target_acceleration = [0.0; 2];
        }
        if cycle % 1000 == 999 {
            assert!(s7.update(&bad7, &mut out7).is_err());
            s2.reset();
        }
        if cycle % 1000 >= 900 {
            s7.brake(&in7, &mut out7).unwrap();
            s2.brake(&in2, &mut out2).unwrap();
            brakes += 1;
        } else {
            s7.update(&in7, &mut out7).unwrap();
            s2.update(&in2, &mut out2).unwrap();
        }
        recalculations += out7.new_calculation as usize;
        out7.pass_to_input(&mut in7);
        out2.pass_to_input(&mut in2);
    }
    let after = alloc_counters();
    println!(
        "{cycles} cycles x 2 smoothers ({recalculations} 7-DoF recalculations, {brakes} brake cycles): \
         {} Rust allocations, {} malloc calls",
        after.0 - before.0,
        after.1 - before.1
    );
    assert!(
        recalculations >= cycles / 250,
        "the recalculation path was not exercised"
    );
    assert_eq!(after.0 - before.0, 0, "Rust allocations during updates");
    assert_eq!(
        after.1 - before.1,
        0,
        "malloc calls (C++ included) during updates"
    );
}

#[test]
fn zero_allocations_on_the_staged_path() {
    // The servo loop's order: a cycle's call (from a staged trajectory
    // when it is this call's, swapping the two instances), then the next
    // cycle's call staged ahead. Every 100 cycles a new target, staged
    // right (a hit) or wrong (a miss); stretches of braking, staged too.
    let mut rng = ChaCha8Rng::seed_from_u64(SEED ^ 0x57A6E);
    let mut live = Smoother::<7>::new(0.001).unwrap();
    let mut stage = Stage::<7>::new(0.001).unwrap();
    let targets: Vec<SmoothingInput<7>> = (0..64).map(|_| random_input(&mut rng)).collect();
    let mut input = targets[0];
    input.target_velocity = [0.0; 7];
    input.target_acceleration = [0.0; 7];
    let mut out = SmoothingOutput::default();
    let script = |k: usize, input: &mut SmoothingInput<7>| {
        input.target_position = targets[(k / 100) % targets.len()].target_position;
        if k % 1000 >= 900 {
            SmoothingCall::Brake
        } else {
            SmoothingCall::Update
        }
    };
    // Warm up both instances (the first calls may touch lazily initialised
    // runtime state), then swap them once.
    live.update(&input, &mut out).unwrap();
    stage.prepare(&live, SmoothingCall::Brake, &input);
    stage
        .call(&mut live, SmoothingCall::Brake, &input, &mut out)
        .unwrap();

    let cycles = 12_000;
    let before = alloc_counters();
    for k in 0..cycles {
        let call = script(k, &mut input);
        stage.call(&mut live, call, &input, &mut out).unwrap();
        out.pass_to_input(&mut input);
        let mut next = input;
        let next_call = script(k + 1, &mut next);
        if (k + 1) % 300 == 0 {
            // Foreseen wrong: this one is thrown away.
            next.target_position[0] += 0.01;
        }
        stage.prepare(&live, next_call, &next);
    }
    let after = alloc_counters();
    let c = *stage.counters();
    println!(
        "{cycles} staged cycles ({c:?}): {} Rust allocations, {} malloc calls",
        after.0 - before.0,
        after.1 - before.1
    );
    assert!(c.hits > 60 && c.misses > 30, "{c:?}");
    assert_eq!(after.0 - before.0, 0, "Rust allocations on the staged path");
    assert_eq!(
        after.1 - before.1,
        0,
        "malloc calls (C++ included) on the staged path"
    );
}

/// Runs random trajectories and checks every cycle against the limits:
/// velocity and acceleration directly, jerk as the finite difference of
/// consecutive accelerations over dt.
fn limits_respected<const N: usize>(cases: usize, asymmetric: bool)
where
    Dofs<N>: SupportedDofs,
{
    let mut rng = ChaCha8Rng::seed_from_u64(SEED.wrapping_add(N as u64 * 31 + asymmetric as u64));
    let mut checked = 0usize;
    for _ in 0..cases {
        let dt = random_dt(&mut rng);
        let mut s = Smoother::<N>::new(dt).unwrap();
        let mut input: SmoothingInput<N> = random_input(&mut rng);
        if asymmetric {
            let mut v_min = [0.0; N];
            let mut a_min = [0.0; N];
            for d in 0..N {
                v_min[d] = -input.max_velocity[d] * rng.random_range(0.3..1.5);
                a_min[d] = -input.max_acceleration[d] * rng.random_range(0.3..1.5);
                // Start inside the new, narrower limits and target rest.
                input.current_velocity[d] = input.current_velocity[d].max(0.5 * v_min[d]);
                input.current_acceleration[d] = 0.0;
                input.target_velocity[d] = 0.0;
                input.target_acceleration[d] = 0.0;
            }
            input.min_velocity = Some(v_min);
            input.min_acceleration = Some(a_min);
        }
        let v_lo = input.min_velocity.unwrap_or(input.max_velocity.map(|v| -v));
        let a_lo = input
            .min_acceleration
            .unwrap_or(input.max_acceleration.map(|a| -a));
        let mut out = SmoothingOutput::default();
        let mut prev_acc = input.current_acceleration;
        for cycle in 0..20_000 {
            let status = s.update(&input, &mut out).unwrap();
            for d in 0..N {
                let (v, a) = (out.new_velocity[d], out.new_acceleration[d]);
                assert!(out.new_position[d].is_finite());
                let v_tol = 1e-9 * input.max_velocity[d];
                let a_tol = 1e-9 * input.max_acceleration[d];
                assert!(
                    v <= input.max_velocity[d] + v_tol && v >= v_lo[d] - v_tol,
                    "velocity {v} outside [{}, {}] at cycle {cycle}, dof {d}",
                    v_lo[d],
                    input.max_velocity[d]
                );
                assert!(
                    a <= input.max_acceleration[d] + a_tol && a >= a_lo[d] - a_tol,
                    "acceleration {a} outside [{}, {}] at cycle {cycle}, dof {d}",
                    a_lo[d],
                    input.max_acceleration[d]
                );
                let jerk = (a - prev_acc[d]) / dt;
                assert!(
                    jerk.abs() <= input.max_jerk[d] * (1.0 + 1e-6) + 1e-6,
                    "jerk {jerk} beyond {} at cycle {cycle}, dof {d}",
                    input.max_jerk[d]
                );
                checked += 1;
            }
            prev_acc = out.new_acceleration;
            out.pass_to_input(&mut input);
            if status == SmoothingStatus::Finished {
                break;
            }
        }
    }
    println!("{N}-DoF limits (asymmetric: {asymmetric}): {checked} DoF-cycles checked");
}

#[test]
fn limits_respected_7dof() {
    limits_respected::<7>(100, false);
    limits_respected::<7>(50, true);
}

#[test]
fn limits_respected_2dof() {
    limits_respected::<2>(200, false);
    limits_respected::<2>(100, true);
}

#[test]
fn brake_stops_within_limits_from_random_states() {
    let mut rng = ChaCha8Rng::seed_from_u64(SEED ^ 0xB4A4E);
    for _ in 0..100 {
        let dt = random_dt(&mut rng);
        let mut s = Smoother::<7>::new(dt).unwrap();
        let mut input: SmoothingInput<7> = random_input(&mut rng);
        let mut out = SmoothingOutput::default();
        let mut prev_acc = input.current_acceleration;
        let mut finished = false;
        let mut recalculations = 0;
        for _ in 0..20_000 {
            let status = s.brake(&input, &mut out).unwrap();
            recalculations += out.new_calculation as usize;
            for (d, (a, a_prev)) in out.new_acceleration.iter().zip(prev_acc).enumerate() {
                assert!(a.abs() <= input.max_acceleration[d] * (1.0 + 1e-9));
                let jerk = (a - a_prev) / dt;
                assert!(jerk.abs() <= input.max_jerk[d] * (1.0 + 1e-6) + 1e-6);
            }
            prev_acc = out.new_acceleration;
            out.pass_to_input(&mut input);
            if status == SmoothingStatus::Finished {
                finished = true;
                break;
            }
        }
        assert!(finished);
        // Feeding back the output keeps ruckig on its cached stop trajectory.
        assert_eq!(recalculations, 1, "brake recalculated mid-stop");
        for d in 0..7 {
            assert!(out.new_velocity[d].abs() < 1e-9, "still moving: {out:?}");
            assert!(out.new_acceleration[d].abs() < 1e-9);
        }
        // Once stopped, braking holds still.
        let held = out.new_position;
        s.brake(&input, &mut out).unwrap();
        for (p, p_held) in out.new_position.iter().zip(held) {
            assert!((p - p_held).abs() < 1e-12);
        }
    }
}

#[test]
fn errors_are_reported_not_nan_output() {
    let mut rng = ChaCha8Rng::seed_from_u64(SEED ^ 0xE44);
    let mut s = Smoother::<7>::new(0.001).unwrap();
    let good: SmoothingInput<7> = random_input(&mut rng);
    // A sentinel output that any write would change.
    let sentinel = SmoothingOutput::<7> {
        new_position: [123.0; 7],
        ..SmoothingOutput::default()
    };

    type Mutation = fn(&mut SmoothingInput<7>);
    let cases: [(&str, Mutation); 12] = [
        ("NaN current position", |i| i.current_position[0] = f64::NAN),
        ("NaN current velocity", |i| i.current_velocity[6] = f64::NAN),
        ("Inf current acceleration", |i| {
            i.current_acceleration[2] = f64::INFINITY
        }),
        ("NaN target position", |i| i.target_position[5] = f64::NAN),
        ("-Inf target velocity", |i| {
            i.target_velocity[1] = f64::NEG_INFINITY
        }),
        ("zero velocity limit", |i| i.max_velocity[3] = 0.0),
        ("zero acceleration limit", |i| i.max_acceleration[0] = 0.0),
        ("zero jerk limit", |i| i.max_jerk[4] = 0.0),
        ("negative jerk limit", |i| i.max_jerk[4] = -5.0),
        ("infinite jerk limit", |i| i.max_jerk[1] = f64::INFINITY),
        ("NaN velocity limit", |i| i.max_velocity[2] = f64::NAN),
        ("positive min_velocity", |i| i.min_velocity = Some([0.1; 7])),
    ];
    for (what, mutate) in cases {
        let mut bad = good;
        mutate(&mut bad);
        let mut out = sentinel;
        let err = s.update(&bad, &mut out).expect_err(what);
        assert!(
            matches!(
                err,
                SmoothingError::NonFinite { .. } | SmoothingError::InvalidLimit { .. }
            ),
            "{what}: {err}"
        );
        assert_eq!(out, sentinel, "{what}: output must stay untouched");
        assert!(!err.to_string().is_empty());
    }

    // Inputs that pass our cheap checks but that ruckig itself rejects.
    let mut bad = good;
    bad.target_velocity[0] = 2.0 * bad.max_velocity[0];
    let mut out = sentinel;
    assert_eq!(s.update(&bad, &mut out), Err(SmoothingError::InvalidInput));
    assert_eq!(out, sentinel);
    let mut bad = good;
    bad.target_acceleration[0] = 2.0 * bad.max_acceleration[0];
    assert_eq!(s.update(&bad, &mut out), Err(SmoothingError::InvalidInput));
    assert_eq!(out, sentinel);

    // Braking needs only the current state and acceleration/jerk limits...
    let mut bad = good;
    bad.target_position[0] = f64::NAN;
    bad.max_velocity[0] = 0.0;
    assert!(s.brake(&bad, &mut out).is_ok());
    // ...but those it checks.
    let mut bad = good;
    bad.max_jerk[0] = 0.0;
    let mut out = sentinel;
    assert!(matches!(
        s.brake(&bad, &mut out),
        Err(SmoothingError::InvalidLimit {
            field: "max_jerk",
            ..
        })
    ));
    assert_eq!(out, sentinel);

    // After errors the instance is still usable and the output finite.
    let mut out = sentinel;
    s.update(&good, &mut out).unwrap();
    assert!(out.new_position.iter().all(|p| p.is_finite()));
}
