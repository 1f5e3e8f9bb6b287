"""Training throughput against the simulator's: env capacity and training rate side by side.

For each config, in one run on the same machine:

- **env capacity**: the config's vectorised training envs (the same count, worker
  processes, reward wrapper and observation normaliser) stepped with random actions
  and nothing else, in env steps/s;
- **training rate**: a run of the config for ``--periods`` of its evaluation interval
  (so that its held-out evaluations take the share of the wall time they take in a
  long run), in env steps/s over the wall time of learning, evaluations included;
- the seconds its evaluations took, and the time per env step of training against
  that of the envs alone.

The command line records the figures in benchmarks/train.json.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from .rewards import RewardConfig
from .training import TrainConfig, train, training_envs

A2C_TARGET = 0.80  # training rate, evaluations included, as a fraction of env capacity
TD3_TARGET = 2.0  # TD3's time per env step, in env steps of the envs alone


def env_capacity(config: TrainConfig, seconds: float, seed: int = 0) -> float:
    """Env steps/s of the config's training envs stepped alone with random actions."""
    from stable_baselines3.common.vec_env import VecNormalize

    gamma = float(config.hyperparams.get("gamma", 0.99))
    venv = training_envs(config, config.env, seed, RewardConfig(preset=config.reward, weights=dict(config.reward_weights), gamma=gamma))
    if config.normalize_obs:
        venv = VecNormalize(venv, norm_obs=True, norm_reward=False, clip_obs=10.0, gamma=gamma)
    rng = np.random.default_rng(seed)
    shape = (config.n_envs, *venv.action_space.shape)
    try:
        venv.reset()
        for _ in range(20):  # warm-up: worker start, first contacts, compiled kernels
            venv.step(rng.uniform(-1.0, 1.0, shape).astype(np.float32))
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            venv.step(rng.uniform(-1.0, 1.0, shape).astype(np.float32))
            n += 1
        return n * config.n_envs / (time.perf_counter() - t0)
    finally:
        venv.close()


def training_rate(config: TrainConfig, steps: int, seed: int = 0) -> dict[str, Any]:
    """A run of ``steps`` env steps: env steps/s over its wall time, evaluations included, and their seconds."""
    with tempfile.TemporaryDirectory(prefix="flipper_bench_train_") as tmp:
        summary = train(config, tmp, seed=seed, timesteps=steps, progress_bar=False)
        evals = json.loads((Path(tmp) / "evaluations.json").read_text()) if (Path(tmp) / "evaluations.json").exists() else []
    wall = float(summary["wall_seconds"])
    eval_s = [float(e["eval_seconds"]) for e in evals]
    return {"timesteps": int(summary["timesteps"]), "wall_seconds": wall, "steps_per_s": round(summary["timesteps"] / wall, 1),
            "evaluations": len(eval_s), "eval_seconds": [round(s, 1) for s in eval_s], "eval_share": round(sum(eval_s) / wall, 3)}


def measure_config(name: str, periods: int, capacity_seconds: float) -> dict[str, Any]:
    config = TrainConfig.load(name)
    capacity = env_capacity(config, capacity_seconds)
    steps = periods * config.eval_every
    run = training_rate(config, steps)
    row = {"config": name, "algo": config.algo, "n_envs": config.n_envs, "net_arch": config.hyperparams.get("policy_kwargs", {}).get("net_arch"),
           "eval_every": config.eval_every, "eval_episodes": config.eval_episodes, "env_capacity_steps_per_s": round(capacity, 1), **run,
           "rate_over_capacity": round(run["steps_per_s"] / capacity, 3),
           "ms_per_env_step_training": round(1000.0 / run["steps_per_s"], 2), "ms_per_env_step_envs_alone": round(1000.0 / capacity, 2)}
    row["training_over_env_step"] = round(row["ms_per_env_step_training"] / row["ms_per_env_step_envs_alone"], 2)
    if config.algo == "a2c":
        row["target"], row["meets_target"] = f"rate_over_capacity >= {A2C_TARGET}", row["rate_over_capacity"] >= A2C_TARGET
    else:
        row["target"], row["meets_target"] = f"training_over_env_step <= {TD3_TARGET}", row["training_over_env_step"] <= TD3_TARGET
    return row


