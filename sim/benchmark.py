"""Simulator throughput: our environment against raw pybullet stepping (`flipper bench sim`).

Both rates come from the same run, robot and courses.  The env rate is
FlipperEnv.step with everything (belt traction, sensors, filters, heightmap,
observation).  The raw rate is pybullet's stepSimulation alone, in a tight
loop, from the states the env itself visits: every ``RAW_EVERY`` env steps the
engine state is saved, stepped ``RAW_STEPS`` times with no Python work, and
restored, so the env goes on from where it was.  The engine's cost depends on
the state (contacts, which terrain boxes are near): the robot parked at the
start of a course costs it more than the robot driving, so a reference taken
only there would flatter the ratio.  That figure is reported beside it, as
``raw_physics_steps_per_s_at_start``.

``ratio`` = env steps/s x physics steps per env step / raw physics steps/s.
``env_steps_per_s_workers`` sums the env steps/s of ``workers`` processes that step one
env each over the same wall-clock window (as a training run's vectorised envs do).
``time_shares`` splits an env step's wall time between its parts with
perf_counter wrappers (a profiler would inflate the Python parts).
The command line records the figures in benchmarks/sim_throughput.json.
"""

from __future__ import annotations

import os
import time
from collections import defaultdict
from contextlib import contextmanager
from typing import Iterator

import numpy as np
import pybullet as p

from .env import FlipperEnv

RAW_EVERY = 20  # env steps between raw-stepping samples
RAW_STEPS = 50  # physics steps per raw sample


def _raw_at_start(env: FlipperEnv, seconds: float) -> float:
    """Raw stepping from the state after reset (the robot parked at the start)."""
    c = env.world.client
    sid = p.saveState(physicsClientId=c)
    for _ in range(50):
        p.stepSimulation(physicsClientId=c)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(100):
            p.stepSimulation(physicsClientId=c)
        n += 100
    rate = n / (time.perf_counter() - t0)
    p.restoreState(sid, physicsClientId=c)
    p.removeState(sid, physicsClientId=c)
    return rate


def _raw_sample(env: FlipperEnv) -> float:
    """Seconds for RAW_STEPS engine steps from the env's current state, which is then restored."""
    c = env.world.client
    sid = p.saveState(physicsClientId=c)
    t0 = time.perf_counter()
    for _ in range(RAW_STEPS):
        p.stepSimulation(physicsClientId=c)
    dt = time.perf_counter() - t0
    p.restoreState(sid, physicsClientId=c)
    p.removeState(sid, physicsClientId=c)
    return dt


def _measure(env: FlipperEnv, seconds: float, seed: int) -> tuple[float, float, int]:
    """(env steps/s, raw physics steps/s from the visited states, episodes reset)."""
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    n, episodes, env_time, raw_time, raw_n = 0, 0, 0.0, 0.0, 0
    while env_time < seconds:
        if n % RAW_EVERY == 0:
            raw_time += _raw_sample(env)
            raw_n += RAW_STEPS
        a = rng.uniform(-1.0, 1.0, 5).astype(np.float32) * 0.5
        t0 = time.perf_counter()
        _, _, term, trunc, _ = env.step(a)
        n += 1
        if term or trunc or n % 1200 == 0:
            env.reset()
            episodes += 1
        env_time += time.perf_counter() - t0
    return n / env_time, raw_n / raw_time, episodes


@contextmanager
def _timed(parts: dict[str, tuple[object, str]], acc: dict[str, float]) -> Iterator[None]:
    """Wrap each ``owner.name`` (a module function or a class's method) with a
    perf_counter accumulator for the duration of the block."""
    saved = [(owner, name, getattr(owner, name)) for owner, name in parts.values()]
    for label, (owner, name) in parts.items():
        f = getattr(owner, name)

        def wrapper(*a, _f=f, _label=label, **k):
            t0 = time.perf_counter()
            try:
                return _f(*a, **k)
            finally:
                acc[_label] += time.perf_counter() - t0

        setattr(owner, name, wrapper)
    try:
        yield
    finally:
        for owner, name, f in saved:
            setattr(owner, name, f)


def _time_shares(env: FlipperEnv, steps: int, seed: int) -> dict[str, float]:
    """Share of env.step's wall time spent in each part (episode resets excluded)."""
    from ..onboard import FlipperTrajectory, ObservationBuilder, StateEstimator
    from .sensors import SimSensors
    from .tracks import TrackTraction

    parts = {
        "pybullet stepSimulation": (p, "stepSimulation"),
        "heightmap ray casts": (SimSensors, "heightmap"),
        "belt traction (sim/tracks.py)": (TrackTraction, "apply"),
        "state estimators (filterpy)": (StateEstimator, "update"),
        "observation builder (incl. inpainting)": (ObservationBuilder, "build"),
        "ruckig set-points": (FlipperTrajectory, "step"),
    }
    acc: dict[str, float] = defaultdict(float)
    rng = np.random.default_rng(seed)
    total = 0.0
    with _timed(parts, acc):
        env.reset(seed=seed)
        acc.clear()
        for _ in range(steps):
            t0 = time.perf_counter()
            _, _, term, trunc, _ = env.step(rng.uniform(-0.5, 0.5, 5).astype(np.float32))
            total += time.perf_counter() - t0
            if term or trunc:
                before = dict(acc)
                env.reset()
                acc.clear()
                acc.update(before)
    shares = {label: acc[label] / total for label in parts}
    shares["everything else"] = 1.0 - sum(shares.values())
    return {k: round(v, 3) for k, v in shares.items()}


