"""What a telemetry record costs the drive loop, by format: ``python -m flipperctl.hardware.mcap_bench``.

The controller writes its record after the cycle's RPDOs are sent (FlipperController._cycle),
so the write is off the TPDO-to-RPDO path; what it takes from the cycle is its own time.  This
times TelemetryWriter.write per record for .csv, .jsonl and .mcap on the same records: those of
a lockstep run of the sweep policy on the in-process virtual robot (or of a CSV telemetry file
given with --records), and reports the median, the tail and the file size per 1000 records.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from .telemetry import TelemetryWriter, read_telemetry

ARRAYS = {"q": 4, "dq": 4, "tau": 4, "q_setpoint": 4, "q_target": 4, "track_position": 2, "track_velocity": 2,
          "track_command": 2, "gyro": 3, "accel": 3, "rpy": 3, "action": 5}
FORMATS = (".csv", ".jsonl", ".mcap")


def records_from_csv(path: str | Path) -> list[dict[str, Any]]:
    """A CSV telemetry file's rows back as the controller's records (arrays as numpy arrays)."""
    out = []
    for row in read_telemetry(path):
        rec: dict[str, Any] = {k: v for k, v in row.items() if k.rsplit("_", 1)[0] not in ARRAYS or not k.rsplit("_", 1)[-1].isdigit()}
        for name, n in ARRAYS.items():
            rec[name] = np.array([row[f"{name}_{i}"] for i in range(n)], dtype=float)
        rec["policy_step"] = row.get("policy_step") in (True, "True")
        rec["invalid_action"] = row.get("invalid_action") or ""
        out.append(rec)
    return out


def recorded_run(cycles: int, folder: Path) -> list[dict[str, Any]]:
    """The records of ``cycles`` lockstep cycles of the sweep policy on the virtual robot."""
    from ..policies.runtime.simple import SweepPolicy
    from .config import HardwareConfig
    from .controller import FlipperController
    from .virtual import NumpyPlant, VirtualRobot

    channel = f"mcap_bench_{os.getpid()}_{time.monotonic_ns()}"
    cfg = HardwareConfig().with_bus(interface="virtual", channel=channel)
    path = folder / "run.csv"
    with VirtualRobot("virtual", channel, NumpyPlant(), mode="lockstep", config=cfg):
        with FlipperController(cfg, SweepPolicy(), speed=0.2, realtime=False, telemetry=path) as ctl:
            ctl.run(cycles=cycles)
    return records_from_csv(path)


def measure(records: list[dict[str, Any]], rounds: int, folder: Path) -> dict[str, dict[str, float]]:
    """Per format: median, p99, p99.9 and max of one write and its CPU time (best round) (us),
    close (ms), bytes per 1000 records."""
    times: dict[str, list[float]] = {f: [] for f in FORMATS}
    medians: dict[str, list[float]] = {f: [] for f in FORMATS}
    closes: dict[str, list[float]] = {f: [] for f in FORMATS}
    cpu: dict[str, list[float]] = {f: [] for f in FORMATS}  # this thread's CPU time per record: blind to preemption
    sizes: dict[str, int] = {}
    for _ in range(rounds):
        for fmt in FORMATS:  # interleaved, so that a busy spell of the machine hits every format
            path = folder / f"bench{fmt}"
            writer = TelemetryWriter(path)
            one = []
            c0 = time.thread_time()
            for rec in records:
                t0 = time.perf_counter()
                writer.write(rec)
                one.append(time.perf_counter() - t0)
            cpu[fmt].append((time.thread_time() - c0) / len(records))
            t0 = time.perf_counter()
            writer.close()
            closes[fmt].append(time.perf_counter() - t0)
            times[fmt] += one
            medians[fmt].append(statistics.median(one))
            sizes[fmt] = path.stat().st_size
    out = {}
    for fmt in FORMATS:
        t = sorted(times[fmt])
        out[fmt] = {"median_us": 1e6 * statistics.median(medians[fmt]), "cpu_us": 1e6 * min(cpu[fmt]), "p99_us": 1e6 * t[int(0.99 * (len(t) - 1))],
                    "p999_us": 1e6 * t[int(0.999 * (len(t) - 1))], "max_us": 1e6 * t[-1],
                    "close_ms": 1e3 * statistics.median(closes[fmt]), "bytes_per_1000_records": 1000 * sizes[fmt] / len(records)}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m flipperctl.hardware.mcap_bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--records", type=Path, metavar="CSV", help="a CSV telemetry file to take the records from (default: a lockstep run)")
    ap.add_argument("--cycles", type=int, default=2000, help="cycles of the lockstep run (default: 2000)")
    ap.add_argument("--rounds", type=int, default=3, help="passes over the records per format (default: 3)")
    ap.add_argument("--json", type=Path, metavar="OUT", help="write the figures here as JSON")
    args = ap.parse_args(argv)
    if args.rounds < 1 or args.cycles < 1:
        ap.error("--rounds and --cycles must be at least 1")
    with tempfile.TemporaryDirectory(prefix="mcap_bench_") as tmp:
        folder = Path(tmp)
        records = records_from_csv(args.records) if args.records else recorded_run(args.cycles, folder)
        result = measure(records, args.rounds, folder)
    load = os.getloadavg()
    for fmt, r in result.items():
        print(f"{fmt:7s} write median {r['median_us']:6.1f} us  CPU {r['cpu_us']:6.1f} us  p99 {r['p99_us']:7.1f} us  p99.9 {r['p999_us']:7.1f} us  "
              f"max {r['max_us']:8.1f} us  close {r['close_ms']:6.1f} ms  {r['bytes_per_1000_records'] / 1e3:6.1f} kB per 1000 records")
    print(f"{len(records)} records x {args.rounds} rounds; load average {load[0]:.2f} on {os.cpu_count()} CPUs")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"records": len(records), "rounds": args.rounds, "load_average": load, "formats": result}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
