#!/usr/bin/env python3
"""An example robot driver for ndapd, written in Python with the `iceoryx2`
package from PyPI, from ``docs/wire.md`` and ``docs/frames.md`` alone.

It plays the robot for the **gantry2** profile: a 2-axis XY stage whose two
prismatic joints *are* the pusher's table-frame x and y, in metres, next to
an object tracker that reports the T-block's pose. Each tick (1 kHz by
default) it

1. takes the newest ``JointCommand`` from ``ndap/<instance>/command``,
   validates it (ABI version, joint count, finite values, joint limits, a
   sequence that does not go backwards; the daemon's ``seq`` counts control
   periods, so it may jump by more than one) and applies its ``q`` -- this
   "robot" is a perfect servo, so its position becomes the commanded one;
2. publishes a ``RobotState`` on ``ndap/<instance>/state`` (ABI version 1,
   ``n_joints`` 2, a ``seq`` that increases by one per state, a
   CLOCK_MONOTONIC ``stamp_ns``, the joints, ``ee_xy = q``, the object's
   pose with ``object_valid = 1``, the ``episode`` and the ``seq`` of the
   last command applied);
3. notifies ``ndap/<instance>/state-event``, which wakes a daemon that runs
   with ``loop.trigger = "state"``.

The object: this stage has no physics and no camera, so the T-block stays
where ``--object X Y THETA`` puts it (the T's body origin in the table
frame, m and rad; docs/frames.md), reported as a tracker would report it.
ndapd's planner runs only on a valid object pose: with ``object_valid = 0``
``ndapctl start`` is refused.

Resets: with ``--reset-every S`` the driver puts the stage back at
``--start`` every S seconds, as a person resetting the scene would, and
bumps ``episode`` in the same state: a changed ``episode`` is what tells
ndapd to restart its trajectory from the measured joints instead of
commanding a jump back. Until ndapd has seen that state, its commands still
continue the old trajectory: the driver holds on every command whose
``state_seq`` is lower than the ``seq`` of the episode's first state
(counted as ``commands_before_reset``).

When it stops (``--seconds`` elapsed, SIGINT or SIGTERM) it prints one JSON
line on stdout: ticks, commands applied and rejected, episodes and the
final ``q``.

Run it next to a daemon::

    pip install iceoryx2==0.10.0        # the same version as the Rust crate
    python3 daemon/examples/python_driver.py --instance default --start 0.1 0.1
    ndapctl check-driver --config config/gantry2.toml   # what ndapd would make of it
    ndapd --config config/gantry2.toml &
    ndapctl goto 300 200                # mm, table frame
    ndapctl start push-t                # the planner pushes the (tracked) T

The ctypes structures below mirror the tables of ``docs/wire.md`` field by
field, and ``check_layout`` compares them with the tables parsed from that
document at start-up (and with ``--self-check``), so a change to the ABI
that is not mirrored here stops the driver instead of corrupting messages.

Rules a client must keep (docs/wire.md, "Services"), or iceoryx2 refuses it
(or, worse, accepts it with weaker guarantees):

- The payload type names (``ndap::RobotState``, ``ndap::JointCommand``),
  sizes and alignments must be exactly those of the Rust types.
- Whoever opens a service first *creates* it, so every peer opens with the
  same settings (see ``open_ports``): both ``state`` and ``command`` allow
  one publisher. A weaker setting would fail the daemon's open; a command
  service created with more than one publisher would let a second
  commander in.
- The Python package and the Rust crate must be the same iceoryx2 release
  (0.10.0): the shared-memory layout of iceoryx2 itself is not stable
  across releases.
- Scheduling (docs/operations.md, "Scheduling"): ndapd stops the robot when
  no fresh state comes for ``safety.stale_cycles`` cycles (50 ms by
  default). Run the driver at SCHED_FIFO where you can (``chrt -f 80``);
  at SCHED_OTHER it must not share its core with other busy real-time work.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import math
import re
import signal
import sys
import time
from pathlib import Path

try:
    import iceoryx2 as iox2
except ImportError:  # pragma: no cover - depends on the machine
    sys.exit(
        "python_driver: the iceoryx2 Python package is missing; "
        "run `pip install iceoryx2` (the version of the Rust crate, 0.10.0)"
    )

# --------------------------------------------------------------------- wire ABI
# docs/wire.md, "Messages". Only the two messages a robot driver exchanges.

ABI_VERSION = 1
MAX_JOINTS = 7

F64x7 = ctypes.c_double * MAX_JOINTS
F64x3 = ctypes.c_double * 3
F64x2 = ctypes.c_double * 2


class RobotState(ctypes.Structure):
    """``ndap::RobotState`` (304 bytes): robot -> daemon, every tick."""

    _fields_ = [
        ("abi_version", ctypes.c_uint32),
        ("n_joints", ctypes.c_uint32),
        ("seq", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("sim_time_ns", ctypes.c_uint64),
        ("q", F64x7),
        ("dq", F64x7),
        ("tau", F64x7),
        ("gripper_width", ctypes.c_double),
        ("gripper_force", ctypes.c_double),
        ("ee_xy", F64x2),
        ("object_pose", F64x3),
        ("coverage", ctypes.c_double),
        ("last_command_seq", ctypes.c_uint64),
        ("rejected_commands", ctypes.c_uint32),
        ("missed_commands", ctypes.c_uint32),
        ("total_missed_commands", ctypes.c_uint32),
        ("object_valid", ctypes.c_uint32),
        ("status_flags", ctypes.c_uint32),
        ("fault_code", ctypes.c_uint32),
        ("episode", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        # iceoryx2 matches this string against the Rust type's
        # `#[type_name("ndap::RobotState")]`.
        return "ndap::RobotState"


class JointCommand(ctypes.Structure):
    """``ndap::JointCommand`` (168 bytes): daemon -> robot, every servo cycle."""

    _fields_ = [
        ("abi_version", ctypes.c_uint32),
        ("n_joints", ctypes.c_uint32),
        ("seq", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("state_seq", ctypes.c_uint64),
        ("q", F64x7),
        ("dq", F64x7),
        ("gripper_width", ctypes.c_double),
        ("gripper_speed", ctypes.c_double),
        ("mode_flags", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "ndap::JointCommand"


# RobotState.status_flags bits.
STATUS_COMMAND_APPLIED = 1 << 2
# JointCommand.mode_flags bits.
MODE_POSITION = 1 << 0

# ------------------------------------------------------- layout self-check

WIRE_DOC = Path(__file__).resolve().parents[2] / "docs" / "wire.md"


def _wire_type(ctype) -> str:
    """The type as docs/wire.md spells it: u32, u64, f64, [f64; 7]."""
    if issubclass(ctype, ctypes.Array):
        return f"[{_wire_type(ctype._type_)}; {ctype._length_}]"
    names = {
        ctypes.c_uint32: "u32",
        ctypes.c_uint64: "u64",
        ctypes.c_double: "f64",
    }
    return names[ctype]


def parse_wire_doc(text: str) -> dict[str, tuple[int, list[tuple[int, str, str]]]]:
    """Every ``### Name (N bytes)`` table of docs/wire.md, as
    ``{name: (N, [(offset, field, type), ...])}``."""
    tables: dict[str, tuple[int, list[tuple[int, str, str]]]] = {}
    current = None
    for line in text.splitlines():
        heading = re.match(r"^###\s+(\w+)\s+\((\d+)\s+bytes\)", line)
        if heading:
            current = heading.group(1)
            tables[current] = (int(heading.group(2)), [])
            continue
        if line.startswith("#"):
            current = None
            continue
        row = re.match(r"^\|\s*(\d+)\s*\|\s*`(\w+)`\s*\|\s*([^|]+?)\s*\|", line)
        if current is not None and row:
            tables[current][1].append((int(row.group(1)), row.group(2), row.group(3)))
    return tables


def check_layout(doc_path: Path = WIRE_DOC) -> list[str]:
    """Compares the ctypes structures with the tables of ``doc_path``.
    Returns the differences (empty: the layouts match)."""
    tables = parse_wire_doc(doc_path.read_text(encoding="utf-8"))
    problems = []
    for struct in (RobotState, JointCommand):
        name = struct.__name__
        if name not in tables:
            problems.append(f"{doc_path}: no table '### {name} (N bytes)'")
            continue
        doc_size, doc_rows = tables[name]
        ours = [
            (getattr(struct, field).offset, field, _wire_type(ctype))
            for field, ctype in struct._fields_
        ]
        if ctypes.sizeof(struct) != doc_size:
            problems.append(f"{name}: ctypes size {ctypes.sizeof(struct)}, the doc says {doc_size}")
        if ours != doc_rows:
            for i in range(max(len(ours), len(doc_rows))):
                a = ours[i] if i < len(ours) else None
                b = doc_rows[i] if i < len(doc_rows) else None
                if a != b:
                    problems.append(f"{name} field {i}: ctypes {a}, the doc says {b}")
        # No implicit padding: each field starts where the previous one ends.
        end = 0
        for field, ctype in struct._fields_:
            offset = getattr(struct, field).offset
            if offset != end:
                problems.append(f"{name}.{field}: {offset - end} bytes of implicit padding before it")
            end = offset + ctypes.sizeof(ctype)
        if end != ctypes.sizeof(struct):
            problems.append(f"{name}: {ctypes.sizeof(struct) - end} bytes of trailing padding")
    return problems


# ------------------------------------------------------------ the robot

# rt-core/src/kinematics/mod.rs, `limits`: the gantry2 axes, table frame.
N_JOINTS = 2
Q_MIN = (-0.010, -0.010)  # m
Q_MAX = (0.522, 0.522)  # m
DQ_MAX = (1.0, 1.0)  # m/s
# docs/frames.md: the table is [0, 0.512]^2 m.
TABLE_M = 0.512


def validate_command(c: JointCommand) -> str | None:
    """Why the command must not be applied, or None when it is fine
    (the same checks as ``ndap_rt::wire::validate_command``)."""
    if c.abi_version != ABI_VERSION:
        return f"abi_version is {c.abi_version}, this driver speaks {ABI_VERSION}"
    if c.n_joints != N_JOINTS:
        return f"n_joints is {c.n_joints}, the gantry has {N_JOINTS}"
    for i in range(N_JOINTS):
        q, dq = c.q[i], c.dq[i]
        if not (math.isfinite(q) and math.isfinite(dq)):
            return f"joint {i} is not finite (q {q}, dq {dq})"
        if not Q_MIN[i] <= q <= Q_MAX[i]:
            return f"q[{i}] = {q} m is outside {Q_MIN[i]}..{Q_MAX[i]}"
        if abs(dq) > DQ_MAX[i]:
            return f"dq[{i}] = {dq} m/s exceeds {DQ_MAX[i]}"
    return None


class Ports:
    """The driver's iceoryx2 ports on one instance."""

    def __init__(self, instance: str):
        iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
        # The node's signal handling is off: this script handles SIGINT and
        # SIGTERM itself, so it can print its summary.
        self.node = (
            iox2.NodeBuilder.new()
            .name(iox2.NodeName.new("ndap-python-driver"))
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )

        def name(leaf: str):
            return iox2.ServiceName.new(f"ndap/{instance}/{leaf}")

        # The settings of rt-core/src/ipc.rs, exactly (see the module doc):
        # one publisher, up to 8 subscribers, each holding only the newest
        # sample, no history, and overflow replaces the oldest sample.
        def pubsub(leaf: str, payload):
            return (
                self.node.service_builder(name(leaf))
                .publish_subscribe(payload)
                .max_publishers(1)
                .max_subscribers(8)
                .subscriber_max_buffer_size(1)
                .history_size(0)
                .enable_safe_overflow(True)
                .open_or_create()
            )

        try:
            state = pubsub("state", RobotState)
            command = pubsub("command", JointCommand)
            state_event = (
                self.node.service_builder(name("state-event"))
                .event()
                .max_notifiers(2)
                .max_listeners(8)
                .open_or_create()
            )
        except Exception as e:  # iceoryx2's *OpenOrCreateError types
            raise SystemExit(
                f"python_driver: cannot open the services of instance '{instance}': {e!r}. "
                "Their payload types or settings differ from this driver's: is the "
                "daemon of another ndap ABI or iceoryx2 release?"
            ) from e
        try:
            # Fails while another robot driver or ndap-sim publishes on this
            # instance (max_publishers 1).
            self.state_pub = state.publisher_builder().create()
        except iox2.PublisherCreateError as e:
            raise SystemExit(
                f"python_driver: cannot publish on ndap/{instance}/state: {e!r}. "
                "Is another robot driver or ndap-sim running on this instance?"
            ) from e
        self.command_sub = command.subscriber_builder().buffer_size(1).create()
        self.state_notifier = state_event.notifier_builder().create()

    def newest_command(self) -> tuple[JointCommand, int] | None:
        """The newest command since the last call and its publisher's id, or
        None. Older ones are superseded: a servo follows the latest set-point."""
        newest = None
        while True:
            sample = self.command_sub.receive()
            if sample is None:
                break
            # Copy the payload out of shared memory, then release the sample
            # at once (a subscriber may only borrow a few at a time).
            copy = JointCommand()
            ctypes.memmove(ctypes.addressof(copy), sample.payload_ptr, ctypes.sizeof(copy))
            newest = (copy, sample.header.publisher_id.value)
            sample.delete()
        return newest

    def publish(self, state: RobotState) -> None:
        self.state_pub.send_copy(state)
        self.state_notifier.notify()

    def close(self) -> None:
        # Ports first, so the node's resources are released cleanly.
        for port in (self.state_notifier, self.command_sub, self.state_pub):
            port.delete()


