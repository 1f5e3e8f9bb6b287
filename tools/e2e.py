"""End to end: a policy through the hardware layer, over CAN frames only, on the
simulator-backed virtual robot (issue 5).

`run_over_can` drives one episode: VirtualRobot (lockstep: one physics cycle per
SYNC) with a SimPlant, a FlipperController with the policy, the SimPerception
heightmap and the operator speed of that episode.  It returns a record with the
same fields as policies.evaluation.run_episode, so the two can be compared seed
by seed, plus the controller's timing, bus and safety report.
"""

from __future__ import annotations

import itertools
import os
import time
from pathlib import Path

import numpy as np

from ..hardware.config import HardwareConfig
from ..hardware.controller import FlipperController
from ..hardware.virtual import VirtualRobot
from ..onboard import ActionMapping, HeightmapSpec, ObservationBuilder
from ..robot import DEFAULT_ROBOT
from ..sim.plant import SimPerception, SimPlant

_channels = itertools.count()


def controller_policy(spec: str):
    """'baseline', 'shipped-td3' / 'shipped-a2c' / 'shipped', or an exported policy folder."""
    if spec == "baseline":
        from ..policies.baseline import BaselineController

        return BaselineController(ObservationBuilder(DEFAULT_ROBOT, HeightmapSpec(), 5), ActionMapping(DEFAULT_ROBOT))
    from ..policies.evaluation import SHIPPED, SHIPPED_DIR
    from ..policies.runtime import load_policy

    return load_policy(SHIPPED_DIR / SHIPPED[spec] if spec in SHIPPED else Path(spec))


def run_over_can(
    policy_spec: str,
    terrain: str,
    difficulty,
    seed: int,
    env_config: dict | None = None,
    max_seconds: float = 60.0,
    can_log: str | Path | None = None,
    telemetry: str | Path | None = None,
    trace: bool = False,
    hardware_config: HardwareConfig | None = None,
    frame_hook=None,
) -> dict:
    """One episode over the virtual CAN bus; see the module docstring."""
    plant = SimPlant(terrain, difficulty, seed, env_config)
    channel = f"e2e_{os.getpid()}_{next(_channels)}"
    cfg = (hardware_config or HardwareConfig()).with_bus(interface="virtual", channel=channel).validate()
    policy = controller_policy(policy_spec)
    speed = plant.info["speed_command"]
    rows = []
    t_wall = time.perf_counter()
    with VirtualRobot("virtual", channel, plant, mode="lockstep", config=cfg) as vr:
        if frame_hook is not None:
            frame_hook(vr)
        ctl = FlipperController(cfg, policy, perception=SimPerception(plant), speed=speed, realtime=False, can_log=can_log, telemetry=telemetry)
        try:
            ctl.configure()
            ctl.activate()
            plant.begin_episode()
            counts0 = ctl._frame_counts()
            cycles = 0
            max_pitch = max_roll = 0.0
            limit = int(round(max_seconds * cfg.timing.cycle_hz))
            st = plant.status()
            while not st["done"] and cycles < limit and not ctl.supervisor.stopped:
                ctl.step()
                cycles += 1
                st = plant.status()
                max_pitch = max(max_pitch, abs(st["pitch"]))
                max_roll = max(max_roll, abs(st["roll"]))
                if trace and cycles % ctl.decimation == 0:
                    rows.append({"t": st["time"], "x": st["x"], "pitch": st["pitch"], "roll": st["roll"],
                                 "flippers": [float(v) for v in st["flipper_position"]], "action": [float(v) for v in ctl.action]})
            report = ctl.report(time.perf_counter() - t_wall, counts0)
            report["safety"]["events"] = [e.as_dict() for e in ctl.supervisor.events]
            ctl.deactivate()
        finally:
            ctl.cleanup()
    rec = {
        "seed": seed,
        "terrain": st["terrain"],
        "difficulty": float(st["difficulty"]),
        "success": bool(st["goal_reached"]),
        "time_to_goal": st["time"] if st["goal_reached"] else None,
        "steps": cycles // max(1, ctl.decimation),
        "max_abs_pitch": max_pitch,
        "max_abs_roll": max_roll,
        "tipped": bool(st["tipped"]),
        "stuck": bool(st["stuck"]),
        "safety_stopped": bool(ctl.supervisor.stopped),
        "wall_seconds": time.perf_counter() - t_wall,
        "report": report,
    }
    if trace:
        rec["trace"] = rows
    return rec
