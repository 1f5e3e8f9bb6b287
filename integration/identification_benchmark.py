"""``flipper bench identify``: identification of plants outside the training ranges.

For each plant file (sim/plants), the routine runs on the virtual robot over the virtual
CAN bus with that plant behind the drives, and :func:`identify` fits its log; the result
holds, per parameter, the truth, the estimate, its standard deviation and whether it lies
within the tolerance, and the fit's residuals and time.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from .benchmark_report import measure
from ..sim.config import plant_file
from .identification import identify, record_routine

DEFAULT_PLANTS = ("nominal", "shifted", "heavy_slippery", "light_weak_slow")
# Tolerances: 10% of a scale, 10 ms of latency, 5 mm of the centre of mass (a sixth of the
# +-3 cm the randomisation spans).
TOLERANCE = {"mass": ("relative", 0.10), "ground_friction": ("relative", 0.10), "flipper_strength": ("relative", 0.10),
             "latency": ("absolute", 0.010), "com_x": ("absolute", 0.005), "com_y": ("absolute", 0.005)}


def within(name: str, truth: float, value: float) -> bool:
    kind, tol = TOLERANCE[name]
    return abs(value - truth) <= (tol * abs(truth) if kind == "relative" else tol)


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--plants", nargs="+", default=list(DEFAULT_PLANTS), metavar="NAME",
                    help=f"plant files or shipped plants' names (default: {' '.join(DEFAULT_PLANTS)})")
    ap.add_argument("--seed", type=int, default=0, help="seed of the virtual robot's sensor noise and biases (default: 0)")
    ap.add_argument("--out", default=None, help="result file (default: benchmarks/identification.json)")


def run(args: argparse.Namespace, command: str) -> int:
    for name in args.plants:
        try:
            plant_file(name)
        except FileNotFoundError as exc:
            raise SystemExit(f"error: {exc}") from None
    measure("identification", command, lambda: measure_plants(tuple(args.plants), args.seed), args.out)
    return 0


def measure_plants(plants: tuple[str, ...] = DEFAULT_PLANTS, seed: int = 0) -> dict[str, Any]:
    """Record and identify each plant; the per-parameter truth, estimate and verdict."""
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in plants:
            log = Path(tmp) / f"{name}.jsonl"
            t0 = time.perf_counter()
            truth = record_routine(name, log, seed=seed)
            recorded = time.perf_counter() - t0
            ident = identify(log)
            params = {}
            for k, e in ident.estimates.items():
                params[k] = {"truth": truth[k], "value": e.value, "std": e.std, "within": within(k, truth[k], e.value)}
            results.append({
                "plant": name, "parameters": params,
                "gyro_bias_error": float(np.abs(ident.gyro_bias - np.asarray(truth["gyro_bias"])).max()),
                "accel_bias_error": float(np.abs(ident.accel_bias - np.asarray(truth["accel_bias"])).max()),
                "residual_nominal": ident.residual_nominal, "residual_fitted": ident.residual_fitted,
                "noise_floor": ident.noise_floor, "identify_s": ident.seconds, "record_s": recorded, "replays": ident.replays,
            })
            print(f"{name}: " + ", ".join(f"{k} {v['value']:.3f} ({v['truth']:.3f}){'' if v['within'] else ' OUT'}" for k, v in params.items())
                  + f"; {ident.seconds:.0f} s", flush=True)
    total = sum(len(r["parameters"]) for r in results)
    inside = sum(v["within"] for r in results for v in r["parameters"].values())
    return {"seed": seed, "tolerance": TOLERANCE, "within": inside, "parameters": total, "plants": results}
