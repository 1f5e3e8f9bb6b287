"""Size of an A2C run's residual and of its gSDE exploration noise at each checkpoint.

States: the belly-push baseline's own (zero residual) on 6 nominal mixed courses; each
checkpoint sees them through its own observation normalisation. Prints, per checkpoint,
the mean |network output| (before the residual's 0.4 scale) and the median noise std per action.
usage: python docs/candidates/twentieth/sizes.py RUN_DIR (checkpoints and the final model)
"""
import sys
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import A2C
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from flipperctl.policies.rewards import RewardConfig
from flipperctl.policies.training import make_env_fn

run = Path(sys.argv[1])
fns = [make_env_fn("Flipper-Mixed-v0", 90000, 0, RewardConfig(preset="dense", gamma=0.99), {}, residual_scale=0.4, belly_push=True)]
env = DummyVecEnv(fns)
states = []
for episode in range(6):
    obs = env.reset()
    for _ in range(600):
        obs, _, done, _ = env.step(np.zeros((1, 5), np.float32))
        states.append(obs[0])
        if done[0]:
            break
states = np.array(states)
checkpoints = sorted((run / "checkpoints").glob("model_*_steps.zip"), key=lambda p: int(p.stem.split("_")[1]))
models = [(f.stem.split("_")[1], f, run / "checkpoints" / f"vecnormalize_{f.stem.split('_')[1]}_steps.pkl") for f in checkpoints]
if (run / "final_model.zip").exists():
    models.append(("final", run / "final_model.zip", run / "final_vecnormalize.pkl"))
for steps, model_file, stats in models:
    norm = VecNormalize.load(str(stats), env)  # only its statistics are used: the one env serves every checkpoint
    model = A2C.load(str(model_file), device="cpu")
    x = torch.as_tensor(norm.normalize_obs(states), dtype=torch.float32)
    with torch.no_grad():
        dist = model.policy.get_distribution(x).distribution
    mean, std = dist.mean.numpy(), dist.stddev.numpy()
    print(f"{steps:>8} steps: mean |output| {np.abs(np.clip(mean, -1, 1)).mean():.3f}, noise std median {np.median(std):.3f} (per action {np.median(std, axis=0).round(3)})")
