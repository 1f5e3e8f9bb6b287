"""A hand-made flipper controller: the reference every learned policy must beat.

It reads the same observation vector as the learned policies (through the
observation layout, never the simulator): the heightmap ahead and under the
robot, pitch, and the flipper angles.  Rules, in the spirit of an experienced
operator:

- flat ground: flippers slightly raised (less turning resistance, ready);
- a rising edge ahead: front flippers up to meet it (steeper for higher edges),
  rear flippers down to push and to stop a backward tip;
- nose up on the climb: front flippers level out once the front is over the edge;
- a drop ahead or nose down: front flippers down to catch the robot, rear
  flippers up so they do not lift the tail;
- full torque when the terrain is not flat, softer on flat ground;
- with ``belly_push`` (off by default, so that the policies trained on these rules act as they
  were measured): where the terrain reaches the belly, the flippers of that end push down to
  lift it off: the rear pair where the rear half of the belly sits on something (the robot
  high-centred on rough ground, the rear of the belly on the last blocks), the front pair where
  a block between the tracks meets the front of the belly.

``stairs_up_ahead`` tells a flight of stairs up from the other obstacles in the
same heightmap; a residual policy's gate uses it to hand a flight back to these
rules (policies.runtime.gates).
"""

from __future__ import annotations

import math

import numpy as np

from ...onboard import ActionMapping, HeightmapSpec, ObservationBuilder
from ...robot import DEFAULT_ROBOT, RobotDescription
from .interface import Policy

# A stair edge: a rise of more than this between two neighbouring heightmap rows.  Above the
# 0.079 m that the steepest ramp of the courses (38.5 deg) rises per 0.1 m row, below their
# lowest stair rise (0.09 m): sim/terrain.py times the terrain randomisation's scale, 0.9-1.1
# (tests/policies/test_baseline_and_eval.py reads both from there).
STAIR_EDGE = 0.08  # m
STEEPEST_RAMP = math.radians(35.0 * 1.1)
# belly_push: the terrain is taken to touch the belly where it comes this close to the belly's
# plane, and the flippers then push this far down. On 70 rough-ground courses (seeds 66000+) a
# 0.02 m margin crossed 61, 0.01 m 53, the plain rules 48; the heightmap's noise is 0.005-0.02 m std per cell, so the median over rows.
BELLY_MARGIN = 0.02  # m
BELLY_PUSH = math.radians(35.0)


