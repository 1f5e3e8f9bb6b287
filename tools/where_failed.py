"""Where and how a policy's failed episodes ended (a script).

Re-runs only the episodes that an earlier evaluation of the policy failed, from a
`flipper eval --json` file or from an episodes CSV of docs/candidates/ (`--csv-policy` names its
rows), and counts them by the obstacle they ended at: tipped, stuck, and of those stuck, high-centred
(the belly carrying more than half the robot's weight over the last second) or with the body's front
face against the obstacle (pushed back by as much). Episodes repeat exactly by seed, so these are the
episodes the earlier run failed; the script says how many of them failed again (all, unless the
simulator or the policy changed since).

    python -m flipperctl.tools.where_failed --policy shipped-td3 --episodes policies/shipped/td3_mixed/eval_nominal_mixed_200.json
    python -m flipperctl.tools.where_failed --policy baseline --episodes docs/candidates/residual_price_episodes.csv --csv-policy baseline --suite nominal_mixed_200
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

from ..policies.evaluation import failures_by_obstacle, load_suite, run_episodes


def failed_episodes(path: Path, suite: str | None = None, csv_policy: str | None = None) -> tuple[str, list[tuple[str, int]]]:
    """The suite name and the (entry, seed) pairs of the failed episodes in an eval JSON or an episodes CSV
    (``suite``: the CSV rows' suite)."""
    if path.suffix == ".csv":
        if not (csv_policy and suite):
            raise ValueError(f"{path}: a CSV holds several policies and suites: give --csv-policy and --suite")
        with path.open() as f:
            rows = [r for r in csv.DictReader(f) if r["policy"] == csv_policy and r["suite"] == suite]
        if not rows:
            raise ValueError(f"{path}: no rows of policy {csv_policy!r} on suite {suite!r}")
        return suite, [(r["entry"], int(r["seed"])) for r in rows if r["success"] != "1"]
    result = json.loads(path.read_text())
    return result["suite"], [(e["entry"], int(e["seed"])) for e in result["episodes"] if not e["success"]]


def rerun(policy: str, suite: dict, failed: list[tuple[str, int]], workers: int = 1) -> list[dict]:
    """Records of the (entry, seed) episodes of ``suite`` (a loaded suite), run again."""
    by_entry: dict[str, list[tuple[int, int]]] = {}
    for i, (name, seed) in enumerate(failed):
        by_entry.setdefault(name, []).append((i, seed))
    records = run_episodes(policy, suite, by_entry, workers)
    for r in records:
        r.pop("trace", None)
    return records


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", required=True, help="baseline, shipped-td3, ... or an exported folder: the policy the file evaluated")
    ap.add_argument("--episodes", required=True, type=Path, help="a flipper eval --json file, or an episodes CSV")
    ap.add_argument("--suite", default=None, help="the suite, a name or a TOML file (default: the JSON's; needed with a CSV)")
    ap.add_argument("--csv-policy", default=None, help="the CSV rows' policy label")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default=None, help="write the re-run records and the counts here")
    args = ap.parse_args(argv)
    try:
        suite = load_suite(args.suite) if args.suite else None
        name, failed = failed_episodes(args.episodes, suite["name"] if suite else None, args.csv_policy)
        suite = suite or load_suite(name)
        if suite["name"] != name:
            raise ValueError(f"{args.episodes} holds episodes of suite {name!r}, not {suite['name']!r}")
        records = rerun(args.policy, suite, failed, args.workers)
    except (ValueError, KeyError, FileNotFoundError) as exc:
        print(f"where_failed: {exc}", file=sys.stderr)
        return 2
    counts = failures_by_obstacle(records)
    again = sum(not r["success"] for r in records)
    print(f"{args.policy} on {name}: {len(failed)} failed episodes re-run, {again} failed again.")
    print("| ended at | failed | tipped | stuck | stuck high-centred | stuck, front face |")
    print("|---|---|---|---|---|---|")
    for fam, c in counts.items():
        print(f"| {fam} | {c['failed']} | {c['tipped']} | {c['stuck']} | {c['high_centred']} | {c['front_face']} |")
    if args.json:
        Path(args.json).write_text(json.dumps({"policy": args.policy, "suite": name, "failed_again": again, "counts": counts, "episodes": records}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
