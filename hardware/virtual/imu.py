"""A virtual IMU node: gyro, accelerometer and orientation as synchronous TPDOs."""

from __future__ import annotations

import numpy as np

from .. import protocol as p
from .node import VirtualNode


class VirtualImu(VirtualNode):
    """Samples the plant's IMU reading on SYNC; INTEGER16 values scaled by
    protocol.GYRO_LSB / ACCEL_LSB / ANGLE_LSB (saturating)."""

    def __init__(self, node_id: int, name: str = "imu") -> None:
        super().__init__(name, node_id, p.IMU_EDS)
        self.gyro = np.zeros(3)
        self.accel = np.zeros(3)
        self.rpy = np.zeros(3)

    def sample(self, gyro: np.ndarray, accel: np.ndarray, rpy: np.ndarray) -> None:
        self.gyro, self.accel, self.rpy = gyro, accel, rpy

    def value(self, index: int, subindex: int) -> int:
        if index == p.IMU_GYRO:
            return p.to_int16(float(self.gyro[subindex - 1]), p.GYRO_LSB)
        if index == p.IMU_ACCEL:
            return p.to_int16(float(self.accel[subindex - 1]), p.ACCEL_LSB)
        if index == p.IMU_ORIENTATION:
            return p.to_int16(float(self.rpy[subindex - 1]), p.ANGLE_LSB)
        if index == p.ERROR_REGISTER:
            return 0
        return super().value(index, subindex)

    def live(self, index: int, subindex: int) -> int | None:
        if index in (p.IMU_GYRO, p.IMU_ACCEL, p.IMU_ORIENTATION) and subindex >= 1:
            return self.value(index, subindex)
        return None