class BaselineController(Policy):
    """Observation in, action in [-1, 1]^5 out, on the observation layout and action
    mapping it is built with."""

    blind = False

    def __init__(self, builder: ObservationBuilder, mapping: ActionMapping, control_hz: float = 20.0, belly_push: bool = False) -> None:
        if builder.heightmap is None:
            raise ValueError("the baseline controller needs the heightmap (a non-blind observation)")
        self.builder = builder
        self.mapping = mapping
        self.control_hz = control_hz
        spec: HeightmapSpec = builder.heightmap
        gx, gy = spec.cell_centres()
        self._x = gx[:, 0]  # forward position of each heightmap row
        across = np.abs(gy[0]) <= 0.35  # columns under the robot's tracks and flippers
        self._cols = np.flatnonzero(across)
        self._under = (self._x >= -0.35) & (self._x <= 0.35)
        self._ahead = (self._x > 0.35) & (self._x <= 0.75)
        self._shape = spec.shape
        self._row_spacing = spec.resolution
        # Stairs are told from ramps only if the steepest ramp rises less than a stair edge per row.
        self._stairs_readable = self._row_spacing * math.tan(STEEPEST_RAMP) < STAIR_EDGE
        # The belly in the heightmap: rows under its rear half, rows under its front half and one
        # row ahead of its front face, columns under it and columns near the tracks.
        robot = mapping.robot
        self.belly_push = bool(belly_push)
        half = 0.5 * robot.body.length + 1e-6
        self._belly_z = robot.body.z_offset - 0.5 * robot.body.height  # below the base frame (axle height)
        self._rear_rows = np.flatnonzero((self._x < 0) & (self._x >= -half))
        self._front_rows = np.flatnonzero((self._x > 0) & (self._x <= half + self._row_spacing))
        self._belly_cols = np.flatnonzero(np.abs(gy[0]) <= 0.5 * robot.body.width)
        self._track_cols = np.flatnonzero(np.abs(np.abs(gy[0]) - robot.track.y_offset) <= robot.track.width)

    @property
    def heightmap_spec(self) -> HeightmapSpec:
        return self.builder.heightmap

    def observation_builder(self, robot: RobotDescription = DEFAULT_ROBOT) -> ObservationBuilder:
        """A builder of the layout these rules read (its heightmap and action size) for ``robot``."""
        return ObservationBuilder(robot, self.builder.heightmap, self.mapping.size)

    def action_mapping(self, robot: RobotDescription = DEFAULT_ROBOT) -> ActionMapping:
        """The action scaling these rules act through, for ``robot``."""
        return ActionMapping(robot, self.mapping.spec)

    def _profile(self, obs: np.ndarray) -> np.ndarray:
        """Terrain height along the heading, one value per heightmap row (rear to front)."""
        hm = obs[self.builder.slices["heightmap"]].reshape(self._shape)[:, self._cols]
        return np.median(hm, axis=1)

    def stairs_up_ahead(self, obs: np.ndarray) -> bool:
        """A flight of stairs up under or ahead of the robot: two or more stair edges up along
        the heading and no drop of as much.  A single step shows one edge, rough ground
        drops as often as it rises, a ramp rises less than an edge per row.  Rises in
        neighbouring rows are one edge: a tall step whose edge falls inside a row shows as two."""
        if not self._stairs_readable:
            raise ValueError(
                f"heightmap rows {self._row_spacing} m apart: a {math.degrees(STEEPEST_RAMP):.0f} deg ramp rises a stair edge "
                f"({STAIR_EDGE} m) per row, so stairs cannot be told from ramps"
            )
        steps = np.diff(self._profile(np.asarray(obs)))
        rises = steps > STAIR_EDGE
        edges = int(rises[0]) + int(np.count_nonzero(rises[1:] & ~rises[:-1]))
        return bool(edges >= 2 and not np.any(steps < -STAIR_EDGE))

    def _clearance(self, hm: np.ndarray, pitch: float, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Per heightmap row, the least height of the belly's plane above the terrain (m)."""
        line = self._belly_z / math.cos(pitch) - math.tan(pitch) * self._x[rows]
        return (line[:, None] - hm[np.ix_(rows, cols)]).min(axis=1)

    def belly_contact(self, obs: np.ndarray) -> tuple[bool, bool]:
        """Whether the terrain reaches the rear half of the belly, and whether a block between
        the tracks reaches its front half.  Rear: the median over the rows under it (the robot
        sits on something, not one noisy cell).  Front: the second-closest row (a block is 0.2 m
        long: two rows), where the columns near the tracks are 0.03 m clearer: an edge across
        the course (a step, a stair) is the front flippers' to meet, not this rule's.  Neither
        while the nose is down past 5 deg (rear) or up past 12 deg (front): there the rear
        flippers hold the tail up on a descent, the front ones reach over an edge."""
        pitch = float(obs[self.builder.slices["roll_pitch"]][1])
        hm = obs[self.builder.slices["heightmap"]].reshape(self._shape)
        rear = pitch < math.radians(5.0) and float(np.median(self._clearance(hm, pitch, self._rear_rows, self._belly_cols))) < BELLY_MARGIN
        front = False
        if pitch > math.radians(-12.0):
            belly = float(np.sort(self._clearance(hm, pitch, self._front_rows, self._belly_cols))[1])
            tracks = float(np.sort(self._clearance(hm, pitch, self._front_rows, self._track_cols))[1])
            front = belly < BELLY_MARGIN and tracks > belly + 0.03
        return rear, front

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        s = self.builder.slices
        pitch = float(obs[s["roll_pitch"]][1])  # > 0 is nose down (ZYX Euler angles)
        profile = self._profile(obs)  # height along the heading
        ground = float(np.median(profile[self._under]))
        # Heights ahead relative to the line the body already climbs (or descends):
        # on a flight of stairs the robot aligned with the slope sees no edge.
        line = ground - math.tan(pitch) * self._x[self._ahead]
        ahead = profile[self._ahead] - line
        rise = float(ahead.max())
        drop = float(-ahead.min())

        front, rear, stiff = math.radians(15.0), math.radians(10.0), 0.0
        if rise > 0.04:
            # Meet the edge: the higher it is, the steeper the front flippers.
            front = math.radians(min(55.0, 25.0 + 60.0 * rise))
            stiff = 1.0
        elif drop > 0.04:
            front = math.radians(-45.0)
            rear = math.radians(30.0)
            stiff = 1.0
        if pitch < math.radians(-10.0):  # nose up: climbing
            if rise < 0.04:
                front = math.radians(5.0)  # the front is over the edge: reach forward and grip
            rear = math.radians(-10.0)  # push, and prop the robot against a backward tip
            stiff = 1.0
        elif pitch > math.radians(12.0):  # nose down: descending
            front = math.radians(-40.0)
            rear = math.radians(35.0)
            stiff = 1.0
        f = self.mapping.robot.flipper
        if self.belly_push:
            on_rear, on_front = self.belly_contact(obs)
            if on_rear:
                rear, stiff = -BELLY_PUSH, 1.0
            if on_front:
                front, stiff = -BELLY_PUSH, 1.0
        torque = f.min_torque + (f.max_torque - f.min_torque) * (0.5 + 0.5 * stiff)
        return self.mapping.to_action(np.array([front, front, rear, rear]), torque)
