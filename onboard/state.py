"""The data that crosses from sensors to estimators to the policy.

The simulator fills a SensorReading from physics plus noise; the hardware layer
fills it from CAN frames.  Everything after that is the same code.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def _zeros(n: int):
    return field(default_factory=lambda: np.zeros(n))


@dataclass
class SensorReading:
    """Raw measurements at one instant, in SI units and FLIPPER_NAMES / TRACK_NAMES order."""

    time: float = 0.0
    gyro: np.ndarray = _zeros(3)  # rad/s, body frame
    accel: np.ndarray = _zeros(3)  # m/s^2 specific force, body frame (reads +g up at rest)
    orientation_rpy: np.ndarray = _zeros(3)  # the IMU's own orientation output (rad)
    flipper_position: np.ndarray = _zeros(4)  # rad, from the encoders
    flipper_velocity: np.ndarray = _zeros(4)  # rad/s, as reported by the drives
    flipper_torque: np.ndarray = _zeros(4)  # N m, from the motor currents
    track_position: np.ndarray = _zeros(2)  # m of belt travelled, left and right
    track_velocity: np.ndarray = _zeros(2)  # m/s belt speed reported by the drives
    track_torque: np.ndarray = _zeros(2)  # N m, from the track motors' currents


@dataclass
class EstimatedState:
    """Filtered state that the observation builder turns into the policy input."""

    roll: float = 0.0
    pitch: float = 0.0
    angular_velocity: np.ndarray = _zeros(3)  # rad/s body frame, bias-corrected
    flipper_position: np.ndarray = _zeros(4)
    flipper_velocity: np.ndarray = _zeros(4)
    flipper_torque: np.ndarray = _zeros(4)
    forward_speed: float = 0.0  # m/s, from track odometry
    yaw_rate_odometry: float = 0.0  # rad/s, from the track speed difference
    distance: float = 0.0  # m travelled along the tracks
