"""Policies with no network: hold the flippers, a constant action, a slow sweep.

Bring-up checks, tests and the hardware benchmark run these (``flipper deploy
--policy hold`` is the default deployment); they read the standard blind
observation layout and act through the standard action mapping (the defaults
of :class:`Policy`).
"""

from __future__ import annotations

import numpy as np

from ...onboard.config import CONTROL_HZ
from ...onboard.observation import ObservationBuilder
from .interface import Policy

# The previous action is appended after the proprioception and before the heightmap,
# so its slice is the same in the blind and the seeing layouts.
_PREVIOUS_ACTION = ObservationBuilder(heightmap=None).slices["previous_action"]


class HoldPolicy(Policy):
    """Repeats the previous action (read from the observation), so the flippers
    hold the targets they have.  At activation the previous action is the measured
    flipper positions clipped to the action range (as in the simulator's reset)
    at full stiffness."""

    blind = True

    def __init__(self, control_hz: float = CONTROL_HZ) -> None:
        self.control_hz = control_hz

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(obs, dtype=np.float32)[_PREVIOUS_ACTION].copy()


class ConstantPolicy(Policy):
    """Always the same action (tests, bring-up checks)."""

    def __init__(self, action: np.ndarray | list[float], blind: bool = True, control_hz: float = CONTROL_HZ) -> None:
        self.action = np.asarray(action, dtype=np.float32).reshape(-1)
        self.blind = blind
        self.control_hz = control_hz

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.action.copy()


class SweepPolicy(Policy):
    """All four flipper targets on a slow sine at full stiffness: a bring-up and
    benchmark exercise (``amplitude`` in action units, ``period`` in seconds)."""

    blind = True

    def __init__(self, amplitude: float = 0.5, period: float = 4.0, control_hz: float = CONTROL_HZ) -> None:
        self.amplitude, self.period, self.control_hz = amplitude, period, control_hz
        self._k = 0

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        t = self._k / self.control_hz
        self._k += 1
        a = self.amplitude * float(np.sin(2.0 * np.pi * t / self.period))
        return np.array([a, a, a, a, 1.0], dtype=np.float32)
