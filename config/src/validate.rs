//! Value checks. Each check appends to one list, so a file with several
//! mistakes reports all of them at once.

use crate::physics::{
    COM_OFFSET_MM_RANGE, DAMPING_PER_S_RANGE, FRICTION_RANGE, INERTIA_SCALE_RANGE,
    PUSHER_RADIUS_MM_RANGE,
};
use crate::{Config, FieldProblem, PhysicsConfig};
use std::fmt::Display;
use std::ops::RangeInclusive;

struct Checker {
    problems: Vec<FieldProblem>,
}

impl Checker {
    fn range<T: PartialOrd + Display + Copy>(
        &mut self,
        path: &str,
        value: T,
        allowed: RangeInclusive<T>,
    ) {
        // `contains` is false for NaN, so NaN is reported too.
        if !allowed.contains(&value) {
            self.problems.push(FieldProblem {
                path: path.to_string(),
                value: value.to_string(),
                rule: format!("must be in {}..={}", allowed.start(), allowed.end()),
            });
        }
    }

    fn problem(&mut self, path: &str, value: impl Display, rule: impl Into<String>) {
        self.problems.push(FieldProblem {
            path: path.to_string(),
            value: value.to_string(),
            rule: rule.into(),
        });
    }
}

impl Config {
    /// Checks every value; returns all problems found.
    pub fn validate(&self) -> Result<(), Vec<FieldProblem>> {
        let mut c = Checker {
            problems: Vec::new(),
        };
        let l = &self.servo_loop;
        c.range("loop.rate_hz", l.rate_hz, 10..=10_000);
        c.range("loop.priority", l.priority, 1..=99);
        if let Some(cpu) = l.cpu {
            c.range("loop.cpu", cpu, 0..=1023);
        }
        for (i, &cpu) in l.control_cpus.iter().enumerate() {
            c.range(&format!("loop.control_cpus[{i}]"), cpu, 0..=1023);
        }

        let r = &self.robot;
        c.range("robot.limit_scale", r.limit_scale, 0.05..=1.0);
        c.range("robot.pusher_height_mm", r.pusher_height_mm, 0.0..=100.0);

        let name = &self.ipc.instance;
        let valid_chars = name
            .chars()
            .all(|ch| ch.is_ascii_alphanumeric() || ch == '_' || ch == '-');
        if name.is_empty() || name.len() > 32 || !valid_chars {
            c.problem(
                "ipc.instance",
                format!("{name:?}"),
                "must be 1..=32 characters of [A-Za-z0-9_-]",
            );
        }

        let s = &self.sim;
        c.range("sim.rate_hz", s.rate_hz, 100..=10_000);
        c.range("sim.missed_command_limit", s.missed_command_limit, 1..=1000);
        c.range("sim.servo_bandwidth_hz", s.servo_bandwidth_hz, 1.0..=1000.0);
        c.range("sim.gripper_speed_mm_s", s.gripper_speed_mm_s, 1.0..=200.0);
        c.range("sim.lockstep_timeout_ms", s.lockstep_timeout_ms, 1..=60_000);
        if s.servo_bandwidth_hz * 10.0 > f64::from(s.rate_hz) {
            c.problem(
                "sim.servo_bandwidth_hz",
                s.servo_bandwidth_hz,
                format!(
                    "must be at most a tenth of sim.rate_hz ({}) for a stable discrete servo",
                    s.rate_hz
                ),
            );
        }

        if let Some(cpu) = s.cpu {
            c.range("sim.cpu", cpu, 0..=1023);
        }
        check_physics(&mut c, &s.physics);

        let t = &self.task;
        c.range("task.max_seconds", t.max_seconds, 1.0..=600.0);
        c.range("task.success_coverage", t.success_coverage, 0.5..=1.0);
        let g = &t.region;
        c.range("task.region.x_mm", g.x_mm, 0.0..=512.0);
        c.range("task.region.y_mm", g.y_mm, 0.0..=512.0);
        c.range("task.region.theta_deg", g.theta_deg, -180.0..=180.0);
        c.range(
            "task.region.half_width_x_mm",
            g.half_width_x_mm,
            0.0..=256.0,
        );
        c.range(
            "task.region.half_width_y_mm",
            g.half_width_y_mm,
            0.0..=256.0,
        );
        c.range(
            "task.region.half_width_theta_deg",
            g.half_width_theta_deg,
            0.0..=180.0,
        );

        let f = &self.safety;
        c.range("safety.stale_cycles", f.stale_cycles, 1..=10_000);
        c.range(
            "safety.state_velocity_tolerance",
            f.state_velocity_tolerance,
            1.0..=10.0,
        );

        let p = &self.planner;
        c.range("planner.rate_hz", p.rate_hz, 1..=50);
        let servo_hz = self.servo_loop.rate_hz;
        // Only meaningful once both rates are in range themselves.
        if (10..=10_000).contains(&servo_hz)
            && (1..=50).contains(&p.rate_hz)
            && !servo_hz.is_multiple_of(p.rate_hz)
        {
            c.problem(
                "planner.rate_hz",
                p.rate_hz,
                format!("must divide loop.rate_hz ({servo_hz})"),
            );
        }
        for (path, value) in [
            ("planner.policy_weights", &p.policy_weights),
            ("planner.dynamics_weights", &p.dynamics_weights),
            (
                "planner.select_dynamics_weights",
                &p.select_dynamics_weights,
            ),
        ] {
            if value.is_empty() {
                c.problem(path, "\"\"", "must name a weights file");
            }
        }
        if let Some(cpu) = p.cpu {
            c.range("planner.cpu", cpu, 0..=1023);
        }
        // The policy file's own n_action_steps bounds it further; the
        // loader checks that once the file is read.
        c.range("planner.policy_replan_steps", p.policy_replan_steps, 0..=64);
        c.range("planner.policy_candidates", p.policy_candidates, 1..=64);
        c.range("planner.fallback_ticks", p.fallback_ticks, 1..=600);

        let m = &self.mppi;
        c.range("mppi.samples", m.samples, 8..=8192);
        c.range("mppi.horizon_steps", m.horizon_steps, 1..=64);
        c.range("mppi.iterations", m.iterations, 1..=32);
        c.range("mppi.temperature", m.temperature, 1e-3..=10.0);
        c.range("mppi.noise_sigma_mm", m.noise_sigma_mm, 0.1..=200.0);
        c.range("mppi.noise_correlation", m.noise_correlation, 0.0..=0.99);
        c.range("mppi.max_step_mm", m.max_step_mm, 1.0..=100.0);
        c.range("mppi.weight_pose", m.weight_pose, 0.0..=1000.0);
        c.range("mppi.weight_approach", m.weight_approach, 0.0..=1000.0);
        c.range("mppi.weight_smooth", m.weight_smooth, 0.0..=1000.0);
        c.range("mppi.weight_center", m.weight_center, 0.0..=10.0);
        c.range("mppi.weight_behind", m.weight_behind, 0.0..=1000.0);
        c.range("mppi.committed_steps", m.committed_steps, 0..=4);
        if m.committed_steps != 0 && m.committed_steps >= m.horizon_steps {
            c.problem(
                "mppi.committed_steps",
                m.committed_steps,
                format!(
                    "must be below mppi.horizon_steps ({}): a replan needs steps of its own to plan",
                    m.horizon_steps
                ),
            );
        }
        if m.primitives != 0 && m.primitives >= m.samples {
            c.problem(
                "mppi.primitives",
                m.primitives,
                format!(
                    "must be below mppi.samples ({}): sample 0 is the current plan",
                    m.samples
                ),
            );
        }

        // Which threads may share a CPU (cpus.rs).
        c.problems.extend(self.partition_problems());

        let r = &self.recorder;
        c.range("recorder.seconds", r.seconds, 0.0..=60.0);
        if r.dump_dir.is_empty() {
            c.problem("recorder.dump_dir", "\"\"", "must name a directory");
        }

        if c.problems.is_empty() {
            Ok(())
        } else {
            Err(c.problems)
        }
    }
}

