"""How long a full garbage collection stops the drive loop, with and without the
controller's heap freeze (timing.freeze_gc), and whether the run survives it (a script).

    python -m flipperctl.integration.gc_benchmark --ballast 1000000 --runs 3 --markdown BENCHMARKS.md

Each run drives the shipped TD3 over the virtual CAN bus on flat ground for 1 s (100 cycles,
lockstep) and forces a full collection (gc.collect) after the 10th cycle. ``--ballast`` objects
are kept alive before the controller is configured, standing in for a long-lived process's heap
(a pytest session, a notebook). The pause is the timing report's gc_pause_max_ms.
"""

from __future__ import annotations

import argparse
import gc
import statistics
import time
from pathlib import Path

from ..hardware.config import HardwareConfig
from .benchmarks_md import arguments, machine_line, update_section
from .over_can import once_after_cycle, run_over_can

SECTION = "## Garbage-collection pauses in the drive loop (issue 4)"


def one_run(freeze: bool) -> dict:
    cfg = HardwareConfig.from_dict({"timing": {"freeze_gc": freeze}})
    rec = run_over_can("shipped", "flat", 0.0, 0, max_seconds=1.0, on_cycle=once_after_cycle(10, gc.collect), hardware_config=cfg)
    return {"pause_ms": rec["report"]["timing"]["gc_pause_max_ms"], "cycles": rec["cycles"], "stopped": rec["safety_stopped"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ballast", type=int, default=1_000_000, help="objects kept alive before configure (default: 1000000)")
    ap.add_argument("--runs", type=int, default=3, help="runs per setting (default: 3)")
    ap.add_argument("--markdown", default=None, metavar="FILE", help="write the figures into this file's section")
    args = ap.parse_args(argv)
    if args.ballast < 0 or args.runs < 1:
        ap.error("--ballast must be >= 0 and --runs >= 1")
    machine = machine_line()
    ballast = [[i, (i,)] for i in range(args.ballast)]
    heap = len(gc.get_objects())
    rows = []
    t0 = time.time()
    for freeze in (True, False):
        runs = [one_run(freeze) for _ in range(args.runs)]
        pauses = [r["pause_ms"] for r in runs]
        survived = sum(r["cycles"] == 100 and not r["stopped"] for r in runs)
        rows.append((freeze, statistics.median(pauses), max(pauses), survived, len(runs)))
        print(f"freeze_gc={freeze}: full collection {statistics.median(pauses):.0f} ms median, {max(pauses):.0f} max; "
              f"{survived} of {len(runs)} runs completed without a stop", flush=True)
    del ballast
    lines = [SECTION, "", f"Command: `python -m flipperctl.integration.gc_benchmark {arguments(argv)}`", "",
             f"Machine: {machine}; {time.time() - t0:.0f} s. Heap: {heap} objects tracked by the collector at the start.", "",
             "| timing.freeze_gc | full collection in the loop: median | max | runs without a stop (100 cycles) |", "|---|---|---|---|"]
    lines += [f"| {'on (default)' if f else 'off'} | {med:.0f} ms | {mx:.0f} ms | {ok} of {n} |" for f, med, mx, ok, n in rows]
    lines += ["", "A full collection stops every thread of the process: the cycle, the controller's heartbeat thread and, "
              "here, the virtual robot. With the heap frozen at configure it scans only what the loop allocated. "
              "Runs without a stop with freeze_gc off rely on the virtual robot not counting a whole-process stall "
              "as a lost heartbeat (hardware/virtual/robot.py); on a real robot the bus would have gone that long without a SYNC. "
              "Before the virtual robot learnt that (2026-12-18), forced collections of 474-666 ms with freeze_gc off stopped "
              "4 of 4 runs after 11 cycles with EMCY 0x8130 from front_left: the failure a CI run met once in session 11."]
    if args.markdown:
        update_section(Path(args.markdown), SECTION, "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
