"""Soak of the split deploy: the controller in this process, the virtual robot in its own, for an hour.

    flipper bench soak --minutes 60          # records benchmarks/soak.json
    flipper bench soak --minutes 2 --out out/soak_smoke.json

The virtual robot (numpy plant) serves its bus on 127.0.0.1 (``flipper virtual-robot``);
the controller connects over python-can-remote (interface ``remote``) and runs the sweep
policy with the tracks at 0.25 m/s in real time.  Checked at the end:

* memory: the resident set of both processes, sampled every ``--sample`` s; its growth
  from the end of the warm-up to the end of the run must stay below 5 MB;
* overruns: under 0.1 % of the cycles (the loop runs in one-minute segments back to back:
  a single run keeps 8 bytes per cycle and timing series for its percentiles);
* safety stops: none expected; one is counted with its reason and time, and the soak
  re-arms and drives on (memory and frames are still measured);
* frames: every frame the controller wrote to the connection was read by the robot's
  bridge and put on its bus, and every frame the bridge wrote was read by the
  controller (both ends count; the close handshake drains what is in flight).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import threading
import time
from typing import Any

import numpy as np

from .benchmark_report import ROOT, measure
from .robot_process import RobotProcess, rss_bytes

TARGETS = {"rss_growth_mb": 5.0, "overrun_fraction": 0.001}


def soak(minutes: float, warmup_minutes: float, sample_s: float = 10.0, rt_priority: int = 0, speed: float = 0.25,
         segment_s: float = 60.0) -> dict[str, Any]:
    """One soak run; returns its figures and its samples.  Timing figures: the median over the
    one-minute segments and the worst segment (``*_worst_ms``)."""
    from ..hardware.config import HardwareConfig
    from ..hardware.controller import FlipperController
    from ..hardware.errors import ArmingError
    from ..hardware.safety import stop_events
    from ..hardware.timing import set_realtime_priority
    from ..policies.runtime.simple import SweepPolicy

    if minutes <= 0 or not 0 <= warmup_minutes < minutes:
        raise ValueError(f"need minutes > 0 and 0 <= warm-up < minutes, got {minutes} and {warmup_minutes}")
    fifo = set_realtime_priority(rt_priority) if rt_priority else False
    samples: list[dict[str, float]] = []
    segments: list[dict[str, Any]] = []
    rearm_refused: list[str] = []
    with RobotProcess(rt_priority=rt_priority) as robot:
        cfg = HardwareConfig().with_bus(interface="remote", channel=robot.url).validate()
        ctl = FlipperController(cfg, SweepPolicy(), speed=speed, realtime=True)
        done = threading.Event()
        t0 = time.monotonic()

        def sampler() -> None:
            while not done.is_set():
                try:
                    samples.append({"t_s": round(time.monotonic() - t0, 1), "controller_rss": rss_bytes(os.getpid()),
                                    "robot_rss": rss_bytes(robot.pid), "cycles": ctl.cycle_index})
                except OSError:
                    pass
                done.wait(sample_s)

        try:
            ctl.configure()
            ctl.activate()
            bus = ctl.network.bus  # type: ignore[union-attr]
            threading.Thread(target=sampler, name="soak rss", daemon=True).start()
            # One-minute runs back to back: a run keeps 8 bytes per cycle and timing series for its
            # percentiles (about 12 MB an hour), by design; growth beyond that is what is measured here.
            end = time.monotonic() + minutes * 60.0
            while end - time.monotonic() >= 10 * cfg.timing.period:
                seg = ctl.run(duration=min(segment_s, end - time.monotonic()))["timing"]
                if seg["cycles"] > 1:
                    segments.append(seg)
                if ctl.supervisor.stopped:  # counted below; the operator re-arms so that the soak goes on driving
                    ctl.reset_faults()
                    try:
                        ctl.arm()
                    except ArmingError as exc:
                        rearm_refused.append(str(exc))
            ctl.deactivate()
            stopped = ctl.supervisor.events
        finally:
            done.set()
            ctl.cleanup()
            if fifo:
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        time.sleep(0.5)  # the bridge logs the closed connection
        conn = robot.status()["connections"][-1]
        robot_alive = robot.alive()
    t = {"cycles": sum(g["cycles"] for g in segments), "overruns": sum(g["overruns"] for g in segments)}
    for key in ("jitter_p50_ms", "jitter_p99_ms", "latency_p50_ms", "latency_p99_ms"):
        t[key] = float(np.median([g[key] for g in segments])) if segments else float("nan")
        t[key.replace("_ms", "_worst_ms")] = max((g[key] for g in segments), default=float("nan"))
    t["jitter_max_ms"] = max((g["jitter_max_ms"] for g in segments), default=float("nan"))
    t["latency_max_ms"] = max((g["latency_max_ms"] for g in segments), default=float("nan"))
    t["tpdo_timeouts"] = sum(g["tpdo_timeouts"] for g in segments)
    t["gc_collections"] = sum(g["gc_collections"] for g in segments)
    t["gc_pause_max_ms"] = max((g["gc_pause_max_ms"] for g in segments), default=0.0)
    after = [s for s in samples if s["t_s"] >= warmup_minutes * 60.0]
    growth = {k: (after[-1][k] - after[0][k]) / 1e6 if len(after) >= 2 else None for k in ("controller_rss", "robot_rss")}
    overrun_fraction = t["overruns"] / max(1, t["cycles"])
    frames = {"controller_sent": bus.tx_frames, "robot_received": conn["rx_frames"],
              "robot_sent": conn["tx_frames"], "controller_received": bus.rx_frames}
    lost = {"to_robot": frames["controller_sent"] - frames["robot_received"], "to_controller": frames["robot_sent"] - frames["controller_received"]}
    stops = stop_events([e.as_dict() for e in stopped])
    for e in stops:
        e["t_s"] = round(e["time"] - t0, 2)  # into the soak
    res = {
        "minutes": minutes, "warmup_minutes": warmup_minutes, "scheduling": f"SCHED_FIFO {rt_priority}" if fifo else "normal (SCHED_OTHER)",
        "cycles": t["cycles"], "overruns": t["overruns"], "overrun_fraction": overrun_fraction,
        "segment_s": segment_s, "segments": len(segments),
        **{k: v for k, v in t.items() if k not in ("cycles", "overruns")},
        "rss_growth_mb": growth, "rss_start_mb": {k: after[0][k] / 1e6 for k in ("controller_rss", "robot_rss")} if after else None,
        "frames": frames, "frames_lost": lost, "safety_stops": stops, "rearm_refused": rearm_refused, "robot_alive_at_end": robot_alive,
        "samples": samples,
    }
    res["checks"] = {
        "rss_growth": all(g is not None and g < TARGETS["rss_growth_mb"] for g in growth.values()),
        "overruns": overrun_fraction < TARGETS["overrun_fraction"],
        "no_frame_lost": lost == {"to_robot": 0, "to_controller": 0},
        "no_safety_stop": not stops,
    }
    res["passed"] = all(res["checks"].values())
    return res


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--minutes", type=float, default=60.0, help="length of the run (default: 60)")
    ap.add_argument("--warmup-minutes", type=float, default=None, help="memory growth counts from here (default: 5, or a quarter of a shorter run)")
    ap.add_argument("--sample", type=float, default=10.0, metavar="S", help="seconds between memory samples (default: 10)")
    ap.add_argument("--rt-priority", type=int, default=50, metavar="N",
                    help="SCHED_FIFO priority of both processes, as on a robot computer; 0 normal scheduling (default: 50; normal where refused)")
    ap.add_argument("--out", default=str(ROOT / "soak.json"), help="result file (default: benchmarks/soak.json)")


def run(args: argparse.Namespace, command: str) -> int:
    warm = args.warmup_minutes if args.warmup_minutes is not None else min(5.0, args.minutes / 4.0)
    res = measure("soak", command, lambda: soak(args.minutes, warm, args.sample, args.rt_priority), args.out)
    print(json.dumps({k: v for k, v in res.items() if k != "samples"}, indent=1, default=str))
    return 0 if res["passed"] else 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m flipperctl.integration.soak", description=__doc__.split("\n\n")[0])
    add_arguments(ap)
    args = ap.parse_args(argv)
    return run(args, shlex.join([*ap.prog.split(), *(sys.argv[1:] if argv is None else argv)]))


if __name__ == "__main__":
    raise SystemExit(main())
