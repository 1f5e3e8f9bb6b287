"""The policy interface: what the control loop, the evaluation and the registry call.

A policy maps one observation vector (``onboard.ObservationBuilder``'s layout) to
one action: five values in [-1, 1], four flipper targets and the compliance
(``onboard.ActionMapping``).  Beside the call it states what it needs:

- ``blind``: True if it reads no heightmap;
- ``control_hz``: the rate it was trained to act at;
- ``heightmap_spec``: the heightmap it reads (None when blind);
- ``observation_builder(robot)`` / ``action_mapping(robot)``: the observation layout
  it reads and the action scaling it was trained with, for that robot.

Any object with these members is a policy (the Protocol is structural).  A class
that subclasses :class:`Policy` explicitly inherits the defaults below (the
standard heightmap, observation layout and action scaling) and only has to
give ``blind``, ``control_hz`` and ``__call__``.  :class:`PolicyWrapper` wraps a
policy and passes its metadata through (a wrapper that slows or corrupts the
calls runs against the same layout as the policy it wraps).

numpy and onboard/ only: the hardware layer imports this module.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from ...onboard.action import ActionMapping
from ...onboard.observation import HeightmapSpec, ObservationBuilder
from ...robot import DEFAULT_ROBOT, RobotDescription

ACTION_SIZE = 5  # four flipper targets and the compliance


@runtime_checkable
class Policy(Protocol):
    """Observation in, action in [-1, 1]^5 out, and the metadata to build that observation."""

    blind: bool
    control_hz: float

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """The action for one observation vector."""
        ...

    @property
    def heightmap_spec(self) -> HeightmapSpec | None:
        """The heightmap this policy reads: None when blind, else the standard one."""
        return None if self.blind else HeightmapSpec()

    def action_mapping(self, robot: RobotDescription = DEFAULT_ROBOT) -> ActionMapping:
        """How this policy's actions become flipper targets and a torque limit on ``robot``."""
        return ActionMapping(robot)

    def observation_builder(self, robot: RobotDescription = DEFAULT_ROBOT) -> ObservationBuilder:
        """The builder of the observations this policy reads on ``robot``."""
        return ObservationBuilder(robot, self.heightmap_spec, ACTION_SIZE)


class PolicyWrapper(Policy):
    """A policy that calls ``self.policy`` and has its metadata (subclasses change ``__call__``)."""

    def __init__(self, policy: Policy) -> None:
        self.policy = policy

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.policy(obs)

    @property
    def blind(self) -> bool:  # type: ignore[override]
        return self.policy.blind

    @property
    def control_hz(self) -> float:  # type: ignore[override]
        return self.policy.control_hz

    @property
    def heightmap_spec(self) -> HeightmapSpec | None:
        return self.policy.heightmap_spec

    def action_mapping(self, robot: RobotDescription = DEFAULT_ROBOT) -> ActionMapping:
        return self.policy.action_mapping(robot)

    def observation_builder(self, robot: RobotDescription = DEFAULT_ROBOT) -> ObservationBuilder:
        return self.policy.observation_builder(robot)
