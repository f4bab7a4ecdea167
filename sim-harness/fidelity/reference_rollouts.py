"""Record seeded open-loop Push-T rollouts from the reference environment (gym-pusht).

The recorded file is the ground truth for `cargo run --release -p ndap-sim
--example fidelity -- PATH.json`, which replays the recorded pusher (agent)
path through ndap's rapier2d world and compares the block poses.

Install the reference (a virtualenv keeps it off the system Python):

    python3 -m venv /tmp/pusht-venv
    /tmp/pusht-venv/bin/pip install gym-pusht==0.1.8

(gym-pusht 0.1.8 pulls pymunk 6.x, pygame, shapely, opencv-python, gymnasium.)

Regenerate the shipped file:

    /tmp/pusht-venv/bin/python sim-harness/fidelity/reference_rollouts.py \
        --out sim-harness/fidelity/reference_rollouts.json

What is recorded, per trajectory (units: mm, rad, s, exactly the reference's):
- `actions`: the 10 Hz open-loop target positions given to `env.step`;
- `agent`: the agent (pusher) position after every 10 ms physics substep,
  index 0 being the state right after `reset` (t = 0), index k at t = k * 10 ms;
- `block`: the block pose (body origin x, y, raw pymunk angle) at the same
  instants; the fidelity example reads t = 0, 1 s and 3 s, and can plot more.

The substeps are observed by wrapping the env's own `space.step`, so the
reference's PD loop (`acc = 100 (target - pos) + 20 (0 - vel)`, 10 substeps
per action) runs unmodified.

Trajectory design: the block pose is drawn like the reference's reset
(position away from the walls, uniform angle), the agent starts just outside
the block, and the actions sweep a straight line through a point near the
block's centre of gravity at 60-160 mm/s, with a lateral offset (so that
pushes also rotate the block) and 3 mm action noise. Odd seeds turn by
30-70 degrees at t = 1.5 s so the pusher also slides along the block.
Every trajectory must touch the block before t = 0.6 s, otherwise its seed
is redrawn (the sub-seed is recorded).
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
        actions.append(np.clip(target, 0.0, 512.0))
    return actions


def rollout(seed: int, seconds: float):
    env = gym.make("gym_pusht/PushT-v0", obs_type="state")
    u = env.unwrapped
    for sub in range(100):
        rng = np.random.default_rng([seed, sub])
        block_state = [rng.uniform(150.0, 362.0), rng.uniform(150.0, 362.0), rng.uniform(-math.pi, math.pi)]
        # First reset with a far-away agent only to learn the block's actual pose: the
        # reference sets the position before the angle, and the angle rotates the body
        # about its centre of gravity (0, 45), so the pose it ends up with differs from
        # the one requested.
        env.reset(seed=seed, options={"reset_to_state": [20.0, 20.0] + block_state})
        geom = block_geometry(u.block)
        cog = tuple(u.block.local_to_world(u.block.center_of_gravity))
        phi = rng.uniform(0.0, 2.0 * math.pi)
        r = rng.uniform(80.0, 100.0)
        agent0 = None
        while r < 200.0:
            p = (cog[0] + r * math.cos(phi), cog[1] + r * math.sin(phi))
            if geom.distance(sg.Point(p)) > AGENT_RADIUS + 2.0:
                agent0 = p
                break
            r += 2.0
        if agent0 is None or not (30.0 < agent0[0] < 482.0 and 30.0 < agent0[1] < 482.0):
            continue
        env.reset(seed=seed, options={"reset_to_state": list(agent0) + block_state})
        turn = seed % 2 == 1
        actions = make_actions(rng, agent0, cog, seconds, turn)

        agent, block, contact = [], [], []

        def record():
            agent.append([float(u.agent.position.x), float(u.agent.position.y)])
            block.append([float(u.block.position.x), float(u.block.position.y), float(u.block.angle)])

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
            "kind": "turn" if turn else "straight",
            "first_contact_s": first_contact,
            "actions": [[float(x), float(y)] for x, y in actions],
            "contacts_per_action": contact,
            "agent": agent,
            "block": block,
        }
    raise RuntimeError(f"seed {seed}: no contacting trajectory found")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, help="output JSON path")
    ap.add_argument("--n", type=int, default=24, help="number of trajectories (>= 20)")
    ap.add_argument("--seconds", type=float, default=3.0)
    args = ap.parse_args()
    trajs = [rollout(seed, args.seconds) for seed in range(args.n)]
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
