//! From a config's `[robot]` section to the runtime objects both the daemon
//! and the simulator need, so the two always agree on kinematics and limits.

use crate::kinematics::{
    Gantry2, JointLimits, Kinematics, MAX_DOF, Panda7Ik, Panda7IkConfig, Panda7Mount,
};
use crate::wire::JointBounds;
use ndap_config::{RobotConfig, RobotProfile};

/// IK iterations per servo cycle for panda7 (each ~0.5 µs).
pub const SERVO_IK_ITERATIONS: u32 = 8;

/// The profile's kinematics with the configured pusher height.
pub fn kinematics_for(robot: &RobotConfig) -> Kinematics {
    match robot.profile {
        RobotProfile::Panda7 => {
            let mount = Panda7Mount::default().with_pusher_height_m(robot.pusher_height_mm * 1e-3);
            // A bounded per-cycle budget: after a new target the solver
            // converges over a few servo cycles (ruckig follows the moving
            // joint target smoothly) instead of spending up to 64 iterations
            // (~33 µs) in one cycle.
            let config = Panda7IkConfig {
                max_iters: SERVO_IK_ITERATIONS,
                ..Panda7IkConfig::default()
            };
            Kinematics::Panda7(Panda7Ik::new(mount, config))
        }
        RobotProfile::Gantry2 => Kinematics::Gantry2(Gantry2::default()),
    }
}

/// The hardware limits of a profile.
pub fn hardware_limits(profile: RobotProfile) -> &'static JointLimits {
    match profile {
        RobotProfile::Panda7 => &JointLimits::PANDA7,
        RobotProfile::Gantry2 => &JointLimits::GANTRY2,
    }
}

/// The box a message's joints must lie in, with velocities allowed up to
/// `velocity_tolerance` × the hardware limit.
pub fn joint_bounds(limits: &JointLimits, velocity_tolerance: f64) -> JointBounds {
    let mut dq_max = [0.0; MAX_DOF];
    for (d, l) in dq_max.iter_mut().zip(limits.dq_max.iter()) {
        *d = l * velocity_tolerance;
    }
    JointBounds {
        n_joints: limits.n_joints,
        q_min: limits.q_min,
        q_max: limits.q_max,
        dq_max,
    }
}

/// Solves IK to convergence from the ready pose (start-up and resets only:
/// it iterates, so it is not for the servo loop). Returns `None` when the
/// point is not reachable.
pub fn settle_ik(kin: &mut Kinematics, xy_table_m: [f64; 2]) -> Option<[f64; MAX_DOF]> {
    let mut q = kin.ready();
    for _ in 0..200 {
        let mut out = q;
        let report = kin.solve(&q, xy_table_m, &mut out);
        if !report.input_valid {
            return None;
        }
        q = out;
        if report.converged {
            return Some(q);
        }
    }
    None
}
