"""Simulator-only evaluation against the same policy over CAN.

For each seed, the same course, randomisation and start pose are driven twice:
once by `flipper eval`'s episode runner straight in the simulator, once through
the hardware layer over the virtual CAN bus on the simulator-backed robot
(lockstep).  Prints both success rates, the per-seed disagreements and the
sim-to-real gap on each plant outside the training ranges (shifted, heavy_slippery,
light_weak_slow), paired by seed with the nominal plant; records them in benchmarks/agreement.json.

    flipper bench agreement --seeds 30 --workers 1
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from concurrent.futures import ProcessPoolExecutor
import numpy as np

from .benchmark_report import ROOT, measure


NOISE_SEED_OFFSET = 1_000_000


def _episodes(policy: str, suite_name: str, seeds: list[int]) -> list[dict]:
    """Both runs of each seed in ``seeds``: one row per seed."""
    from ..policies.learning.evaluation import load_suite, make_eval_env, resolve_policy, run_episode
    from .over_can import run_over_can

    suite = load_suite(suite_name)
    entry = suite["entry"][0]
    env = make_eval_env(entry["terrain"], entry["difficulty"], entry.get("config"))
    pol = resolve_policy(policy, env)
    rows = []
    try:
        for seed in seeds:
            t0 = time.time()
            sim = run_episode(env, pol, seed)
            t1 = time.time()
            # The same episode with another sensor-noise stream: how often a seed's
            # outcome flips on noise alone, the floor for sim-vs-CAN disagreement.
            resampled = run_episode(env, pol, seed, options={"noise_seed": seed + NOISE_SEED_OFFSET})
            can_rec = run_over_can(policy, entry["terrain"], entry["difficulty"], seed, env_config=entry.get("config"))
            rows.append({
                "seed": seed, "terrain": sim["terrain"], "difficulty": sim["difficulty"],
                "sim_success": sim["success"], "can_success": can_rec["success"], "sim_resampled_success": resampled["success"],
                "sim_time": sim["time_to_goal"], "can_time": can_rec["time_to_goal"],
                "sim_max_pitch_deg": float(np.degrees(sim["max_abs_pitch"])), "can_max_pitch_deg": float(np.degrees(can_rec["max_abs_pitch"])),
                "can_safety_stopped": can_rec["safety_stopped"],
                "sim_wall_s": round(t1 - t0, 2), "can_wall_s": round(can_rec["wall_seconds"], 2),
            })
            print(f"{suite_name} seed {seed}: sim {'ok' if sim['success'] else '--'}  sim/noise {'ok' if resampled['success'] else '--'}  can {'ok' if can_rec['success'] else '--'}  {sim['terrain']} d={sim['difficulty']:.2f}", flush=True)
    finally:
        env.close()
    return rows


def compare(policy: str, suite_name: str, seeds: int, first_seed: int, workers: int = 1) -> dict:
    """Sim-only vs over-CAN success on ``seeds`` consecutive seeds of a suite's first entry.

    With ``workers`` > 1 the seeds are split between processes; every episode is
    seeded on its own, so the split does not change any result.
    """
    all_seeds = list(range(first_seed, first_seed + seeds))
    if workers <= 1:
        rows = _episodes(policy, suite_name, all_seeds)
    else:
        chunks = [all_seeds[k::workers] for k in range(workers)]
        with ProcessPoolExecutor(workers) as pool:
            parts = list(pool.map(_episodes, [policy] * workers, [suite_name] * workers, chunks))
        rows = sorted((r for part in parts for r in part), key=lambda r: r["seed"])
    sim_rate = float(np.mean([r["sim_success"] for r in rows]))
    can_rate = float(np.mean([r["can_success"] for r in rows]))
    resampled_rate = float(np.mean([r["sim_resampled_success"] for r in rows]))
    return {
        "suite": suite_name, "policy": policy, "seeds": seeds, "first_seed": first_seed,
        "sim_success_rate": sim_rate, "can_success_rate": can_rate, "difference_points": round(100 * (can_rate - sim_rate), 1),
        "sim_resampled_success_rate": resampled_rate,
        "noise_flips": sum(r["sim_success"] != r["sim_resampled_success"] for r in rows),
        "disagreements": [r for r in rows if r["sim_success"] != r["can_success"]], "episodes": rows,
    }


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--policy", default="shipped", help="'shipped', 'baseline' or an exported policy folder (default: shipped)")
    ap.add_argument("--seeds", type=int, default=30, help="seeds per suite (default: 30)")
    ap.add_argument("--first-seed", type=int, default=20000, help="first seed (default: nominal's held-out seeds)")
    ap.add_argument("--suites", nargs="+", default=["nominal", "shifted", "heavy_slippery", "light_weak_slow"],
                    help="suites whose first entry's seeds are driven (default: nominal and the three plants outside the training ranges)")
    ap.add_argument("--workers", type=int, default=1, help="processes per suite (default: 1)")
    ap.add_argument("--out", default=str(ROOT / "agreement.json"), help="result file (default: benchmarks/agreement.json)")


def run(args: argparse.Namespace, command: str) -> int:
    results = measure("agreement", command, lambda: [compare(args.policy, s, args.seeds, args.first_seed, args.workers) for s in args.suites], args.out)
    for r in results:
        print(f"{r['suite']}: sim {100 * r['sim_success_rate']:.0f}%  over CAN {100 * r['can_success_rate']:.0f}%  "
              f"(difference {r['difference_points']:+.0f} points, {len(r['disagreements'])} seeds disagree)")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m flipperctl.integration.agreement", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(ap)
    args = ap.parse_args(argv)
    return run(args, shlex.join([*ap.prog.split(), *(sys.argv[1:] if argv is None else argv)]))


def paired_gap(nominal: dict, shifted: dict) -> dict | None:
    """Seeds that succeed on the nominal plant and fail on the shifted one (lost), and the
    reverse (gained), on the seeds both ran with the same course."""
    a = {r["seed"]: r for r in nominal["episodes"]}
    b = {r["seed"]: r for r in shifted["episodes"]}
    both = [s for s in a if s in b and a[s]["terrain"] == b[s]["terrain"] and a[s]["difficulty"] == b[s]["difficulty"]]
    if not both:
        return None
    out = {"seeds": len(both)}
    for mode in ("sim", "can"):
        out[f"{mode}_lost"] = sum(a[s][f"{mode}_success"] and not b[s][f"{mode}_success"] for s in both)
        out[f"{mode}_gained"] = sum(b[s][f"{mode}_success"] and not a[s][f"{mode}_success"] for s in both)
    return out


if __name__ == "__main__":
    sys.exit(main())
