"""Crash faults between the controller's process and the virtual robot's (split deploy).

The virtual robot runs in a process of its own (``flipper virtual-robot``, numpy plant),
served on 127.0.0.1; the controller connects with interface ``remote``.  Each scenario
crashes one side ``ONSET`` s after the drives are enabled and checks that the robot
ends in a safe state within three heartbeat periods, that the reaction is logged with
its cause, and that the controller exits with a clear message (or, when the controller
was the one killed, that a new controller can connect and drive again).  Both processes
run under SCHED_FIFO 50 (as `flipper bench faults --rt-priority 50`), and the heartbeat
timeout is two periods (HEARTBEAT_TIMEOUT: a consumer counts from the last heartbeat it
saw, up to a period before the crash):

- ``kill -9 of the virtual robot``: the controller sees its connection closed and stops;
- ``kill -9 of the controller``: the bridge stops the controller's heartbeat at once;
  the drives' heartbeat consumers (0x1016) stop the robot on their timeout; a new
  controller finds the drives in FAULT, refuses to drive until it resets them, then drives;
- ``SIGSTOP of the virtual robot``: a frozen robot; its TPDOs go stale and the controller
  stops, then ends the run when the robot has been silent for the link timeout;
- ``bridge drops the connection``: both sides react, each on its own evidence.

``integration.fault_matrix`` includes these scenarios (``flipper bench faults``);
``python -m flipperctl.integration.crash_faults`` runs them alone.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..hardware import protocol as p
from ..hardware.config import HardwareConfig
from ..hardware.safety import SafetyState, stop_events, stop_message
from .robot_process import RobotProcess

ONSET = 2.0  # s after the drives are enabled
LINK_TIMEOUT = 1.0  # s of silence after which the controller gives a frozen robot up
# A drive's consumer counts its timeout from the last heartbeat it saw, up to one period
# before the crash: within three periods of the crash needs a timeout of at most two.
HEARTBEAT_TIMEOUT = 0.2  # s, with the default 0.1 s heartbeat period
RT_PRIORITY = 50  # both processes under SCHED_FIFO, as on the robot (`flipper bench faults --rt-priority 50`)


def crash_config() -> HardwareConfig:
    """The configuration the scenarios run with (see HEARTBEAT_TIMEOUT)."""
    return HardwareConfig.from_dict({"timing": {"heartbeat_timeout": HEARTBEAT_TIMEOUT}})


@dataclass(frozen=True)
class CrashScenario:
    name: str
    kind: str  # "kill robot", "kill controller", "freeze robot", "drop bridge"
    note: str = ""


SCENARIOS = (
    CrashScenario("kill -9 of the virtual robot process", "kill robot",
                  "the connection closes with the process: the controller stops and exits naming the lost connection"),
    CrashScenario("kill -9 of the controller process", "kill controller",
                  "the bridge stops the controller's heartbeat with its connection; the drives stop on their consumer timeout; a new controller then connects and drives"),
    CrashScenario("SIGSTOP of the virtual robot process", "freeze robot",
                  "TPDOs and heartbeats stop: the controller stops, then gives the silent robot up after the link timeout"),
    CrashScenario("the bridge drops the connection", "drop bridge",
                  "both sides see the connection go: the controller stops and exits; the drives stop on the lost heartbeat"),
)


def scenarios() -> list[CrashScenario]:
    return list(SCENARIOS)


def _within(config: HardwareConfig) -> float:
    return 3.0 * config.timing.heartbeat_period


def _drives_stopped_after(status: dict[str, Any], t_fault: float) -> tuple[float | None, list[str]]:
    """Latest time (wall clock) at which a drive left OPERATION ENABLED after ``t_fault``, and
    the drives' fault reasons since; None if some drive is still enabled."""
    latest, why = 0.0, []
    for d in status["drives"].values():
        if d["state"] == p.OPERATION_ENABLED:
            return None, why
        left = [t for t, s in d["changes"] if t >= t_fault - 0.05 and s != p.OPERATION_ENABLED]
        if not left:
            return None, why
        latest = max(latest, min(left))
        why += [w for _, w, t in d["faults"] if t >= t_fault - 0.05]
    return latest, why


def _wait_drives_stopped(robot: RobotProcess, t_fault: float, timeout: float = 3.0) -> tuple[float | None, list[str], dict | None]:
    end = time.time() + timeout
    status = None
    while time.time() < end:
        try:
            status = robot.status(timeout=0.5)
        except OSError:
            time.sleep(0.05)
            continue
        t, why = _drives_stopped_after(status, t_fault)
        if t is not None:
            return t, why, status
        time.sleep(0.05)
    return None, [], status


