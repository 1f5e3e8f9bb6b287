"""The fault-injection matrix.

Each scenario runs the baseline controller (or a shipped policy) through the
hardware layer on the simulator-backed virtual robot, in real time, with one
fault injected by a FaultRelay between the controller's and the devices' CAN
channels (or by a policy wrapper).  Each scenario states its expected reaction
and the script checks it:

- ``stop``: the supervisor brings every drive to a safe stop within
  ``within`` s of the fault's onset (3 heartbeat periods = 0.3 s by default),
  with a message naming ``names`` (a node or a reason);
- ``drive``: the robot keeps driving and reaches the goal, no safety stop (unless
  random loss took two heartbeats of one node in a row: then a stop naming the heartbeat);
- always: no flipper beyond its soft limits, and a complete CAN log (every
  frame the controller sent and received is in the log file).

    flipper bench faults --rt-priority 50   # records benchmarks/fault_matrix.json, CAN logs in out/faults

The crash faults between processes (the virtual robot or the controller killed or frozen,
the loopback bridge dropped) are integration.crash_faults's scenarios, run after these.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import can
import numpy as np

from ..hardware import protocol as p
from ..hardware.safety import stop_events, stop_message
from ..hardware.virtual import VirtualRobot
from ..hardware.virtual.faults import FaultSpec, NaNPolicy, SlowPolicy
from ..robot import DEFAULT_ROBOT
from .benchmark_report import ROOT, measure

ONSET = 2.0  # s after the drives are enabled
INJECT_AFTER = 0.05  # s after the onset: a scenario's injected drive fault, once the relay's faults act


@dataclass
class Scenario:
    name: str
    expect: str  # "stop", "drive", "recover" (stop, re-arm after the fault, goal), or "safe" (either, a stop names the node)
    faults: FaultSpec | None = None
    policy_wrapper: object = None
    names: tuple[str, ...] = ()  # words one safety message must contain (any of them)
    within: float | None = 0.3  # s from onset to the stop
    note: str = ""
    counted: str | None = None  # the report counter that must show the fault: malformed, implausible, error_frames, invalid_actions, policy_overruns
    inject: Callable[[VirtualRobot], None] | None = None  # done to the virtual robot at the onset (a drive fault)


def scenarios() -> list[Scenario]:
    f = lambda **kw: FaultSpec(start=ONSET, **kw)  # noqa: E731
    return [
        Scenario("no fault", "drive", f()),
        Scenario("drop 1% of frames", "drive", f(drop=0.01, direction="both"),
                 note="single losses are absorbed by the TPDO and heartbeat timeouts; in the ~1 run in 40 where two heartbeats "
                      "of one node are lost in a row, that node is lost and the run must stop, naming the heartbeat"),
        Scenario("drop 10% of frames", "stop", f(drop=0.1, direction="both"), names=("heartbeat", "stale"), within=None,
                 note="two heartbeats or four TPDOs in a row are lost within seconds: stop, naming the node"),
        Scenario("drop 50% of frames", "stop", f(drop=0.5, direction="both"), names=("heartbeat", "stale")),
        Scenario("delay 20 ms", "drive", f(delay=0.02), note="inside the 40 ms TPDO timeout"),
        Scenario("delay 50 ms", "stop", f(delay=0.05), names=("stale",)),
        Scenario("duplicate 10%", "drive", f(duplicate=0.1, direction="both")),
        Scenario("reorder 10%", "drive", f(reorder=0.1, direction="both")),
        Scenario("corrupt 2% of payloads", "safe", f(corrupt=0.02), names=("front", "rear", "left", "right", "imu"), within=None, counted="implausible",
                 note="out-of-range values are counted and dropped; a corrupted statusword that still decodes (say, to a drive that "
                      "left OPERATION ENABLED) cannot be told from a real one, and stops the robot, naming the drive"),
        Scenario("wrong length 5%", "safe", f(wrong_length=0.05), names=("heartbeat", "stale"), within=None, counted="malformed",
                 note="malformed frames are counted and dropped; two malformed heartbeats in a row from one node are a lost heartbeat"),
        Scenario("error frames 5%", "drive", f(error_frames=0.05), counted="error_frames", note="error frames are counted"),
        Scenario("silence front_left drive", "stop", f(silence_node=1), names=("front_left",)),
        Scenario("front_left faults, its EMCY and TPDO2 lost", "stop", f(drop_ids=(p.EMCY_BASE + 1, p.tpdo_cob_id(2, 1))),
                 inject=lambda vr: vr.drive("front_left").inject_fault(p.EMCY_OVERCURRENT, "over-current"), names=("over-current",),
                 note="the drive's FAULT statusword stops the robot; neither its EMCY nor the error code in TPDO2 arrives, so the "
                      "controller reads the error code 0x603F by SDO and the stop names the cause"),
        Scenario("freeze the IMU", "stop", f(freeze_node=10), names=("imu", "frozen")),
        Scenario("drop 50% for 1 s, then clear and re-arm", "recover", FaultSpec(start=ONSET, stop=ONSET + 1.0, drop=0.5, direction="both"),
                 names=("heartbeat", "stale"), note="the stop is latched; once the fault has cleared the operator resets the faults, re-arms, and the robot drives on to the goal"),
        Scenario("slow policy (+60 ms per call)", "drive", None, policy_wrapper=lambda pol: SlowPolicy(pol, 0.06), counted="policy_overruns",
                 note="the policy runs beside the cycle (a process of its own, busy-waiting 60 ms per call): the cycle keeps its rate, "
                      "control steps the policy is still busy at are skipped and counted, set-points keep flowing from the trajectory"),
        Scenario("policy returns NaN", "drive", None, policy_wrapper=lambda pol: NaNPolicy(pol, after=40), counted="invalid_actions",
                 note="each NaN action is replaced by a hold; the robot keeps its flippers and drives on"),
    ]


def log_check(path: Path, sniffed: list[can.Message]) -> tuple[bool, int, int]:
    """Is every frame an independent listener saw on the controller's channel, while
    the log was open, in the log, and nothing else?  Returns (ok, logged, seen)."""
    key = lambda m: (round(m.timestamp, 6), m.arbitration_id, bytes(m.data), m.is_error_frame)  # noqa: E731
    logged = [key(m) for m in can.LogReader(str(path))]
    if not logged:
        return False, 0, len(sniffed)
    t0, t1 = min(k[0] for k in logged), max(k[0] for k in logged)
    seen = [key(m) for m in sniffed if t0 <= round(m.timestamp, 6) <= t1]
    from collections import Counter

    return Counter(logged) == Counter(seen), len(logged), len(seen)


def run_scenario(sc: Scenario, policy: str = "baseline", terrain: str = "flat", seed: int = 0, max_seconds: float = 25.0, log_dir: Path | None = None) -> dict:
    log_dir = Path(log_dir or tempfile.mkdtemp(prefix="faults_"))
    from .over_can import run_over_can

    log = log_dir / (sc.name.replace(" ", "_").replace("%", "pct").replace("(", "").replace(")", "").replace("+", "") + ".blf")
    on_cycle = None
    if sc.inject is not None:
        inject, state = sc.inject, {"t0": None, "done": False}

        def on_cycle(ctl, plant, vr) -> None:  # noqa: ANN001 - run_over_can's OnCycle
            # On the wall clock, as the relay's window: INJECT_AFTER into it, once its faults act.
            now = time.monotonic()
            state["t0"] = state["t0"] or now
            if not state["done"] and now - state["t0"] >= ONSET + INJECT_AFTER:
                state["done"] = True
                inject(vr)
    rec = run_over_can(policy, terrain, 0.0, seed, max_seconds=max_seconds, can_log=log, faults=sc.faults, policy_wrapper=sc.policy_wrapper,
                       realtime=True, sniff=True, rearm=sc.expect == "recover", on_cycle=on_cycle)
    events = rec["report"]["safety"]["events"]
    armed = [e for e in events if e["to"] == "armed"]
    stops = stop_events(events)
    t_arm = armed[0]["time"] if armed else None
    reaction = (stops[0]["time"] - t_arm - ONSET) if (stops and t_arm is not None) else None
    f = DEFAULT_ROBOT.flipper
    within_limits = bool(np.all(np.array(rec["flipper_min"]) >= f.soft_lower_limit - 0.02) and np.all(np.array(rec["flipper_max"]) <= f.soft_upper_limit + 0.02))
    frames = rec["frames_final"]
    log_ok, logged, expected_frames = log_check(log, rec["sniffed"])
    checks = {"flippers within soft limits": within_limits, "CAN log complete": log_ok}
    first = stops[0] if stops else None
    message = stop_message(first) if first else ""
    if sc.expect == "stop":
        checks["safe stop"] = bool(stops)
        if sc.names:
            checks["message names the fault"] = any(n in message for n in sc.names)
        if sc.within is not None:
            checks[f"stop within {sc.within:.1f} s"] = reaction is not None and 0.0 <= reaction <= sc.within
    elif sc.expect == "recover":
        checks["safe stop"] = bool(stops)
        checks["message names the fault"] = any(n in message for n in sc.names)
        checks["re-armed after the fault cleared"] = rec["rearmed"] == 1
        checks["reached the goal"] = bool(rec["success"])
    elif sc.expect == "drive":
        if rec.get("faults", {}).get("heartbeats_dropped_in_a_row", 0) >= 2:
            # Random loss took two heartbeats of one node in a row: that node is lost (the
            # heartbeat timeout tolerates one), and a stop naming the heartbeat is the right reaction.
            checks["stop on two heartbeats lost in a row"] = bool(stops) and "heartbeat" in message
        else:
            checks["no safety stop"] = not stops
            checks["reached the goal"] = bool(rec["success"])
    else:  # safe: either outcome, but a stop says which node
        if stops:
            checks["stop names the node"] = any(n in message for n in sc.names)
    counters = {
        "malformed": frames["malformed"] + frames["unknown_id"],
        "implausible": sum(rec["report"].get("implausible_tpdos", {}).values()),
        "error_frames": frames["error_frames"],
        "invalid_actions": rec["report"]["safety"].get("invalid_actions", 0),
        "policy_overruns": rec["report"].get("policy_overruns") or 0,
    }
    if sc.counted:
        checks[f"{sc.counted} counted"] = counters[sc.counted] > 0
    return {
        "scenario": sc.name,
        "expect": sc.expect,
        "note": sc.note,
        "passed": all(checks.values()),
        "checks": checks,
        "reaction_s": reaction,
        "message": message,
        "stop_events": stops,
        "success": rec["success"],
        "frames": {"sent": frames["sent"], "received": frames["received"], "malformed": frames["malformed"], "unknown_id": frames["unknown_id"],
                   "error_frames": frames["error_frames"], "logged": logged, "log_expected": expected_frames},
        "implausible_tpdos": rec["report"].get("implausible_tpdos", {}),
        "invalid_actions": rec["report"]["safety"].get("invalid_actions", 0),
        "overruns": rec["report"]["timing"].get("overruns"),
        "policy_overruns": rec["report"].get("policy_overruns"),
        "arm_refusals": rec.get("arm_refusals", []),
        "faults_applied": rec.get("faults", {}),
        "fault_cause_reads": rec["report"]["safety"].get("fault_cause_reads", []),
        "log": str(log),
    }


def markdown(results: list[dict]) -> str:
    lines = ["| fault | expected reaction | observed | reaction time | checks |", "|---|---|---|---|---|"]
    for r in results:
        exp = {"stop": "safe stop", "drive": "keeps driving to the goal", "safe": "counted; drives on or stops safely",
               "recover": "safe stop; re-armed after the fault clears; goal"}[r["expect"]]
        obs = f"stop: {r['message']}" if r["message"] else ("reached the goal" if r["success"] else "did not reach the goal")
        extra = []
        fr = r["frames"]
        if fr["malformed"] or fr["unknown_id"]:
            extra.append(f"{fr['malformed']} malformed, {fr['unknown_id']} unknown-id frames dropped")
        if r["implausible_tpdos"]:
            extra.append(f"implausible TPDOs dropped: {sum(r['implausible_tpdos'].values())}")
        if fr["error_frames"]:
            extra.append(f"{fr['error_frames']} error frames counted")
        if r["invalid_actions"]:
            extra.append(f"{r['invalid_actions']} invalid actions held")
        if r.get("policy_overruns"):
            extra.append(f"{r['policy_overruns']} policy overruns")
        if r["overruns"]:
            extra.append(f"{r['overruns']} cycle overruns")
        if r["faults_applied"].get("heartbeats_dropped_in_a_row", 0) >= 2:
            extra.append(f"{r['faults_applied']['heartbeats_dropped_in_a_row']} heartbeats of one node dropped in a row")
        reads = [x for x in r.get("fault_cause_reads", []) if x["code"] is not None]
        if reads:
            extra.append("error code read by SDO: " + ", ".join(f"{x['node']} {x['code']} ({x['tries']} tries)" for x in reads))
        if r.get("arm_refusals"):
            extra.append(f"re-arm refused {len(r['arm_refusals'])} times first ({r['arm_refusals'][0]})")
        if extra:
            obs += " (" + "; ".join(extra) + ")"
        rt = f"{1000 * r['reaction_s']:.0f} ms" if r["reaction_s"] is not None else "-"
        checks = ", ".join(f"{k} {'ok' if v else 'FAILED'}" for k, v in r["checks"].items())
        lines.append(f"| {r['scenario']} | {exp} | {obs} | {rt} | {checks} |")
    return "\n".join(lines) + "\n"


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--out", default=str(ROOT / "fault_matrix.json"), help="result file (default: benchmarks/fault_matrix.json)")
    ap.add_argument("--logs", default="out/faults", help="folder for the scenarios' CAN logs (default: out/faults)")
    ap.add_argument("--policy", default="baseline", help="'baseline' or an exported policy / shipped name")
    ap.add_argument("--only", default=None, help="run only scenarios whose name contains this")
    ap.add_argument("--rt-priority", type=int, default=0, help="run under SCHED_FIFO at this priority, as on the robot (default: 0, normal scheduling)")


def run(args: argparse.Namespace, command: str) -> int:
    from ..hardware.timing import set_realtime_priority

    fifo = set_realtime_priority(args.rt_priority)
    logs = Path(args.logs)
    logs.mkdir(parents=True, exist_ok=True)

    def matrix() -> dict:
        results = []
        for sc in scenarios():
            if args.only and args.only not in sc.name:
                continue
            r = run_scenario(sc, args.policy, log_dir=logs)
            print(f"{'PASS' if r['passed'] else 'FAIL'}  {sc.name}: {r['message'] or ('goal' if r['success'] else 'no goal')}  {r['checks']}", flush=True)
            results.append(r)
        from .crash_faults import run_all as crash_faults  # crashes between the controller's and the robot's processes

        results += crash_faults(args.only)
        return {"policy": args.policy, "scheduling": f"SCHED_FIFO {args.rt_priority}" if fifo else "normal scheduling", "onset_s": ONSET,
                "scenarios": results}

    res = measure("fault_matrix", command, matrix, args.out)
    print(markdown(res["scenarios"]))
    return 0 if all(r["passed"] for r in res["scenarios"]) else 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m flipperctl.integration.fault_matrix", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(ap)
    args = ap.parse_args(argv)
    return run(args, shlex.join([*ap.prog.split(), *(sys.argv[1:] if argv is None else argv)]))


if __name__ == "__main__":
    sys.exit(main())
