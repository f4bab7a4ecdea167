#!/usr/bin/env python3
"""The example driver (daemon/examples/python_driver.py) with one rule of
docs/wire.md broken on purpose, for the tests of `ndapctl check-driver`
(tests/tests/check_driver.rs).

    faulty_driver.py --fault NAME [python_driver.py options]

Each fault is named after the check that must catch it (FAULTS below).
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import sys
import time
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[2] / "daemon" / "examples" / "python_driver.py"


def load_example():
    spec = importlib.util.spec_from_file_location("python_driver", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def object_invalid(s, robot, tick):
    # What the example sent before issue 22: no object pose.
    s.object_valid = 0


def nan_tau(s, robot, tick):
    s.tau[1] = math.nan


def bad_abi(s, robot, tick):
    s.abi_version = 2


def seq_backwards(s, robot, tick):
    # Every 500 ticks, 20 states in a row carry an older sequence number
    # (more than one, so a reader that keeps only the newest sample sees one).
    if tick % 500 < 20:
        s.seq = max(tick - 100, 1)


def realtime_stamp(s, robot, tick):
    s.stamp_ns = time.time_ns()  # CLOCK_REALTIME, not CLOCK_MONOTONIC


def y_flip(s, robot, tick):
    # The gym-pusht pixel frame taken as image rows: y flipped. The table
    # frame has no flip (docs/frames.md).
    s.ee_xy[1] = 0.512 - s.q[1]


def object_mm(s, robot, tick):
    for i in range(2):
        s.object_pose[i] *= 1000.0  # mm instead of m


def every(seconds):
    """True once per `seconds` of CLOCK_MONOTONIC (wall time, not ticks:
    a driver on a loaded machine runs fewer ticks than its rate)."""
    state = {"next": time.monotonic() + seconds}

    def due():
        now = time.monotonic()
        if now < state["next"]:
            return False
        state["next"] = now + seconds
        return True

    return due


_move_now = every(0.5)


def silent_reset(s, robot, tick):
    # Every 0.5 s the stage is put 250 mm elsewhere (or back) without a new
    # `episode`.
    if _move_now():
        away = robot.q[0] == robot.start[0]
        robot.q = [robot.start[0] + (0.25 if away else 0.0), robot.start[1]]
    for i in range(2):
        s.q[i] = s.ee_xy[i] = robot.q[i]


_stall_now = every(1.0)


def stall(s, robot, tick):
    # A 120 ms hiccup every second: longer than ndapd's 50 ms stale window.
    if _stall_now():
        time.sleep(0.12)


FAULTS = {
    "object_never_valid": object_invalid,
    "not_finite": nan_tau,
    "abi_version": bad_abi,
    "seq_regressed": seq_backwards,
    "stamp_not_monotonic_clock": realtime_stamp,
    "ee_xy_not_fk": y_flip,
    "object_outside_table": object_mm,
    "teleport_without_episode": silent_reset,
    "stale_gap": stall,
}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], add_help=False)
    p.add_argument("--fault", required=True, choices=sorted(FAULTS))
    ours, rest = p.parse_known_args()
    if "--start" not in rest:
        # Off the table's centre, where a flipped y would go unseen.
        rest += ["--start", "0.1", "0.15"]
    return load_example().main(rest, FAULTS[ours.fault])


if __name__ == "__main__":
    sys.exit(main())