def _controller_here(sc: CrashScenario, robot: RobotProcess, config: HardwareConfig) -> dict[str, Any]:
    """Scenarios whose controller runs in this process: the fault hits the robot or the bridge."""
    from ..hardware.controller import FlipperController
    from ..hardware.remote import link, watch_link
    from ..policies.runtime.simple import SweepPolicy

    cfg = config.with_bus(interface="remote", channel=robot.url).validate()
    ctl = FlipperController(cfg, SweepPolicy(), speed=0.25, realtime=True)
    run_stop, ended = threading.Event(), threading.Event()
    fault: dict[str, float] = {}
    lk = link(cfg.bus.channel)

    def on_end() -> None:  # the link's verdict is a safety stop with its reason, then the run ends
        ended.wait()
        ctl.supervisor.trip(SafetyState.QUICK_STOP, lk.reason or "the virtual robot's run ended")
        time.sleep(0.3)
        run_stop.set()

    def inject() -> None:
        time.sleep(ONSET)
        fault["wall"], fault["mono"] = time.time(), time.monotonic()
        if sc.kind == "kill robot":
            robot.signal(signal.SIGKILL)
        elif sc.kind == "freeze robot":
            robot.signal(signal.SIGSTOP)
        elif sc.kind == "drop bridge":
            robot.signal(signal.SIGUSR1)

    try:
        ctl.configure()
        ctl.activate()
        watch_link(cfg.bus.channel, ended, silent_after=LINK_TIMEOUT)
        threading.Thread(target=on_end, daemon=True).start()
        threading.Thread(target=inject, daemon=True).start()
        ctl.run(duration=ONSET + 10.0, stop=run_stop)
        events = [e.as_dict() for e in ctl.supervisor.events]
    finally:
        ctl.cleanup()
    robot_stop = None
    drive_reasons: list[str] = []
    if sc.kind == "drop bridge":
        t, drive_reasons, _ = _wait_drives_stopped(robot, fault["wall"])
        robot_stop = None if t is None else t - fault["wall"]
    if sc.kind == "freeze robot":
        robot.signal(signal.SIGCONT)
    t_fault = fault.get("mono", float("inf"))
    early = [e for e in stop_events(events) if e["time"] < t_fault]
    stops = [e for e in stop_events(events) if e["time"] >= t_fault]
    first = stops[0] if stops else None
    return {"controller_stop_s": None if first is None else first["time"] - t_fault, "message": stop_message(first) if first else "",
            "exit_message": lk.reason, "robot_stop_s": robot_stop, "drive_reasons": drive_reasons, "events": events,
            "early_stops": [stop_message(e) for e in early]}


def _controller_process(sc: CrashScenario, robot: RobotProcess, config: HardwareConfig, workdir: Path) -> dict[str, Any]:
    """kill -9 of a controller process; then a second controller connects and drives."""
    from .robot_process import config_overrides

    cfg_file = workdir / "controller_config.json"
    cfg_file.write_text(json.dumps(config_overrides(config)))
    cmd = [sys.executable, "-m", "flipperctl.tools.hardware_commands", "deploy", "--interface", "remote", "--channel", robot.url,
           "--policy", "sweep", "--speed", "0.25", "--duration", "30", "--config", str(cfg_file), "--rt-priority", str(robot.rt_priority)]
    out = workdir / "controller.log"
    with open(out, "wb") as f:
        ctl = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    try:
        end = time.time() + 60.0
        while time.time() < end:  # until every drive is enabled
            try:
                st = robot.status(timeout=0.5)
                if all(d["state"] == p.OPERATION_ENABLED for d in st["drives"].values()):
                    break
            except OSError:
                pass
            if ctl.poll() is not None:
                raise RuntimeError(f"the controller exited before enabling the drives: {out.read_text()[-800:]}")
            time.sleep(0.05)
        else:
            raise RuntimeError("the drives were not enabled within 60 s")
        time.sleep(ONSET)
        t_kill = time.time()
        ctl.kill()
        ctl.wait()
        t, reasons, _ = _wait_drives_stopped(robot, t_kill)
    finally:
        if ctl.poll() is None:
            ctl.kill()
            ctl.wait()
    return {"controller_stop_s": None, "robot_stop_s": None if t is None else t - t_kill, "drive_reasons": reasons,
            "message": reasons[0] if reasons else "", "exit_message": "", **_reconnect(robot, config)}


