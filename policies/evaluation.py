"""Evaluation: episodes on seeded terrains, per-episode records and summaries."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

Policy = Callable[[np.ndarray], np.ndarray]


def run_episode(env, policy: Policy, seed: int, options: dict | None = None, max_steps: int | None = None, trace: bool = False) -> dict:
    """One episode; returns its record (and the per-step trace when asked)."""
    obs, info = env.reset(seed=seed, options=options)
    start_x, goal_x = info["x"], info["goal_x"]
    u = env.unwrapped
    limit = max_steps or (env.spec.max_episode_steps if env.spec and env.spec.max_episode_steps else 1200)
    ret, max_pitch, max_roll, rates, energy, collisions = 0.0, 0.0, 0.0, [], 0.0, 0
    steps, last = 0, info
    rows = []
    terminated = truncated = False
    while not (terminated or truncated):
        action = policy(obs)
        obs, r, terminated, truncated, last = env.step(action)
        steps += 1
        ret += float(r)
        max_pitch = max(max_pitch, abs(last["pitch"]))
        max_roll = max(max_roll, abs(last["roll"]))
        rates.append(last["pitch_rate"])
        energy += last["flipper_energy"]
        collisions += int(last["body_collision"])
        if trace:
            rows.append(
                {
                    "t": last["time"],
                    "x": last["x"],
                    "pitch": last["pitch"],
                    "roll": last["roll"],
                    "flippers": [float(v) for v in last["flipper_position"]],
                    "action": [float(v) for v in np.asarray(action).ravel()],
                }
            )
        if steps >= limit:
            truncated = True
    success = bool(last.get("goal_reached", False))
    rec = {
        "seed": int(seed),
        "terrain": info.get("terrain"),
        "difficulty": float(info.get("difficulty", float("nan"))),
        "success": success,
        "time_to_goal": float(last["time"]) if success else None,
        "steps": steps,
        "return": ret,
        "max_abs_pitch": max_pitch,
        "max_abs_roll": max_roll,
        "rms_pitch_rate": float(np.sqrt(np.mean(np.square(rates)))) if rates else 0.0,
        "flipper_energy": energy,
        "tipped": bool(last.get("tipped", False)),
        "stuck": bool(last.get("stuck", False)),
        "body_collision_steps": collisions,
        "progress_fraction": float(np.clip((last.get("x", start_x) - start_x) / max(goal_x - start_x, 1e-6), 0.0, 1.0)),
        "randomization": info.get("randomization", {}),
    }
    if trace:
        rec["trace"] = rows
    del u
    return rec
