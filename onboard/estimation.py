"""State estimators (filterpy), run identically in the simulator and on the robot.

They run once per control period (20 Hz by default) on the latest sensor
reading: cheap enough for training throughput and the same cadence on both
sides.  One filter covers all four flippers (8 states) rather than four
filters: one predict/update per period instead of four.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import ExtendedKalmanFilter, KalmanFilter
from scipy.linalg import block_diag

from ..robot import DEFAULT_ROBOT, RobotDescription
from .state import EstimatedState, SensorReading

GRAVITY = 9.81


@dataclass(frozen=True)
class EstimatorConfig:
    """Noise models of the filters (the sensors' nominal specs)."""

    flipper_encoder_std: float = 0.004  # rad
    flipper_accel_std: float = 4.0  # rad/s^2, process noise (robot's flipper acceleration limit)
    gyro_std: float = 0.01  # rad/s
    gyro_bias_walk: float = 1e-4  # rad/s per sqrt(s)
    accel_std: float = 0.3  # m/s^2; inflated while the robot accelerates
    track_position_std: float = 0.002  # m
    track_accel_std: float = 1.0  # m/s^2


class ConstantVelocityFilter:
    """Position and velocity of ``n`` independent channels from position
    measurements: one constant-velocity Kalman filter with state
    [p_0..p_n-1, v_0..v_n-1] (all flippers in one filter, both tracks in another).

    The model is linear and time-invariant, so the covariance and the gain
    converge; once the covariance changes by less than ``STEADY_TOL`` (relative)
    in a step, the filter runs on filterpy's steady-state predict/update, which
    skips the covariance and gain arithmetic.  A reset starts the full filter again.
    """

    STEADY_TOL = 1e-12

    def __init__(self, n: int, dt: float, measurement_std: float, accel_std: float) -> None:
        kf = KalmanFilter(dim_x=2 * n, dim_z=n)
        kf.F = np.eye(2 * n)
        kf.F[:n, n:] = np.eye(n) * dt
        kf.H = np.hstack([np.eye(n), np.zeros((n, n))])
        kf.R = np.eye(n) * measurement_std**2
        q = Q_discrete_white_noise(dim=2, dt=dt, var=accel_std**2)
        # Reorder the per-channel [p, v] blocks into [p_0..p_n-1, v_0..v_n-1].
        order = [2 * i for i in range(n)] + [2 * i + 1 for i in range(n)]
        kf.Q = block_diag(*([q] * n))[np.ix_(order, order)]
        self.n = n
        self.kf = kf
        self._p0 = measurement_std**2
        self.reset(np.zeros(n))

    def reset(self, position: np.ndarray) -> None:
        n = self.n
        self.kf.x = np.concatenate([np.asarray(position, dtype=float), np.zeros(n)]).reshape(2 * n, 1)
        self.kf.P = np.diag([self._p0] * n + [1e-2] * n)
        self.steady = False

    def update(self, position: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        kf = self.kf
        z = np.asarray(position, dtype=float).reshape(self.n, 1)
        if self.steady:
            kf.predict_steadystate()
            kf.update_steadystate(z)
        else:
            before = kf.P
            kf.predict()
            kf.update(z)
            self.steady = float(np.abs(kf.P - before).max()) <= self.STEADY_TOL * float(np.abs(kf.P).max())
        x = kf.x.ravel()
        return x[: self.n].copy(), x[self.n :].copy()


def _gravity_in_body(roll: float, pitch: float) -> np.ndarray:
    """Specific force read by a resting accelerometer (ZYX Euler angles)."""
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    return GRAVITY * np.array([-sp, sr * cp, cr * cp])


def _gravity_jacobian(x: np.ndarray) -> np.ndarray:
    roll, pitch = float(x[0, 0]), float(x[1, 0])
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    h = np.zeros((3, 4))
    h[0, 1] = -GRAVITY * cp
    h[1, 0], h[1, 1] = GRAVITY * cr * cp, -GRAVITY * sr * sp
    h[2, 0], h[2, 1] = -GRAVITY * sr * cp, -GRAVITY * cr * sp
    return h


class AttitudeEstimator:
    """Roll and pitch from gyro and accelerometer: an EKF with state
    [roll, pitch, gyro bias x, gyro bias y].  The gyro drives the prediction
    (Euler-angle kinematics), the accelerometer's gravity direction corrects it;
    the accelerometer is trusted less while the robot accelerates."""

    def __init__(self, dt: float, config: EstimatorConfig) -> None:
        self.dt = dt
        self.config = config
        ekf = ExtendedKalmanFilter(dim_x=4, dim_z=3)
        self.ekf = ekf
        self.reset()

    def reset(self, roll: float = 0.0, pitch: float = 0.0) -> None:
        ekf = self.ekf
        ekf.x = np.array([[roll], [pitch], [0.0], [0.0]])
        ekf.P = np.diag([0.05, 0.05, 1e-4, 1e-4])
        c = self.config
        ekf.Q = np.diag([(c.gyro_std * self.dt) ** 2] * 2 + [c.gyro_bias_walk**2 * self.dt] * 2)

    def update(self, gyro: np.ndarray, accel: np.ndarray) -> tuple[float, float, np.ndarray]:
        ekf, dt = self.ekf, self.dt
        roll, pitch, bx, by = ekf.x.ravel()
        wx, wy, wz = float(gyro[0]) - bx, float(gyro[1]) - by, float(gyro[2])
        cr, sr = math.cos(roll), math.sin(roll)
        cp = max(math.cos(pitch), 0.05)
        tp = math.sin(pitch) / cp
        # Euler-angle rates from body rates (ZYX).
        droll = wx + sr * tp * wy + cr * tp * wz
        dpitch = cr * wy - sr * wz
        ekf.x = np.array([[roll + droll * dt], [pitch + dpitch * dt], [bx], [by]])
        f = np.eye(4)
        f[0, 2] = -dt
        f[0, 3] = -sr * tp * dt
        f[1, 3] = -cr * dt
        ekf.F = f
        ekf.P = f @ ekf.P @ f.T + ekf.Q
        a = np.asarray(accel, dtype=float)
        excess = abs(float(np.linalg.norm(a)) - GRAVITY)
        std = self.config.accel_std * (1.0 + 4.0 * excess)
        ekf.update(a.reshape(3, 1), _gravity_jacobian, lambda x: _gravity_in_body(x[0, 0], x[1, 0]).reshape(3, 1), R=np.eye(3) * std**2)
        x = ekf.x.ravel()
        rate = np.array([float(gyro[0]) - x[2], float(gyro[1]) - x[3], float(gyro[2])])
        return float(x[0]), float(x[1]), rate


class StateEstimator:
    """All estimators together: SensorReading in, EstimatedState out."""

    def __init__(self, dt: float, robot: RobotDescription = DEFAULT_ROBOT, config: EstimatorConfig | None = None) -> None:
        self.dt = dt
        self.robot = robot
        self.config = config or EstimatorConfig()
        c = self.config
        self.flippers = ConstantVelocityFilter(4, dt, c.flipper_encoder_std, c.flipper_accel_std)  # from the encoders
        self.attitude = AttitudeEstimator(dt, c)
        self.odometry = ConstantVelocityFilter(2, dt, c.track_position_std, c.track_accel_std)  # belt travel, left and right
        self._start_distance = 0.0

    def reset(self, reading: SensorReading) -> EstimatedState:
        """Initialise from a first reading (robot assumed at rest)."""
        a = reading.accel
        roll = math.atan2(a[1], a[2])
        pitch = math.atan2(-a[0], math.hypot(a[1], a[2]))
        self.attitude.reset(roll, pitch)
        self.flippers.reset(reading.flipper_position)
        self.odometry.reset(reading.track_position)
        self._start_distance = float(np.mean(reading.track_position))
        return EstimatedState(
            roll=roll,
            pitch=pitch,
            angular_velocity=np.asarray(reading.gyro, dtype=float).copy(),
            flipper_position=np.asarray(reading.flipper_position, dtype=float).copy(),
            flipper_velocity=np.zeros(4),
            flipper_torque=np.asarray(reading.flipper_torque, dtype=float).copy(),
        )

    def update(self, reading: SensorReading) -> EstimatedState:
        roll, pitch, rate = self.attitude.update(reading.gyro, reading.accel)
        q, dq = self.flippers.update(reading.flipper_position)
        s, v = self.odometry.update(reading.track_position)
        return EstimatedState(
            roll=roll,
            pitch=pitch,
            angular_velocity=rate,
            flipper_position=q,
            flipper_velocity=dq,
            flipper_torque=np.asarray(reading.flipper_torque, dtype=float).copy(),
            forward_speed=float(0.5 * (v[0] + v[1])),
            yaw_rate_odometry=float((v[1] - v[0]) / self.robot.track_separation),
            distance=float(0.5 * (s[0] + s[1])) - self._start_distance,
        )
