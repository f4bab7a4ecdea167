//! Forward and inverse kinematics for the robot profiles.
//!
//! Policies act in task space: they command the pusher's target `(x, y)` in
//! the **table frame** (metres, origin at one corner of the 512 × 512 mm
//! table, z up; see `docs/frames.md`). The servo loop maps that target to
//! joint positions here, every cycle, and then smooths the joints with ruckig.
//!
//! - [`panda7`]: a Franka-Panda-like 7-DoF arm (Craig DH kinematics, geometric
//!   Jacobian, damped-least-squares IK with a nullspace posture and joint-limit
//!   term).
//! - [`gantry2`]: a 2-axis XY stage whose joints *are* the table coordinates.
//! - [`Kinematics`]: one allocation-free interface over both.
//! - [`limits`]: the hardware joint limits of both profiles.
//!
//! Nothing here allocates: every type is a fixed-size nalgebra matrix or a
//! plain array, so the whole module is usable on the real-time path.

pub mod gantry2;
pub mod panda7;

pub use gantry2::Gantry2;
pub use panda7::{Panda7Ik, Panda7IkConfig, Panda7Mount};

/// The largest number of joints of any profile; joint vectors that cross the
/// profile boundary (wire messages, [`Kinematics`]) are `[f64; MAX_DOF]` with
/// an explicit `n_joints`, so they never need a `Vec`.
pub const MAX_DOF: usize = 7;

/// Hardware joint limits. These are the robot's own limits, not planning
/// limits: the daemon plans with a fraction of them (`robot.limit_scale`) so a
/// command never grazes the arm's reflex thresholds.
pub mod limits {
    /// Number of joints of the panda7 profile.
    pub const PANDA7_DOF: usize = 7;
    /// Number of joints of the gantry2 profile.
    pub const GANTRY2_DOF: usize = 2;

    /// Panda joint position lower limits (rad), libfranka / Franka datasheet.
    pub const PANDA7_Q_MIN: [f64; PANDA7_DOF] = [
        -2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973,
    ];
    /// Panda joint position upper limits (rad).
    pub const PANDA7_Q_MAX: [f64; PANDA7_DOF] =
        [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973];
    /// Panda joint velocity limits (rad/s), libfranka `rate_limiting.h`.
    pub const PANDA7_DQ_MAX: [f64; PANDA7_DOF] = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61];
    /// Panda joint acceleration limits (rad/s²).
    pub const PANDA7_DDQ_MAX: [f64; PANDA7_DOF] = [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0];
    /// Panda joint jerk limits (rad/s³).
    pub const PANDA7_DDDQ_MAX: [f64; PANDA7_DOF] =
        [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0];

    /// Gantry axis position lower limits (m, table frame). The stage travels
    /// 10 mm beyond the 0..512 mm workspace on each side, as a real stage's
    /// soft limits sit inside its end stops: a target on the workspace edge is
    /// then reachable without commanding the axis onto its limit.
    pub const GANTRY2_Q_MIN: [f64; GANTRY2_DOF] = [-0.010, -0.010];
    /// Gantry axis position upper limits (m, table frame).
    pub const GANTRY2_Q_MAX: [f64; GANTRY2_DOF] = [0.522, 0.522];
    /// Gantry axis velocity limits (m/s): a belt-driven stage's usual range,
    /// and about twice the fastest agent motion in the Push-T reference.
    pub const GANTRY2_DQ_MAX: [f64; GANTRY2_DOF] = [1.0, 1.0];
    /// Gantry axis acceleration limits (m/s²): the Push-T agent's PD law
    /// (`acc = 100·(target − pos) − 20·vel`) stays below this for the target
    /// steps a 10 Hz policy makes (≤ 0.1 m).
    pub const GANTRY2_DDQ_MAX: [f64; GANTRY2_DOF] = [10.0, 10.0];
    /// Gantry axis jerk limits (m/s³): full acceleration in 10 ms, gentle on
    /// the belt, and negligible against the 100 ms policy period.
    pub const GANTRY2_DDDQ_MAX: [f64; GANTRY2_DOF] = [1000.0, 1000.0];
}

/// Pusher disk radius (m): the Push-T agent is a circle of radius 15 mm.
pub const PUSHER_RADIUS_M: f64 = 0.015;

