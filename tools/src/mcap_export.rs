//! Flight-recorder dumps and lockstep episodes as MCAP files, the container
//! robot teams open in Foxglove (and ROS 2's default bag format): JSON
//! messages with JSON schemas, one channel per topic, Foxglove's
//! well-known schemas where one fits (`foxglove.Log`,
//! `foxglove.FrameTransforms`, `foxglove.SceneUpdate`), flat numeric
//! messages for everything that is plotted. Topic list and how to open a
//! file: docs/flight-recorder.md ("Opening a recording in Foxglove").
//!
//! This runs off the real-time path only: it lives in ndap-tools, which
//! ndapd does not link; `ndap export` converts a dump file after the fact
//! and `ndap eval --record-mcap` converts an episode's ring after the
//! episode.
//!
//! Times. Every message's log and publish time is the record's
//! `wake_ns` (CLOCK_MONOTONIC at the cycle's wake-up). Records from the
//! lockstep rig have no clock (`wake_ns` = 0 in every record): their time
//! is the controller's period clock instead, `periods` summed from the
//! window's first cycle, one period = 1 / `rate_hz`.

use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};
use ndap_config::{Config, TaskName};
use ndap_models::planner::PlanMode;
use ndap_rt::plan::MAX_CHUNK;
use ndap_rt::recorder::outcome::RequestOutcome;
use ndap_rt::recorder::{self, CycleRecord, Dump, flags, outcome};
use ndap_rt::supervisor::SupervisorState;
use ndap_rt::task::{Pose2, insertt, pusht};
use ndap_rt::wire::{MAX_JOINTS, control_op, mode, status};
use serde::Serialize;
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::io::{Seek, Write};
use std::path::Path;
use std::time::Instant;

/// The topics, in the order their channels are added.
pub mod topic {
    /// Measured joints (`ndap.JointState`), each cycle that received a state.
    pub const JOINT_STATES: &str = "/joint_states";
    /// The smoothed joint command (`ndap.JointCommand`), each cycle that produced one.
    pub const COMMAND: &str = "/command";
    /// Pusher: measured, commanded (task-space target) and smoothed (the
    /// command's forward kinematics), table frame (`ndap.Pusher`), each cycle.
    pub const PUSHER: &str = "/pusher";
    /// Block pose, coverage and episode flags (`ndap.TaskState`), each cycle
    /// that received a state.
    pub const TASK: &str = "/task";
    /// Supervisor state code and name (`ndap.SupervisorState`), each cycle.
    pub const SUPERVISOR: &str = "/supervisor";
    /// Wake-up latency, previous compute time, periods (`ndap.CycleTiming`), each cycle.
    pub const TIMING: &str = "/timing";
    /// Transitions, requests, refusals, stalls, reflexes (`foxglove.Log`).
    pub const LOG: &str = "/log";
    /// Each action chunk offered to the controller and its outcome (`ndap.Chunk`).
    pub const CHUNKS: &str = "/chunks";
    /// table → block and table → pusher (`foxglove.FrameTransforms`), each
    /// cycle that received a state.
    pub const TF: &str = "/tf";
    /// Table, goal, block and pusher shapes (`foxglove.SceneUpdate`), at the
    /// first cycle and once a second after it.
    pub const SCENE: &str = "/scene";
    /// Each taken chunk's targets as a line in the table (`foxglove.SceneUpdate`).
    pub const CHUNK_PATH: &str = "/chunk_path";
    /// Episode recordings only: each planner step's mode and outcome (`ndap.PlannerStep`).
    pub const PLANNER: &str = "/planner";

    /// Every topic of a dump's export.
    pub const DUMP: [&str; 11] = [
        JOINT_STATES,
        COMMAND,
        PUSHER,
        TASK,
        SUPERVISOR,
        TIMING,
        LOG,
        CHUNKS,
        TF,
        SCENE,
        CHUNK_PATH,
    ];
}

/// Messages per topic.
pub type TopicCounts = BTreeMap<&'static str, u64>;

/// What one planner step of a lockstep episode did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannerStep {
    /// The controller cycle the step's chunk (if any) was offered to.
    pub cycle: u64,
    /// Planner tick within the episode (10 Hz).
    pub tick: u64,
    pub mode: PlanMode,
    pub outcome: StepOutcome,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepOutcome {
    /// A new chunk, taken by the controller.
    NewChunk,
    /// A new chunk the controller refused.
    Refused,
    /// Keep executing the current chunk.
    Keep,
    /// The planner failed (its output was discarded).
    Error,
}

impl StepOutcome {
    pub fn name(self) -> &'static str {
        match self {
            StepOutcome::NewChunk => "new_chunk",
            StepOutcome::Refused => "refused",
            StepOutcome::Keep => "keep",
            StepOutcome::Error => "error",
        }
    }
}

/// What an episode recording adds to a dump's topics.
pub struct EpisodeExtras<'a> {
    pub planner_steps: &'a [PlannerStep],
    /// The episode's result (as in `ndap eval --json`), stored as the
    /// `ndap.episode` metadata record, one key per field.
    pub result: &'a Value,
}

/// Which clock the log times come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Clock {
    /// The records' `wake_ns` (CLOCK_MONOTONIC).
    Monotonic,
    /// The controller's period clock (records without a clock: the rig).
    Periods,
}

/// The log time of each record (see the module docs) and which clock it is.
pub fn log_times(records: &[CycleRecord], rate_hz: u32) -> (Vec<u64>, Clock) {
    if records.iter().any(|r| r.wake_ns != 0) {
        return (
            records.iter().map(|r| r.wake_ns).collect(),
            Clock::Monotonic,
        );
    }
    let period_ns = 1e9 / f64::from(rate_hz.max(1));
    let mut periods = records.first().map_or(0, |r| r.cycle);
    let times = records
        .iter()
        .enumerate()
        .map(|(k, r)| {
            if k > 0 {
                periods += u64::from(r.periods.max(1));
            }
            (periods as f64 * period_ns).round() as u64
        })
        .collect();
    (times, Clock::Periods)
}

// ---------------------------------------------------------------------------
// Checking a dump's fields before exporting it.

/// Flags a record can carry.
const KNOWN_FLAGS: u32 = flags::STATE_RECEIVED
    | flags::SOURCE_CHANGED
    | flags::EXIT_REQUESTED
    | flags::CHUNK_OFFERED
    | flags::COMMAND
    | flags::ORDER_VIOLATED;

