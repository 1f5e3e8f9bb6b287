"""A stand-in for the human operator: forward speed plus heading hold.

The operator commands the tracks (speed and steering); the policy commands only
the flippers.  The simulator's tasks and the virtual-robot deployment both use
this, so that the tracks are driven the same way in both.
"""

from __future__ import annotations

import math
from typing import Protocol

from ..robot import DEFAULT_ROBOT, RobotDescription


class Operator(Protocol):
    """What commands the tracks: the forward speed the policy is told, and the belt speeds."""

    speed: float

    def track_speeds(self, yaw: float) -> tuple[float, float]:
        """Left and right belt speed commands (m/s) given the measured yaw (rad)."""
        ...


class HeadingHoldOperator:
    """Drives at ``speed`` and steers back to ``heading`` with a proportional yaw-rate command."""

    def __init__(self, speed: float, heading_gain: float = 2.0, heading: float = 0.0, robot: RobotDescription = DEFAULT_ROBOT) -> None:
        self.speed = speed
        self.heading_gain = heading_gain
        self.heading = heading
        self.robot = robot

    def track_speeds(self, yaw: float) -> tuple[float, float]:
        """Left and right belt speed commands (m/s) given the measured yaw (rad)."""
        err = math.atan2(math.sin(yaw - self.heading), math.cos(yaw - self.heading))
        w_max = self.robot.track.max_yaw_rate
        yaw_rate = max(-w_max, min(w_max, -self.heading_gain * err))
        half = 0.5 * self.robot.track_separation * yaw_rate
        return self.speed - half, self.speed + half
