"""How long one TD3 gradient step takes on this machine, per torch thread count.

On a small machine the learner's gradient steps, not the simulator, set the pace of TD3
training: the environments wait on them. This times ``TD3.train`` alone on random
transitions with the shipped TD3's sizes, read from policies/shipped/td3_mixed (observation
and action sizes, hidden width, batch), so the figure is the learner's. ``--width`` times
other widths (two hidden layers of that width).

    flipper bench learner --threads 1 2 --steps 200   # records benchmarks/learner.json
    python -m flipperctl.policies.learning.learner_benchmark --threads 1 --width 256 128   # prints only
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np


def shipped_sizes() -> dict:
    """The shipped TD3's observation and action sizes, hidden width and batch (its export and the
    training config its training.json records)."""
    import json

    from ..runtime.exported import load_policy, policy_path

    policy = load_policy(policy_path("shipped-td3"))
    hyper = json.loads((policy_path("shipped-td3") / "training.json").read_text())["config"]["hyperparams"]
    return {"obs_dim": policy.obs_size, "act_dim": len(policy.action_low),
            "width": int(hyper["policy_kwargs"]["net_arch"][0]), "batch": int(hyper["batch_size"])}


def time_gradient_steps(threads: int, steps: int, *, obs_dim: int, act_dim: int, width: int, batch: int,
                        repeats: int = 3) -> list[float]:
    """Milliseconds per gradient step, one figure per repeat (main passes the shipped TD3's sizes)."""
    import gymnasium as gym
    import torch
    from stable_baselines3 import TD3
    from stable_baselines3.common.logger import configure

    torch.set_num_threads(threads)
    obs_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
    act_space = gym.spaces.Box(-1.0, 1.0, (act_dim,), np.float32)

    class Blank(gym.Env):
        observation_space, action_space = obs_space, act_space

        def reset(self, seed=None, options=None):
            return np.zeros(obs_dim, np.float32), {}

        def step(self, action):
            return np.zeros(obs_dim, np.float32), 0.0, False, False, {}

    model = TD3("MlpPolicy", Blank(), device="cpu", seed=0, batch_size=batch, buffer_size=5000, learning_starts=0,
                policy_kwargs={"net_arch": [width, width]})
    model.set_logger(configure(None, []))
    rng = np.random.default_rng(0)
    for _ in range(3000):
        model.replay_buffer.add(rng.normal(size=(1, obs_dim)), rng.normal(size=(1, obs_dim)), rng.uniform(-1, 1, (1, act_dim)),
                                rng.normal(size=1), np.zeros(1), [{}])
    model.train(gradient_steps=10, batch_size=batch)  # warm-up
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        model.train(gradient_steps=steps, batch_size=batch)
        out.append(1000.0 * (time.perf_counter() - t0) / steps)
    return out


REPEATS = 3


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch thread counts to time (default: 1 2)")
    ap.add_argument("--steps", type=int, default=200, help="gradient steps per timing (default: 200)")
    ap.add_argument("--width", type=int, nargs="+", default=None, help="hidden-layer widths to time (default: the shipped TD3's)")


def measure(args: argparse.Namespace) -> dict:
    """The shipped TD3's sizes and, per width and thread count, ms per gradient step (median of REPEATS)."""
    if min(args.threads) < 1 or args.steps < 1 or (args.width and min(args.width) < 1):
        raise ValueError("--threads, --steps and --width must be >= 1")
    sizes = shipped_sizes()
    rows = []
    print("| networks | torch threads | ms per gradient step (median of 3) |")
    print("|---|---|---|")
    for w in args.width or [sizes["width"]]:
        for n in args.threads:
            ms = time_gradient_steps(n, args.steps, obs_dim=sizes["obs_dim"], act_dim=sizes["act_dim"], width=w, batch=sizes["batch"], repeats=REPEATS)
            rows.append({"width": w, "threads": n, "ms": [round(m, 2) for m in ms], "ms_median": round(statistics.median(ms), 2)})
            print(f"| {w}x{w} | {n} | {statistics.median(ms):.1f} ({', '.join(f'{m:.1f}' for m in ms)}) |", flush=True)
    return {**sizes, "steps": args.steps, "repeats": REPEATS, "rows": rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m flipperctl.policies.learning.learner_benchmark", description=__doc__.splitlines()[0])
    add_arguments(ap)
    try:
        measure(ap.parse_args(argv))
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