def _reconnect(robot: RobotProcess, config: HardwareConfig) -> dict[str, Any]:
    """A new controller after a crash: it finds the drives in FAULT and refuses to drive until
    the operator resets them (reset_faults), then drives for a second."""
    from ..hardware.controller import FlipperController
    from ..hardware.errors import HardwareError
    from ..policies.runtime.simple import SweepPolicy

    cfg = config.with_bus(interface="remote", channel=robot.url).validate()
    ctl = FlipperController(cfg, SweepPolicy(), speed=0.25, realtime=True)
    refused = ""
    try:
        ctl.configure()
        try:
            ctl.activate()
        except HardwareError as exc:
            refused = str(exc)
            ctl.reset_faults()
            ctl.activate()
        report = ctl.run(duration=1.0)
        ctl.deactivate()
        ok = not stop_events([e.as_dict() for e in ctl.supervisor.events])
    except HardwareError as exc:
        return {"reconnected": False, "refused_before_reset": refused, "reconnect_error": str(exc)}
    finally:
        ctl.cleanup()
    return {"reconnected": ok and report["timing"]["cycles"] >= 90, "refused_before_reset": refused}


def run_scenario(sc: CrashScenario, config: HardwareConfig | None = None, workdir: str | Path | None = None,
                 rt_priority: int = RT_PRIORITY) -> dict[str, Any]:
    """One scenario; a result in the fault matrix's format (plus the crash-specific fields)."""
    import os

    from ..hardware.timing import set_realtime_priority

    config = (config or crash_config()).validate()
    within = _within(config)
    already = os.sched_getscheduler(0) == os.SCHED_FIFO  # e.g. `flipper bench faults --rt-priority 50`
    fifo = already or (set_realtime_priority(rt_priority) if rt_priority else False)
    robot = RobotProcess(config=config, workdir=workdir, rt_priority=rt_priority if fifo else 0)
    try:
        robot.start()
        if sc.kind == "kill controller":
            r = _controller_process(sc, robot, config, robot.dir)
        else:
            r = _controller_here(sc, robot, config)
        robot_log = robot.tail(4000)
    finally:
        robot.stop()
        robot.cleanup()
        if fifo and not already:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    checks: dict[str, bool] = {}
    if sc.kind == "kill controller":
        checks[f"drives stopped within {within:.1f} s"] = r["robot_stop_s"] is not None and r["robot_stop_s"] <= within
        checks["drives name the lost heartbeat"] = any("heartbeat" in w for w in r["drive_reasons"])
        checks["robot logs the disconnect"] = "disconnected" in robot_log
        checks["a new controller refuses faulted drives, resets them and drives"] = r["reconnected"] and "FAULT" in r.get("refused_before_reset", "")
        reaction = r["robot_stop_s"]
    else:
        checks["no stop before the crash"] = not r["early_stops"]
        checks[f"controller stopped within {within:.1f} s"] = r["controller_stop_s"] is not None and 0.0 <= r["controller_stop_s"] <= within
        checks["controller exits with a clear message"] = any(w in r["exit_message"] for w in ("lost", "sent nothing"))
        if sc.kind == "drop bridge":
            checks[f"drives stopped within {within:.1f} s"] = r["robot_stop_s"] is not None and r["robot_stop_s"] <= within
            checks["drives name the lost heartbeat"] = any("heartbeat" in w for w in r["drive_reasons"])
        reaction = r["controller_stop_s"] if sc.kind != "drop bridge" else max(r["controller_stop_s"] or 0.0, r["robot_stop_s"] or 0.0)
    return {
        "scenario": sc.name, "expect": "stop", "note": sc.note, "passed": all(checks.values()), "checks": checks,
        "reaction_s": reaction, "message": r["message"] or r["exit_message"], "success": False,
        "frames": {"sent": 0, "received": 0, "malformed": 0, "unknown_id": 0, "error_frames": 0, "logged": 0, "log_expected": 0},
        "implausible_tpdos": {}, "invalid_actions": 0, "overruns": None, "policy_overruns": None,
        "arm_refusals": [], "faults_applied": {},
        "crash": {k: v for k, v in r.items() if k != "events"}, "log": "",
    }


def run_all(only: str | None = None, config: HardwareConfig | None = None) -> list[dict[str, Any]]:
    results = []
    for sc in scenarios():
        if only and only not in sc.name:
            continue
        r = run_scenario(sc, config)
        print(f"{'PASS' if r['passed'] else 'FAIL'}  {sc.name}: {r['message']}  {r['checks']}", flush=True)
        results.append(r)
    return results


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m flipperctl.integration.crash_faults", description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", default=None, help="run only scenarios whose name contains this")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    args = ap.parse_args(argv)
    results = run_all(args.only)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1, default=str) + "\n")
    return 0 if all(r["passed"] for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
