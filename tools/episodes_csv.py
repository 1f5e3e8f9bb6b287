"""Flatten `flipper eval --json` files into one CSV, one row per episode (a script).

Keeps the per-episode outcomes of candidates that are evaluated but not shipped, whose
run folders are not committed (docs/candidates/). Each input is NAME=FILE; NAME labels
the policy in the `policy` column, the file's own `suite` fills the `suite` column.

    python -m flipperctl.tools.episodes_csv --out docs/candidates/x.csv baseline=out/b/select_150.json cand=out/c/select_150.json
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

RESIDUAL_COLUMNS = ("residual_mean_abs", "residual_saturated_share", "residual_flat_share")
END_COLUMNS = ("end_obstacle", "end_belly_push", "end_front_push")  # from 2026-12-18 (fourteenth session) on
COLUMNS = ("policy", "suite", "entry", "seed", "terrain", "difficulty", "success", "tipped", "stuck", *END_COLUMNS, *RESIDUAL_COLUMNS)


def rows(name: str, result: dict) -> list[dict]:
    out = []
    for e in result["episodes"]:
        row = {"policy": name, "suite": result["suite"], "entry": e["entry"], "seed": e["seed"], "terrain": e["terrain"],
               "difficulty": round(e["difficulty"], 4), "success": int(e["success"]), "tipped": int(e["tipped"]),
               "stuck": int(e["stuck"])}
        push = e.get("end_body_push")  # evaluations from before it existed leave these empty
        row["end_obstacle"] = e.get("end_obstacle", "")
        row["end_belly_push"] = round(push["belly"], 3) if push else ""
        row["end_front_push"] = round(push["front"], 3) if push else ""
        for k in RESIDUAL_COLUMNS:  # residual policies only; a column an older eval did not write stays empty
            row[k] = round(e[k], 4) if k in e else ""
        out.append(row)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("inputs", nargs="+", metavar="NAME=FILE", help="a policy label and a flipper eval --json file")
    ap.add_argument("--out", required=True, type=Path)
    args = ap.parse_args(argv)
    table = []
    for item in args.inputs:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            print(f"error: expected NAME=FILE, got {item!r}", file=sys.stderr)
            return 2
        if not Path(path).exists():
            print(f"error: no file {path}", file=sys.stderr)
            return 2
        table += rows(name, json.loads(Path(path).read_text()))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(table)
    print(f"{len(table)} episodes -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
