"""Record seeded open-loop Push-T rollouts from the reference environment (gym-pusht).

The recorded file is the ground truth for `cargo run --release -p ndap-sim
--example fidelity -- PATH.json`, which replays the recorded pusher (agent)
path through ndap's rapier2d world and compares the block poses.

Install the reference (a virtualenv keeps it off the system Python):

    python3 -m venv /tmp/pusht-venv
    /tmp/pusht-venv/bin/pip install gym-pusht==0.1.8

(gym-pusht 0.1.8 pulls pymunk 6.x, pygame, shapely, opencv-python, gymnasium.)

Regenerate the two shipped files (seeds 0-29, used while tuning, and the
held-out seeds 1000-1029, used only to check the tuned parameters):

    /tmp/pusht-venv/bin/python sim-harness/fidelity/reference_rollouts.py \
        --out sim-harness/fidelity/reference_rollouts.json
    /tmp/pusht-venv/bin/python sim-harness/fidelity/reference_rollouts.py \
        --first-seed 1000 --out sim-harness/fidelity/reference_rollouts_heldout.json

What is recorded, per trajectory (units: mm, rad, s, exactly the reference's):
- `actions`: the 10 Hz open-loop target positions given to `env.step`;
- `agent`: the agent (pusher) position after every 10 ms physics substep,
  index 0 being the state right after `reset` (t = 0), index k at t = k * 10 ms;
- `block`: the block pose (body origin x, y, raw pymunk angle) at the same
  instants; the fidelity example reads t = 0, 1 s and 3 s, and can plot more.

The substeps are observed by wrapping the env's own `space.step`, so the
reference's PD loop (`acc = 100 (target - pos) + 20 (0 - vel)`, 10 substeps
per action) runs unmodified.

Trajectory design, by `seed % 3`:
- 0, `straight`: the block pose is drawn like the reference's reset (inside
  the table, uniform angle), the agent starts just outside the block, and the
  actions sweep a straight line through a point near the block's centre of
  gravity at 60-160 mm/s, with a lateral offset of up to 35 mm (so that
  pushes also rotate the block and the pusher slides round corners) and 3 mm
  action noise;
- 1, `turn`: the same, turning by 30-70 degrees at t = 1.5 s, so the pusher
  also slides along the block's edges;
- 2, `wall`: the block starts 70-100 mm (centre of gravity to wall face) from
  a random wall and is pushed towards it, so block-wall contact is exercised.
Targets are clipped to [55, 457] mm: the pusher then always stays more than
30 mm (the T's thinnest part) from the walls' faces, so it can never pin the
block against a wall (a kinematic squeeze that no two engines resolve alike).
Every trajectory must touch the block before t = 0.6 s, otherwise the
sub-seed is redrawn (and recorded).
"""

import argparse
import json
import math

import gymnasium as gym
import gym_pusht  # noqa: F401  (registers gym_pusht/PushT-v0)
import numpy as np
import pymunk
import shapely.geometry as sg

DT = 0.01
CONTROL_HZ = 10
SUBSTEPS = int(1 / (DT * CONTROL_HZ))
AGENT_RADIUS = 15.0


def block_geometry(block) -> sg.MultiPolygon:
    polys = []
    for shape in block.shapes:
        verts = [tuple(block.local_to_world(v)) for v in shape.get_vertices()]
        polys.append(sg.Polygon(verts))
    return sg.MultiPolygon(polys)


TARGET_MIN, TARGET_MAX = 55.0, 457.0


def make_actions(rng, agent0, cog, seconds, turn):
    """Open-loop 10 Hz targets along a line from agent0 past the block."""
    agent0 = np.asarray(agent0, dtype=float)
    to_cog = np.asarray(cog, dtype=float) - agent0
    d = to_cog / np.linalg.norm(to_cog)
    perp = np.array([-d[1], d[0]])
    aim = np.asarray(cog) + rng.uniform(-35.0, 35.0) * perp
    d = (aim - agent0) / np.linalg.norm(aim - agent0)
    speed = rng.uniform(60.0, 160.0)
    turn_angle = math.radians(rng.uniform(30.0, 70.0)) * (1 if rng.random() < 0.5 else -1)
    n = int(round(seconds * CONTROL_HZ))
    actions = []
    pos = agent0.copy()
    for k in range(n):
        t = (k + 1) / CONTROL_HZ
        if turn and abs(t - 1.5) < 1e-9:
            c, s = math.cos(turn_angle), math.sin(turn_angle)
            d = np.array([c * d[0] - s * d[1], s * d[0] + c * d[1]])
        pos = pos + d * speed / CONTROL_HZ
        target = pos + rng.normal(0.0, 3.0, size=2)
        actions.append(np.clip(target, TARGET_MIN, TARGET_MAX))
    return actions