_barrier = None  # in a worker process of parallel_rates: where the workers meet before measuring


def _set_barrier(barrier) -> None:
    global _barrier
    _barrier = barrier


def _worker_rate(job: tuple[str, float, int]) -> float:
    """Env steps/s of one env in this process over ``seconds``, once every worker is ready."""
    terrain, seconds, seed = job
    env = FlipperEnv(terrain=terrain)
    try:
        rng = np.random.default_rng(seed)
        env.reset(seed=seed)
        for _ in range(20):  # warm-up: first contacts, compiled kernels
            env.step(rng.uniform(-0.5, 0.5, 5).astype(np.float32))
        _barrier.wait()  # every worker measures the same window
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            _, _, term, trunc, _ = env.step(rng.uniform(-0.5, 0.5, 5).astype(np.float32))
            n += 1
            if term or trunc or n % 1200 == 0:
                env.reset()
        return n / (time.perf_counter() - t0)
    finally:
        env.close()


def parallel_rates(workers: int, seconds: float, terrain: str = "mixed", seed: int = 0) -> list[float]:
    """Env steps/s of each of ``workers`` processes stepping at the same time (resets included)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    ctx = multiprocessing.get_context("spawn")
    jobs = [(terrain, seconds, seed + 1000 * i) for i in range(workers)]
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_set_barrier, initargs=(ctx.Barrier(workers),)) as pool:
        return list(pool.map(_worker_rate, jobs))


def run(seconds: float = 10.0, terrain: str = "mixed", seed: int = 0, repeats: int = 3, workers: int = 2) -> dict:
    """Median of ``repeats`` measurements, each on its own seed's courses."""
    if seconds <= 0 or repeats < 1:
        raise ValueError(f"seconds must be > 0 and repeats >= 1, got seconds={seconds}, repeats={repeats}")
    env = FlipperEnv(terrain=terrain)
    try:
        raws, starts, envs, eps = [], [], [], 0
        for k in range(repeats):
            env.reset(seed=seed + k)
            starts.append(_raw_at_start(env, seconds / 4))
            rate, raw, e = _measure(env, seconds, seed + k)
            envs.append(rate)
            raws.append(raw)
            eps += e
        shares = _time_shares(env, 600, seed)
        per_worker = parallel_rates(workers, seconds, terrain, seed) if workers > 0 else []
        raw = float(np.median(raws))
        rate = float(np.median(envs))
        sub = env.config.physics.substeps
        return {
            "env_steps_per_s": round(rate, 1),
            "raw_physics_steps_per_s": round(raw, 1),
            "physics_steps_per_env_step": sub,
            "ratio": round(rate * sub / raw, 3),
            "real_time_factor": round(rate / env.config.physics.control_hz, 2),
            "raw_physics_steps_per_s_at_start": round(float(np.median(starts)), 1),
            "ratio_at_start": round(rate * sub / float(np.median(starts)), 3),
            "control_hz": env.config.physics.control_hz,
            "physics_hz": env.config.physics.physics_hz,
            "terrain": terrain,
            "seconds_per_measurement": seconds,
            "repeats": repeats,
            "raw_sampling": f"{RAW_STEPS} engine steps every {RAW_EVERY} env steps, state saved and restored",
            "episodes_reset_during_run": eps,
            "time_shares": shares,
            "workers": workers,
            "env_steps_per_s_per_worker": [round(r, 1) for r in per_worker],
            "env_steps_per_s_workers": round(sum(per_worker), 1),
        }
    finally:
        env.close()



def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def reset_memory(resets: int = 1000, warmup: int = 50, terrain: str = "mixed", every: int = 100) -> dict:
    """Resident memory of this process over ``resets`` episode resets after ``warmup`` (Linux /proc)."""
    import gc

    if resets < 1 or warmup < 0 or every < 1:
        raise ValueError(f"resets and every must be >= 1 and warmup >= 0; got {resets}, {every}, {warmup}")
    env = FlipperEnv(terrain=terrain)
    try:
        for seed in range(warmup):  # allocator pools, caches of the first episodes
            env.reset(seed=seed)
        gc.collect()
        start = _rss_mb()
        trace = [(0, round(start, 1))]
        for k, seed in enumerate(range(warmup, warmup + resets), start=1):
            env.reset(seed=seed)
            if k % every == 0 or k == resets:
                gc.collect()
                trace.append((k, round(_rss_mb(), 1)))
        return {"terrain": terrain, "warmup_resets": warmup, "resets": resets, "rss_mb_after_warmup": round(start, 1),
                "rss_mb_end": trace[-1][1], "growth_mb": round(trace[-1][1] - start, 2), "rss_mb_by_reset": trace}
    finally:
        env.close()
