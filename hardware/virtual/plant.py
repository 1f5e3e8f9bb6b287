"""The physical plant behind the virtual devices.

The virtual drives and the virtual IMU talk CAN on one side and a :class:`Plant`
on the other.  A plant is anything that takes joint set-points, advances time
by ``dt`` when told to, and reports what the sensors would read.  It owns no
clock: the :class:`~flipperctl.hardware.virtual.robot.VirtualRobot` decides when
to step it (once per SYNC in lockstep mode, to wall-clock time in real-time mode).

To plug in another plant (for example a physics simulator), implement the four
methods below; nothing in the hardware layer needs to know.  The joint servo
loops belong to the plant (a physics engine runs its motors at its own rate):

* flippers: position loop with velocity feed-forward, the motor torque saturated
  at the commanded torque limit (the drive's 0x6072 max torque);
* tracks: belt velocity loop.

``read()`` returns an :class:`~flipperctl.onboard.state.SensorReading`, exactly
what the simulator's sensor model produces, so a simulator-backed plant can return
its sensor model's output unchanged.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ...onboard.estimation import GRAVITY
from ...onboard.state import SensorReading
from ...robot import DEFAULT_ROBOT, RobotDescription


@dataclass
class PlantCommand:
    """Set-points from the drives, in SI units and FLIPPER_NAMES / TRACK_NAMES order."""

    flipper_position: np.ndarray = field(default_factory=lambda: np.zeros(4))  # rad
    flipper_velocity: np.ndarray = field(default_factory=lambda: np.zeros(4))  # rad/s feed-forward
    flipper_torque_limit: np.ndarray = field(default_factory=lambda: np.full(4, DEFAULT_ROBOT.flipper.max_torque))  # N m
    track_velocity: np.ndarray = field(default_factory=lambda: np.zeros(2))  # m/s belt speed


class Plant(abc.ABC):
    """What the virtual devices drive.  Implementations must be cheap to ``read``
    (the devices read once per SYNC) and must not keep their own clock."""

    @abc.abstractmethod
    def reset(self, flipper_position: np.ndarray | None = None) -> SensorReading:
        """Back to rest (flippers at ``flipper_position`` rad, default 0); returns the first reading."""

    @abc.abstractmethod
    def apply(self, command: PlantCommand) -> None:
        """Latch new set-points; they act from the next ``step`` on."""

    @abc.abstractmethod
    def step(self, dt: float) -> None:
        """Advance the physics by ``dt`` seconds (any positive value)."""

    @abc.abstractmethod
    def read(self) -> SensorReading:
        """What the sensors read now (may be noisy)."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release resources (a simulator connection ...)."""


@dataclass(frozen=True)
class NumpyPlantConfig:
    """Parameters of the default plant.  Masses and limits come from the robot."""

    flipper_reflected_inertia: float = 0.2  # kg m^2 at the flipper axis (motor through gearbox), assumed
    flipper_kp: float = 600.0  # N m/rad, servo position gain
    flipper_kd: float = 25.0  # N m s/rad, servo velocity gain
    flipper_friction: float = 1.0  # N m s/rad viscous
    track_time_constant: float = 0.05  # s, belt velocity loop
    substep: float = 0.001  # s, internal integration step
    # Sensor noise (standard deviations) and its seed; a little IMU noise, none elsewhere.
    gyro_noise: float = 0.003  # a live IMU is never bit-identical twice (the frozen-IMU check relies on it)
    accel_noise: float = 0.03
    orientation_noise: float = 0.0
    encoder_noise: float = 0.0
    torque_noise: float = 0.0
    track_noise: float = 0.0  # m, belt travel (slip, encoder)
    seed: int = 0


