"""How deep a TD3 run's actor sits in tanh's tails, and how steep its critic is (a script).

For states drawn from the run's saved replay buffer, and each checkpoint asked for:
the actor's output before its tanh, u, and the slope of the first critic in the
action at the actor's action, |dQ1/da|. A large |u| means tanh'(u) ~ 0: the critic's
gradient no longer reaches the actor's weights. The slope sizes a penalty on u
(policies/training.py, add_pre_tanh_penalty).

    python -m flipperctl.tools.critic_slope --run runs/td3pen_mixed_s2 --steps 25000 50000 150000
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
from pathlib import Path

import numpy as np


def measure(run: Path, steps: list[int], states: int = 4096, seed: int = 0) -> list[dict]:
    import torch
    from stable_baselines3 import TD3

    from ..policies.evaluation import TANH_FLAT
    from ..policies.training import actor_pre_tanh, checkpoint_files

    buffers = sorted((run / "checkpoints").glob("replay_buffer_*_steps.pkl"))
    if not buffers:
        raise FileNotFoundError(f"no replay buffer in {run / 'checkpoints'} (TD3 runs keep the newest)")
    with open(buffers[-1], "rb") as f:
        rb = pickle.load(f)  # a file this package's training wrote, not one from elsewhere
    filled = rb.buffer_size if rb.full else rb.pos
    obs_raw = rb.observations[np.random.default_rng(seed).integers(0, filled, states), 0]
    rows = []
    for step in steps:
        model_file, stats_file = checkpoint_files(run, step)
        if not model_file.exists():
            raise FileNotFoundError(f"no checkpoint {model_file}")
        model = TD3.load(str(model_file), device="cpu")
        obs = obs_raw
        if stats_file.exists():
            with open(stats_file, "rb") as f:
                obs = pickle.load(f).normalize_obs(obs_raw)
        obs = torch.as_tensor(obs, dtype=torch.float32)
        with torch.no_grad():
            u = actor_pre_tanh(model, obs)
        action = torch.tanh(u).requires_grad_(True)
        slope = torch.autograd.grad(model.critic.q1_forward(obs, action).sum(), action)[0].abs()
        rows.append({
            "step": step,
            "pre_tanh_abs_median": round(float(u.abs().median()), 3),
            "pre_tanh_abs_mean": round(float(u.abs().mean()), 3),
            "flat_share": round(float((1.0 - torch.tanh(u) ** 2 < TANH_FLAT).float().mean()), 3),
            "slope_median": round(float(slope.median()), 4),
            "slope_p90": round(float(slope.quantile(0.9)), 4),
        })
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, type=Path, help="a TD3 run directory (flipper train --out)")
    ap.add_argument("--steps", required=True, type=int, nargs="+", help="checkpoint steps")
    ap.add_argument("--states", type=int, default=4096)
    ap.add_argument("--json", type=Path, help="also write the rows here")
    args = ap.parse_args(argv)
    try:
        rows = measure(args.run, args.steps, args.states)
    except FileNotFoundError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print("| step | median abs u | mean abs u | share tanh' < 0.01 | median abs dQ/da | 90th pct abs dQ/da |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['step']} | {r['pre_tanh_abs_median']} | {r['pre_tanh_abs_mean']} | {r['flat_share']:.0%} | {r['slope_median']} | {r['slope_p90']} |")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
