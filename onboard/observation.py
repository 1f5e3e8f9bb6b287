"""The one observation builder: estimated state + heightmap -> policy input.

The simulator and the robot both call ObservationBuilder.build; if the two
built observations differently the policy would not transfer, so there is no
second implementation anywhere.  Needs numpy and OpenCV only (no pybullet).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..robot import DEFAULT_ROBOT, MIRRORED_FLIPPERS, RobotDescription
from .state import EstimatedState


@dataclass(frozen=True)
class HeightmapSpec:
    """A robot-centred, heading-aligned grid of terrain heights.

    Cells are ``resolution`` wide; the grid spans ``length`` along the heading
    (its centre ``offset_x`` ahead of the robot) and ``width`` across.  Heights
    are relative to the robot's base frame origin and clipped to +-``clip``.
    Row 0 is the rearmost row, column 0 the leftmost column.
    """

    length: float = 2.0
    width: float = 1.0
    resolution: float = 0.1
    offset_x: float = 0.3
    clip: float = 1.0

    @property
    def shape(self) -> tuple[int, int]:
        return (int(round(self.length / self.resolution)), int(round(self.width / self.resolution)))

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """x (forward) and y (left) of every cell centre in the heading frame, shape ``self.shape``."""
        nx, ny = self.shape
        xs = self.offset_x + (np.arange(nx) - (nx - 1) / 2.0) * self.resolution
        ys = ((ny - 1) / 2.0 - np.arange(ny)) * self.resolution
        return np.meshgrid(xs, ys, indexing="ij")


def fill_missing(heightmap: np.ndarray) -> np.ndarray:
    """Fill missing (NaN) cells by OpenCV inpainting (Navier-Stokes)."""
    h = np.asarray(heightmap, dtype=np.float32)
    missing = ~np.isfinite(h)
    if not missing.any():
        return h
    if missing.all():
        return np.zeros_like(h)
    src = np.where(missing, 0.0, h).astype(np.float32)
    return cv2.inpaint(src, missing.astype(np.uint8), 2, cv2.INPAINT_NS)


class ObservationBuilder:
    """Builds the flat float32 policy input; ``layout`` names every slice."""

    def __init__(
        self,
        robot: RobotDescription = DEFAULT_ROBOT,
        heightmap: HeightmapSpec | None = HeightmapSpec(),
        action_size: int = 5,
    ) -> None:
        self.robot = robot
        self.heightmap = heightmap
        f = robot.flipper
        self._vel_scale = 1.0 / f.max_velocity
        self._torque_scale = 1.0 / f.max_torque
        self._speed_scale = 1.0 / robot.track.max_speed
        parts = [
            ("roll_pitch", 2),
            ("angular_velocity", 3),
            ("flipper_position", 4),
            ("flipper_velocity", 4),
            ("flipper_torque", 4),
            ("forward_speed", 1),
            ("commanded_speed", 1),
            ("previous_action", action_size),
        ]
        if heightmap is not None:
            nx, ny = heightmap.shape
            parts.append(("heightmap", nx * ny))
        self.layout: tuple[tuple[str, int], ...] = tuple(parts)
        self.slices: dict[str, slice] = {}
        start = 0
        for name, size in self.layout:
            self.slices[name] = slice(start, start + size)
            start += size
        self.size = start
        # The heightmap refreshes at 10 Hz under 20 Hz control, so every other
        # build gets the same map: its inpainted, clipped cells are kept and reused.
        self._last_heightmap: np.ndarray | None = None
        self._last_cells: np.ndarray | None = None

    @property
    def blind(self) -> bool:
        return self.heightmap is None

    def build(
        self,
        state: EstimatedState,
        commanded_speed: float,
        previous_action: np.ndarray,
        heightmap: np.ndarray | None = None,
    ) -> np.ndarray:
        obs = np.empty(self.size, dtype=np.float32)
        s = self.slices
        obs[s["roll_pitch"]] = (state.roll, state.pitch)
        obs[s["angular_velocity"]] = np.asarray(state.angular_velocity) * 0.5
        obs[s["flipper_position"]] = state.flipper_position
        obs[s["flipper_velocity"]] = np.asarray(state.flipper_velocity) * self._vel_scale
        obs[s["flipper_torque"]] = np.asarray(state.flipper_torque) * self._torque_scale
        obs[s["forward_speed"]] = state.forward_speed * self._speed_scale
        obs[s["commanded_speed"]] = commanded_speed * self._speed_scale
        obs[s["previous_action"]] = previous_action
        if self.heightmap is not None:
            if heightmap is None:
                raise ValueError("this builder expects a heightmap (it was made with a HeightmapSpec)")
            obs[s["heightmap"]] = self._heightmap_cells(heightmap)
        bad = ~np.isfinite(obs)
        if bad.any():  # (np.nan_to_num does the same at several times the cost)
            obs[bad] = 0.0
        return obs

    def _heightmap_cells(self, heightmap: np.ndarray) -> np.ndarray:
        """Inpainted and clipped heightmap cells, flat; the last result is reused
        for an identical map (same values, NaNs in the same cells)."""
        last = self._last_heightmap
        if last is not None and np.array_equal(last, heightmap, equal_nan=True):  # (False for another shape)
            return self._last_cells
        h = fill_missing(heightmap)
        if h.shape != self.heightmap.shape:
            raise ValueError(f"heightmap shape {h.shape} != {self.heightmap.shape}")
        cells = np.clip(h, -self.heightmap.clip, self.heightmap.clip).ravel()
        self._last_heightmap, self._last_cells = np.array(heightmap, dtype=float, copy=True), cells
        return cells

    def mirror(self, obs: np.ndarray) -> np.ndarray:
        """The observation of the robot's left-right mirror image (reflection y -> -y).

        The robot is left-right symmetric, so a policy that acts on the mirror image
        must act mirrored.  Roll and the angular rates about x and z change sign
        (angular velocity is a pseudovector), left and right flippers swap (they share
        one joint axis and sign convention, robot/urdf.py), the heightmap's columns
        reverse (column 0 is the leftmost).  Works on a batch (leading axes) too.
        """
        o = np.asarray(obs)
        if o.shape[-1] != self.size:
            raise ValueError(f"observation has {o.shape[-1]} values, this builder makes {self.size}")
        m = o.copy()
        s = self.slices
        m[..., s["roll_pitch"].start] *= -1.0
        w = s["angular_velocity"].start
        m[..., w] *= -1.0
        m[..., w + 2] *= -1.0
        for name in ("flipper_position", "flipper_velocity", "flipper_torque", "previous_action"):
            k = s[name].start
            m[..., k : k + 4] = o[..., [k + i for i in MIRRORED_FLIPPERS]]
        if self.heightmap is not None:
            cells = m[..., s["heightmap"]].reshape(o.shape[:-1] + self.heightmap.shape)
            m[..., s["heightmap"]] = cells[..., ::-1].reshape(o.shape[:-1] + (-1,))
        return m

    def describe(self) -> list[dict]:
        """The layout as data (exported next to a policy's weights)."""
        return [{"name": n, "start": self.slices[n].start, "size": k} for n, k in self.layout]
