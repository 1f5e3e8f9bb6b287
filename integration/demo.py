"""`flipper demo`: the README's main job.

Drives the shipped policy over mixed courses and prints a summary table,
writes a plot of pitch, roll and flipper angles and an mp4.  By default the
policy runs through the hardware layer over CAN, on the simulator-backed virtual
robot in a process of its own (served on 127.0.0.1; ``in_process`` keeps it in
this process on the virtual bus), and the first course's telemetry is an MCAP
file that opens in Foxglove (or CSV); ``--sim-only`` drives the simulator
directly (its first course as MCAP too).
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


def run_demo(out: str | Path = "out/demo", *, seed: int = 1, courses: int = 3, policy: str = "shipped", video: bool = True,
             sim_only: bool = False, telemetry: str = "mcap", in_process: bool = False) -> int:
    """Drive ``courses`` mixed courses from ``seed`` with ``policy`` (over the virtual CAN bus,
    or in the simulator alone with ``sim_only``); the summary, the plot, the telemetry
    (``telemetry``: mcap or csv) and (with ``video``) the mp4 of the first course go to ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    spec = _policy_spec(policy)
    if sim_only:
        rows = _demo_sim(spec, seed, courses, video, out, telemetry)
        tel = out / "course_0.mcap" if telemetry == "mcap" else None
    else:
        from .virtual_demo import demo_over_can

        # The virtual robot in a process of its own, served on 127.0.0.1 (in_process: in this one).
        rows = demo_over_can(spec, out, seed=seed, courses=courses, video=video, telemetry=telemetry, split=not in_process)
        tel = out / f"course_0_telemetry.{telemetry}"
    _print_table(rows)
    (out / "summary.json").write_text(json.dumps(rows, indent=1, default=float))
    print(f"\nwrote {out / 'summary.json'}, {out / 'demo_trace.png'}" + (f", {out / 'demo.mp4'}" if video else "")
          + (f", {tel}" if tel is not None and tel.exists() else ""))
    return 0


def _demo_sim(spec: str, seed: int, courses: int, video: bool, out: Path, telemetry: str = "mcap") -> list[dict]:
    from ..policies.learning.evaluation import drive_once
    from ..policies.learning.plots import plot_episode_trace

    rows = []
    for k in range(courses):
        t0 = time.time()
        mp4 = str(out / "demo.mp4") if (video and k == 0) else None
        rec = drive_once(spec, "mixed", 0.5, seed + k, mp4)
        if k == 0:
            plot_episode_trace(rec, out / "demo_trace.png")
            if telemetry == "mcap":
                _episode_mcap(spec, 0.5, seed + k, out / "course_0.mcap", rec)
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


def _episode_mcap(spec: str, difficulty: float, seed: int, path: Path, rec: dict) -> None:
    """The simulator-only course as MCAP, re-run from its seed (policies.learning.episode_mcap)."""
    from ..policies.learning.episode_mcap import record_episode
    from ..policies.learning.evaluation import make_eval_env, resolve_policy

    env = make_eval_env("mixed", (difficulty, difficulty))
    try:
        record_episode(env, resolve_policy(spec, env), seed, path, rec, {"policy": spec})
    finally:
        env.close()


def _print_table(rows: list[dict]) -> None:
    if not rows:
        return
    keys = list(rows[0])
    widths = {k: max(len(k), *(len(_fmt(r[k])) for r in rows)) for k in keys}
    print("  ".join(k.ljust(widths[k]) for k in keys))
    for r in rows:
        print("  ".join(_fmt(r[k]).ljust(widths[k]) for k in keys))


def _fmt(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.2f}"
    return str(v)
