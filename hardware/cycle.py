"""What one control cycle passes from stage to stage: read -> update -> write.

``FlipperController.read`` turns the bus frames of this SYNC into a
:class:`CycleSample`; ``update`` makes the safety decision on it and returns the
:class:`Command` it allows; ``write`` sends that command as RPDOs;
``step_policy`` then exchanges an observation and an answer with the policy
(:class:`PolicyStep`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..onboard.state import SensorReading
from .devices import DriveSample
from .safety import SafetyState


@dataclass(frozen=True)
class CycleSample:
    """The robot as this cycle's TPDOs show it."""

    started: float  # time.perf_counter() at the start of the cycle (before the SYNC)
    monotonic: float  # time.monotonic() once the TPDOs were in (or their wait timed out)
    drives: dict[str, DriveSample]  # by drive name (each drive's sample object, updated in place by the next read)
    reading: SensorReading  # the drives and the IMU in the estimator's units
    emcy: list[tuple[str, int, str]]  # (node, error code, description) received since the last cycle


@dataclass(frozen=True)
class Command:
    """What the drives get this cycle, and the safety state it was decided in."""

    safety: SafetyState
    controlwords: dict[str, int]  # by drive name
    flipper_setpoint: np.ndarray  # rad, FLIPPER_NAMES order, within the soft limits
    torque_limit: float  # N m, for every flipper
    track_command: np.ndarray  # m/s, TRACK_NAMES order


class PolicyStep(NamedTuple):
    """Whether an observation was due this cycle, and why an action was replaced or missing (or None)."""

    due: bool
    invalid: str | None