/// Checks the codes and counts of every record of `dump` (read from
/// `bytes`, which [`recorder::parse_dump`] accepted): a corrupted field that
/// the file's structure does not catch is refused here with its record,
/// field, byte offset and the valid values, rather than exported as
/// nonsense.
pub fn check_fields(bytes: &[u8], dump: &Dump) -> Result<(), String> {
    let h = &dump.header;
    let le32 = |at: usize| u32::from_le_bytes(bytes[at..at + 4].try_into().expect("4 bytes"));
    let record_size = le32(16) as usize;
    let header_len = le32(12) as usize;
    let bad = |at: usize, field: &str, value: String, valid: &str| {
        Err(format!(
            "{field} = {value} at byte {at}: valid values are {valid}; the dump is corrupt"
        ))
    };
    let profile_joints = match h.profile.as_str() {
        "panda7" => 7,
        "gantry2" => 2,
        other => {
            return Err(format!(
                "profile {other:?} (bytes 64..80): valid profiles are panda7, gantry2"
            ));
        }
    };
    if h.n_joints != profile_joints {
        return bad(
            80,
            "header n_joints",
            h.n_joints.to_string(),
            &format!("{profile_joints} for {}", h.profile),
        );
    }
    if h.rate_hz == 0 {
        return bad(84, "header rate_hz", "0".into(), "at least 1 Hz");
    }
    for (k, r) in dump.records.iter().enumerate() {
        let base = header_len + k * record_size;
        let field = |name: &str| format!("record {k} (cycle {}): {name}", r.cycle);
        if r.flags & !KNOWN_FLAGS != 0 {
            return bad(
                base + 32,
                &field("flags"),
                format!("{:#x}", r.flags),
                &format!("bits of {KNOWN_FLAGS:#x}"),
            );
        }
        if SupervisorState::from_code(r.supervisor_state).is_none() {
            return bad(
                base + 36,
                &field("supervisor_state"),
                r.supervisor_state.to_string(),
                "0..=6",
            );
        }
        if r.n_requests as usize > recorder::MAX_REQUESTS {
            return bad(
                base + 40,
                &field("n_requests"),
                r.n_requests.to_string(),
                "0..=4",
            );
        }
        for (i, q) in r.requests[..r.n_requests as usize].iter().enumerate() {
            let at = base + 56 + 24 * i;
            if !(control_op::GOTO..=control_op::RESET).contains(&q.op) {
                return bad(
                    at,
                    &field(&format!("requests[{i}].op")),
                    q.op.to_string(),
                    "3 goto, 4 hold, 5 start, 6 stop, 7 reset",
                );
            }
            if outcome::request_outcome(q.result).is_none() {
                return bad(
                    at + 4,
                    &field(&format!("requests[{i}].result")),
                    q.result.to_string(),
                    "0 ok, 1..=13 the refusal's code",
                );
            }
        }
        if r.has(flags::CHUNK_OFFERED) {
            if ![
                outcome::OK,
                outcome::CHUNK_NOT_RUNNING,
                outcome::CHUNK_INVALID,
            ]
            .contains(&r.chunk_result)
            {
                return bad(
                    base + 48,
                    &field("chunk_result"),
                    r.chunk_result.to_string(),
                    "0 taken, 2 not in RUN, 3 invalid",
                );
            }
            if r.chunk_result == outcome::OK && !(1..=MAX_CHUNK as u32).contains(&r.chunk_len) {
                return bad(
                    base + 52,
                    &field("chunk_len"),
                    r.chunk_len.to_string(),
                    "1..=16 for a taken chunk",
                );
            }
        }
        if r.has(flags::COMMAND) && r.command.n_joints != h.n_joints {
            return bad(
                base + 712 + 4,
                &field("command.n_joints"),
                r.command.n_joints.to_string(),
                &format!("{} (the header's n_joints)", h.n_joints),
            );
        }
        // Version 1 and 2 records have no `periods` (read as 1).
        if record_size >= recorder::RECORD_BYTES && r.periods == 0 {
            return bad(base + 880, &field("periods"), "0".into(), "at least 1");
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------
// Messages. Field names follow sensor_msgs/JointState and Foxglove's
// schemas, so Foxglove's panels (Plot, Raw Messages, 3D, Log) find them.

#[derive(Serialize, Clone, Copy)]
struct Time {
    sec: u32,
    nsec: u32,
}

fn time(ns: u64) -> Time {
    Time {
        sec: (ns / 1_000_000_000) as u32,
        nsec: (ns % 1_000_000_000) as u32,
    }
}

#[derive(Serialize, Clone, Copy)]
struct Xy {
    x: f64,
    y: f64,
}

fn xy(p: [f64; 2]) -> Xy {
    Xy { x: p[0], y: p[1] }
}

#[derive(Serialize)]
struct JointStateMsg<'a> {
    timestamp: Time,
    cycle: u64,
    seq: u64,
    stamp_ns: u64,
    name: &'a [&'a str],
    position: &'a [f64],
    velocity: &'a [f64],
    effort: &'a [f64],
    gripper_width: f64,
    gripper_force: f64,
    status_flags: u32,
    fault_code: u32,
}

#[derive(Serialize)]
struct CommandMsg<'a> {
    timestamp: Time,
    cycle: u64,
    seq: u64,
    state_seq: u64,
    name: &'a [&'a str],
    position: &'a [f64],
    velocity: &'a [f64],
    gripper_width: f64,
    gripper_speed: f64,
    mode_flags: u32,
    braking: bool,
}

#[derive(Serialize)]
struct PusherMsg {
    timestamp: Time,
    cycle: u64,
    measured: Option<Xy>,
    commanded: Option<Xy>,
    /// `chunk` (RUN) or `goto` (GOTO); null without a target.
    commanded_source: Option<&'static str>,
    smoothed: Option<Xy>,
}

#[derive(Serialize)]
struct BlockPose {
    x: f64,
    y: f64,
    theta: f64,
}

#[derive(Serialize)]
struct TaskMsg {
    timestamp: Time,
    cycle: u64,
    episode: u32,
    sim_time_ns: u64,
    object_valid: bool,
    block: Option<BlockPose>,
    coverage: f64,
    success: bool,
    episode_done: bool,
}

