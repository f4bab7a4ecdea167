#!/usr/bin/env python3
"""Reads a LeRobot dataset back with LeRobot and prints it as JSON.

Used by the export round-trip test (`tools/tests/lerobot_export.rs`):

    python3 scripts/lerobot/read_dataset.py --root DIR --repo-id ID

prints {"fps", "info_features", "tasks", "frames": [{"episode_index",
"frame_index", "timestamp", "task", "observation.state",
"observation.environment_state", "action"}...], "window": {...}} where
`window` is frame 1 loaded again with `delta_timestamps` (the two-step
observation window and the 16-step action horizon diffusion policies
train on), proving the dataset also loads the way LeRobot's trainer reads
it. Needs `lerobot`; downloads nothing.
"""

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402

KEYS = ("observation.state", "observation.environment_state", "action")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", type=Path, required=True)
    ap.add_argument("--repo-id", required=True)
    args = ap.parse_args()
    ds = LeRobotDataset(args.repo_id, root=args.root)
    frames = []
    for i in range(len(ds)):
        item = ds[i]
        frames.append(
            {
                "episode_index": int(item["episode_index"]),
                "frame_index": int(item["frame_index"]),
                "timestamp": float(item["timestamp"]),
                "task": item["task"],
                **{k: item[k].reshape(-1).tolist() for k in KEYS},
            }
        )
    dt = 1.0 / ds.fps
    win = LeRobotDataset(
        args.repo_id,
        root=args.root,
        delta_timestamps={
            "observation.state": [-dt, 0.0],
            "observation.environment_state": [-dt, 0.0],
            "action": [k * dt for k in range(-1, 15)],
        },
    )
    w = win[1]
    info = json.loads((args.root / "meta" / "info.json").read_text())
    print(
        json.dumps(
            {
                "fps": ds.fps,
                "info_features": info["features"],
                "tasks": sorted({f["task"] for f in frames}),
                "frames": frames,
                "window": {
                    "observation.state": list(w["observation.state"].shape),
                    "action": list(w["action"].shape),
                    "action_is_pad": w["action_is_pad"].tolist(),
                    "state_values": w["observation.state"].reshape(-1).tolist(),
                },
            }
        )
    )


if __name__ == "__main__":
    main()
