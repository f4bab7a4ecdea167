//! The servo loop held off its CPU in mid-motion, against the emulated arm.
//!
//! The emulated arm keeps its own 1 kHz clock, as a real one does: while
//! commands are missing it extrapolates the last one, and it differences
//! the next command against the last over their sequence spacing. A
//! controller that wakes from a stall must therefore continue its trajectory where real time has got to,
//! not where it stopped; otherwise its next command lies behind the arm's
//! extrapolated target, and the arm's joints swing back hard enough to
//! break the velocity bounds a state is validated against (seen in soaks).

use ndap_config::{Config, RobotProfile};
use ndap_daemon::controller::Controller;
use ndap_rt::profile::hardware_limits;
use ndap_rt::supervisor::{Request, SupervisorState};
use ndap_rt::task::Pose2;
use ndap_rt::wire::{JointCommand, RobotState, status};
use ndap_sim::Simulator;

/// What one GOTO did (`--nocapture` prints it: docs/reliability.md).
struct Outcome {
    /// Largest measured |dq| over the run, as a fraction of the joint's limit.
    peak_speed: f64,
    rejected_states: u64,
    reflex: bool,
    reached: bool,
}

impl std::fmt::Display for Outcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "peak |dq| {:.2} of the limit, {} rejected states, reflex {}, reached {}",
            self.peak_speed, self.rejected_states, self.reflex, self.reached
        )
    }
}

/// A GOTO across the table, with the controller missing `stall` periods
/// `at` cycles after the GOTO; `report` says whether it is told.
fn goto_with_stall(
    profile: RobotProfile,
    scale: f64,
    at: u32,
    stall: u32,
    report: bool,
) -> Outcome {
    let mut config = Config::shipped_default();
    config.robot.profile = profile;
    config.robot.limit_scale = scale;
    let limits = *hardware_limits(profile);
    let mut sim = Simulator::new(&config).unwrap();
    sim.reset_to(Pose2::new(0.4, 0.4, 0.0), [0.1, 0.1]).unwrap();
    let mut controller = Controller::new(&config);
    let mut ignore = |_| {};
    let mut peak_speed = 0.0f64;
    let mut reflex = false;
    let observe = |s: &RobotState, peak: &mut f64, reflex: &mut bool| {
        for i in 0..s.n_joints as usize {
            *peak = peak.max(s.dq[i].abs() / limits.dq_max[i]);
        }
        *reflex |= s.status_flags & status::REFLEX_STOP != 0;
    };
    let mut command: Option<JointCommand> = None;
    let mut state = *sim.tick(None);
    let mut reached = false;
    for k in 0..6000u32 {
        if k == 20 {
            controller
                .request(Request::Goto([0.3, 0.25]), &mut ignore)
                .unwrap();
        }
        if k == 20 + at {
            for _ in 0..stall {
                state = *sim.tick(None);
                observe(&state, &mut peak_speed, &mut reflex);
            }
            if report {
                controller.note_periods(u64::from(stall) + 1);
            }
        }
        command = controller.cycle(Some(&state), &mut ignore).copied();
        state = *sim.tick(command.as_ref());
        observe(&state, &mut peak_speed, &mut reflex);
        if k > 20 + at && controller.supervisor().state() == SupervisorState::Hold {
            reached = true;
            break;
        }
    }
    let _ = command;
    Outcome {
        peak_speed,
        rejected_states: controller.counters().rejected_states,
        reflex,
        reached,
    }
}

/// A stall of 19 periods, one short of the emulated arm's missed-command
/// limit (20), at several points of a GOTO at full planning limits.
const STALL: u32 = 19;
const STALL_AT: [u32; 4] = [100, 150, 200, 300];

#[test]
fn a_controller_told_of_a_stall_continues_in_real_time_and_the_arm_stays_within_bounds() {
    for profile in [RobotProfile::Panda7, RobotProfile::Gantry2] {
        for at in STALL_AT {
            let o = goto_with_stall(profile, 1.0, at, STALL, true);
            let case = format!("{profile:?}, stall at cycle {at}");
            println!("told: {case}: {o}");
            assert!(!o.reflex, "{case}: reflex stop");
            assert!(o.reached, "{case}: the GOTO did not finish");
            assert_eq!(o.rejected_states, 0, "{case}: rejected states");
            // Measured 1.14 at worst (the arm extrapolated at constant
            // speed while the trajectory accelerated), against the 1.5 a
            // state is validated with.
            assert!(
                o.peak_speed < 1.25,
                "{case}: peak |dq| {:.2} of the limit",
                o.peak_speed
            );
        }
    }
}

/// What the catch-up fixes: the same stalls, the controller not told (it
/// resumes where it stopped, as it did before `note_periods`). This is
/// what the 30-minute soaks showed as rejected states after a stall.
#[test]
fn a_controller_that_resumes_where_it_stopped_makes_the_arm_swing_back_past_its_bounds() {
    let mut rejected = 0;
    let mut peak = 0.0f64;
    for profile in [RobotProfile::Panda7, RobotProfile::Gantry2] {
        for at in STALL_AT {
            let o = goto_with_stall(profile, 1.0, at, STALL, false);
            println!("not told: {profile:?}, stall at cycle {at}: {o}");
            rejected += o.rejected_states;
            peak = peak.max(o.peak_speed);
        }
    }
    assert!(peak > 1.5, "peak |dq| {peak:.2} of the limit");
    assert!(rejected > 0);
}
