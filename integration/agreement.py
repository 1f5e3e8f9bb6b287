"""Simulator-only evaluation vs the same policy over CAN (issue 5, section 2), a script.

For each seed, the same course, randomisation and start pose are driven twice:
once by `flipper eval`'s episode runner straight in the simulator, once through
the hardware layer over the virtual CAN bus on the simulator-backed robot
(lockstep).  Prints both success rates, the per-seed disagreements and the
sim-to-real gap on the `shifted` plant; writes a JSON file.

    python -m flipperctl.integration.agreement --policy shipped --seeds 60 --workers 2 --out out/agreement.json --markdown BENCHMARKS.md
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from ..policies.learning.evaluation import load_suite, make_eval_env, resolve_policy, run_episode
from ..policies.runtime.exported import SHIPPED
from .over_can import run_over_can


NOISE_SEED_OFFSET = 1_000_000


def _episodes(policy: str, suite_name: str, seeds: list[int]) -> list[dict]:
    """Both runs of each seed in ``seeds``: one row per seed."""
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", default="shipped", help="'shipped', 'baseline' or an exported policy folder")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=20000, help="first seed (default: nominal's held-out seeds)")
    ap.add_argument("--suites", nargs="+", default=["nominal", "shifted"])
    ap.add_argument("--workers", type=int, default=1, help="processes per suite (default: 1)")
    ap.add_argument("--out", default="out/agreement.json")
    ap.add_argument("--markdown", default=None, metavar="FILE", help="also write the section into this file (e.g. BENCHMARKS.md)")
    args = ap.parse_args(argv)
    from .benchmarks_md import arguments, machine_line, update_section

    machine = machine_line()
    results = [compare(args.policy, s, args.seeds, args.first_seed, args.workers) for s in args.suites]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=1))
    for r in results:
        print(f"{r['suite']}: sim {100 * r['sim_success_rate']:.0f}%  over CAN {100 * r['can_success_rate']:.0f}%  "
              f"(difference {r['difference_points']:+.0f} points, {len(r['disagreements'])} seeds disagree)")
    if args.markdown:
        update_section(Path(args.markdown), SECTION, section(results, machine, arguments(argv)))
    return 0


SECTION = "## Simulator vs over CAN, and the sim-to-real gap (issue 5)"


def section(results: list[dict], machine: str, argv: str) -> str:
    lines = [SECTION, "", f"Command: `python -m flipperctl.integration.agreement {argv}`", "", f"Machine: {machine}.", "",
             "Each seed's course, randomisation and start pose driven twice: by `flipper eval`'s episode runner in the "
             "simulator, and through the hardware layer over the virtual CAN bus on the simulator-backed robot (lockstep). "
             "The over-CAN run has the same course, dynamics and start but its own sensor-noise stream, so as a control the "
             "simulator also drives each seed a second time with another noise stream (`noise_seed`): the seeds whose outcome "
             "flips on noise alone.", "",
             *[f"Policy `{name}`: policies/shipped/{SHIPPED[name]} (its README says how it was trained).\n"
               for name in dict.fromkeys(r["policy"] for r in results) if name in SHIPPED],
             "| plant | policy | seeds | simulator only | over CAN | difference | seeds that disagree | simulator, other noise | seeds that flip on noise alone |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r['suite']} | {r['policy']} | {r['seeds']} | {100 * r['sim_success_rate']:.0f}% | {100 * r['can_success_rate']:.0f}% | "
                     f"{r['difference_points']:+.0f} points | {len(r['disagreements'])} | {100 * r['sim_resampled_success_rate']:.0f}% | {r['noise_flips']} |")
    nominal = next((r for r in results if r["suite"].startswith("nominal")), None)
    shifted = next((r for r in results if r["suite"] == "shifted"), None)
    if nominal and shifted:
        lines += ["", f"Sim-to-real gap (nominal plant vs the shifted stand-in for the real robot, both over CAN): "
                  f"{100 * nominal['can_success_rate']:.0f}% -> {100 * shifted['can_success_rate']:.0f}% "
                  f"({100 * (shifted['can_success_rate'] - nominal['can_success_rate']):+.0f} points)."]
        gap = paired_gap(nominal, shifted)
        if gap:
            lines += [f"A seed draws the same course on both plants, so the gap is paired: over CAN, {gap['can_lost']} seeds reach "
                      f"the goal on the nominal plant and fail on the shifted one, {gap['can_gained']} the reverse; in the "
                      f"simulator alone {gap['sim_lost']} and {gap['sim_gained']} (of {gap['seeds']} seeds)."]
    for r in results:
        for d in r["disagreements"]:
            lines.append(f"- {r['suite']} seed {d['seed']} ({d['terrain']}, difficulty {d['difficulty']:.2f}): simulator "
                         f"{'reached the goal' if d['sim_success'] else 'failed'}, over CAN {'reached the goal' if d['can_success'] else 'failed'}"
                         + (" (safety stop)" if d["can_safety_stopped"] else ""))
    return "\n".join(lines) + "\n"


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