def markdown(rows: list[dict]) -> str:
    lines = ["| config | envs | env capacity (steps/s) | training (steps/s, evaluations included) | training / capacity | ms per env step: training / envs alone | evaluations (s each) | target |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        evals = f"{r['evaluations']} ({', '.join(f'{s:.0f}' for s in r['eval_seconds'])})" if r["evaluations"] else "0"
        lines.append(f"| {r['config']} | {r['n_envs']} | {r['env_capacity_steps_per_s']:.0f} | {r['steps_per_s']:.0f} | {r['rate_over_capacity']:.2f} | "
                     f"{r['ms_per_env_step_training']:.2f} / {r['ms_per_env_step_envs_alone']:.2f} = {r['training_over_env_step']:.2f}x | {evals} | "
                     f"{r['target']}: {'met' if r['meets_target'] else 'not met'} |")
    return "\n".join(lines)


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--config", nargs="+", default=["a2c", "td3"], metavar="NAME", help="training configs to measure (default: a2c td3, the bases)")
    ap.add_argument("--periods", type=int, default=2, help="evaluation intervals each training run lasts (default: 2)")
    ap.add_argument("--capacity-seconds", type=float, default=30.0, help="seconds the envs step alone (default: 30)")
    ap.add_argument("--out", type=Path, default=None, help="result file (default: benchmarks/train.json)")


def measure(args: argparse.Namespace) -> list[dict]:
    """The rows of ``flipper bench train``: one per config, printed as a table."""
    if args.periods < 1 or args.capacity_seconds <= 0:
        raise ValueError(f"--periods must be >= 1 and --capacity-seconds > 0; got {args.periods} and {args.capacity_seconds}")
    rows = [measure_config(name, args.periods, args.capacity_seconds) for name in args.config]
    print(markdown(rows))
    return rows


# -- learning curves against wall-clock time ------------------------------------------------
def wall_clock_curve(run_dir: Path) -> dict[str, Any]:
    """A run's held-out evaluations against its learning time: wall-clock seconds since the run
    started minus the seconds its own evaluations took (so that how often a config evaluates does
    not decide its curve)."""
    meta = json.loads((run_dir / "run.json").read_text())
    evals = json.loads((run_dir / "evaluations.json").read_text())
    start = meta.get("started_unix")
    if start is None:
        raise ValueError(f"{run_dir / 'run.json'} has no started_unix: the run predates wall-clock curves")
    points, spent = [], 0.0
    for e in evals:
        spent += float(e["eval_seconds"])
        # wall_time is stamped when an evaluation ends: its own seconds are subtracted with the earlier ones.
        points.append({"timesteps": int(e["timesteps"]), "learning_seconds": round(float(e["wall_time"]) - start - spent, 1),
                       "success_rate": float(e["success_rate"]), "mean_progress": round(float(e["mean_progress"]), 4)})
    cfg = meta["config"]
    return {"run": str(run_dir), "command": meta.get("command"), "seed": meta["seed"], "n_envs": cfg["n_envs"],
            "net_arch": cfg["hyperparams"].get("policy_kwargs", {}).get("net_arch"), "points": points}


def plot_curves(curves: dict[str, dict], out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for label, c in curves.items():
        t = [p["learning_seconds"] / 60.0 for p in c["points"]]
        axes[0].plot(t, [p["mean_progress"] for p in c["points"]], marker="o", label=label)
        axes[1].plot(t, [p["success_rate"] for p in c["points"]], marker="o", label=label)
    for ax, what in zip(axes, ("mean progress (fraction of the course)", "success rate")):
        ax.set_xlabel("learning time (min, evaluations excluded)")
        ax.set_ylabel(what)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def add_curve_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("runs", nargs="+", metavar="LABEL=RUN_DIR", help="training runs (flipper train --out), each with a label")
    ap.add_argument("--plot", type=Path, default=Path("benchmarks/train_curves.png"), help="figure (default: benchmarks/train_curves.png)")
    ap.add_argument("--out", type=Path, default=None, help="result file (default: benchmarks/train_curves.json)")


def measure_curves(args: argparse.Namespace) -> dict[str, Any]:
    curves = {}
    for item in args.runs:
        label, sep, path = item.partition("=")
        if not sep or not label or not path:
            raise ValueError(f"runs are given as LABEL=RUN_DIR; got {item!r}")
        curves[label] = wall_clock_curve(Path(path))
    plot_curves(curves, args.plot)
    print("\n".join(f"{label}: " + ", ".join(f"{p['learning_seconds'] / 60:.1f} min {p['mean_progress']:.3f}" for p in c["points"]) for label, c in curves.items()))
    return {"plot": str(args.plot), "curves": curves}