#[derive(Serialize)]
struct SupervisorMsg {
    timestamp: Time,
    cycle: u64,
    state: u32,
    name: &'static str,
}

#[derive(Serialize)]
struct TimingMsg {
    timestamp: Time,
    cycle: u64,
    wake_ns: u64,
    latency_us: f64,
    prev_compute_us: f64,
    periods: u32,
}

/// foxglove.Log levels.
mod level {
    pub const DEBUG: u8 = 1;
    pub const INFO: u8 = 2;
    pub const WARNING: u8 = 3;
    pub const ERROR: u8 = 4;
}

#[derive(Serialize)]
struct LogMsg<'a> {
    timestamp: Time,
    level: u8,
    message: &'a str,
    name: &'static str,
    file: &'static str,
    line: u32,
}

#[derive(Serialize)]
struct ChunkMsg {
    timestamp: Time,
    cycle: u64,
    result: &'static str,
    result_code: u32,
    len: u32,
    /// Control periods between the state it was planned from and this
    /// cycle: its step 0 was due that many periods ago.
    age_periods: u32,
    targets: Vec<Xy>,
}

#[derive(Serialize)]
struct PlannerMsg {
    timestamp: Time,
    cycle: u64,
    tick: u64,
    mode: &'static str,
    mode_code: u32,
    outcome: &'static str,
}

