"""Action <-> flipper command mapping, the same in simulation and on the robot."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..robot import DEFAULT_ROBOT, MIRRORED_FLIPPERS, RobotDescription
from .config import ActionSpec


@dataclass(frozen=True)
class FlipperCommand:
    """Flipper position targets (rad, FLIPPER_NAMES order) and one torque limit (N m)."""

    targets: np.ndarray
    torque_limit: float


class ActionMapping:
    """Maps a policy action in [-1, 1]^5 to a FlipperCommand and back."""

    def __init__(self, robot: RobotDescription = DEFAULT_ROBOT, spec: ActionSpec | None = None) -> None:
        self.robot = robot
        self.spec = spec or ActionSpec()
        self.size = self.spec.size
        self._mid = 0.5 * (self.spec.target_high + self.spec.target_low)
        self._half = 0.5 * (self.spec.target_high - self.spec.target_low)
        f = robot.flipper
        self._tmid = 0.5 * (f.max_torque + f.min_torque)
        self._thalf = 0.5 * (f.max_torque - f.min_torque)

    def to_command(self, action: np.ndarray) -> FlipperCommand:
        a = np.clip(np.asarray(action, dtype=float).reshape(-1), -1.0, 1.0)
        if a.shape != (self.size,):
            raise ValueError(f"action must have {self.size} values (4 flipper targets + compliance), got {a.shape}")
        return FlipperCommand(targets=self._mid + self._half * a[:4], torque_limit=float(self._tmid + self._thalf * a[4]))

    def to_action(self, targets: np.ndarray, torque_limit: float) -> np.ndarray:
        a = np.empty(self.size, dtype=np.float32)
        a[:4] = (np.asarray(targets, dtype=float) - self._mid) / self._half
        a[4] = (torque_limit - self._tmid) / self._thalf
        return np.clip(a, -1.0, 1.0)

    def mirror(self, action: np.ndarray) -> np.ndarray:
        """The action for the robot's left-right mirror image: left and right flippers
        swap (FLIPPER_NAMES order), compliance stays.  Works on a batch too."""
        a = np.asarray(action)
        if a.shape[-1] != self.size:
            raise ValueError(f"action must have {self.size} values (4 flipper targets + compliance), got {a.shape}")
        return a[..., [*MIRRORED_FLIPPERS, 4]]  # (fancy indexing copies)
