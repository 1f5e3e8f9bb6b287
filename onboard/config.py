"""Rates and ranges shared by the simulator and the robot.

These defaults exist once: the simulator and the hardware layer both read
them, so that the policy sees the same timing on both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# The policy runs at CONTROL_HZ; set-points, drives and (in the simulator)
# physics run at CYCLE_HZ.  CYCLE_HZ must be an integer multiple of CONTROL_HZ.
CONTROL_HZ = 20.0
CYCLE_HZ = 100.0


@dataclass(frozen=True)
class ActionSpec:
    """How the policy's Box(-1, 1, 5) action maps to flipper commands.

    Action[0:4]: flipper position targets in FLIPPER_NAMES order, mapped
    linearly onto [target_low, target_high] (rad; positive lifts the tip).
    Action[4]: compliance, mapped onto [robot min_torque, max_torque]: -1 is the
    softest flipper, +1 the stiffest.
    """

    target_low: float = math.radians(-60.0)  # FTR-Bench's +-60 deg target range
    target_high: float = math.radians(60.0)

    @property
    def size(self) -> int:
        return 5