#[derive(Serialize, Clone, Copy)]
struct Vec3 {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Serialize, Clone, Copy)]
struct Quat {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

fn yaw(theta: f64) -> Quat {
    let (s, c) = (theta / 2.0).sin_cos();
    Quat {
        x: 0.0,
        y: 0.0,
        z: s,
        w: c,
    }
}

#[derive(Serialize)]
struct FrameTransform {
    timestamp: Time,
    parent_frame_id: &'static str,
    child_frame_id: &'static str,
    translation: Vec3,
    rotation: Quat,
}

#[derive(Serialize)]
struct FrameTransforms {
    transforms: Vec<FrameTransform>,
}

#[derive(Serialize, Clone, Copy)]
struct Pose3 {
    position: Vec3,
    orientation: Quat,
}

#[derive(Serialize, Clone, Copy)]
struct Color {
    r: f64,
    g: f64,
    b: f64,
    a: f64,
}

#[derive(Serialize)]
struct Cube {
    pose: Pose3,
    size: Vec3,
    color: Color,
}

#[derive(Serialize)]
struct Cylinder {
    pose: Pose3,
    size: Vec3,
    bottom_scale: f64,
    top_scale: f64,
    color: Color,
}

#[derive(Serialize)]
struct Line {
    /// 0 line strip, 1 line loop, 2 line list.
    r#type: u8,
    pose: Pose3,
    thickness: f64,
    scale_invariant: bool,
    points: Vec<Vec3>,
    color: Color,
    colors: [Color; 0],
    indices: [u32; 0],
}

#[derive(Serialize)]
struct Entity {
    timestamp: Time,
    frame_id: &'static str,
    id: &'static str,
    lifetime: Time,
    frame_locked: bool,
    metadata: [(); 0],
    arrows: [(); 0],
    cubes: Vec<Cube>,
    spheres: [(); 0],
    cylinders: Vec<Cylinder>,
    lines: Vec<Line>,
    triangles: [(); 0],
    texts: [(); 0],
    models: [(); 0],
}

#[derive(Serialize)]
struct SceneUpdate {
    deletions: [(); 0],
    entities: Vec<Entity>,
}

const IDENTITY: Pose3 = Pose3 {
    position: Vec3 {
        x: 0.0,
        y: 0.0,
        z: 0.0,
    },
    orientation: Quat {
        x: 0.0,
        y: 0.0,
        z: 0.0,
        w: 1.0,
    },
};

/// Height the block and the fixture are drawn with, m (the task is planar).
const BLOCK_HEIGHT_M: f64 = 0.02;

fn entity(t: Time, frame_id: &'static str, id: &'static str) -> Entity {
    Entity {
        timestamp: t,
        frame_id,
        id,
        lifetime: Time { sec: 0, nsec: 0 },
        // Drawn in its own frame, moving with it.
        frame_locked: true,
        metadata: [],
        arrows: [],
        cubes: Vec::new(),
        spheres: [],
        cylinders: Vec::new(),
        lines: Vec::new(),
        triangles: [],
        texts: [],
        models: [],
    }
}

/// A rectangle of the task (body frame of `pose`) as a cube in `pose`'s
/// parent frame.
fn rect_cube(r: &pusht::Rect, pose: &Pose2, color: Color) -> Cube {
    let [cx, cy] = pose.transform_point(r.centroid());
    Cube {
        pose: Pose3 {
            position: Vec3 {
                x: cx,
                y: cy,
                z: BLOCK_HEIGHT_M / 2.0,
            },
            orientation: yaw(pose.theta),
        },
        size: Vec3 {
            x: r.width(),
            y: r.height(),
            z: BLOCK_HEIGHT_M,
        },
        color,
    }
}

/// The static scene: the table's outline and the goal (push-t: the T's
/// outline at the goal pose; insert-t: the slot fixture) in `table`, the
/// block in `block`, the pusher in `pusher`.
fn scene(t: Time, task: TaskName, pusher_radius_m: f64) -> SceneUpdate {
    let side = pusht::TABLE_SIZE;
    let mut table = entity(t, "table", "table");
    table.lines.push(Line {
        r#type: 1,
        pose: IDENTITY,
        thickness: 0.003,
        scale_invariant: false,
        points: [[0.0, 0.0], [side, 0.0], [side, side], [0.0, side]]
            .map(|[x, y]| Vec3 { x, y, z: 0.0 })
            .to_vec(),
        color: Color {
            r: 0.6,
            g: 0.6,
            b: 0.6,
            a: 1.0,
        },
        colors: [],
        indices: [],
    });
    let mut goal = entity(t, "table", "goal");
    let ghost = Color {
        r: 0.2,
        g: 0.8,
        b: 0.3,
        a: 0.35,
    };
    match task {
        TaskName::PushT => {
            for r in &pusht::BLOCK_PARTS {
                let mut c = rect_cube(r, &pusht::GOAL_POSE, ghost);
                // Flat, so the block shows through it.
                c.size.z = 0.002;
                c.pose.position.z = 0.001;
                goal.cubes.push(c);
            }
        }
        TaskName::InsertT => {
            for r in &insertt::FIXTURE {
                goal.cubes.push(rect_cube(r, &pusht::GOAL_POSE, ghost));
            }
        }
    }
    let mut block = entity(t, "block", "block");
    for r in &pusht::BLOCK_PARTS {
        block.cubes.push(rect_cube(
            r,
            &Pose2::IDENTITY,
            Color {
                r: 0.45,
                g: 0.55,
                b: 0.75,
                a: 1.0,
            },
        ));
    }
    let mut pusher = entity(t, "pusher", "pusher");
    pusher.cylinders.push(Cylinder {
        pose: Pose3 {
            position: Vec3 {
                x: 0.0,
                y: 0.0,
                z: 0.02,
            },
            orientation: IDENTITY.orientation,
        },
        size: Vec3 {
            x: 2.0 * pusher_radius_m,
            y: 2.0 * pusher_radius_m,
            z: 0.04,
        },
        bottom_scale: 1.0,
        top_scale: 1.0,
        color: Color {
            r: 0.9,
            g: 0.35,
            b: 0.2,
            a: 1.0,
        },
    });
    SceneUpdate {
        deletions: [],
        entities: vec![table, goal, block, pusher],
    }
}

fn chunk_path(t: Time, targets: &[[f64; 2]]) -> SceneUpdate {
    let mut e = entity(t, "table", "chunk");
    e.lines.push(Line {
        r#type: 0,
        pose: IDENTITY,
        thickness: 0.004,
        scale_invariant: false,
        points: targets
            .iter()
            .map(|&[x, y]| Vec3 { x, y, z: 0.005 })
            .collect(),
        color: Color {
            r: 0.95,
            g: 0.8,
            b: 0.1,
            a: 1.0,
        },
        colors: [],
        indices: [],
    });
    SceneUpdate {
        deletions: [],
        entities: vec![e],
    }
}

// ---------------------------------------------------------------------------
// Schemas: JSON Schema text for each message above (what Foxglove's
// Plot and Raw Messages panels list as fields). Foxglove's JSON Schema
// reader takes a subset: every `type` one string (boolean, string,
// number, integer, object, array), every object with `properties`, every
// array with typed `items`; a field that may be null (a NaN, a missing
// target) is declared with its non-null type. tools/tests/mcap_export.rs
// checks the written schemas against that subset.

fn num() -> Value {
    json!({"type": "number"})
}
fn int() -> Value {
    json!({"type": "integer"})
}
fn time_schema() -> Value {
    json!({"type": "object", "properties": {"sec": int(), "nsec": int()}, "required": ["sec", "nsec"]})
}
fn xy_schema() -> Value {
    json!({"type": "object", "properties": {"x": num(), "y": num()}})
}
fn numbers() -> Value {
    json!({"type": "array", "items": num()})
}
fn vec3_schema() -> Value {
    json!({"type": "object", "properties": {"x": num(), "y": num(), "z": num()}})
}
fn quat_schema() -> Value {
    json!({"type": "object", "properties": {"x": num(), "y": num(), "z": num(), "w": num()}})
}
fn pose_schema() -> Value {
    json!({"type": "object", "properties": {"position": vec3_schema(), "orientation": quat_schema()}})
}
fn color_schema() -> Value {
    json!({"type": "object", "properties": {"r": num(), "g": num(), "b": num(), "a": num()}})
}
/// An object schema for a field this exporter always writes empty.
fn unused() -> Value {
    json!({"type": "object", "properties": {}})
}
fn object(title: &str, description: &str, properties: Value) -> Value {
    json!({"title": title, "description": description, "type": "object", "properties": properties})
}

fn scene_schema() -> Value {
    let array = |items: Value| json!({"type": "array", "items": items});
    let entity = json!({
        "type": "object",
        "properties": {
            "timestamp": time_schema(),
            "frame_id": {"type": "string"},
            "id": {"type": "string"},
            "lifetime": time_schema(),
            "frame_locked": {"type": "boolean"},
            "metadata": array(json!({"type": "object", "properties": {
                "key": {"type": "string"}, "value": {"type": "string"}}})),
            "arrows": array(unused()),
            "cubes": array(json!({"type": "object", "properties": {
                "pose": pose_schema(), "size": vec3_schema(), "color": color_schema()}})),
            "spheres": array(unused()),
            "cylinders": array(json!({"type": "object", "properties": {
                "pose": pose_schema(), "size": vec3_schema(), "bottom_scale": num(),
                "top_scale": num(), "color": color_schema()}})),
            "lines": array(json!({"type": "object", "properties": {
                "type": int(), "pose": pose_schema(), "thickness": num(),
                "scale_invariant": {"type": "boolean"}, "points": array(vec3_schema()),
                "color": color_schema(), "colors": array(color_schema()),
                "indices": array(int())}})),
            "triangles": array(unused()),
            "texts": array(unused()),
            "models": array(unused()),
        }
    });
    object(
        "foxglove.SceneUpdate",
        "An update to the entities displayed in a 3D scene",
        json!({"deletions": array(json!({"type": "object", "properties": {
            "timestamp": time_schema(), "type": int(), "id": {"type": "string"}}})),
            "entities": array(entity)}),
    )
}

/// (topic, schema name, schema) of every channel; `planner` adds `/planner`.
fn channels(planner: bool) -> Vec<(&'static str, &'static str, Value)> {
    let joints = |extra: Value| {
        let mut p = json!({
            "timestamp": time_schema(), "cycle": int(), "seq": int(),
            "name": {"type": "array", "items": {"type": "string"}},
            "position": numbers(), "velocity": numbers(),
        });
        p.as_object_mut()
            .expect("an object")
            .extend(extra.as_object().expect("an object").clone());
        p
    };
    let mut v = vec![
        (
            topic::JOINT_STATES,
            "ndap.JointState",
            object(
                "ndap.JointState",
                "Measured joints (rad, rad/s, N·m; gantry2: m, m/s, N), as sensor_msgs/JointState",
                joints(
                    json!({"stamp_ns": int(), "effort": numbers(), "gripper_width": num(),
                    "gripper_force": num(), "status_flags": int(), "fault_code": int()}),
                ),
            ),
        ),
        (
            topic::COMMAND,
            "ndap.JointCommand",
            object(
                "ndap.JointCommand",
                "The smoothed joint command: ruckig's output within the limits",
                joints(json!({"state_seq": int(), "gripper_width": num(),
                    "gripper_speed": num(), "mode_flags": int(), "braking": {"type": "boolean"}})),
            ),
        ),
        (
            topic::PUSHER,
            "ndap.Pusher",
            object(
                "ndap.Pusher",
                "Pusher in the table frame, m: measured, commanded target, smoothed (the command's forward kinematics)",
                json!({"timestamp": time_schema(), "cycle": int(), "measured": xy_schema(),
                    "commanded": xy_schema(),
                    "commanded_source": {"type": "string", "description": "chunk, goto, or null without a target"},
                    "smoothed": xy_schema()}),
            ),
        ),
        (
            topic::TASK,
            "ndap.TaskState",
            object(
                "ndap.TaskState",
                "Block pose (table frame, m and rad), goal coverage and episode flags from the state",
                json!({"timestamp": time_schema(), "cycle": int(), "episode": int(),
                    "sim_time_ns": int(), "object_valid": {"type": "boolean"},
                    "block": {"type": "object", "properties": {"x": num(), "y": num(), "theta": num()}},
                    "coverage": num(), "success": {"type": "boolean"},
                    "episode_done": {"type": "boolean"}}),
            ),
        ),
        (
            topic::SUPERVISOR,
            "ndap.SupervisorState",
            object(
                "ndap.SupervisorState",
                "Supervisor state after the cycle: 0 INIT, 1 IDLE, 2 GOTO, 3 HOLD, 4 RUN, 5 BRAKING, 6 FAULT",
                json!({"timestamp": time_schema(), "cycle": int(), "state": int(),
                    "name": {"type": "string"}}),
            ),
        ),
        (
            topic::TIMING,
            "ndap.CycleTiming",
            object(
                "ndap.CycleTiming",
                "Servo cycle timing: wake-up latency, the previous cycle's compute time, control periods since the previous cycle",
                json!({"timestamp": time_schema(), "cycle": int(), "wake_ns": int(),
                    "latency_us": num(), "prev_compute_us": num(), "periods": int()}),
            ),
        ),
        (
            topic::LOG,
            "foxglove.Log",
            object(
                "foxglove.Log",
                "A log message",
                json!({"timestamp": time_schema(),
                    "level": {"type": "integer", "description": "1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
                    "message": {"type": "string"}, "name": {"type": "string"},
                    "file": {"type": "string"}, "line": int()}),
            ),
        ),
        (
            topic::CHUNKS,
            "ndap.Chunk",
            object(
                "ndap.Chunk",
                "An action chunk offered to the controller: pusher targets (table frame, m), one per planner period",
                json!({"timestamp": time_schema(), "cycle": int(),
                    "result": {"type": "string", "enum": ["taken", "not in RUN", "invalid"]},
                    "result_code": int(), "len": int(), "age_periods": int(),
                    "targets": {"type": "array", "items": xy_schema()}}),
            ),
        ),
        (
            topic::TF,
            "foxglove.FrameTransforms",
            object(
                "foxglove.FrameTransforms",
                "An array of FrameTransform messages",
                json!({"transforms": {"type": "array", "items": {"type": "object", "properties": {
                    "timestamp": time_schema(), "parent_frame_id": {"type": "string"},
                    "child_frame_id": {"type": "string"}, "translation": vec3_schema(),
                    "rotation": quat_schema()}}}}),
            ),
        ),
        (topic::SCENE, "foxglove.SceneUpdate", scene_schema()),
        (topic::CHUNK_PATH, "foxglove.SceneUpdate", scene_schema()),
    ];
    if planner {
        v.push((
            topic::PLANNER,
            "ndap.PlannerStep",
            object(
                "ndap.PlannerStep",
                "One 10 Hz planner step of an evaluation episode: the planner's mode and what the step did",
                json!({"timestamp": time_schema(), "cycle": int(), "tick": int(),
                    "mode": {"type": "string", "enum": ["dp", "mppi", "scripted"]},
                    "mode_code": int(),
                    "outcome": {"type": "string", "enum": ["new_chunk", "refused", "keep", "error"]}}),
            ),
        ));
    }
    v
}

// ---------------------------------------------------------------------------
// Writing.

/// The channels of one file and their sequence counters.
struct Sink<W: Write + Seek> {
    writer: Writer<W>,
    ids: Vec<u16>,
    counts: Vec<u32>,
    topics: Vec<&'static str>,
    buf: Vec<u8>,
}

impl<W: Write + Seek> Sink<W> {
    fn new(out: W, planner: bool) -> Result<Self, String> {
        let e = |e: mcap::McapError| format!("cannot write MCAP: {e}");
        let mut writer = WriteOptions::new()
            // lz4: the zstd feature would rebuild every C build script of
            // the workspace (see the workspace Cargo.toml).
            .compression(Some(Compression::Lz4))
            .library(format!("ndap {}", env!("CARGO_PKG_VERSION")))
            .create(out)
            .map_err(e)?;
        let (mut ids, mut topics) = (Vec::new(), Vec::new());
        for (topic, name, schema) in channels(planner) {
            let schema = serde_json::to_vec(&schema).expect("a schema serializes");
            let sid = writer.add_schema(name, "jsonschema", &schema).map_err(e)?;
            ids.push(
                writer
                    .add_channel(sid, topic, "json", &BTreeMap::new())
                    .map_err(e)?,
            );
            topics.push(topic);
        }
        Ok(Self {
            writer,
            counts: vec![0; ids.len()],
            ids,
            topics,
            buf: Vec::with_capacity(4096),
        })
    }

    fn put(&mut self, topic: &'static str, t: u64, msg: &impl Serialize) -> Result<(), String> {
        let i = self
            .topics
            .iter()
            .position(|&x| x == topic)
            .expect("a known topic");
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, msg).expect("messages serialize");
        let header = MessageHeader {
            channel_id: self.ids[i],
            sequence: self.counts[i],
            log_time: t,
            publish_time: t,
        };
        self.counts[i] += 1;
        self.writer
            .write_to_known_channel(&header, &self.buf)
            .map_err(|e| format!("cannot write MCAP: {e}"))
    }

    fn log(&mut self, t: u64, level: u8, message: &str) -> Result<(), String> {
        self.put(
            topic::LOG,
            t,
            &LogMsg {
                timestamp: time(t),
                level,
                message,
                name: "ndapd",
                file: "",
                line: 0,
            },
        )
    }

    fn metadata(&mut self, name: &str, fields: BTreeMap<String, String>) -> Result<(), String> {
        self.writer
            .write_metadata(&Metadata {
                name: name.into(),
                metadata: fields,
            })
            .map_err(|e| format!("cannot write MCAP: {e}"))
    }

    fn finish(mut self) -> Result<TopicCounts, String> {
        self.writer
            .finish()
            .map_err(|e| format!("cannot write MCAP: {e}"))?;
        Ok(self
            .topics
            .iter()
            .zip(&self.counts)
            .map(|(&t, &n)| (t, u64::from(n)))
            .collect())
    }
}

fn request_name(op: u32) -> &'static str {
    match op {
        control_op::GOTO => "GOTO",
        control_op::HOLD => "HOLD",
        control_op::START => "START",
        control_op::STOP => "STOP",
        control_op::RESET => "RESET",
        _ => "unknown",
    }
}

