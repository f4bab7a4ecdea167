//! [`Stage`]: the next call's trajectory, computed ahead on a second
//! ruckig instance, and swapped in when the call comes with exactly the
//! staged input.
//!
//! Why it is bit for bit the same as computing in the call: a call that
//! computes a new trajectory (`Ruckig::update` with an input unequal to its
//! cached one) gives a result that depends on the input and the control
//! cycle only, not on what the instance computed before (which is also
//! what [`Smoother::restore_cache`] relies on). So if the live instance
//! would recalculate for the call's input ([`Smoother::would_recalculate`],
//! exact), and a spare instance, reset, already ran the same call on an
//! input equal bit for bit, the spare holds exactly the state the live
//! instance would reach: the trajectory, its time, the output, and on the
//! Rust side the same [`CachedTrajectory`] record (call, input, 1 call).
//! Swapping the two handles (no copy of C++ state, no allocation) then
//! stands for the call. In every other case the staged result is thrown
//! away and the call runs on the live instance as it would have anyway.
//!
//! [`CachedTrajectory`]: super::CachedTrajectory

use super::{
    Dofs, Smoother, SmoothingCall, SmoothingError, SmoothingInput, SmoothingOutput,
    SmoothingStatus, SupportedDofs,
};

/// What the staging did so far. Not part of any checkpoint: no command
/// depends on them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StagingCounters {
    /// New trajectories computed ahead ([`Stage::prepare`] found that the
    /// live instance would recalculate on the expected input).
    pub staged: u64,
    /// Calls that used a staged trajectory instead of computing one.
    pub hits: u64,
    /// Staged trajectories thrown away: the next call came with another
    /// input (a new chunk, a fault, a state the prediction did not
    /// foresee), or the staged calculation failed. Between calls,
    /// `staged = hits + misses + (1 if one is pending)`.
    pub misses: u64,
}

/// One staged call and what it gave.
#[derive(Debug, Clone, Copy)]
struct Staged<const N: usize> {
    call: SmoothingCall,
    input: SmoothingInput<N>,
    output: SmoothingOutput<N>,
    status: SmoothingStatus,
}

/// A second ruckig instance for one live [`Smoother`], and at most one
/// staged call on it. Construction allocates the C++ object once;
/// [`Self::prepare`] and [`Self::call`] never allocate.
#[derive(Debug)]
pub struct Stage<const N: usize>
where
    Dofs<N>: SupportedDofs,
{
    spare: Smoother<N>,
    pending: Option<Staged<N>>,
    counters: StagingCounters,
}

