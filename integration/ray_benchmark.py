"""Evaluation episodes per second: in this process, in local worker processes, and on a local Ray instance.

One suite's episodes (by default 20 of the baseline on ``nominal_mixed``) run three ways: one
process, ``--workers`` processes (evaluation's ProcessPoolExecutor), and Ray tasks on a local
instance with as many CPUs (policies.learning.ray_cluster), twice: the first run on Ray pays for its
workers' first imports, the second finds them warm. Ray's start is timed apart. Every way must give
the records of the one-process run (checked), and the sockets the Ray instance listened on are
recorded, each with whether it is on loopback.

    flipper bench ray                          # records benchmarks/ray.json
    flipper bench ray --episodes 6 --out out/ray.json
"""

from __future__ import annotations

import argparse
import time


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--policy", default="baseline", help="policy to evaluate (default: baseline)")
    ap.add_argument("--suite", default="nominal_mixed", help="suite (default: nominal_mixed, the mixed course)")
    ap.add_argument("--episodes", type=int, default=20, help="episodes per suite entry (default: 20)")
    ap.add_argument("--workers", type=int, default=2, help="local worker processes and CPUs of the local Ray instance (default: 2)")
    ap.add_argument("--out", default=None, help="result file (default: benchmarks/ray.json)")


def _slim(records: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "trace"} for r in records]


def measure(args: argparse.Namespace) -> dict:
    """Seconds and episodes/s of each way to run the episodes, Ray's start, and whether the records agree."""
    from ..policies.learning.evaluation import evaluate, load_suite
    from ..policies.learning.ray_cluster import episodes_on, listening_sockets

    if args.episodes < 1 or args.workers < 2:
        raise ValueError("--episodes must be >= 1 and --workers >= 2")
    suite = load_suite(args.suite)
    rows, reference = [], None

    def timed(how: str, workers: int, **kw) -> None:
        nonlocal reference
        t0 = time.perf_counter()
        res = evaluate(args.policy, suite, episodes=args.episodes, workers=workers, **kw)
        seconds = time.perf_counter() - t0
        n = len(res["episodes"])
        same = reference is None or _slim(res["episodes"]) == reference
        reference = reference or _slim(res["episodes"])
        rows.append({"how": how, "workers": workers, "episodes": n, "seconds": round(seconds, 2), "episodes_per_s": round(n / seconds, 3),
                     "same_records": same})
        print(f"{how:32s} {workers} workers  {n} episodes  {seconds:7.1f} s  {n / seconds:6.3f} episodes/s  same records: {same}", flush=True)

    timed("one process", 1)
    timed("local worker processes", args.workers)
    t0 = time.perf_counter()
    with episodes_on("local", num_cpus=args.workers):
        start = time.perf_counter() - t0
        print(f"Ray start: {start:.1f} s", flush=True)
        sockets = listening_sockets()
        timed("Ray tasks, first run", args.workers)
        timed("Ray tasks, second run", args.workers)
    return {"policy": args.policy, "suite": suite["name"], "episodes_per_entry": args.episodes, "workers": args.workers,
            "ray_start_seconds": round(start, 2), "rows": rows, "records_identical": all(r["same_records"] for r in rows),
            "ray_sockets": [{k: s[k] for k in ("process", "proto", "address", "loopback")} for s in sockets]}


def run(args: argparse.Namespace, command_line: str) -> int:
    """`flipper bench ray`: measure and record in benchmarks/ray.json (or --out); 1 where the records differ or Ray left loopback."""
    from .benchmark_report import measure as record

    res = record("ray", command_line, lambda: measure(args), args.out)
    return 0 if res["records_identical"] and all(s["loopback"] for s in res["ray_sockets"]) else 1
