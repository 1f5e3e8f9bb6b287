"""`flipper demo`: the README's main job.

Drives the shipped policy over mixed courses and prints a summary table,
writes a plot of pitch, roll and flipper angles and an mp4.  By default the
policy runs through the hardware layer over the embedded virtual CAN bus, on
the simulator-backed virtual robot; ``--sim-only`` drives the simulator
directly.
"""

from __future__ import annotations

import json
import time
from pathlib import Path


def _policy_spec(name: str) -> str:
    """``name`` if the registry resolves it (a clear error now, not after the first course)."""
    from ..policies.runtime.registry import resolve

    resolve(name)
    return name


def run_demo(args) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    spec = _policy_spec(args.policy)
    if args.sim_only:
        rows = _demo_sim(spec, args, out)
    else:
        from .virtual_demo import demo_over_can

        rows = demo_over_can(spec, args, out)
    _print_table(rows)
    (out / "summary.json").write_text(json.dumps(rows, indent=1, default=float))
    print(f"\nwrote {out / 'summary.json'}, {out / 'demo_trace.png'}" + ("" if args.no_video else f", {out / 'demo.mp4'}"))
    return 0


def _demo_sim(spec: str, args, out: Path) -> list[dict]:
    from ..policies.learning.evaluation import drive_once
    from ..policies.learning.plots import plot_episode_trace

    rows = []
    for k in range(args.courses):
        t0 = time.time()
        video = None if (args.no_video or k > 0) else str(out / "demo.mp4")
        rec = drive_once(spec, "mixed", 0.5, args.seed + k, video)
        if k == 0:
            plot_episode_trace(rec, out / "demo_trace.png")
        rows.append(
            {
                "course": rec["terrain"],
                "seed": rec["seed"],
                "success": rec["success"],
                "time_s": rec["time_to_goal"] if rec["success"] else rec["steps"] / 20.0,
                "max_pitch_deg": rec["max_abs_pitch"] * 57.29578,
                "max_roll_deg": rec["max_abs_roll"] * 57.29578,
                "wall_s": time.time() - t0,
            }
        )
    return rows


def _print_table(rows: list[dict]) -> None:
    if not rows:
        return
    keys = list(rows[0])
    widths = {k: max(len(k), *(len(_fmt(r[k])) for r in rows)) for k in keys}
    print("  ".join(k.ljust(widths[k]) for k in keys))
    for r in rows:
        print("  ".join(_fmt(r[k]).ljust(widths[k]) for k in keys))


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.2f}"
    return str(v)
