"""Where the policy's heightmap comes from on the robot.

A :class:`PerceptionSource` returns the latest heightmap (robot-centred,
heading-aligned, heights relative to the base frame origin, NaN for missing
cells: the layout of :class:`~flipperctl.onboard.observation.HeightmapSpec`), or
None when it has none.  A mapping pipeline (lidar + elevation map) would
implement it; the defaults let a blind policy run, or a heightmap policy run on
flat ground.
"""

from __future__ import annotations

import abc

import numpy as np

from ..onboard.observation import HeightmapSpec
from ..robot import DEFAULT_ROBOT, RobotDescription


class PerceptionSource(abc.ABC):
    @abc.abstractmethod
    def heightmap(self) -> np.ndarray | None:
        """The latest heightmap, or None when there is none (yet)."""

    def close(self) -> None:  # noqa: B027 - optional hook
        pass


class NoPerception(PerceptionSource):
    """No heightmap at all: for blind policies."""

    def heightmap(self) -> np.ndarray | None:
        return None


class FlatPerception(PerceptionSource):
    """Flat ground under the tracks: every cell at -wheel_radius (the base frame
    origin is at axle height)."""

    def __init__(self, spec: HeightmapSpec | None = None, robot: RobotDescription = DEFAULT_ROBOT) -> None:
        self.spec = spec or HeightmapSpec()
        self._map = np.full(self.spec.shape, -robot.track.wheel_radius, dtype=np.float32)

    def heightmap(self) -> np.ndarray | None:
        return self._map