/// The table frame: origin at one corner of the table surface, x and y in the
/// plane, z up. The policy's workspace is `[0, size_x] × [0, size_y]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TableFrame {
    /// Workspace extent along table x (m).
    pub size_x_m: f64,
    /// Workspace extent along table y (m).
    pub size_y_m: f64,
}

impl Default for TableFrame {
    /// The Push-T table: 512 × 512 mm (1 px of the reference env = 1 mm).
    fn default() -> Self {
        Self {
            size_x_m: 0.512,
            size_y_m: 0.512,
        }
    }
}

impl TableFrame {
    /// Clamps a table-frame point into the workspace. Returns the clamped
    /// point and whether it moved (a non-finite coordinate is not handled
    /// here; callers check finiteness first).
    #[inline]
    pub fn clamp_xy(&self, xy: [f64; 2]) -> ([f64; 2], bool) {
        let c = [
            xy[0].clamp(0.0, self.size_x_m),
            xy[1].clamp(0.0, self.size_y_m),
        ];
        (c, c != xy)
    }

    /// Whether `xy` lies inside the workspace (edges included).
    #[inline]
    pub fn contains(&self, xy: [f64; 2]) -> bool {
        (0.0..=self.size_x_m).contains(&xy[0]) && (0.0..=self.size_y_m).contains(&xy[1])
    }

    /// The workspace centre.
    #[inline]
    pub fn centre(&self) -> [f64; 2] {
        [0.5 * self.size_x_m, 0.5 * self.size_y_m]
    }
}

/// What an IK call did. It is plain data so the servo loop can copy it into
/// its fixed-size counters and flight-recorder ring.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct IkReport {
    /// Position and tilt errors are both within the solver's tolerances.
    pub converged: bool,
    /// False when the seed or the target held NaN/Inf; `out` is then left
    /// untouched and must not be used.
    pub input_valid: bool,
    /// The target lay outside the table workspace and was clamped onto it.
    pub target_clamped: bool,
    /// Solver iterations run in this call (bounded by the config).
    pub iterations: u32,
    /// Distance from the flange to its 3-D target at `out` (m).
    pub pos_err_m: f64,
    /// Angle between the flange z axis and straight down at `out` (rad).
    pub tilt_err_rad: f64,
    /// Bit `i` set: joint `i` of `out` sits on its hard clamp.
    pub joints_at_limit: u8,
}

impl IkReport {
    /// A usable command: valid input and a converged solution.
    #[inline]
    pub fn is_ok(&self) -> bool {
        self.input_valid && self.converged
    }
}

/// Hardware limits of one profile as fixed arrays of [`MAX_DOF`]; entries at
/// and beyond `n_joints` are zero and meaningless.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    pub n_joints: usize,
    pub q_min: [f64; MAX_DOF],
    pub q_max: [f64; MAX_DOF],
    pub dq_max: [f64; MAX_DOF],
    pub ddq_max: [f64; MAX_DOF],
    pub dddq_max: [f64; MAX_DOF],
}

/// Copies `src` into the front of a zeroed `[f64; MAX_DOF]` (const so the
/// limit tables below are built at compile time).
const fn pad<const N: usize>(src: [f64; N]) -> [f64; MAX_DOF] {
    let mut out = [0.0; MAX_DOF];
    let mut i = 0;
    while i < N {
        out[i] = src[i];
        i += 1;
    }
    out
}

impl JointLimits {
    /// Franka-Panda hardware limits.
    pub const PANDA7: JointLimits = JointLimits {
        n_joints: limits::PANDA7_DOF,
        q_min: pad(limits::PANDA7_Q_MIN),
        q_max: pad(limits::PANDA7_Q_MAX),
        dq_max: pad(limits::PANDA7_DQ_MAX),
        ddq_max: pad(limits::PANDA7_DDQ_MAX),
        dddq_max: pad(limits::PANDA7_DDDQ_MAX),
    };
    /// XY-stage hardware limits.
    pub const GANTRY2: JointLimits = JointLimits {
        n_joints: limits::GANTRY2_DOF,
        q_min: pad(limits::GANTRY2_Q_MIN),
        q_max: pad(limits::GANTRY2_Q_MAX),
        dq_max: pad(limits::GANTRY2_DQ_MAX),
        ddq_max: pad(limits::GANTRY2_DDQ_MAX),
        dddq_max: pad(limits::GANTRY2_DDDQ_MAX),
    };
}

