//! The allocation-free ruckig shim and the servo loop's smoothing path
//! (`JointSmoother`: target clamp, ruckig, stopping guard, fallback brake,
//! final clamp), on states, targets and limits built from the input bytes.
//!
//! Properties (shared with the proptests, `rt-core/tests/support/ruckig_check.rs`):
//! - physically valid cases: no NaN/Inf, velocity/acceleration/jerk within
//!   the limits (continuous, and as finite differences of positions); a
//!   ruckig error leaves the output untouched and the brake that follows
//!   stops within the limits;
//! - any bytes at all as input (NaN, Inf, 1e300, negative limits): no crash,
//!   an error leaves the output untouched, a success is finite;
//! - `JointSmoother` on random hardware limits: every published command
//!   passes the arm's finite-difference check against the scaled limits,
//!   stays in the hardware box, and the final clamp never fires.
//!
//! The first byte picks the case kind, the rest builds the case.

#![no_main]

use libfuzzer_sys::fuzz_target;

#[path = "../../rt-core/tests/support/ruckig_check.rs"]
mod ruckig_check;
use ruckig_check::{Units, check_joint_smoother, check_shim, check_shim_raw};

fuzz_target!(|data: &[u8]| {
    let Some((&kind, rest)) = data.split_first() else {
        return;
    };
    let u = &mut Units::new(rest);
    let result = match kind % 6 {
        0 => check_shim::<7>(u, 3000).map(drop),
        1 => check_shim::<2>(u, 3000).map(drop),
        2 => check_shim_raw::<7>(u),
        3 => check_shim_raw::<2>(u),
        4 => check_joint_smoother(u, 7, 2500).map(drop),
        _ => check_joint_smoother(u, 2, 2500).map(drop),
    };
    if let Err(why) = result {
        panic!("case kind {}: {why}", kind % 6);
    }
});
