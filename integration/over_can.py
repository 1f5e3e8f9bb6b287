"""End to end: a policy through the hardware layer, over CAN frames only, on the
simulator-backed virtual robot.

`run_over_can` drives one episode: VirtualRobot (lockstep: one physics cycle per
SYNC) with a SimPlant, a FlipperController with the policy, the SimPerception
heightmap and the operator speed of that episode.  It returns a record with the
same fields as policies.learning.evaluation.run_episode, so the two can be compared seed
by seed, plus the controller's timing, bus and safety report.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import os
import time
from pathlib import Path
from typing import Callable

import can
import numpy as np

from ..hardware.config import HardwareConfig
from ..hardware.controller import FlipperController
from ..hardware.errors import ArmingError
from ..hardware.timing import RateScheduler, TimingStats
from ..hardware.virtual import VirtualRobot
from ..hardware.virtual.faults import FaultRelay, FaultSpec
from .sim_plant import SimPerception, SimPlant
from ..policies.runtime.interface import Policy
from ..policies.runtime.registry import resolve

_channels = itertools.count()
REARM_PATIENCE = 2.0  # s the operator keeps trying to re-arm after a fault cleared


OnCycle = Callable[[FlipperController, SimPlant, VirtualRobot], None]  # run_over_can's hook after every cycle


def once_after_cycle(k: int, action: Callable[[], object]) -> OnCycle:
    """An ``on_cycle`` hook for run_over_can: calls ``action()`` once, after the k-th drive-loop cycle."""
    seen = {"n": 0}

    def on_cycle(ctl: FlipperController, plant: SimPlant, vr: VirtualRobot) -> None:
        seen["n"] += 1
        if seen["n"] == k:
            action()
    return on_cycle


def run_over_can(
    policy_spec: str,
    terrain: str,
    difficulty: float | tuple[float, float],
    seed: int,
    env_config: dict | None = None,
    max_seconds: float = 60.0,
    can_log: str | Path | None = None,
    telemetry: str | Path | None = None,
    trace: bool = False,
    hardware_config: HardwareConfig | None = None,
    faults: FaultSpec | None = None,
    policy_wrapper: Callable[[Policy], Policy] | None = None,
    realtime: bool = False,
    on_cycle: OnCycle | None = None,
    sniff: bool = False,
    keep_plant: dict | None = None,
    rearm: bool = False,
) -> dict:
    """One episode over the virtual CAN bus; see the module docstring.

    ``faults`` puts a FaultRelay between the controller's channel and the
    devices' channel (it starts acting ``faults.start`` s after the drives are
    enabled); ``policy_wrapper`` wraps the policy (SlowPolicy, NaNPolicy);
    ``realtime`` runs robot and controller on the wall clock instead of in
    lockstep; ``on_cycle(controller, plant, vr)`` is called after every cycle;
    ``sniff`` records every frame on the controller's channel with an
    independent listener (to check the controller's CAN log against);
    ``keep_plant`` (a dict) receives the still open SimPlant under "plant"
    (the caller releases it); ``rearm`` plays the operator after a safety
    stop: once the fault window is over it resets the faults and re-arms, once.
    """
    plant = SimPlant(terrain, difficulty, seed, env_config)
    if keep_plant is not None:
        plant.keep_open = True
        keep_plant["plant"] = plant
    channel = f"e2e_{os.getpid()}_{next(_channels)}"
    device_channel = channel + "_dev" if faults is not None else channel
    cfg = (hardware_config or HardwareConfig()).with_bus(interface="virtual", channel=channel).validate()
    policy = resolve(policy_spec)
    if policy_wrapper is not None:
        policy = policy_wrapper(policy)
    speed = plant.info["speed_command"]
    rows = []
    t_wall = time.perf_counter()
    relay = None
    sniffed: list[can.Message] = []
    with contextlib.ExitStack() as stack:
        if sniff:
            tap = can.Bus(interface="virtual", channel=channel)
            notifier = can.Notifier(tap, [sniffed.append], timeout=0.01)
            stack.callback(tap.shutdown)
            stack.callback(notifier.stop)
        vr = stack.enter_context(VirtualRobot("virtual", device_channel, plant, mode="realtime" if realtime else "lockstep", config=cfg))
        if faults is not None:
            # The fault window counts from the end of bring-up (see below).
            relay = stack.enter_context(FaultRelay(channel, device_channel, dataclasses.replace(faults, start=1e9, stop=None)))
        ctl = FlipperController(cfg, policy, perception=SimPerception(plant), speed=speed, realtime=realtime, can_log=can_log, telemetry=telemetry)
        try:
            ctl.configure()
            ctl.activate()
            plant.begin_episode()
            if relay is not None:
                t_on = time.monotonic() - relay._t0
                relay.spec = dataclasses.replace(faults, start=t_on + faults.start, stop=None if faults.stop is None else t_on + faults.stop)
            counts0 = ctl._frame_counts()
            cycles = 0
            max_pitch = max_roll = 0.0
            limit = int(round(max_seconds * cfg.timing.cycle_hz))
            st = plant.status()
            sched = RateScheduler(cfg.timing.period, cfg.timing.spin) if realtime else None
            flipper_min, flipper_max = np.full(4, np.inf), np.full(4, -np.inf)
            rearmed = 0
            arm_refusals: list[str] = []
            rearm_deadline: float | None = None
            stopped_once = False

            def paced_step() -> None:  # one controller cycle, on the real-time schedule if any
                if sched is not None:
                    sched.wait()
                ctl.step()
                if sched is not None:
                    sched.advance()

            # The timing report covers this loop only: the bring-up and shut-down cycles are
            # paced by sleeping a period, not by the scheduler, and read as 2-8 ms of jitter.
            ctl.timing = TimingStats(cfg.timing.period)
            while not st["done"] and cycles < limit:
                stopped_once = stopped_once or ctl.supervisor.stopped
                # After a stop the robot is stopped, or disarmed once reset_faults has
                # cleared the latch and arm() was refused: either way not armed.
                if stopped_once and not ctl.supervisor.armed:
                    if not rearm or rearmed:
                        break
                    cleared = relay is None or (relay.spec.stop is not None and not relay.active() and time.monotonic() - relay._t0 > relay.spec.stop)
                    if not cleared:  # hold the stop until the fault clears
                        ctl.step()
                        cycles += 1
                        continue
                    ctl.reset_faults()
                    try:
                        ctl.arm()
                    except ArmingError as exc:
                        # A node not back yet (its next heartbeat still due): the operator
                        # tries again, for REARM_PATIENCE s after the fault cleared.
                        arm_refusals.append(str(exc))
                        if rearm_deadline is None:
                            rearm_deadline = time.monotonic() + REARM_PATIENCE
                        if time.monotonic() > rearm_deadline:
                            break
                        for _ in range(10):  # 0.1 s of cycles before the next try
                            paced_step()
                            cycles += 1
                        continue
                    rearmed += 1
                paced_step()
                cycles += 1
                st = plant.status()
                flipper_min = np.minimum(flipper_min, st["flipper_position"])
                flipper_max = np.maximum(flipper_max, st["flipper_position"])
                if on_cycle is not None:
                    on_cycle(ctl, plant, vr)
                max_pitch = max(max_pitch, abs(st["pitch"]))
                max_roll = max(max_roll, abs(st["roll"]))
                if trace and cycles % ctl.decimation == 0:
                    rows.append({"t": st["time"], "x": st["x"], "pitch": st["pitch"], "roll": st["roll"],
                                 "flippers": [float(v) for v in st["flipper_position"]], "action": [float(v) for v in ctl.action]})
            stopped = bool(ctl.supervisor.stopped)
            if sched is not None:  # as FlipperController.run does: the loop's scheduler counts into its stats
                ctl.timing.overruns, ctl.timing.skipped = sched.overruns, sched.skipped
            loop_timing = ctl.timing.report()  # before the shut-down cycles
            ctl.deactivate()
            report = ctl.report(time.perf_counter() - t_wall, counts0)
            report["timing"] = loop_timing
            report["safety"]["events"] = [e.as_dict() for e in ctl.supervisor.events]
        finally:
            ctl.cleanup()
    frames_final = ctl.stats.as_dict()  # after clean-up: everything the log file holds
    rec = {
        "seed": seed,
        "terrain": st["terrain"],
        "difficulty": float(st["difficulty"]),
        "success": bool(st["goal_reached"]),
        "time_to_goal": st["time"] if st["goal_reached"] else None,
        "steps": cycles // max(1, ctl.decimation),
        "cycles": cycles,
        "max_abs_pitch": max_pitch,
        "max_abs_roll": max_roll,
        "tipped": bool(st["tipped"]),
        "stuck": bool(st["stuck"]),
        "safety_stopped": stopped,
        "rearmed": rearmed,
        "arm_refusals": arm_refusals,
        "flipper_min": flipper_min.tolist(),
        "flipper_max": flipper_max.tolist(),
        "wall_seconds": time.perf_counter() - t_wall,
        "report": report,
        "frames_final": frames_final,
    }
    if relay is not None:
        rec["faults"] = dataclasses.asdict(relay.counts)
    if sniff:
        rec["sniffed"] = sniffed
    if trace:
        rec["trace"] = rows
    return rec
