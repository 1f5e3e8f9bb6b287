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


def _profile(env: FlipperEnv, steps: int, seed: int) -> dict[str, float]:
    """Share of env-step time spent in each part (cProfile, so slower than the timed runs)."""
    import cProfile
    import pstats

    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(rng.uniform(-0.5, 0.5, 5).astype(np.float32))
        if term or trunc:
            env.reset()
    prof.disable()
    st = pstats.Stats(prof).stats
    total = sum(v[2] for k, v in st.items())  # tottime of everything
    def cum(name: str, file_part: str = "") -> float:
        # The outermost match only: nested functions of the same name are inside it.
        return max([v[3] for k, v in st.items() if k[2] == name and file_part in k[0]] or [0.0])

    parts = {
        "pybullet stepSimulation": cum("<built-in method pybullet.stepSimulation>"),
        "heightmap ray casts": cum("heightmap", "sensors"),
        "belt traction (sim/tracks.py)": cum("apply", "tracks"),
        "state estimators (filterpy)": cum("update", "estimation"),
        "observation builder (incl. inpainting)": cum("build", "observation"),
        "ruckig set-points": cum("step", "trajectory"),
    }
    parts["everything else"] = total - sum(parts.values())
    return {k: round(v / total, 3) for k, v in parts.items()}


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
        shares = _profile(env, 300, seed)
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
            "time_shares": shares,
            "machine": f"{os.cpu_count()} cores, {platform.machine()}, Python {platform.python_version()}",
            "load_at_start": load,
        }
    finally:
        env.close()


TARGETS = {"ratio": 0.70, "env_steps_per_s": 600.0}
SECTION = "## Simulator throughput (issue 2)"  # its heading in BENCHMARKS.md


def markdown(res: dict, command: str) -> str:
    ok = {k: res[k] >= v for k, v in TARGETS.items()}
    return "\n".join([
        SECTION,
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
        "Where an env step's time goes (cProfile over 300 steps, same run):",
        "",
        "| part | share |",
        "|---|---|",
        *[f"| {k} | {100 * v:.0f}% |" for k, v in res["time_shares"].items()],
        "",
        f"The physics engine gets {100 * res['time_shares']['pybullet stepSimulation']:.0f}% of the time under the profiler. "
        "Meeting the ratio target would leave the Python side (belt traction once per physics step, 200 heightmap rays "
        "at 10 Hz, three filters, the observation) under 43% of the engine's own time.",
        "",
    ])
