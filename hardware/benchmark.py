"""Benchmark of the hardware loop: 60 s at 100 Hz against the virtual robot in real-time mode.

    python -m flipperctl.hardware.benchmark                       # one run, JSON on stdout
    python -m flipperctl.hardware.benchmark --rt-priority 0 50 --markdown BENCHMARKS.md

Prints JSON with the period jitter (p50/p99), the TPDO-to-RPDO latency (p99), overruns
and the estimated load of a 1 Mbit/s bus (frame counts by length, 111 bit times per
8-byte frame nominal, 135 with worst-case stuffing).  Targets: p99 jitter <= 0.5 ms,
p99 latency <= 2 ms, load <= 25 %.  The virtual robot runs in this process (python-can's
virtual bus), so its work competes with the controller's for the GIL: on a real bus
that work is done by the drives.  ``--rt-priority N`` runs the loop under SCHED_FIFO
(as a robot computer would); 0 keeps normal scheduling.  ``flipper bench hardware``
calls ``add_arguments``/``run``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

TARGETS = {"jitter_p99_ms": 0.5, "latency_p99_ms": 2.0, "load_worst_case": 0.25}
SECTION = "## Hardware layer (issue 4)"


def machine() -> dict[str, Any]:
    try:
        load = os.getloadavg()
    except OSError:
        load = (float("nan"),) * 3
    return {
        "cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(), "loadavg_1m_at_start": round(load[0], 2),
    }


def run_once(duration: float = 60.0, rt_priority: int = 0, channel: str | None = None, log: str | None = None) -> dict[str, Any]:
    """One benchmark run; returns the figures (and the whole deploy report under "report")."""
    from . import HardwareConfig, SweepPolicy, deploy
    from .timing import set_realtime_priority

    fifo = set_realtime_priority(rt_priority) if rt_priority else False
    try:
        config = HardwareConfig().with_bus(interface="virtual", channel=channel or f"bench_{os.getpid()}_{time.monotonic_ns()}")
        info = machine()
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
        "frames_by_length": b["frames_by_length"], "safety_ok": report["ok"], "can_log": log, "machine": info,
    }
    figures["meets_targets"] = bool(
        figures["jitter_p99_ms"] <= TARGETS["jitter_p99_ms"] and figures["latency_p99_ms"] <= TARGETS["latency_p99_ms"]
        and figures["load_worst_case"] <= TARGETS["load_worst_case"])
    return figures


def markdown(runs: list[dict[str, Any]], command: str) -> str:
    m = runs[0]["machine"]
    loaded = m["loadavg_1m_at_start"] >= 0.75 * m["cpus"]
    lines = [
        SECTION, "",
        f"Command: `{command}`", "",
        f"Machine: {m['cpus']} cores, no GPU, Python {m['python']} ({m['platform']}); the virtual robot runs in the same "
        "process (python-can `virtual` bus), so the drives' work shares the GIL with the controller's; the policy runs "
        "in a process of its own (timing.policy_runner). "
        f"Load average at start {m['loadavg_1m_at_start']}" + (" (the machine was busy with other work)." if loaded else "."), "",
        "Controller at 100 Hz against the virtual robot in real-time mode, SweepPolicy (all flippers on a sine), tracks at "
        "0.25 m/s, 60 s. Jitter is |period - 10 ms|; latency is from the last TPDO received to the last RPDO sent; "
        "bus load of a 1 Mbit/s bus from the frame counts by length (111 bit times per 8-byte frame, 135 with worst-case "
        "stuffing).", "",
        "| scheduling | cycles | jitter p50 / p99 / max (ms) | TPDO->RPDO p50 / p99 / max (ms) | overruns | bus load nominal / worst case | meets targets |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        lines.append(
            f"| {r['scheduling']} | {r['cycles']} | {r['jitter_p50_ms']:.3f} / {r['jitter_p99_ms']:.3f} / {r['jitter_max_ms']:.2f} | "
            f"{r['latency_p50_ms']:.3f} / {r['latency_p99_ms']:.3f} / {r['latency_max_ms']:.2f} | {r['overruns']} | "
            f"{100 * r['load_nominal']:.1f} % / {100 * r['load_worst_case']:.1f} % | {'yes' if r['meets_targets'] else 'no'} |")
    lines += ["", "Targets: p99 jitter <= 0.5 ms, p99 TPDO-to-RPDO latency <= 2 ms, load <= 25 % (worst-case stuffing).",
              "On the robot run the loop under SCHED_FIFO (`flipper deploy --rt-priority 50`, needs CAP_SYS_NICE): the kernel "
              "then gives the cycle the core whenever it is runnable, ahead of other processes (the policy's included).",
              f"Frames per second: {runs[0]['bus_frames_per_s']:.0f} (by data length: {runs[0]['frames_by_length']}); "
              "TPDO2 (velocity, error code) on every 5th SYNC (timing.velocity_tpdo_every) keeps the worst case under 25 %.", ""]
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=60.0, help="seconds per run (default: 60)")
    parser.add_argument("--rt-priority", type=int, nargs="+", default=[0], metavar="N",
                        help="one run per value: 0 normal scheduling, N>0 SCHED_FIFO priority N (default: 0)")
    parser.add_argument("--log", metavar="FILE", help="also record the CAN traffic (.blf/.asc/.log) of the first run")
    parser.add_argument("--json", type=Path, metavar="OUT", help="write the figures as JSON here too")
    parser.add_argument("--markdown", type=Path, metavar="FILE", help=f"write the '{SECTION}' section of this markdown file")


def run(args: argparse.Namespace) -> int:
    runs = [run_once(args.duration, prio, log=args.log if i == 0 else None) for i, prio in enumerate(args.rt_priority)]
    text = json.dumps(runs if len(runs) > 1 else runs[0], indent=2)
    print(text)
    if args.json is not None:
        args.json.write_text(text + "\n")
    if args.markdown is not None:
        cmd = "python -m flipperctl.hardware.benchmark " + " ".join(sys.argv[1:]) if sys.argv[1:] else "python -m flipperctl.hardware.benchmark"
        from ..integration.benchmarks_md import update_section

        update_section(args.markdown, SECTION, markdown(runs, cmd))
    return 0 if all(r["safety_ok"] for r in runs) else 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bench_hardware", description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