class Gantry:
    """A perfect-servo XY stage (its position is the last valid command)
    and the tracked pose of the T-block next to it."""

    def __init__(self, start: tuple[float, float], object_pose: tuple[float, float, float]):
        self.start = list(start)
        self.object_pose = list(object_pose)
        self.episode = 0
        self.q = list(start)
        self.dq = [0.0, 0.0]
        self.applied = 0
        self.rejected = 0
        self.missed = 0  # consecutive ticks without a new command
        self.total_missed = 0
        self.last_command_seq = 0
        self.last_reject_reason = None
        self.before_reset = 0  # valid commands answering a state of an earlier episode
        self._episode_seq = 0  # seq of the first state of this episode
        self._source = None  # publisher id of the daemon we follow
        self._last_seq = None

    def apply(self, received: tuple[JointCommand, int] | None) -> bool:
        """Applies a newly received command if it is valid. Returns True when
        the position changed to a command this tick."""
        if received is None:
            self._hold()
            return False
        command, source = received
        if source != self._source:
            # A new daemon (restarted): its sequence numbers start again.
            self._source, self._last_seq = source, None
        reason = validate_command(command)
        if reason is None and self._last_seq is not None and command.seq < self._last_seq:
            reason = f"seq {command.seq} is older than the last applied {self._last_seq}"
        if reason is not None:
            self.rejected += 1
            self.last_reject_reason = reason
            self._hold()
            return False
        if command.seq == self._last_seq:  # the same command again: not fresh
            self._hold()
            return False
        self._last_seq = command.seq
        if not command.mode_flags & MODE_POSITION:  # no set-point in it: hold
            self._hold()
            return False
        if command.state_seq < self._episode_seq:
            # Computed from a state of the previous episode, before ndapd
            # saw the reset: it continues the old trajectory from the old
            # position. A perfect servo would jump back there; hold until
            # ndapd answers a state of this episode (docs/wire.md,
            # "Episodes and resets").
            self.before_reset += 1
            self._hold()
            return False
        self.q = [command.q[i] for i in range(N_JOINTS)]
        self.dq = [command.dq[i] for i in range(N_JOINTS)]
        self.last_command_seq = command.seq
        self.applied += 1
        self.missed = 0
        return True

    def _hold(self) -> None:
        self.dq = [0.0, 0.0]
        self.missed += 1
        self.total_missed += 1

    def reset(self, seq: int) -> None:
        """Puts the stage back at its start, as a person resetting the scene
        would, and starts a new episode: the ``episode`` change in the next
        state (number ``seq``) tells ndapd to continue from the measured
        joints, and commands answering older states are ignored."""
        self.q = list(self.start)
        self.dq = [0.0, 0.0]
        self.episode += 1
        self._episode_seq = seq

    def fill(self, s: RobotState, seq: int, applied_now: bool) -> None:
        """Writes this tick's state into ``s`` (every field the driver owns;
        the rest stay 0 from construction)."""
        s.abi_version = ABI_VERSION
        s.n_joints = N_JOINTS
        s.seq = seq
        for i in range(N_JOINTS):
            s.q[i] = self.q[i]
            s.dq[i] = self.dq[i]
            s.ee_xy[i] = self.q[i]  # gantry2: forward kinematics is the identity
        # The T's body origin (not its centre of gravity) in the table
        # frame, m and rad, and a flag saying it is a measurement.
        for i in range(3):
            s.object_pose[i] = self.object_pose[i]
        s.object_valid = 1
        s.episode = self.episode
        s.last_command_seq = self.last_command_seq
        s.rejected_commands = min(self.rejected, 0xFFFFFFFF)
        s.missed_commands = min(self.missed, 0xFFFFFFFF)
        s.total_missed_commands = min(self.total_missed, 0xFFFFFFFF)
        s.status_flags = STATUS_COMMAND_APPLIED if applied_now else 0
        s.fault_code = 0
        # Stamped last, right before publication.
        s.stamp_ns = time.clock_gettime_ns(time.CLOCK_MONOTONIC)