/// Either profile's kinematics behind one interface.
///
/// An enum rather than a trait object: the profile is picked once from the
/// config at start-up, and an enum holds either solver *by value* (no `Box`,
/// no allocation, no vtable), can live inside the servo loop's preallocated
/// state, and makes every `match` exhaustive when a profile is added. A
/// generic `<K: Kinematics>` would instead push a type parameter through the
/// daemon, the simulator and the recorder for no gain: the per-cycle cost of
/// one `match` is nothing next to an IK solve. Joint vectors are
/// `[f64; MAX_DOF]` with [`Kinematics::n_joints`] valid entries, the same
/// layout as the wire messages.
#[derive(Debug, Clone)]
#[expect(
    clippy::large_enum_variant,
    reason = "held by value on purpose: boxing the panda7 solver would allocate, and there is one per process"
)]
pub enum Kinematics {
    Panda7(Panda7Ik),
    Gantry2(Gantry2),
}

impl Kinematics {
    /// The profile's kinematics with its default mount and solver settings.
    pub fn for_profile(profile: ndap_config::RobotProfile) -> Self {
        match profile {
            ndap_config::RobotProfile::Panda7 => Kinematics::Panda7(Panda7Ik::default()),
            ndap_config::RobotProfile::Gantry2 => Kinematics::Gantry2(Gantry2::default()),
        }
    }

    /// The profile's kinematics for a `[robot]` config section: panda7 holds
    /// the pusher `robot.pusher_height_mm` above the table.
    pub fn from_config(robot: &ndap_config::RobotConfig) -> Self {
        match robot.profile {
            ndap_config::RobotProfile::Panda7 => Kinematics::Panda7(Panda7Ik::new(
                Panda7Mount::default().with_pusher_height_m(robot.pusher_height_mm * 1e-3),
                Panda7IkConfig::default(),
            )),
            ndap_config::RobotProfile::Gantry2 => Kinematics::Gantry2(Gantry2::default()),
        }
    }

    /// Number of valid entries in joint vectors.
    #[inline]
    pub fn n_joints(&self) -> usize {
        match self {
            Kinematics::Panda7(_) => limits::PANDA7_DOF,
            Kinematics::Gantry2(_) => limits::GANTRY2_DOF,
        }
    }

    /// The profile's hardware limits.
    #[inline]
    pub fn limits(&self) -> &'static JointLimits {
        match self {
            Kinematics::Panda7(_) => &JointLimits::PANDA7,
            Kinematics::Gantry2(_) => &JointLimits::GANTRY2,
        }
    }

    /// The nominal start/posture configuration (panda7: flange down over the
    /// table centre; gantry2: the table centre).
    pub fn ready(&self) -> [f64; MAX_DOF] {
        match self {
            Kinematics::Panda7(ik) => pad(ik.mount().q_ready),
            Kinematics::Gantry2(g) => pad(g.ready()),
        }
    }

    /// The pusher's position projected onto the table (m, table frame).
    #[inline]
    pub fn ee_xy_table(&self, q: &[f64; MAX_DOF]) -> [f64; 2] {
        match self {
            Kinematics::Panda7(ik) => ik.mount().ee_xy_table(&head(q)),
            Kinematics::Gantry2(g) => g.ee_xy_table(&head(q)),
        }
    }

    /// One incremental IK solve toward `target_xy_table_m`, seeded with
    /// `q_seed` (normally the previous cycle's solution). Writes the first
    /// `n_joints` entries of `out` and zeroes the rest (unless the input was
    /// invalid, in which case `out` is untouched).
    #[inline]
    pub fn solve(
        &mut self,
        q_seed: &[f64; MAX_DOF],
        target_xy_table_m: [f64; 2],
        out: &mut [f64; MAX_DOF],
    ) -> IkReport {
        match self {
            Kinematics::Panda7(ik) => {
                let mut o = head(out);
                let r = ik.solve(&head(q_seed), target_xy_table_m, &mut o);
                if r.input_valid {
                    *out = pad(o);
                }
                r
            }
            Kinematics::Gantry2(g) => {
                let mut o = head(out);
                let r = g.solve(&head(q_seed), target_xy_table_m, &mut o);
                if r.input_valid {
                    *out = pad(o);
                }
                r
            }
        }
    }
}

/// The first `N` entries of a `MAX_DOF` joint vector.
#[inline]
fn head<const N: usize>(q: &[f64; MAX_DOF]) -> [f64; N] {
    let mut o = [0.0; N];
    o.copy_from_slice(&q[..N]);
    o
}
