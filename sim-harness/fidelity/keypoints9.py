"""Recompute diffusion_policy's 9 low-dim Push-T block keypoints (body frame, mm).

diffusion_policy's `PushTKeypointsEnv` (real-stanford/diffusion_policy,
`diffusion_policy/env/pusht/pymunk_keypoint_manager.py`,
`PymunkKeypointManager.create_from_pusht_env(env, n_block_kps=9, seed=0)`)
does not hard-code its keypoints; it derives them once, at start-up:

1. render the T-block alone at pose (256, 300, 0) on a white 512x512 pygame
   surface with the pymunk debug-draw options (filled polygons plus a 2 px fat
   outline, so the mask is the T grown by about 2 px);
2. take every non-white pixel centre (x, y) and express it in the block's body
   frame (subtract (256, 300));
3. with `rng = np.random.default_rng(0)`, pick a start pixel with
   `rng.choice(n_pixels)`, run 9-point farthest-point sampling, and add
   `rng.uniform(0, 1, size=(9, 2))`.

This script re-runs that procedure with gym-pusht's renderer (its
`pymunk_override.DrawOptions` draws exactly like diffusion_policy's) and
prints the 9 points as a Rust array for `ndap_rt::task::pusht::KEYPOINTS9_LOCAL`.
The algorithm is re-implemented here (it is a few lines of numpy), not copied.

    python3 -m venv /tmp/pusht-venv
    /tmp/pusht-venv/bin/pip install gym-pusht==0.1.8
    /tmp/pusht-venv/bin/python sim-harness/fidelity/keypoints9.py
"""

import numpy as np
import pygame
import pymunk
from gym_pusht.envs.pusht import PushTEnv
from gym_pusht.envs.pymunk_override import DrawOptions


def render_mask() -> np.ndarray:
    space = pymunk.Space()
    PushTEnv.add_tee(space, (256, 300), 0)
    screen = pygame.Surface((512, 512))
    screen.fill(pygame.Color("white"))
    space.debug_draw(DrawOptions(screen))
    img = np.uint8(pygame.surfarray.array3d(screen).transpose(1, 0, 2))  # (row=y, col=x, rgb)
    return (img != np.array([255, 255, 255], dtype=np.uint8)).any(axis=-1)


def main() -> None:
    mask = render_mask()
    rows, cols = np.nonzero(mask)  # row-major order, as boolean indexing yields it
    local = np.stack([cols - 256.0, rows - 300.0], axis=1)
    rng = np.random.default_rng(seed=0)
    chosen = [local[rng.choice(len(local))]]
    for _ in range(8):
        d = np.linalg.norm(local[:, None, :] - np.array(chosen)[None, :, :], axis=-1).min(axis=1)
        chosen.append(local[np.argmax(d)])
    kps = np.array(chosen) + rng.uniform(0, 1, size=(9, 2))
    print(f"# {len(local)} mask pixels, pygame {pygame.version.ver}")
    for x, y in kps:
        print(f"    [{float(x)!r}, {float(y)!r}],")


if __name__ == "__main__":
    main()