impl<const N: usize> Stage<N>
where
    Dofs<N>: SupportedDofs,
{
    /// For a live smoother of control cycle `delta_time`. Start-up only:
    /// this allocates.
    pub fn new(delta_time: f64) -> Result<Self, SmoothingError> {
        Ok(Self {
            spare: Smoother::new(delta_time)?,
            pending: None,
            counters: StagingCounters::default(),
        })
    }

    pub fn counters(&self) -> &StagingCounters {
        &self.counters
    }

    /// A staged result is waiting for its call.
    pub fn is_pending(&self) -> bool {
        self.pending.is_some()
    }

    /// Throws away a staged result that was not used (a miss).
    fn discard(&mut self) {
        if self.pending.take().is_some() {
            self.counters.misses += 1;
        }
    }

    /// Ahead of the call expected next on `live` (`call` on `input`): if
    /// that call would compute a new trajectory, computes it now on the
    /// spare instance. Returns whether a result is now staged. A result
    /// staged earlier and not used is discarded first. Costs what the
    /// call would have cost, one full calculation; nothing otherwise.
    pub fn prepare(
        &mut self,
        live: &Smoother<N>,
        call: SmoothingCall,
        input: &SmoothingInput<N>,
    ) -> bool {
        self.discard();
        if live.delta_time().to_bits() != self.spare.delta_time().to_bits()
            || !live.would_recalculate(call, input)
        {
            return false;
        }
        // Forget the spare's cache, so that its call surely calculates.
        self.spare.reset();
        self.counters.staged += 1;
        let mut output = SmoothingOutput::default();
        match self.spare.call(call, input, &mut output) {
            Ok(status) => {
                self.pending = Some(Staged {
                    call,
                    input: *input,
                    output,
                    status,
                });
                true
            }
            Err(_) => {
                // The call will fail the same way on the live instance.
                self.counters.misses += 1;
                false
            }
        }
    }

    /// `call` on `input`, on `live`: from the staged result if it is for
    /// exactly this call (bit for bit the same input) and `live` would
    /// compute a new trajectory for it (then the two instances are
    /// swapped); otherwise `live` runs the call itself. Either way the
    /// staged result is used up, and `live` and `output` end as
    /// [`Smoother::call`] would leave them.
    pub fn call(
        &mut self,
        live: &mut Smoother<N>,
        call: SmoothingCall,
        input: &SmoothingInput<N>,
        output: &mut SmoothingOutput<N>,
    ) -> Result<SmoothingStatus, SmoothingError> {
        if let Some(staged) = self.pending.take() {
            if staged.call == call
                && staged.input.bits_eq(input)
                && live.would_recalculate(call, input)
            {
                std::mem::swap(live, &mut self.spare);
                *output = staged.output;
                self.counters.hits += 1;
                return Ok(staged.status);
            }
            self.counters.misses += 1;
        }
        live.call(call, input, output)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits(i: &mut SmoothingInput<7>, scale: f64) {
        i.max_velocity = [1.0 * scale; 7];
        i.max_acceleration = [3.0 * scale; 7];
        i.max_jerk = [30.0 * scale; 7];
    }

    /// The input and call of cycle `k` of a script that re-targets, brakes,
    /// changes its limits, re-synchronises, and feeds a signed zero, with
    /// the previous output already fed back into `input`.
    fn script(k: u64, input: &mut SmoothingInput<7>) -> SmoothingCall {
        let targets = [0.4, -0.3, 0.1, 0.25];
        input.target_position = [targets[(k / 300) as usize % 4]; 7];
        input.target_position[2] = -0.2;
        // A target that moves every cycle for a stretch (a recalculation
        // every cycle).
        if (1900..1960).contains(&k) {
            input.target_position[0] = 0.1 + 1e-4 * k as f64;
        }
        // Other limits for a stretch.
        limits(input, if (1200..1500).contains(&k) { 0.5 } else { 1.0 });
        // A re-sync: the state jumps (to rest where it was).
        if k == 2500 {
            input.current_velocity = [0.0; 7];
            input.current_acceleration = [0.0; 7];
        }
        // -0.0 for 0.0: equal to ruckig, not bit for bit.
        if k == 2700 {
            for v in &mut input.current_velocity {
                if *v == 0.0 {
                    *v = -0.0;
                }
            }
        }
        if (k / 350) % 4 == 3 {
            SmoothingCall::Brake
        } else {
            SmoothingCall::Update
        }
    }

    /// What the prediction expects for cycle `k`: the script, except that
    /// it does not foresee the re-targets at multiples of 900 nor the
    /// limit change, and guesses wrong at 2700 (the signed zero).
    fn predicted(k: u64, input: &SmoothingInput<7>) -> (SmoothingCall, SmoothingInput<7>) {
        let mut i = *input;
        let call = script(k, &mut i);
        if k.is_multiple_of(900) && k > 0 {
            i.target_position = [0.0; 7];
        }
        if k == 1200 {
            limits(&mut i, 1.0);
        }
        if k == 2700 {
            i.current_velocity = input.current_velocity;
        }
        (call, i)
    }

    #[test]
    fn would_recalculate_is_ruckigs_own_test() {
        let mut s = Smoother::<7>::new(0.001).unwrap();
        let mut input = SmoothingInput::at_rest([0.0; 7], [1.0; 7], [3.0; 7], [30.0; 7]);
        let mut out = SmoothingOutput::default();
        let mut recalculations = 0;
        for k in 0..3000 {
            let call = script(k, &mut input);
            let expected = s.would_recalculate(call, &input);
            s.call(call, &input, &mut out).unwrap();
            assert_eq!(expected, out.new_calculation, "cycle {k}");
            recalculations += u32::from(out.new_calculation);
            out.pass_to_input(&mut input);
        }
        assert!(recalculations > 70, "{recalculations}");
    }

    #[test]
    fn a_signed_zero_hits_the_cache_as_in_cpp() {
        let mut s = Smoother::<2>::new(0.001).unwrap();
        let mut input = SmoothingInput::at_rest([0.1, 0.2], [1.0; 2], [3.0; 2], [30.0; 2]);
        let mut out = SmoothingOutput::default();
        s.update(&input, &mut out).unwrap();
        out.pass_to_input(&mut input);
        assert_eq!(input.current_velocity, [0.0; 2], "at rest on the target");
        let mut signed = input;
        signed.current_velocity = [-0.0; 2];
        signed.target_velocity = [-0.0; 2];
        assert!(!signed.bits_eq(&input));
        assert!(!s.would_recalculate(SmoothingCall::Update, &signed));
        s.update(&signed, &mut out).unwrap();
        assert!(!out.new_calculation);
    }

    #[test]
    fn a_staged_run_gives_the_same_bits_as_a_plain_one() {
        let new = || Smoother::<7>::new(0.001).unwrap();
        let (mut plain, mut live) = (new(), new());
        let mut stage = Stage::<7>::new(0.001).unwrap();
        let rest = SmoothingInput::at_rest([0.0; 7], [1.0; 7], [3.0; 7], [30.0; 7]);
        let (mut i1, mut i2) = (rest, rest);
        let (mut o1, mut o2) = (SmoothingOutput::default(), SmoothingOutput::default());
        let mut recalculations = 0u64;
        for k in 0..3000 {
            let c1 = script(k, &mut i1);
            let c2 = script(k, &mut i2);
            assert_eq!(c1, c2);
            let r1 = plain.call(c1, &i1, &mut o1);
            let r2 = stage.call(&mut live, c2, &i2, &mut o2);
            assert_eq!(r1, r2, "cycle {k}");
            assert_eq!(o1.new_calculation, o2.new_calculation, "cycle {k}");
            for d in 0..7 {
                for (a, b) in [
                    (o1.new_position[d], o2.new_position[d]),
                    (o1.new_velocity[d], o2.new_velocity[d]),
                    (o1.new_acceleration[d], o2.new_acceleration[d]),
                ] {
                    assert_eq!(a.to_bits(), b.to_bits(), "cycle {k}, dof {d}");
                }
            }
            assert_eq!(o1.time.to_bits(), o2.time.to_bits(), "cycle {k}");
            assert_eq!(
                o1.trajectory_duration.to_bits(),
                o2.trajectory_duration.to_bits()
            );
            // The cache record a checkpoint stores is the same too.
            assert_eq!(
                plain.cached().map(|c| (c.call, c.calls)),
                live.cached().map(|c| (c.call, c.calls)),
                "cycle {k}"
            );
            assert!(
                plain
                    .cached()
                    .unwrap()
                    .input
                    .bits_eq(&live.cached().unwrap().input)
            );
            recalculations += u64::from(o1.new_calculation);
            o1.pass_to_input(&mut i1);
            o2.pass_to_input(&mut i2);
            // After the cycle: stage what the next one is expected to be.
            let (call, next) = predicted(k + 1, &i2);
            stage.prepare(&live, call, &next);
        }
        let c = *stage.counters();
        println!("{recalculations} recalculations; staging {c:?}");
        assert_eq!(c.staged, c.hits + c.misses + u64::from(stage.is_pending()));
        // Every recalculation but the unforeseen ones came staged.
        assert!(c.hits > 60, "{c:?}");
        // Staged for 900 and 1800 with the wrong target: discarded.
        assert!(c.misses >= 2, "{c:?}");
        // Those two and the limit change at 1200 computed in the call.
        assert!(recalculations - c.hits >= 3, "{c:?}");
    }

    #[test]
    fn a_result_for_another_call_or_a_cache_hit_is_not_used() {
        let mut live = Smoother::<7>::new(0.001).unwrap();
        let mut stage = Stage::<7>::new(0.001).unwrap();
        let mut input = SmoothingInput::at_rest([0.0; 7], [1.0; 7], [3.0; 7], [30.0; 7]);
        input.target_position = [0.3; 7];
        let mut out = SmoothingOutput::default();
        // Nothing cached: the first call calculates, so it can be staged.
        assert!(stage.prepare(&live, SmoothingCall::Update, &input));
        // Staged as an update, called as a brake: computed in the call.
        stage
            .call(&mut live, SmoothingCall::Brake, &input, &mut out)
            .unwrap();
        assert_eq!(stage.counters().misses, 1);
        assert_eq!(live.cached().unwrap().call, SmoothingCall::Brake);
        // Feeding back the output samples the cache: nothing to stage.
        out.pass_to_input(&mut input);
        assert!(!stage.prepare(&live, SmoothingCall::Brake, &input));
        assert!(!stage.is_pending());
        // A failing calculation is not staged (and the call fails too).
        let mut bad = input;
        bad.target_velocity = [5.0; 7];
        assert!(!stage.prepare(&live, SmoothingCall::Update, &bad));
        assert_eq!(
            *stage.counters(),
            StagingCounters {
                staged: 2,
                hits: 0,
                misses: 2,
            }
        );
        assert!(
            stage
                .call(&mut live, SmoothingCall::Update, &bad, &mut out)
                .is_err()
        );
    }
}
