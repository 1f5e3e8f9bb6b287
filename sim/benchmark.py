"""Simulator throughput: our environment against raw pybullet stepping.

Both are measured in the same run on the same robot and course: the raw rate is
pybullet's stepSimulation in a tight loop (no Python work: no traction, sensors,
filters or observations), the env rate is FlipperEnv.step with all of them.
``ratio`` compares physics steps per second: env steps/s x physics steps per
env step / raw physics steps/s.
"""

from __future__ import annotations

import os
import platform
import time

import numpy as np
import pybullet as p

from .env import FlipperEnv


def _raw_rate(env: FlipperEnv, seconds: float) -> float:
    w = env.world
    c = w.client
    for _ in range(50):
        p.stepSimulation(physicsClientId=c)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(100):
            p.stepSimulation(physicsClientId=c)
        n += 100
    return n / (time.perf_counter() - t0)


def _env_rate(env: FlipperEnv, seconds: float, seed: int) -> tuple[float, int]:
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    n, episodes, t0 = 0, 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        a = rng.uniform(-1.0, 1.0, 5).astype(np.float32) * 0.5
        _, _, term, trunc, _ = env.step(a)
        n += 1
        if term or trunc or n % 1200 == 0:
            env.reset()
            episodes += 1
    return n / (time.perf_counter() - t0), episodes


def run(seconds: float = 10.0, terrain: str = "mixed", seed: int = 0, repeats: int = 3) -> dict:
    """Median of ``repeats`` alternating measurements of both rates."""
    load = round(os.getloadavg()[0], 2)
    env = FlipperEnv(terrain=terrain)
    try:
        env.reset(seed=seed)
        raws, envs, eps = [], [], 0
        for k in range(repeats):
            env.reset(seed=seed + k)
            raws.append(_raw_rate(env, seconds / 2))
            r, e = _env_rate(env, seconds, seed + k)
            envs.append(r)
            eps += e
        raw = float(np.median(raws))
        rate = float(np.median(envs))
        sub = env.config.physics.substeps
        return {
            "env_steps_per_s": round(rate, 1),
            "raw_physics_steps_per_s": round(raw, 1),
            "physics_steps_per_env_step": sub,
            "ratio": round(rate * sub / raw, 3),
            "real_time_factor": round(rate / env.config.physics.control_hz, 2),
            "control_hz": env.config.physics.control_hz,
            "physics_hz": env.config.physics.physics_hz,
            "terrain": terrain,
            "seconds_per_measurement": seconds,
            "repeats": repeats,
            "episodes_reset_during_run": eps,
            "machine": f"{os.cpu_count()} cores, {platform.machine()}, Python {platform.python_version()}",
            "load_at_start": load,
        }
    finally:
        env.close()


TARGETS = {"ratio": 0.70, "env_steps_per_s": 600.0}


def markdown(res: dict, command: str) -> str:
    ok = {k: res[k] >= v for k, v in TARGETS.items()}
    return "\n".join([
        "## Simulator throughput (issue 2)",
        "",
        f"Command: `{command}`",
        "",
        f"Machine: {res['machine']}, one process (one core); load average {res.get('load_at_start', 'n/a')} at start.",
        "",
        "| figure | value | target |",
        "|---|---|---|",
        f"| env steps/s (20 Hz control, all sensors, filters, heightmap, randomisation) | {res['env_steps_per_s']:.0f} | >= 600 ({'met' if ok['env_steps_per_s'] else 'not met'}) |",
        f"| raw pybullet physics steps/s (same robot and course, no Python work) | {res['raw_physics_steps_per_s']:.0f} | |",
        f"| ratio (env steps/s x {res['physics_steps_per_env_step']} physics steps per env step / raw) | {res['ratio']:.2f} | >= 0.70 ({'met' if ok['ratio'] else 'not met'}) |",
        f"| real-time factor | {res['real_time_factor']:.1f} | |",
        "",
        f"Median of {res['repeats']} alternating measurements ({res['seconds_per_measurement']} s env, half that raw), terrain `{res['terrain']}`, "
        f"{res['episodes_reset_during_run']} episode resets included.",
        "",
    ])
