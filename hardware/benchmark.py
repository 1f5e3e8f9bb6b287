"""Benchmark of the hardware loop: 60 s at 100 Hz against the virtual robot in real-time mode.

    flipper bench hardware --rt-priority 0 50      # records benchmarks/hal_timing.json
    python -m flipperctl.hardware.benchmark        # one run, JSON on stdout only

Prints JSON with the period jitter (p50/p99), the TPDO-to-RPDO latency (p99), overruns
and the estimated load of a 1 Mbit/s bus (frame counts by length, 111 bit times per
8-byte frame nominal, 135 with worst-case stuffing).  Targets: p99 jitter <= 0.5 ms,
p99 latency <= 2 ms, load <= 25 %.  The virtual robot runs in this process (python-can's
virtual bus), so its work competes with the controller's for the GIL: on a real bus
that work is done by the drives.  ``--rt-priority N`` runs the loop under SCHED_FIFO
(as a robot computer would); 0 keeps normal scheduling.  ``flipper bench hardware``
calls ``add_arguments`` and ``measure``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any

TARGETS = {"jitter_p99_ms": 0.5, "latency_p99_ms": 2.0, "load_worst_case": 0.25}


def run_once(duration: float = 60.0, rt_priority: int = 0, channel: str | None = None, log: str | None = None) -> dict[str, Any]:
    """One benchmark run; returns the figures (and the whole deploy report under "report")."""
    from ..policies.runtime.simple import SweepPolicy
    from . import HardwareConfig, deploy
    from .timing import set_realtime_priority

    fifo = set_realtime_priority(rt_priority) if rt_priority else False
    try:
        config = HardwareConfig().with_bus(interface="virtual", channel=channel or f"bench_{os.getpid()}_{time.monotonic_ns()}")
        report = deploy(config, SweepPolicy(), duration=duration, speed=0.25, can_log=log, virtual_robot=True, robot_mode="realtime")
    finally:
        if fifo:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    t, b = report["timing"], report["bus"]
    figures = {
        "scheduling": f"SCHED_FIFO {rt_priority}" if fifo else "normal (SCHED_OTHER)",
        "duration_s": duration, "cycles": t["cycles"], "cycle_hz": report["config"]["cycle_hz"],
        "jitter_p50_ms": t["jitter_p50_ms"], "jitter_p99_ms": t["jitter_p99_ms"], "jitter_max_ms": t["jitter_max_ms"],
        "latency_p50_ms": t["latency_p50_ms"], "latency_p99_ms": t["latency_p99_ms"], "latency_max_ms": t["latency_max_ms"],
        "overruns": t["overruns"], "tpdo_timeouts": t["tpdo_timeouts"],
        "bus_frames_per_s": b["frames_per_s"], "load_nominal": b["load_nominal"], "load_worst_case": b["load_worst_case"],
        "frames_by_length": b["frames_by_length"], "safety_ok": report["ok"], "can_log": log,
    }
    figures["meets_targets"] = bool(
        figures["jitter_p99_ms"] <= TARGETS["jitter_p99_ms"] and figures["latency_p99_ms"] <= TARGETS["latency_p99_ms"]
        and figures["load_worst_case"] <= TARGETS["load_worst_case"])
    return figures


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=60.0, help="seconds per run (default: 60)")
    parser.add_argument("--rt-priority", type=int, nargs="+", default=[0], metavar="N",
                        help="one run per value: 0 normal scheduling, N>0 SCHED_FIFO priority N (default: 0)")
    parser.add_argument("--log", metavar="FILE", help="also record the CAN traffic (.blf/.asc/.log) of the first run")


def measure(args: argparse.Namespace) -> list[dict[str, Any]]:
    """One run per ``--rt-priority`` value, printed as it ends."""
    runs = []
    for i, prio in enumerate(args.rt_priority):
        runs.append(run_once(args.duration, prio, log=args.log if i == 0 else None))
        print(json.dumps({k: v for k, v in runs[-1].items() if k != "frames_by_length"}), flush=True)
    return runs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m flipperctl.hardware.benchmark", description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    runs = measure(parser.parse_args(argv))
    return 0 if all(r["safety_ok"] for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
