"""Evaluate policies against the baseline on suites and print a comparison: success with
its 95% interval, and episodes won / lost against the baseline on the same seeds.

    python -m flipperctl.policies.learning.report --policy td3=shipped-td3 --policy mine=out/my_policy \\
        --suites nominal_mixed_200 hard_mixed_200 --workers 1 --out out/eval

Per-episode records, tables and plots go to --out; a result already there is reused.
The shipped policies' figures in BENCHMARKS.md come from their committed eval_SUITE.json
files and the baseline's in benchmarks/eval (`flipper bench report`).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import sys
import time
from pathlib import Path

from .evaluation import evaluate, load_suite, markdown_table, paired_outcomes, success_interval
from .plots import plot_episode_trace, plot_success

TITLE = "## Policies against the baseline"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m flipperctl.policies.learning.report", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", action="append", default=[], metavar="NAME=SPEC", help="a policy to evaluate (repeatable); the baseline is always included")
    ap.add_argument("--suites", nargs="+", default=["nominal", "hard", "shifted"])
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--out", default="out/eval", help="folder for the per-episode records, tables and plots (default: out/eval)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    policies = [("baseline", "baseline")] + [tuple(p.split("=", 1)) for p in args.policy]
    results: dict[str, dict[str, dict]] = {}
    machine = f"{os.cpu_count()} cores, Python {platform.python_version()} ({platform.platform()})"
    t0 = time.time()
    for name, spec in policies:
        for suite_name in args.suites:
            path = out / f"{name}_{suite_name}.json"
            if path.exists():
                res = json.loads(path.read_text())
            else:
                res = evaluate(spec, load_suite(suite_name), workers=args.workers)
                folder = out / f"{name}_{suite_name}"
                folder.mkdir(exist_ok=True)
                plot_success(res, folder / "success_by_terrain.png")
                plot_episode_trace(res["episodes"][0], folder / "episode_trace.png")
                (folder / "table.md").write_text(markdown_table(res))
                res["episodes"] = [{k: v for k, v in r.items() if k != "trace"} for r in res["episodes"]]
                path.write_text(json.dumps(res, indent=1))
            results.setdefault(name, {})[suite_name] = res
            s = res["summary"]
            mixed = s["by_entry"].get("mixed", s)
            print(f"{name:10s} {suite_name:8s} mixed {100 * mixed['success_rate']:5.1f}%  all {100 * s['success_rate']:5.1f}%  ({s['episodes']} episodes)", flush=True)
    text = section(results, args.suites, machine, time.time() - t0, shlex.join(sys.argv[1:] if argv is None else argv))
    print(text)
    return 0


def section(results: dict, suites: list[str], machine: str, seconds: float, argv: str, title: str = TITLE) -> str:
    lines = [title, "", f"Command: `python -m flipperctl.policies.learning.report {argv}`", "", f"Machine: {machine}; {seconds / 60:.0f} min for all evaluations.", ""]
    head = "| policy | " + " | ".join(f"{s}: mixed | {s}: all entries" for s in suites) + " |"
    lines += [head, "|---|" + "---|---|" * len(suites)]
    for name, by_suite in results.items():
        cells = []
        for s in suites:
            r = by_suite[s]["summary"]
            m = r["by_entry"].get("mixed", r)
            low, high = success_interval(round(m["success_rate"] * m["episodes"]), m["episodes"])
            cells += [f"{100 * m['success_rate']:.1f}% ({m['episodes']}; {100 * low:.0f}-{100 * high:.0f})", f"{100 * r['success_rate']:.1f}% ({r['episodes']})"]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "Success rate (episodes; for `mixed`, the 95% Wilson interval). `mixed` is the suite's mixed-course entry (the targets' figure); "
              "`all entries` adds the suite's other entries (single terrains; in `select`, the mixed course at its top difficulties). Suites: policies/suites/*.toml; per-episode records, "
              "tables and plots in the --out folder.", ""]
    if "baseline" in results and len(results) > 1:
        lines += ["Paired with the baseline by seed (the same course and randomisation), mixed entry: episodes won / lost against it, and the exact McNemar p-value "
                  "(two-sided; the chance of a split at least this uneven if the two were equally good).", "",
                  "| policy | " + " | ".join(suites) + " |", "|---|" + "---|" * len(suites)]
        for name, by_suite in results.items():
            if name == "baseline":
                continue
            cells = []
            for s in suites:
                mixed = "mixed" if "mixed" in by_suite[s]["summary"]["by_entry"] else None
                po = paired_outcomes(by_suite[s]["episodes"], results["baseline"][s]["episodes"], entry=mixed)
                p_value = f"{po['p_value']:.2f}" if po["p_value"] >= 0.01 else f"{po['p_value']:.0e}"
                cells.append(f"{po['won']} / {po['lost']} (p {p_value})")
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines.append("")
    for name, by_suite in results.items():
        for s in suites:
            r = by_suite[s]["summary"]
            t = f"{r['mean_time_to_goal']:.1f} s" if r["mean_time_to_goal"] else "-"
            lines.append(f"- {name} on {s}: time to goal {t}, max pitch {r['mean_max_abs_pitch_deg']:.0f} deg, max roll {r['mean_max_abs_roll_deg']:.0f} deg, "
                         f"RMS pitch rate {r['mean_rms_pitch_rate']:.2f} rad/s, flipper energy {r['mean_flipper_energy']:.0f} J, tip-overs {r['tip_overs']}, "
                         f"body-collision steps {r['mean_body_collision_steps']:.1f}")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