class NumpyPlant(Plant):
    """Four servoed flippers and two belts on a body that turns skid-steer.

    Flipper: ``J q'' = tau_motor - b q' + tau_gravity + tau_obstacle`` with
    ``tau_motor = clip(kp (q* - q) + kd (dq* - dq), +-limit)``; the reported
    torque is ``tau_motor`` (from the motor current).  ``set_obstacle`` puts a
    stiff end stop in a flipper's way: the way to see the torque limit act.
    Tracks: first-order velocity loop, each belt's torque what accelerates half the
    body; the body's yaw rate is ``(v_right - v_left) / track_separation``.  Roll and pitch follow
    ``attitude(t)`` (default flat), so the IMU sees gravity move.
    """

    def __init__(self, robot: RobotDescription = DEFAULT_ROBOT, config: NumpyPlantConfig | None = None,
                 attitude: Callable[[float], tuple[float, float]] | None = None) -> None:
        self.robot = robot
        self.config = c = config or NumpyPlantConfig()
        f = robot.flipper
        self._inertia = c.flipper_reflected_inertia + f.mass * (0.5 * f.length) ** 2
        self._gravity_torque = f.mass * GRAVITY * 0.5 * f.length
        self._attitude = attitude
        self._rng = np.random.default_rng(c.seed)
        self._obstacles: dict[int, tuple[float, float]] = {}
        self.command = PlantCommand()
        self.reset()

    # -- Plant --------------------------------------------------------------
    def reset(self, flipper_position: np.ndarray | None = None) -> SensorReading:
        self.time = 0.0
        self.q = np.zeros(4) if flipper_position is None else np.asarray(flipper_position, dtype=float).copy()
        self.dq = np.zeros(4)
        self.tau = np.zeros(4)
        self.s = np.zeros(2)
        self.v = np.zeros(2)
        self.a_belt = np.zeros(2)  # m/s^2, each belt's over the last step
        self.yaw = 0.0
        self.rpy_rate = np.zeros(3)
        self.rpy = np.zeros(3)
        self.command = PlantCommand(flipper_position=self.q.copy(), flipper_torque_limit=np.full(4, self.robot.flipper.max_torque))
        self._update_attitude(0.0)
        return self.read()

    def apply(self, command: PlantCommand) -> None:
        self.command = command

    def step(self, dt: float) -> None:
        if not dt > 0:
            return
        n = max(1, int(math.ceil(dt / self.config.substep - 1e-9)))
        h = dt / n
        c, cmd = self.config, self.command
        q_sp = np.asarray(cmd.flipper_position, dtype=float)
        dq_sp = np.asarray(cmd.flipper_velocity, dtype=float)
        limit = np.abs(np.asarray(cmd.flipper_torque_limit, dtype=float))
        v_sp = np.asarray(cmd.track_velocity, dtype=float)
        alpha = h / (c.track_time_constant + h)
        v_prev = self.v.copy()
        for _ in range(n):
            # Position offsets of the set-point move on during the step (CSP interpolation).
            tau = np.clip(c.flipper_kp * (q_sp - self.q) + c.flipper_kd * (dq_sp - self.dq), -limit, limit)
            ext = -self._gravity_torque * np.cos(self.q + self.rpy[1] * np.array([1.0, 1.0, -1.0, -1.0]))
            for i, (angle, stiffness) in self._obstacles.items():
                if self.q[i] > angle:
                    ext[i] -= stiffness * (self.q[i] - angle) + 2.0 * math.sqrt(stiffness * self._inertia) * self.dq[i]
            ddq = (tau - c.flipper_friction * self.dq + ext) / self._inertia
            self.dq += ddq * h
            self.q += self.dq * h
            self.tau = tau
            self.v += alpha * (v_sp - self.v)
            self.s += self.v * h
            self.yaw += (self.v[1] - self.v[0]) / self.robot.track_separation * h
        self.a_belt = (self.v - v_prev) / dt
        self.time += dt
        self._update_attitude(dt)

    def read(self) -> SensorReading:
        c, rng = self.config, self._rng
        truth = self.truth()

        def noisy(x: np.ndarray, std: float) -> np.ndarray:
            return x + rng.normal(0.0, std, x.shape) if std > 0 else x

        truth.gyro = noisy(truth.gyro, c.gyro_noise)
        truth.accel = noisy(truth.accel, c.accel_noise)
        truth.orientation_rpy = noisy(truth.orientation_rpy, c.orientation_noise)
        truth.flipper_position = noisy(truth.flipper_position, c.encoder_noise)
        truth.flipper_torque = noisy(truth.flipper_torque, c.torque_noise)
        truth.track_position = noisy(truth.track_position, c.track_noise)
        return truth

    # -- extras -------------------------------------------------------------
    def truth(self) -> SensorReading:
        """The noiseless state, as a SensorReading (ground truth for tests)."""
        roll, pitch = float(self.rpy[0]), float(self.rpy[1])
        cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        yaw_rate = float((self.v[1] - self.v[0]) / self.robot.track_separation)
        v = float(np.mean(self.v))
        # Specific force: gravity seen in the body frame plus the body's own acceleration.
        accel = GRAVITY * np.array([-sp, sr * cp, cr * cp]) + np.array([float(np.mean(self.a_belt)), v * yaw_rate, 0.0])
        droll, dpitch = float(self.rpy_rate[0]), float(self.rpy_rate[1])
        gyro = np.array([droll - sp * yaw_rate, cr * dpitch + sr * cp * yaw_rate, -sr * dpitch + cr * cp * yaw_rate])
        return SensorReading(
            time=self.time,
            gyro=gyro,
            accel=accel,
            orientation_rpy=np.array([roll, pitch, math.atan2(math.sin(self.yaw), math.cos(self.yaw))]),
            flipper_position=self.q.copy(),
            flipper_velocity=self.dq.copy(),
            flipper_torque=self.tau.copy(),
            track_position=self.s.copy(),
            track_velocity=self.v.copy(),
            # Each belt accelerates half the body (no rolling resistance on this ground).
            track_torque=0.5 * self.robot.total_mass * self.a_belt * self.robot.track.wheel_radius,
        )

    def set_obstacle(self, flipper: int, angle: float | None, stiffness: float = 2000.0) -> None:
        """Put an end stop at ``angle`` rad in flipper ``flipper``'s way (None removes it)."""
        if angle is None:
            self._obstacles.pop(flipper, None)
        else:
            self._obstacles[flipper] = (float(angle), float(stiffness))

    def _update_attitude(self, dt: float) -> None:
        if self._attitude is None:
            self.rpy_rate[:] = 0.0
            self.rpy[:2] = 0.0
        else:
            roll, pitch = self._attitude(self.time)
            if dt > 0:
                self.rpy_rate[0] = (roll - self.rpy[0]) / dt
                self.rpy_rate[1] = (pitch - self.rpy[1]) / dt
            self.rpy[0], self.rpy[1] = roll, pitch
        self.rpy[2] = self.yaw
