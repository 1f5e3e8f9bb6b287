"""``deploy``: the whole deployment in one call (what ``flipper deploy`` runs).

Starts the virtual robot in-process when asked (python-can's ``virtual`` bus
reaches only this process), then configure -> activate -> run -> cleanup, and
returns the report.  Imports nothing of the simulator or the learning stack.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from pathlib import Path
from typing import Any

from .config import HardwareConfig
from ..onboard.operator import Operator
from .controller import FlipperController
from .perception import PerceptionSource
from ..policies.runtime.interface import Policy
from .safety import stop_events
from .virtual.plant import Plant
from .virtual.robot import VirtualRobot

logger = logging.getLogger(__name__)


def deploy(
    config: HardwareConfig,
    policy: Policy,
    *,
    duration: float | None = None,
    speed: float = 0.0,
    can_log: str | Path | None = None,
    telemetry: str | Path | None = None,
    virtual_robot: bool | None = None,
    robot_mode: str = "realtime",
    plant: Plant | None = None,
    perception: PerceptionSource | None = None,
    stop: threading.Event | None = None,
    realtime: bool = True,
    operator: Operator | None = None,
) -> dict[str, Any]:
    """Run ``policy`` on the robot named by ``config.bus`` for ``duration`` s (or until
    ``stop`` is set).  ``virtual_robot`` (default: the bus is ``virtual``) starts
    the virtual robot on the same channel first.  The report's ``ok`` is False if
    the safety supervisor stopped the robot."""
    config = config.validate()
    if duration is None and stop is None:
        raise ValueError("give a duration or a stop event")
    if virtual_robot is None:
        virtual_robot = config.bus.interface == "virtual"
    with contextlib.ExitStack() as stack:
        if virtual_robot:
            stack.enter_context(VirtualRobot(config.bus.interface, config.bus.channel, plant, mode=robot_mode, config=config))
        ctl = FlipperController(config, policy, perception=perception, speed=speed, operator=operator, can_log=can_log, telemetry=telemetry, realtime=realtime)
        stack.callback(ctl.cleanup)
        ctl.configure()
        ctl.activate()
        report = ctl.run(duration=duration, stop=stop)
        ctl.deactivate()
        report["final_safety_state"] = ctl.supervisor.state.value
        report["safety"]["events"] = [e.as_dict() for e in ctl.supervisor.events]
    stops = stop_events(report["safety"]["events"])
    report["ok"] = not stops
    report["config"] = {
        "interface": config.bus.interface, "channel": config.bus.channel, "bitrate": config.bus.bitrate,
        "cycle_hz": config.timing.cycle_hz, "control_hz": float(policy.control_hz),
        "virtual_robot": bool(virtual_robot), "robot_mode": robot_mode if virtual_robot else None,
        "policy": type(policy).__name__, "robot_hash": config.robot.description_hash(),
    }
    return report
