"""The policy interface as the hardware layer sees it, and trivial policies.

A policy is any object with ``__call__(obs: np.ndarray) -> np.ndarray`` (5 values
in [-1, 1]: four flipper targets and the compliance), ``blind: bool`` and
``control_hz: float``.  Exported policies come from
``flipperctl.policies.runtime.load_policy`` (imported only by the CLI, never here).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from ..onboard.config import CONTROL_HZ
from ..onboard.observation import ObservationBuilder


@runtime_checkable
class Policy(Protocol):
    blind: bool
    control_hz: float

    def __call__(self, obs: np.ndarray) -> np.ndarray: ...


_PREVIOUS_ACTION = ObservationBuilder(heightmap=None).slices["previous_action"]


class HoldPolicy:
    """Repeats the previous action (read from the observation), so the flippers
    hold the targets they have.  At activation the previous action is the measured
    flipper positions clipped to the action range (as in the simulator's reset)
    at full stiffness.  The previous-action slice does not depend on the
    heightmap (it is appended last), so this works for blind and seeing layouts."""

    blind = True

    def __init__(self, control_hz: float = CONTROL_HZ) -> None:
        self.control_hz = control_hz

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(obs, dtype=np.float32)[_PREVIOUS_ACTION].copy()


class ConstantPolicy:
    """Always the same action (tests, bring-up checks)."""

    def __init__(self, action: np.ndarray | list[float], blind: bool = True, control_hz: float = CONTROL_HZ) -> None:
        self.action = np.asarray(action, dtype=np.float32).reshape(-1)
        self.blind = blind
        self.control_hz = control_hz

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.action.copy()


class SweepPolicy:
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


BUILTIN = {"hold": HoldPolicy, "sweep": SweepPolicy}