def rollout(seed: int, seconds: float):
    env = gym.make("gym_pusht/PushT-v0", obs_type="state")
    u = env.unwrapped
    for sub in range(100):
        rng = np.random.default_rng([seed, sub])
        kind = ("straight", "turn", "wall")[seed % 3]
        wall = int(rng.integers(4))  # 0 left, 1 right, 2 bottom, 3 top
        if kind == "wall":
            # Place the centre of gravity 70-100 mm from the wall's face (7 or 504 mm),
            # anywhere along it; the body origin is 45 mm from the CoG.
            gap = rng.uniform(70.0, 100.0)
            along = rng.uniform(150.0, 362.0)
            th = rng.uniform(-math.pi, math.pi)
            face = 7.0 + gap if wall in (0, 2) else 504.0 - gap
            cx, cy = (face, along) if wall < 2 else (along, face)
            # Origin = CoG - R(th) (0, 45).
            block_state = [cx + 45.0 * math.sin(th), cy - 45.0 * math.cos(th), th]
        else:
            block_state = [rng.uniform(150.0, 362.0), rng.uniform(150.0, 362.0), rng.uniform(-math.pi, math.pi)]
        # First reset with a far-away agent only to learn the block's actual pose: the
        # reference sets the position before the angle, and the angle rotates the body
        # about its centre of gravity (0, 45), so the pose it ends up with differs from
        # the one requested.
        env.reset(seed=seed, options={"reset_to_state": [20.0, 20.0] + block_state})
        geom = block_geometry(u.block)
        cog = tuple(u.block.local_to_world(u.block.center_of_gravity))
        if kind == "wall":
            # Start on the side away from the wall, so the push goes into it.
            away = (math.pi, 0.0, 1.5 * math.pi, 0.5 * math.pi)[wall]
            phi = away + rng.uniform(-0.5, 0.5)
        else:
            phi = rng.uniform(0.0, 2.0 * math.pi)
        r = rng.uniform(80.0, 100.0)
        agent0 = None
        while r < 200.0:
            p = (cog[0] + r * math.cos(phi), cog[1] + r * math.sin(phi))
            if geom.distance(sg.Point(p)) > AGENT_RADIUS + 2.0:
                agent0 = p
                break
            r += 2.0
        if agent0 is None or not all(TARGET_MIN <= c <= TARGET_MAX for c in agent0):
            continue
        env.reset(seed=seed, options={"reset_to_state": list(agent0) + block_state})
        actions = make_actions(rng, agent0, cog, seconds, kind == "turn")

        agent, block, contact = [], [], []

        def record():
            # Rounded to 1 nm and 1 nrad: far below any error we measure, and
            # it keeps the shipped JSON small.
            agent.append([round(float(u.agent.position.x), 6), round(float(u.agent.position.y), 6)])
            block.append(
                [round(float(u.block.position.x), 6), round(float(u.block.position.y), 6), round(float(u.block.angle), 9)]
            )

        record()
        orig_step = u.space.step

        def hooked_step(dt, _orig=orig_step):
            _orig(dt)
            record()

        u.space.step = hooked_step
        first_contact = None
        for k, a in enumerate(actions):
            _, _, _, _, info = env.step(np.asarray(a, dtype=np.float64))
            contact.append(int(info["n_contacts"]))
            if first_contact is None and info["n_contacts"] > 0:
                first_contact = k / CONTROL_HZ
        env.close()
        if first_contact is None or first_contact > 0.6:
            env = gym.make("gym_pusht/PushT-v0", obs_type="state")
            u = env.unwrapped
            continue
        assert len(agent) == len(actions) * SUBSTEPS + 1
        return {
            "seed": seed,
            "sub_seed": sub,
            "kind": kind,
            "first_contact_s": first_contact,
            "actions": [[round(float(x), 6), round(float(y), 6)] for x, y in actions],
            "contacts_per_action": contact,
            "agent": agent,
            "block": block,
        }
    raise RuntimeError(f"seed {seed}: no contacting trajectory found")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, help="output JSON path")
    ap.add_argument("--n", type=int, default=30, help="number of trajectories (>= 20)")
    ap.add_argument("--first-seed", type=int, default=0, help="seeds are first-seed .. first-seed + n - 1")
    ap.add_argument("--seconds", type=float, default=3.0)
    args = ap.parse_args()
    trajs = [rollout(seed, args.seconds) for seed in range(args.first_seed, args.first_seed + args.n)]
    out = {
        "reference": f"gym-pusht (pymunk {pymunk.version})",
        "units": {"length": "mm", "angle": "rad", "time": "s"},
        "dt": DT,
        "control_hz": CONTROL_HZ,
        "agent_radius": AGENT_RADIUS,
        "trajectories": trajs,
    }
    with open(args.out, "w") as f:
        json.dump(out, f, separators=(",", ":"))
    moved = [
        math.hypot(t["block"][-1][0] - t["block"][0][0], t["block"][-1][1] - t["block"][0][1]) for t in trajs
    ]
    print(f"wrote {len(trajs)} trajectories to {args.out}; block displacement at {args.seconds} s: "
          f"median {np.median(moved):.1f} mm, min {min(moved):.1f} mm, max {max(moved):.1f} mm")


if __name__ == "__main__":
    main()