fn check_physics(c: &mut Checker, p: &PhysicsConfig) {
    c.range(
        "sim.physics.pusher_friction",
        p.pusher_friction,
        FRICTION_RANGE,
    );
    c.range("sim.physics.wall_friction", p.wall_friction, FRICTION_RANGE);
    c.range(
        "sim.physics.com_offset_x_mm",
        p.com_offset_x_mm,
        COM_OFFSET_MM_RANGE,
    );
    c.range(
        "sim.physics.com_offset_y_mm",
        p.com_offset_y_mm,
        COM_OFFSET_MM_RANGE,
    );
    c.range(
        "sim.physics.inertia_scale",
        p.inertia_scale,
        INERTIA_SCALE_RANGE,
    );
    c.range(
        "sim.physics.pusher_radius_mm",
        p.pusher_radius_mm,
        PUSHER_RADIUS_MM_RANGE,
    );
    c.range(
        "sim.physics.damping_per_s",
        p.damping_per_s,
        DAMPING_PER_S_RANGE,
    );
    // A damping the wipe overrides would silently do nothing.
    if p.wipe_velocity && p.damping_per_s != 0.0 {
        c.problem(
            "sim.physics.damping_per_s",
            p.damping_per_s,
            "applies only with sim.physics.wipe_velocity = false (the wipe already stops the block every step)",
        );
    }
}
