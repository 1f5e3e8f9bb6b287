"""Simulated sensors: raw, noisy readings of what a robot's sensors measure.

IMU (gyro, accelerometer, orientation output) with white noise and a bias
drawn per episode; flipper encoders (quantised, noisy), flipper torque from
motor current; track encoders; a heading-aligned local heightmap from pybullet
ray casts with noise and missing cells.  The observation pipeline (onboard/)
fills the missing cells and filters the rest, exactly as on the robot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..onboard.estimation import GRAVITY
from ..onboard.state import SensorReading
from .config import SensorConfig
from .world import TrackedRobotSim, TrueState


@dataclass
class SensorNoise:
    """One episode's noise levels and biases (after randomisation)."""

    gyro_noise: float
    accel_noise: float
    orientation_noise: float
    gyro_bias: np.ndarray
    accel_bias: np.ndarray
    encoder_noise: float
    torque_noise: float
    track_speed_noise: float
    heightmap_noise: float
    heightmap_dropout: float


def nominal_noise(cfg: SensorConfig) -> SensorNoise:
    return SensorNoise(
        gyro_noise=cfg.gyro_noise,
        accel_noise=cfg.accel_noise,
        orientation_noise=cfg.orientation_noise,
        gyro_bias=np.zeros(3),
        accel_bias=np.zeros(3),
        encoder_noise=cfg.flipper_encoder_noise,
        torque_noise=cfg.torque_noise,
        track_speed_noise=cfg.track_speed_noise,
        heightmap_noise=cfg.heightmap_noise,
        heightmap_dropout=cfg.heightmap_dropout,
    )


_NOISE_DRAWS = 23  # gyro 3, accelerometer 3, orientation 3, encoders 4, flipper velocity 4, torque 4, belt speed 2


class SimSensors:
    """Reads a TrackedRobotSim the way the robot's sensors would."""

    def __init__(self, world: TrackedRobotSim, config: SensorConfig) -> None:
        self.world = world
        self.config = config
        self.noise = nominal_noise(config)
        hm = config.heightmap
        self.heightmap_spec = hm
        gx, gy = hm.cell_centres()
        self._grid = np.column_stack([gx.ravel(), gy.ravel()])
        # Encoder resolutions are the robot's (robot/description.py), as on the drives.
        self._counts_per_rad = world.robot.flipper.encoder_counts_per_rev / (2.0 * math.pi)
        self._track_counts = world.robot.track.encoder_counts_per_m

    def read(self, rng: np.random.Generator, st: TrueState | None = None) -> SensorReading:
        w = self.world
        st = st or w.true_state()
        n = self.noise
        rot = np.array(w.rotation())
        # All of a reading's noise in one draw: the same values, in the same order, as one
        # rng.normal(0, sigma, k) per sensor would give (loc + scale * a standard normal).
        z = rng.standard_normal(_NOISE_DRAWS)
        g = 0.0 + n.gyro_noise * z[0:3]
        # Body-frame rates and specific force (what an accelerometer reads: a - g).
        gyro = rot.T @ st.angular_velocity + n.gyro_bias + g
        specific = w.linear_acceleration + np.array([0.0, 0.0, GRAVITY])
        accel = rot.T @ specific + n.accel_bias + (0.0 + n.accel_noise * z[3:6])
        rpy = st.rpy + (0.0 + n.orientation_noise * z[6:9])
        q = st.flipper_position + (0.0 + n.encoder_noise * z[9:13])
        q = np.round(q * self._counts_per_rad) / self._counts_per_rad
        return SensorReading(
            time=w.time,
            gyro=gyro,
            accel=accel,
            orientation_rpy=rpy,
            flipper_position=q,
            flipper_velocity=st.flipper_velocity + (0.0 + (n.encoder_noise * 10.0) * z[13:17]),
            flipper_torque=st.flipper_torque + (0.0 + n.torque_noise * z[17:21]),
            track_position=np.round(st.track_position * self._track_counts) / self._track_counts,
            track_velocity=st.track_velocity + (0.0 + n.track_speed_noise * z[21:23]),
            track_torque=st.track_torque,
        )

    def heightmap(self, rng: np.random.Generator | None = None, st: TrueState | None = None) -> np.ndarray:
        """Terrain heights relative to the base origin on the heading-aligned grid;
        NaN marks missing cells (ray misses and dropout)."""
        w = self.world
        st = st or w.true_state()
        yaw = float(st.rpy[2])
        c, s = math.cos(yaw), math.sin(yaw)
        origin = w.base_frame_position()
        g = self._grid
        xy = np.column_stack([origin[0] + c * g[:, 0] - s * g[:, 1], origin[1] + s * g[:, 0] + c * g[:, 1]])
        z = w.raycast_heights(xy, origin[2] + 3.0, origin[2] - 3.0) - origin[2]
        if rng is not None:
            n = self.noise
            if n.heightmap_noise > 0:
                z = z + rng.normal(0.0, n.heightmap_noise, z.shape)
            if n.heightmap_dropout > 0:
                z[rng.random(z.shape) < n.heightmap_dropout] = np.nan
        return z.reshape(self.heightmap_spec.shape)