fn state_name(code: u32) -> &'static str {
    SupervisorState::from_code(code).map_or("unknown", |s| s.name())
}

/// Writes `dump` (and an episode's extras) to `out` as MCAP; the messages
/// per topic.
pub fn write_mcap<W: Write + Seek>(
    out: W,
    dump: &Dump,
    episode: Option<&EpisodeExtras<'_>>,
) -> Result<TopicCounts, String> {
    let h = &dump.header;
    let config = Config::from_toml_str(&h.config_toml, "the dump's embedded config")
        .map_err(|e| e.to_string())?;
    let kin = ndap_rt::profile::kinematics_for(&config.robot);
    let n = (h.n_joints as usize).min(MAX_JOINTS);
    let names: Vec<String> = match config.robot.profile {
        ndap_config::RobotProfile::Gantry2 => vec!["x".into(), "y".into()],
        ndap_config::RobotProfile::Panda7 => (1..=n).map(|i| format!("joint{i}")).collect(),
    };
    let names: Vec<&str> = names.iter().map(String::as_str).collect();
    let cycles_per_step =
        u64::from((config.servo_loop.rate_hz / config.planner.rate_hz.max(1)).max(1));
    let (times, clock) = log_times(&dump.records, h.rate_hz);
    let mut sink = Sink::new(out, episode.is_some())?;

    let first = dump.first_cycle().unwrap_or(0);
    let last = first + dump.records.len().saturating_sub(1) as u64;
    let mut about = BTreeMap::from([
        (
            "reason".to_string(),
            recorder::reason::name(h.reason).to_string(),
        ),
        ("profile".into(), h.profile.clone()),
        ("n_joints".into(), h.n_joints.to_string()),
        ("rate_hz".into(), h.rate_hz.to_string()),
        ("capacity".into(), h.capacity.to_string()),
        ("dropped".into(), h.dropped.to_string()),
        ("written_unix_ns".into(), h.written_unix_ns.to_string()),
        ("records".into(), dump.records.len().to_string()),
        ("first_cycle".into(), first.to_string()),
        ("checkpoints".into(), dump.checkpoints.len().to_string()),
        (
            "config_hash".into(),
            format!("{:016x}", recorder::config_hash(&h.config_toml)),
        ),
        (
            "clock".into(),
            match clock {
                Clock::Monotonic => "monotonic (wake_ns)",
                Clock::Periods => "controller periods (the records have no clock)",
            }
            .into(),
        ),
        ("task".into(), config.task.name.name().into()),
    ]);
    if episode.is_some() {
        about.insert("source".into(), "ndap eval --record-mcap".into());
    }
    sink.metadata("ndap.recording", about)?;
    sink.metadata(
        "ndap.config",
        BTreeMap::from([("toml".to_string(), h.config_toml.clone())]),
    )?;
    if let Some(ep) = episode {
        let fields = ep
            .result
            .as_object()
            .map(|o| {
                o.iter()
                    .map(|(k, v)| {
                        let s = match v {
                            Value::String(s) => s.clone(),
                            other => other.to_string(),
                        };
                        (k.clone(), s)
                    })
                    .collect()
            })
            .unwrap_or_default();
        sink.metadata("ndap.episode", fields)?;
    }

    let pusher_radius_m = config.sim.physics.pusher_radius_mm * 1e-3;
    // The commanded target is not in a record: rebuilt as the controller
    // computes it (daemon/src/controller/mod.rs `run_target`): a taken chunk's
    // step (periods since it was taken / periods per planner step) in RUN,
    // the last accepted GOTO target in GOTO. A window that starts mid-run
    // has none until its first chunk or GOTO.
    let mut chunk: Option<([[f64; 2]; MAX_CHUNK], usize, u64)> = None;
    let mut goto: Option<[f64; 2]> = None;
    let mut period: u64 = first;
    let mut prev_state: Option<u32> = None;
    let mut prev_status = 0u32;
    let mut next_scene = 0usize;
    let mut planner_steps = episode
        .map_or(&[][..], |e| e.planner_steps)
        .iter()
        .peekable();
    let scene_every = h.rate_hz.max(1) as usize;
    for (k, r) in dump.records.iter().enumerate() {
        let t = times[k];
        let ts = time(t);
        let c = r.cycle;
        if k == 0 {
            sink.log(
                t,
                level::INFO,
                &format!(
                    "{} dump: {} at {} Hz, cycles {first}..={last}, ring of {}{}",
                    recorder::reason::name(h.reason),
                    h.profile,
                    h.rate_hz,
                    h.capacity,
                    if h.dropped > 0 {
                        format!(", {} records lost while dumping", h.dropped)
                    } else {
                        String::new()
                    }
                ),
            )?;
        }
        if k == next_scene {
            sink.put(
                topic::SCENE,
                t,
                &scene(ts, config.task.name, pusher_radius_m),
            )?;
            next_scene += scene_every;
        }
        if k > 0 {
            period += u64::from(r.periods.max(1));
        }
        // Inputs, in the canonical order the controller applied them.
        for q in &r.requests[..(r.n_requests as usize).min(recorder::MAX_REQUESTS)] {
            let ok = q.result == outcome::OK;
            let verdict = match outcome::request_outcome(q.result) {
                Some(RequestOutcome::Accepted) => "accepted".to_string(),
                Some(RequestOutcome::Refused(refusal)) => format!(
                    "refused ({}, reason {}): {}",
                    refusal.name(),
                    refusal.code(),
                    refusal.reason()
                ),
                // check_fields let no other code through.
                Some(RequestOutcome::RefusedUnrecorded) | None => {
                    "refused (the reason is not recorded in this file's version)".into()
                }
            };
            if ok && q.op == control_op::GOTO {
                goto = Some([q.x, q.y]);
            }
            let what = if q.op == control_op::GOTO {
                format!("GOTO ({:.4}, {:.4}) m", q.x, q.y)
            } else {
                request_name(q.op).to_string()
            };
            sink.log(
                t,
                if ok { level::INFO } else { level::WARNING },
                &format!("cycle {c}: request {what} {verdict}"),
            )?;
        }
        if r.requests_dropped > 0 {
            sink.log(
                t,
                level::WARNING,
                &format!(
                    "cycle {c}: {} requests beyond {} dropped (this record cannot be replayed)",
                    r.requests_dropped,
                    recorder::MAX_REQUESTS
                ),
            )?;
        }
        if r.has(flags::SOURCE_CHANGED) {
            sink.log(
                t,
                level::WARNING,
                &format!("cycle {c}: a new state source (simulator or driver process)"),
            )?;
        }
        if r.has(flags::EXIT_REQUESTED) {
            sink.log(t, level::INFO, &format!("cycle {c}: exit requested"))?;
        }
        if r.has(flags::ORDER_VIOLATED) {
            sink.log(
                t,
                level::ERROR,
                &format!("cycle {c}: inputs handed over out of canonical order"),
            )?;
        }
        if r.has(flags::CHUNK_OFFERED) {
            let len = (r.chunk_len as usize).min(MAX_CHUNK);
            let (result, lvl) = match r.chunk_result {
                outcome::OK => ("taken", level::DEBUG),
                outcome::CHUNK_NOT_RUNNING => ("not in RUN", level::WARNING),
                _ => ("invalid", level::WARNING),
            };
            sink.put(
                topic::CHUNKS,
                t,
                &ChunkMsg {
                    timestamp: ts,
                    cycle: c,
                    result,
                    result_code: r.chunk_result,
                    len: r.chunk_len,
                    age_periods: r.chunk_age,
                    targets: r.chunk_targets_m[..len].iter().map(|&p| xy(p)).collect(),
                },
            )?;
            if r.chunk_result == outcome::OK {
                // Its step 0 was due at the period of the state it was
                // planned from (as the controller schedules it).
                let started = period.saturating_sub(u64::from(r.chunk_age));
                chunk = Some((r.chunk_targets_m, len.max(1), started));
                sink.put(
                    topic::CHUNK_PATH,
                    t,
                    &chunk_path(ts, &r.chunk_targets_m[..len]),
                )?;
            } else {
                sink.log(
                    t,
                    lvl,
                    &format!(
                        "cycle {c}: chunk of {} steps refused: {result}",
                        r.chunk_len
                    ),
                )?;
            }
        }
        if r.periods > 1 {
            sink.log(
                t,
                level::WARNING,
                &format!(
                    "cycle {c}: the loop was held up: {} control periods since the previous cycle",
                    r.periods
                ),
            )?;
        }

        // The cycle.
        let state = r.supervisor_state;
        if prev_state != Some(state) {
            if let Some(p) = prev_state {
                sink.log(
                    t,
                    if state == SupervisorState::Fault.code() {
                        level::ERROR
                    } else {
                        level::INFO
                    },
                    &format!("cycle {c}: {} → {}", state_name(p), state_name(state)),
                )?;
            }
            prev_state = Some(state);
        }
        sink.put(
            topic::SUPERVISOR,
            t,
            &SupervisorMsg {
                timestamp: ts,
                cycle: c,
                state,
                name: state_name(state),
            },
        )?;
        sink.put(
            topic::TIMING,
            t,
            &TimingMsg {
                timestamp: ts,
                cycle: c,
                wake_ns: r.wake_ns,
                latency_us: r.latency_ns as f64 * 1e-3,
                prev_compute_us: r.prev_compute_ns as f64 * 1e-3,
                periods: r.periods,
            },
        )?;
        if state != SupervisorState::Run.code() {
            chunk = None;
        }
        let (commanded, source) = if state == SupervisorState::Run.code() {
            match &chunk {
                Some((targets, len, started)) => {
                    let step = ((period - started) / cycles_per_step) as usize;
                    (Some(targets[step.min(len - 1)]), Some("chunk"))
                }
                None => (None, None),
            }
        } else if state == SupervisorState::Goto.code() {
            (goto, goto.map(|_| "goto"))
        } else {
            (None, None)
        };
        let received = r.has(flags::STATE_RECEIVED);
        let s = &r.state;
        let produced = r.has(flags::COMMAND);
        sink.put(
            topic::PUSHER,
            t,
            &PusherMsg {
                timestamp: ts,
                cycle: c,
                measured: received.then(|| xy(s.ee_xy)),
                commanded: commanded.map(xy),
                commanded_source: source,
                smoothed: produced.then(|| xy(kin.ee_xy_table(&r.command.q))),
            },
        )?;
        if received {
            let sn = (s.n_joints as usize).min(MAX_JOINTS);
            sink.put(
                topic::JOINT_STATES,
                t,
                &JointStateMsg {
                    timestamp: ts,
                    cycle: c,
                    seq: s.seq,
                    stamp_ns: s.stamp_ns,
                    name: &names[..sn.min(names.len())],
                    position: &s.q[..sn],
                    velocity: &s.dq[..sn],
                    effort: &s.tau[..sn],
                    gripper_width: s.gripper_width,
                    gripper_force: s.gripper_force,
                    status_flags: s.status_flags,
                    fault_code: s.fault_code,
                },
            )?;
            let valid = s.object_valid != 0;
            let [bx, by, bt] = s.object_pose;
            sink.put(
                topic::TASK,
                t,
                &TaskMsg {
                    timestamp: ts,
                    cycle: c,
                    episode: s.episode,
                    sim_time_ns: s.sim_time_ns,
                    object_valid: valid,
                    block: valid.then_some(BlockPose {
                        x: bx,
                        y: by,
                        theta: bt,
                    }),
                    coverage: s.coverage,
                    success: s.status_flags & status::SUCCESS != 0,
                    episode_done: s.status_flags & status::EPISODE_DONE != 0,
                },
            )?;
            let mut transforms = Vec::with_capacity(2);
            if valid {
                transforms.push(FrameTransform {
                    timestamp: ts,
                    parent_frame_id: "table",
                    child_frame_id: "block",
                    translation: Vec3 {
                        x: bx,
                        y: by,
                        z: 0.0,
                    },
                    rotation: yaw(bt),
                });
            }
            transforms.push(FrameTransform {
                timestamp: ts,
                parent_frame_id: "table",
                child_frame_id: "pusher",
                translation: Vec3 {
                    x: s.ee_xy[0],
                    y: s.ee_xy[1],
                    z: 0.0,
                },
                rotation: IDENTITY.orientation,
            });
            sink.put(topic::TF, t, &FrameTransforms { transforms })?;
            let rose = s.status_flags & !prev_status;
            if rose & status::REFLEX_STOP != 0 {
                sink.log(
                    t,
                    level::ERROR,
                    &format!(
                        "cycle {c}: the arm reflex-stopped (fault code {})",
                        s.fault_code
                    ),
                )?;
            }
            if rose & status::COMMUNICATION_STOP != 0 {
                sink.log(
                    t,
                    level::WARNING,
                    &format!("cycle {c}: the arm stopped: too many missed commands"),
                )?;
            }
            if rose & status::SUCCESS != 0 {
                sink.log(
                    t,
                    level::INFO,
                    &format!("cycle {c}: success (coverage {:.3})", s.coverage),
                )?;
            }
            prev_status = s.status_flags;
        }
        if produced {
            let cmd = &r.command;
            let cn = (cmd.n_joints as usize).min(MAX_JOINTS);
            sink.put(
                topic::COMMAND,
                t,
                &CommandMsg {
                    timestamp: ts,
                    cycle: c,
                    seq: cmd.seq,
                    state_seq: cmd.state_seq,
                    name: &names[..cn.min(names.len())],
                    position: &cmd.q[..cn],
                    velocity: &cmd.dq[..cn],
                    gripper_width: cmd.gripper_width,
                    gripper_speed: cmd.gripper_speed,
                    mode_flags: cmd.mode_flags,
                    braking: cmd.mode_flags & mode::BRAKING != 0,
                },
            )?;
        }
        // The planner steps whose chunk went with this cycle (or before:
        // steps before the window's first cycle get its time).
        while let Some(p) = planner_steps.next_if(|p| p.cycle <= c) {
            sink.put(
                topic::PLANNER,
                t,
                &PlannerMsg {
                    timestamp: ts,
                    cycle: p.cycle,
                    tick: p.tick,
                    mode: p.mode.name(),
                    mode_code: p.mode.code(),
                    outcome: p.outcome.name(),
                },
            )?;
        }
    }
    // Steps after the last record (the episode ended right after them).
    let t_end = times.last().copied().unwrap_or(0);
    for p in planner_steps {
        sink.put(
            topic::PLANNER,
            t_end,
            &PlannerMsg {
                timestamp: time(t_end),
                cycle: p.cycle,
                tick: p.tick,
                mode: p.mode.name(),
                mode_code: p.mode.code(),
                outcome: p.outcome.name(),
            },
        )?;
    }
    if let Some(ep) = episode {
        sink.log(
            t_end,
            level::INFO,
            &format!("episode result: {}", ep.result),
        )?;
    }
    sink.finish()
}

