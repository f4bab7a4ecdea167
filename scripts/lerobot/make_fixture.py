#!/usr/bin/env python3
"""Writes the LeRobot parity fixtures of `ndap import lerobot`.

Run once, by hand, when LeRobot's format or the fixture's contents change
(CI never runs it: it needs torch). From the repository root:

    python3 -m venv /work/venv-lerobot
    /work/venv-lerobot/bin/pip install lerobot==0.4.4
    HF_HUB_OFFLINE=1 /work/venv-lerobot/bin/python scripts/lerobot/make_fixture.py \
        --out models/tests/fixtures/lerobot

It builds a tiny state-only LeRobot DiffusionPolicy with Push-T's
observation layout (`observation.state` = pusher x, y; `observation.
environment_state` = the block's 9 keypoints; actions = pusher targets;
n_obs_steps 2, horizon 16, n_action_steps 8) and `down_dims` (8, 16, 32),
perturbs every parameter (so GroupNorm scales, biases and every FiLM column
matter), and saves:

- `OUT/ckpt/`: the checkpoint exactly as LeRobot writes it
  (`policy.save_pretrained` and the pre/post-processors' `save_pretrained`,
  with min/max statistics one of whose dimensions is constant, to exercise
  LeRobot's constant-dimension rule);
- `OUT/parity.json`: raw observations → LeRobot's normalised global
  conditioning; U-Net outputs at several timesteps; a full DDIM chain from
  fixed initial noise (normalised actions, and the post-processor's raw
  actions).

Everything is computed by LeRobot's own modules (its pre-processor, its
`_prepare_global_conditioning`, its U-Net, its diffusers scheduler); the
Rust tests (`models/tests/lerobot_import.rs`) compare ndap against these
numbers without torch. Nothing here downloads anything.
"""

import argparse
import json
import os
import shutil
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import torch  # noqa: E402

import lerobot  # noqa: E402
from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature  # noqa: E402
from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig  # noqa: E402
from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy  # noqa: E402
from lerobot.policies.factory import make_pre_post_processors  # noqa: E402

STATE = "observation.state"
ENV = "observation.environment_state"
ACTION = "action"


def tolist(t):
    return t.detach().to(torch.float32).reshape(-1).tolist()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seed", type=int, default=23)
    args = ap.parse_args()
    torch.manual_seed(args.seed)

    cfg = DiffusionConfig(
        input_features={
            STATE: PolicyFeature(type=FeatureType.STATE, shape=(2,)),
            ENV: PolicyFeature(type=FeatureType.ENV, shape=(18,)),
        },
        output_features={ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(2,))},
        normalization_mapping={
            "VISUAL": NormalizationMode.MEAN_STD,
            "STATE": NormalizationMode.MIN_MAX,
            "ENV": NormalizationMode.MIN_MAX,
            "ACTION": NormalizationMode.MIN_MAX,
        },
        n_obs_steps=2,
        horizon=16,
        n_action_steps=8,
        down_dims=(8, 16, 32),
        kernel_size=5,
        n_groups=8,
        diffusion_step_embed_dim=16,
        noise_scheduler_type="DDIM",
        num_train_timesteps=100,
        num_inference_steps=10,
        device="cpu",
        push_to_hub=False,
    )
    policy = DiffusionPolicy(cfg)
    policy.eval()
    with torch.no_grad():
        for name, p in policy.named_parameters():
            # GroupNorm starts at scale 1, bias 0 and several biases at 0: move
            # every parameter so a mis-mapped one shows in the outputs.
            p.add_(0.1 * torch.randn_like(p))

    # Statistics in Push-T's units (mm); environment dimension 5 is constant.
    s_min = torch.tensor([40.0, 35.0])
    s_max = torch.tensor([480.0, 470.0])
    e_min = torch.linspace(20.0, 120.0, 18)
    e_max = e_min + torch.linspace(300.0, 400.0, 18)
    e_max[5] = e_min[5]
    a_min = torch.tensor([30.0, 25.0])
    a_max = torch.tensor([490.0, 480.0])
    stats = {
        STATE: {"min": s_min, "max": s_max},
        ENV: {"min": e_min, "max": e_max},
        ACTION: {"min": a_min, "max": a_max},
    }
    pre, post = make_pre_post_processors(policy_cfg=cfg, dataset_stats=stats)

    ckpt = args.out / "ckpt"
    if ckpt.exists():
        shutil.rmtree(ckpt)
    ckpt.mkdir(parents=True)
    policy.save_pretrained(ckpt)
    pre.save_pretrained(ckpt)
    post.save_pretrained(ckpt)

    # Raw observations (n_obs_steps × feature), oldest first; the constant
    # dimension sits at its value, as it does in any data it was fitted on.
    cases = []
    for k in range(3):
        st = s_min + (s_max - s_min) * torch.rand(2, 2)
        en = e_min + (e_max - e_min) * torch.rand(2, 18)
        en[:, 5] = e_min[5]
        cases.append((st, en))

    diff = policy.diffusion
    unet_cases = []
    cond_cases = []
    chain = None
    with torch.no_grad():
        for ci, (st, en) in enumerate(cases):
            batch = pre({STATE: st.unsqueeze(0), ENV: en.unsqueeze(0)})
            # The pre-processor adds no batch dim to an already batched
            # window; the model wants [B, n_obs, D].
            gc = diff._prepare_global_conditioning(
                {STATE: batch[STATE].reshape(1, 2, 2), ENV: batch[ENV].reshape(1, 2, 18)}
            )
            cond_cases.append(
                {
                    "state": tolist(st),
                    "environment_state": tolist(en),
                    "state_normalized": tolist(batch[STATE]),
                    "environment_state_normalized": tolist(batch[ENV]),
                    "global_cond": tolist(gc),
                }
            )
            for t in [0, 7, 42, 99]:
                x = torch.randn(1, 16, 2)
                out = diff.unet(x, torch.tensor([t]), global_cond=gc)
                unet_cases.append(
                    {
                        "cond_case": ci,
                        "timestep": t,
                        "sample": tolist(x),
                        "output": tolist(out),
                    }
                )
            if ci == 0:
                sched = diff.noise_scheduler
                sched.set_timesteps(diff.num_inference_steps)
                noise = torch.randn(1, 16, 2)
                x = noise.clone()
                for t in sched.timesteps:
                    eps = diff.unet(x, torch.full((1,), t, dtype=torch.long), global_cond=gc)
                    x = sched.step(eps, t, x).prev_sample
                # LeRobot's own sampling loop from the same noise.
                x2 = diff.conditional_sample(1, global_cond=gc, noise=noise.clone())
                assert torch.equal(x2, x), "explicit loop != conditional_sample"
                raw = post(x.clone())
                raw = raw[ACTION] if isinstance(raw, dict) else raw
                chain = {
                    "cond_case": ci,
                    "timesteps": [int(t) for t in sched.timesteps],
                    "noise": tolist(noise),
                    "sample": tolist(x),
                    "actions_raw": tolist(raw),
                }

    out = {
        "generator": "scripts/lerobot/make_fixture.py",
        "lerobot_version": lerobot.__version__,
        "torch_version": torch.__version__,
        "seed": args.seed,
        "horizon": 16,
        "action_dim": 2,
        "n_obs_steps": 2,
        "cond": cond_cases,
        "unet": unet_cases,
        "ddim_chain": chain,
    }
    (args.out / "parity.json").write_text(json.dumps(out, indent=1) + "\n")
    total = sum(f.stat().st_size for f in args.out.rglob("*") if f.is_file())
    print(f"wrote {args.out} ({total} bytes)")


if __name__ == "__main__":
    main()
