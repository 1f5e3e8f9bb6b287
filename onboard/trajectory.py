"""Jerk-limited flipper set-points (ruckig), shared by the simulator and the robot.

The policy gives new flipper targets at the control rate (20 Hz); this turns
them into set-points at the cycle rate (100 Hz) within the robot's velocity,
acceleration and jerk limits.  The generator and its parameter objects are
built once and the cycle time is fixed (the ruckig examples' habit).
`intermediate_positions` is never set: in ruckig Community that calculation is
sent to a cloud service.
"""

from __future__ import annotations

import numpy as np
from ruckig import InputParameter, OutputParameter, Result, Ruckig, RuckigError, Synchronization

from ..robot import DEFAULT_ROBOT, RobotDescription


class FlipperTrajectory:
    """Four independent jerk-limited position profiles."""

    def __init__(self, dt: float, robot: RobotDescription = DEFAULT_ROBOT, dofs: int = 4) -> None:
        if dt <= 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        f = robot.flipper
        self.dt = dt
        self.dofs = dofs
        self.low, self.high = f.soft_lower_limit, f.soft_upper_limit
        self._otg = Ruckig(dofs, dt)
        self._inp = InputParameter(dofs)
        self._out = OutputParameter(dofs)
        self._inp.max_velocity = [f.max_velocity] * dofs
        self._inp.max_acceleration = [f.max_acceleration] * dofs
        self._inp.max_jerk = [f.max_jerk] * dofs
        # Each flipper moves at its own best pace instead of waiting for the slowest.
        self._inp.synchronization = Synchronization.No
        self.reset(np.zeros(dofs))

    def reset(self, position: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """Start from a measured state, at rest unless a velocity is given."""
        pos = np.clip(np.asarray(position, dtype=float), self.low, self.high)
        vel = np.zeros(self.dofs) if velocity is None else np.asarray(velocity, dtype=float)
        inp = self._inp
        inp.current_position = pos.tolist()
        inp.current_velocity = vel.tolist()
        inp.current_acceleration = [0.0] * self.dofs
        inp.target_position = pos.tolist()
        inp.target_velocity = [0.0] * self.dofs
        inp.target_acceleration = [0.0] * self.dofs
        self._pos, self._vel, self._acc = pos.tolist(), vel.tolist(), [0.0] * self.dofs

    def set_target(self, targets: np.ndarray) -> None:
        """New position targets (rad); clipped to the soft joint limits."""
        t = np.clip(np.asarray(targets, dtype=float), self.low, self.high)
        self._inp.target_position = t.tolist()

    def state(self) -> tuple:
        """The profile's state (current set-point, target), for :meth:`restore`: the simulator
        saves it with its world so that a planner can try actions and go back."""
        inp = self._inp
        return (
            list(inp.current_position), list(inp.current_velocity), list(inp.current_acceleration),
            list(inp.target_position), list(self._pos), list(self._vel), list(self._acc),
        )

    def restore(self, state: tuple) -> None:
        """Go back to a :meth:`state`.  The set-points that follow are those of a profile
        computed afresh from that set-point, the same after every restore (ruckig would
        otherwise continue the profile it last computed when the input matches it)."""
        self._otg = Ruckig(self.dofs, self.dt)
        inp = self._inp
        cur_p, cur_v, cur_a, target, pos, vel, acc = state
        inp.current_position, inp.current_velocity, inp.current_acceleration = cur_p, cur_v, cur_a
        inp.target_position = target
        self._pos, self._vel, self._acc = list(pos), list(vel), list(acc)

    @property
    def target(self) -> np.ndarray:
        return np.asarray(self._inp.target_position)

    def step(self) -> tuple[list[float], list[float]]:
        """Advance one cycle; returns the set-point (position, velocity) as lists
        (this runs at the cycle rate; ``position`` etc. give arrays on demand)."""
        try:
            result = self._otg.update(self._inp, self._out)
        except RuckigError:
            # Seen with round-off sized velocities at a target switch: restart the
            # profile from the current set-point at rest, which is continuous in position.
            self._inp.current_velocity = [0.0] * self.dofs
            self._inp.current_acceleration = [0.0] * self.dofs
            try:
                result = self._otg.update(self._inp, self._out)
            except RuckigError:
                result = None
        if result == Result.Working or result == Result.Finished:
            self._out.pass_to_input(self._inp)
            self._pos, self._vel, self._acc = self._out.new_position, self._out.new_velocity, self._out.new_acceleration
        else:  # invalid input: hold the last set-point
            self._vel = self._acc = [0.0] * self.dofs
        return self._pos, self._vel

    @property
    def position(self) -> np.ndarray:
        return np.asarray(self._pos)

    @property
    def velocity(self) -> np.ndarray:
        return np.asarray(self._vel)

    @property
    def acceleration(self) -> np.ndarray:
        return np.asarray(self._acc)
