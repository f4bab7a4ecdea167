#!/usr/bin/env python3
"""The Python half of `ndap export lerobot` (docs/lerobot.md).

`ndap export lerobot --data DEMOS --out DIR` converts ndap's demonstrations
to LeRobot's Push-T state features (in Rust) and runs this script with
`--input DOC.json --out DIR`; the script writes the dataset with LeRobot's
own writer (`LeRobotDataset.create`, `add_frame`, `save_episode`), so the
on-disk layout is whatever the installed LeRobot writes. It needs a Python
with `lerobot` installed (tested with lerobot 0.4.4) and downloads nothing.

DOC.json: {"repo_id", "fps", "source", "features": {name: {"dtype",
"shape", "names", "description"}}, "episodes": [{"task", "seed",
"success", "state": [[x, y]...], "environment_state": [[18 floats]...],
"action": [[x, y]...]}]}.

The features' descriptions (units and frames) are kept in
`meta/info.json` next to LeRobot's own fields.
"""

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402

KEYS = ("observation.state", "observation.environment_state", "action")
DOC_KEY = {
    "observation.state": "state",
    "observation.environment_state": "environment_state",
    "action": "action",
}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--input", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    doc = json.loads(args.input.read_text())

    features = {}
    for k in KEYS:
        f = doc["features"][k]
        features[k] = {"dtype": f["dtype"], "shape": tuple(f["shape"]), "names": f["names"]}
    ds = LeRobotDataset.create(
        repo_id=doc["repo_id"],
        fps=int(doc["fps"]),
        root=args.out,
        features=features,
        use_videos=False,
    )
    for i, ep in enumerate(doc["episodes"]):
        n = len(ep["action"])
        if not (len(ep["state"]) == len(ep["environment_state"]) == n) or n == 0:
            sys.exit(f"{args.input}: episode {i}: state/environment_state/action lengths differ or are 0")
        for t in range(n):
            frame = {k: np.asarray(ep[DOC_KEY[k]][t], dtype=np.float32) for k in KEYS}
            frame["task"] = ep["task"]
            ds.add_frame(frame)
        ds.save_episode()
    if hasattr(ds, "finalize"):
        ds.finalize()

    # Units and frames next to LeRobot's own feature fields.
    info_path = args.out / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    for k in KEYS:
        info["features"][k]["description"] = doc["features"][k]["description"]
    info["ndap_source"] = doc["source"]
    info_path.write_text(json.dumps(info, indent=4) + "\n")
    print(f"{args.out}: {len(doc['episodes'])} episodes written by lerobot")


if __name__ == "__main__":
    main()
