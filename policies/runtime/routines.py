"""Scripted excitation routines: what the robot does while it is being identified.

A routine is a table of segments, each a few seconds of fixed flipper targets,
flipper torque limit and track commands.  :class:`RoutinePolicy` plays the flipper
part through the ordinary policy interface (so the deploy loop, its safety
supervisor and its set-point generator run it as they run any policy) and
:class:`RoutineOperator` plays the track part in the operator's place.  Both count
their own calls at the control rate, so they stay in step wherever the policy runs.

The identification routine (``IDENTIFY``) runs on flat ground in a free area of
about 2 x 2 m and lasts under two minutes.  Each segment excites a few of the
parameters that ``flipper identify`` fits (integration.identification):

- ``still``: nothing moves; the IMU's biases and noise;
- ``sweep``: flipper steps in the air; actuation latency;
- ``press``: front then rear flippers pushed into the ground at low torque limits,
  so that they stall on them; the scale of the torque the flippers reach;
- ``lift`` / ``lift_front`` / ``lift_rear``: the body held up on the flippers,
  statically; the mass and the centre of mass from the holding torques;
- ``drive`` / ``turn``: straight drives and turns on the spot; ground friction
  from the torque the belts need to slide the tracks sideways in the turn.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...onboard.action import ActionMapping
from ...onboard.config import CONTROL_HZ
from ...robot import DEFAULT_ROBOT, RobotDescription
from .interface import Policy


@dataclass(frozen=True)
class Segment:
    """``duration`` s of constant commands: flipper targets (deg, FLIPPER_NAMES order;
    positive lifts the tip), one flipper torque limit (N m; None: the stiffest), the
    forward speed (m/s) and the yaw rate (rad/s) of the tracks."""

    name: str
    duration: float
    flippers: tuple[float, float, float, float]
    torque_limit: float | None = None
    speed: float = 0.0
    yaw_rate: float = 0.0


UP = (25.0, 25.0, 25.0, 25.0)  # every tip off the ground: the rest pose between segments

IDENTIFY: tuple[Segment, ...] = (
    Segment("still", 5.0, UP),
    Segment("sweep", 9.0, UP),  # the targets step inside this segment (sweep_targets)
    Segment("rest", 2.0, UP),
    Segment("press", 6.0, (-30.0, -30.0, 25.0, 25.0), 15.0),
    Segment("press", 6.0, (-30.0, -30.0, 25.0, 25.0), 25.0),
    Segment("rest", 2.0, UP),
    Segment("press", 6.0, (25.0, 25.0, -30.0, -30.0), 15.0),
    Segment("press", 6.0, (25.0, 25.0, -30.0, -30.0), 25.0),
    Segment("rest", 2.0, UP),
    Segment("lift", 6.0, (-25.0, -25.0, -25.0, -25.0)),
    Segment("lift_front", 6.0, (-25.0, -25.0, -10.0, -10.0)),
    Segment("lift_rear", 6.0, (-10.0, -10.0, -25.0, -25.0)),
    Segment("rest", 2.0, UP),
    Segment("drive", 4.0, UP, speed=0.3),
    Segment("drive", 4.0, UP, speed=-0.3),
    Segment("turn", 4.0, UP, yaw_rate=0.5),
    Segment("turn", 4.0, UP, yaw_rate=-0.5),
    Segment("rest", 2.0, UP),
)

ROUTINES: dict[str, tuple[Segment, ...]] = {"identify": IDENTIFY}

SWEEP_STEP_S = 1.5  # s between target steps in a sweep segment
SWEEP_LEVELS = (10.0, 45.0)  # deg


def sweep_targets(t: float) -> tuple[float, float, float, float]:
    """The flipper targets ``t`` s into a sweep segment: front and rear flippers step
    between the sweep levels in opposite phase (deg)."""
    k = int(t // SWEEP_STEP_S)
    lo, hi = SWEEP_LEVELS
    front = hi if k % 2 == 0 else lo
    rear = lo if k % 2 == 0 else hi
    return (front, front, rear, rear)


def duration(routine: tuple[Segment, ...]) -> float:
    """How long ``routine`` runs (s)."""
    return sum(s.duration for s in routine)


def segment_at(routine: tuple[Segment, ...], t: float) -> tuple[int, float]:
    """The index of the segment that runs ``t`` s into ``routine`` and the time into it
    (the last segment past the end)."""
    start = 0.0
    for i, s in enumerate(routine):
        if t < start + s.duration or i == len(routine) - 1:
            return i, t - start
        start += s.duration
    raise ValueError("empty routine")


def segment_times(routine: tuple[Segment, ...]) -> list[tuple[float, float]]:
    """(start, end) s of each segment."""
    out, start = [], 0.0
    for s in routine:
        out.append((start, start + s.duration))
        start += s.duration
    return out


def targets_at(routine: tuple[Segment, ...], t: float) -> tuple[np.ndarray, float | None, float, float]:
    """Flipper targets (rad), torque limit (N m or None), speed (m/s), yaw rate (rad/s) at ``t``."""
    i, into = segment_at(routine, t)
    seg = routine[i]
    deg = sweep_targets(into) if seg.name == "sweep" else seg.flippers
    return np.radians(np.asarray(deg, dtype=float)), seg.torque_limit, seg.speed, seg.yaw_rate


class RoutinePolicy(Policy):
    """The flipper half of a routine, as a blind policy at the control rate."""

    blind = True

    def __init__(self, routine: tuple[Segment, ...] = IDENTIFY, control_hz: float = CONTROL_HZ,
                 robot: RobotDescription = DEFAULT_ROBOT) -> None:
        self.routine, self.control_hz = routine, control_hz
        self._mapping = ActionMapping(robot)
        self._robot = robot
        self._k = 0

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        targets, limit, _, _ = targets_at(self.routine, self._k / self.control_hz)
        self._k += 1
        return self._mapping.to_action(targets, self._robot.flipper.max_torque if limit is None else limit)


class RoutineOperator:
    """The track half of a routine, in the operator's place: ``track_speeds`` is asked
    once per policy answer, as the controller asks its operator."""

    def __init__(self, routine: tuple[Segment, ...] = IDENTIFY, control_hz: float = CONTROL_HZ,
                 robot: RobotDescription = DEFAULT_ROBOT) -> None:
        self.routine, self.control_hz, self.robot = routine, control_hz, robot
        self._k = 0
        self.speed = 0.0

    def track_speeds(self, yaw: float) -> tuple[float, float]:
        _, _, speed, yaw_rate = targets_at(self.routine, self._k / self.control_hz)
        self._k += 1
        self.speed = speed
        half = 0.5 * self.robot.track_separation * yaw_rate
        return speed - half, speed + half


def routine(name: str) -> tuple[Segment, ...]:
    """The routine called ``name`` (``flipper deploy --routine NAME``)."""
    try:
        return ROUTINES[name]
    except KeyError:
        raise ValueError(f"unknown routine {name!r}: give one of {', '.join(ROUTINES)}") from None