// ---------------------------------------------------------------------------
// Files.

#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error(transparent)]
    Dump(#[from] recorder::DumpError),
    #[error("{file}: {problem}")]
    Invalid { file: String, problem: String },
    #[error("{file}: {problem}")]
    Write { file: String, problem: String },
}

/// What one export did.
#[derive(Debug, Clone)]
pub struct ExportReport {
    pub records: usize,
    pub first_cycle: u64,
    pub dump_bytes: u64,
    pub mcap_bytes: u64,
    /// Reading, checking, converting and writing, s.
    pub seconds: f64,
    pub messages: TopicCounts,
}

impl ExportReport {
    pub fn size_ratio(&self) -> f64 {
        self.mcap_bytes as f64 / self.dump_bytes.max(1) as f64
    }
}

/// Writes `dump` (with an episode's extras) to `path` through a temporary
/// file renamed into place, so a reader never sees half a recording.
pub fn write_mcap_file(
    path: &Path,
    dump: &Dump,
    episode: Option<&EpisodeExtras<'_>>,
) -> Result<TopicCounts, ExportError> {
    let file = path.display().to_string();
    let w = |problem: String| ExportError::Write {
        file: file.clone(),
        problem,
    };
    let mut tmp = path.as_os_str().to_os_string();
    tmp.push(".partial");
    let tmp = std::path::PathBuf::from(tmp);
    let f = std::fs::File::create(&tmp).map_err(|e| w(format!("cannot create: {e}")))?;
    let out = std::io::BufWriter::with_capacity(1 << 20, f);
    let counts = match write_mcap(out, dump, episode) {
        Ok(c) => c,
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            return Err(w(e));
        }
    };
    std::fs::rename(&tmp, path).map_err(|e| w(format!("cannot rename into place: {e}")))?;
    Ok(counts)
}

/// `ndap export --mcap OUT DUMP`: reads and checks the dump (structure,
/// then every record's codes), converts it, and reports sizes and time.
pub fn export_dump_file(dump_path: &Path, out: &Path) -> Result<ExportReport, ExportError> {
    let start = Instant::now();
    let file = dump_path.display().to_string();
    let bytes = std::fs::read(dump_path).map_err(|error| recorder::DumpError::Io {
        file: file.clone(),
        error,
    })?;
    let invalid = |problem: String| ExportError::Invalid {
        file: file.clone(),
        problem,
    };
    let dump = recorder::parse_dump(&bytes).map_err(invalid)?;
    check_fields(&bytes, &dump).map_err(invalid)?;
    let messages = write_mcap_file(out, &dump, None)?;
    let mcap_bytes = std::fs::metadata(out)
        .map_err(|e| ExportError::Write {
            file: out.display().to_string(),
            problem: e.to_string(),
        })?
        .len();
    Ok(ExportReport {
        records: dump.records.len(),
        first_cycle: dump.first_cycle().unwrap_or(0),
        dump_bytes: bytes.len() as u64,
        mcap_bytes,
        seconds: start.elapsed().as_secs_f64(),
        messages,
    })
}
