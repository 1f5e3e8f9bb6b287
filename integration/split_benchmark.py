"""Deploy-loop timing with the virtual robot in this process and in a process of its own.

    flipper bench split                      # records benchmarks/split.json
    flipper bench split --seconds 10 --rt-priority 50 --out out/split.json

Each row runs the sweep policy (tracks at 0.25 m/s) for ``--seconds`` at 100 Hz:

* in-process: the virtual robot on python-can's ``virtual`` bus in the controller's
  process (today's ``flipper deploy``);
* split: the virtual robot in its own process (``flipper virtual-robot``), served on
  127.0.0.1 by python-can-remote's websocket bridge; the controller connects with
  interface ``remote``;

each quiet and beside one competing busy process (``python -c "while True: pass"``),
under each ``--rt-priority`` (0: normal scheduling; N: SCHED_FIFO N for the controller
and, in split mode, the robot process).  Reported: period jitter p99, TPDO-to-RPDO
latency p50 / p99, overruns, and the machine's load average around each row.
Target: split mode with one busy process, p99 jitter <= 1 ms and no overrun.
"""

from __future__ import annotations

import argparse
import os
import shlex
import subprocess
import sys
import time
from typing import Any

from .benchmark_report import ROOT, load_average, measure
from .robot_process import RobotProcess

TARGET = {"jitter_p99_ms": 1.0, "overruns": 0}
MODES = ("in-process", "split")
LOADS = ("quiet", "one busy process")


def run_row(mode: str, busy: bool, seconds: float, rt_priority: int) -> dict[str, Any]:
    """One row of the table."""
    from ..hardware import HardwareConfig, deploy
    from ..hardware.timing import set_realtime_priority
    from ..policies.runtime.simple import SweepPolicy

    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if busy else None
    load0 = load_average()
    robot = None
    fifo = set_realtime_priority(rt_priority) if rt_priority else False
    try:
        if mode == "split":
            robot = RobotProcess(rt_priority=rt_priority if fifo else 0).start()
            cfg = HardwareConfig().with_bus(interface="remote", channel=robot.url)
        else:
            cfg = HardwareConfig().with_bus(interface="virtual", channel=f"split_bench_{os.getpid()}_{time.monotonic_ns()}")
        report = deploy(cfg, SweepPolicy(), duration=seconds, speed=0.25, virtual_robot=mode == "in-process", robot_mode="realtime")
    finally:
        if fifo:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        if robot is not None:
            robot.stop()
            robot.cleanup()
        if hog is not None:
            hog.kill()
            hog.wait()
    t = report["timing"]
    row = {
        "mode": mode, "load": LOADS[1] if busy else LOADS[0], "scheduling": f"SCHED_FIFO {rt_priority}" if fifo else "normal (SCHED_OTHER)",
        "seconds": seconds, "cycles": t["cycles"], "jitter_p50_ms": t["jitter_p50_ms"], "jitter_p99_ms": t["jitter_p99_ms"],
        "jitter_max_ms": t["jitter_max_ms"], "latency_p50_ms": t["latency_p50_ms"], "latency_p99_ms": t["latency_p99_ms"],
        "overruns": t["overruns"], "tpdo_timeouts": t["tpdo_timeouts"], "safety_ok": report["ok"],
        "load_average": {"start": load0, "end": load_average()},
    }
    row["meets_target"] = bool(row["jitter_p99_ms"] <= TARGET["jitter_p99_ms"] and row["overruns"] <= TARGET["overruns"])
    return row


def benchmark(seconds: float, priorities: list[int]) -> dict[str, Any]:
    rows = []
    for prio in priorities:
        for busy in (False, True):
            for mode in MODES:
                rows.append(run_row(mode, busy, seconds, prio))
                r = rows[-1]
                print(f"{r['mode']:10s} {r['load']:16s} {r['scheduling']:20s} jitter p99 {r['jitter_p99_ms']:.3f} ms  latency p50/p99 "
                      f"{r['latency_p50_ms']:.3f}/{r['latency_p99_ms']:.3f} ms  overruns {r['overruns']}  load {r['load_average']}", flush=True)
    return {"target": TARGET, "rows": rows}


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--seconds", type=float, default=30.0, help="seconds per row (default: 30)")
    ap.add_argument("--rt-priority", type=int, nargs="+", default=[0, 50], metavar="N",
                    help="the rows once per value: 0 normal scheduling, N SCHED_FIFO N (default: 0 50)")
    ap.add_argument("--out", default=str(ROOT / "split.json"), help="result file (default: benchmarks/split.json)")


def run(args: argparse.Namespace, command: str) -> int:
    if args.seconds <= 0:
        raise SystemExit("error: --seconds must be > 0")
    measure("split", command, lambda: benchmark(args.seconds, args.rt_priority), args.out)
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m flipperctl.integration.split_benchmark", description=__doc__.split("\n\n")[0])
    add_arguments(ap)
    args = ap.parse_args(argv)
    return run(args, shlex.join([*ap.prog.split(), *(sys.argv[1:] if argv is None else argv)]))


if __name__ == "__main__":
    raise SystemExit(main())