def run(args: argparse.Namespace, tamper=None) -> dict:
    """Runs the driver until ``--seconds`` or a signal. ``tamper(state,
    robot, tick)``, if given, may change each state right before it is
    published (tests/drivers/faulty_driver.py breaks the rules with it)."""
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(True))

    ports = Ports(args.instance)
    robot = Gantry((args.start[0], args.start[1]), tuple(args.object))
    state = RobotState()  # zero-initialised, reused every tick
    print(
        f"python_driver: gantry2 robot on instance '{args.instance}' at "
        f"{args.rate:g} Hz, start q = {robot.q}",
        file=sys.stderr,
        flush=True,
    )

    clock = lambda: time.clock_gettime_ns(time.CLOCK_MONOTONIC)  # noqa: E731
    period_ns = round(1e9 / args.rate)
    start_ns = clock()
    end_ns = start_ns + round(args.seconds * 1e9) if args.seconds > 0 else None
    reset_ns = round(args.reset_every * 1e9) if args.reset_every > 0 else None
    next_reset = start_ns + reset_ns if reset_ns else None
    deadline = start_ns
    ticks = late_ticks = 0
    try:
        while not stop and (end_ns is None or deadline < end_ns):
            applied_now = robot.apply(ports.newest_command())
            if next_reset is not None and deadline >= next_reset:
                robot.reset(ticks + 1)  # the seq of the state published below
                applied_now = False
                next_reset += reset_ns
            ticks += 1
            robot.fill(state, ticks, applied_now)
            if tamper is not None:
                tamper(state, robot, ticks)
            ports.publish(state)

            # Absolute deadlines; when late, skip the missed ticks (never
            # run them back to back) and count them.
            deadline += period_ns
            now = clock()
            if now < deadline:
                time.sleep((deadline - now) * 1e-9)
            else:
                behind = (now - deadline) // period_ns
                late_ticks += behind
                deadline += behind * period_ns
    finally:
        ports.close()

    return {
        "ticks": ticks,
        "commands_applied": robot.applied,
        "commands_rejected": robot.rejected,
        "commands_before_reset": robot.before_reset,
        "last_reject_reason": robot.last_reject_reason,
        "total_missed_commands": robot.total_missed,
        "late_ticks": late_ticks,
        "episodes": robot.episode + 1,
        "last_command_seq": robot.last_command_seq,
        "seconds": round((clock() - start_ns) * 1e-9, 3),
        "final_q": robot.q,
    }


