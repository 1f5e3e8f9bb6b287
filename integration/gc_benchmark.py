"""How long a full garbage collection stops the drive loop, with and without the
controller's heap freeze (timing.freeze_gc), and whether the run survives it.

    flipper bench gc --ballast 1000000 --runs 3   # records benchmarks/gc_pause.json

Each run drives the shipped TD3 over the virtual CAN bus on flat ground for 1 s (100 cycles,
lockstep) and forces a full collection (gc.collect) after the 10th cycle. ``--ballast`` objects
are kept alive before the controller is configured, standing in for a long-lived process's heap
(a pytest run, a notebook). The pause is the timing report's gc_pause_max_ms. A full
collection stops every thread of the process: the cycle, the controller's heartbeat thread and,
here, the virtual robot; with the heap frozen at configure it scans only what the loop allocated.
"""

from __future__ import annotations

import argparse
import gc
import shlex
import statistics
import sys

from ..hardware.config import HardwareConfig
from .benchmark_report import ROOT, measure


def one_run(freeze: bool) -> dict:
    from .over_can import once_after_cycle, run_over_can

    cfg = HardwareConfig.from_dict({"timing": {"freeze_gc": freeze}})
    rec = run_over_can("shipped", "flat", 0.0, 0, max_seconds=1.0, on_cycle=once_after_cycle(10, gc.collect), hardware_config=cfg)
    return {"pause_ms": rec["report"]["timing"]["gc_pause_max_ms"], "cycles": rec["cycles"], "stopped": rec["safety_stopped"]}


def pauses(ballast: int, runs: int) -> dict:
    """``runs`` runs with the heap frozen and as many without, beside ``ballast`` live objects."""
    kept = [[i, (i,)] for i in range(ballast)]
    heap = len(gc.get_objects())
    rows = []
    for freeze in (True, False):
        done = [one_run(freeze) for _ in range(runs)]
        ms = [r["pause_ms"] for r in done]
        survived = sum(r["cycles"] == 100 and not r["stopped"] for r in done)
        rows.append({"freeze_gc": freeze, "pause_ms": ms, "pause_ms_median": statistics.median(ms), "pause_ms_max": max(ms),
                     "survived": survived, "runs": runs})
        print(f"freeze_gc={freeze}: full collection {statistics.median(ms):.0f} ms median, {max(ms):.0f} max; "
              f"{survived} of {runs} runs completed without a stop", flush=True)
    del kept
    return {"ballast": ballast, "heap_objects": heap, "rows": rows}


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--ballast", type=int, default=1_000_000, help="objects kept alive before configure (default: 1000000)")
    ap.add_argument("--runs", type=int, default=3, help="runs per setting (default: 3)")
    ap.add_argument("--out", default=str(ROOT / "gc_pause.json"), help="result file (default: benchmarks/gc_pause.json)")


def run(args: argparse.Namespace, command: str) -> int:
    if args.ballast < 0 or args.runs < 1:
        raise SystemExit("error: --ballast must be >= 0 and --runs >= 1")
    measure("gc_pause", command, lambda: pauses(args.ballast, args.runs), args.out)
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m flipperctl.integration.gc_benchmark", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(ap)
    args = ap.parse_args(argv)
    if args.ballast < 0 or args.runs < 1:
        ap.error("--ballast must be >= 0 and --runs >= 1")
    return run(args, shlex.join([*ap.prog.split(), *(sys.argv[1:] if argv is None else argv)]))


if __name__ == "__main__":
    raise SystemExit(main())