def main(argv: list[str] | None = None, tamper=None) -> int:
    """The command line (``argv``, default ``sys.argv[1:]``); ``tamper`` is
    passed to ``run``."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--instance", default="default", help="ndap instance (config ipc.instance)")
    p.add_argument("--seconds", type=float, default=0.0, help="run time; 0: until SIGINT/SIGTERM")
    p.add_argument("--rate", type=float, default=1000.0, help="tick rate, Hz")
    p.add_argument(
        "--start",
        nargs=2,
        type=float,
        default=(0.256, 0.256),
        metavar=("X", "Y"),
        help="start position, m (table frame; default: the table centre)",
    )
    p.add_argument(
        "--object",
        nargs=3,
        type=float,
        default=(0.3, 0.2, 1.0),
        metavar=("X", "Y", "THETA"),
        help="the T-block's pose the tracker reports: body origin x, y (m) and angle (rad), table frame",
    )
    p.add_argument(
        "--reset-every",
        type=float,
        default=0.0,
        metavar="S",
        help="put the stage back at --start and bump `episode` every S seconds (0: never)",
    )
    p.add_argument("--wire-doc", type=Path, default=WIRE_DOC, help="docs/wire.md to check the layouts against")
    p.add_argument("--self-check", action="store_true", help="check the layouts against --wire-doc and exit")
    args = p.parse_args(argv)

    if not 1.0 <= args.rate <= 10000.0:
        p.error(f"--rate {args.rate}: must be in 1..=10000 Hz")
    for i, v in enumerate(args.start):
        if not (math.isfinite(v) and Q_MIN[i] <= v <= Q_MAX[i]):
            p.error(f"--start: axis {i} = {v} m is outside {Q_MIN[i]}..{Q_MAX[i]}")
    for name, v in zip(("X", "Y"), args.object[:2]):
        if not (math.isfinite(v) and 0.0 <= v <= TABLE_M):
            p.error(f"--object {name} = {v} m: must be on the table, 0..{TABLE_M} m")
    if not math.isfinite(args.object[2]):
        p.error(f"--object THETA = {args.object[2]}: must be a finite angle in rad")
    if not (args.reset_every == 0.0 or 0.1 <= args.reset_every <= 3600.0):
        p.error(f"--reset-every {args.reset_every}: must be 0 (never) or 0.1..=3600 s")

    if args.wire_doc.is_file():
        problems = check_layout(args.wire_doc)
        if problems:
            print(f"python_driver: the ctypes layouts differ from {args.wire_doc}:", file=sys.stderr)
            for problem in problems:
                print(f"  {problem}", file=sys.stderr)
            return 1
        if args.self_check:
            sizes = {s.__name__: ctypes.sizeof(s) for s in (RobotState, JointCommand)}
            print(json.dumps({"layout": "ok", "doc": str(args.wire_doc), "sizes": sizes}))
            return 0
    elif args.self_check:
        print(f"python_driver: --self-check needs {args.wire_doc}", file=sys.stderr)
        return 1
    else:
        print(f"python_driver: warning: {args.wire_doc} not found; layouts not checked", file=sys.stderr)

    summary = run(args, tamper)
    print(json.dumps(summary), flush=True)
    return 0



if __name__ == "__main__":
    sys.exit(main())
