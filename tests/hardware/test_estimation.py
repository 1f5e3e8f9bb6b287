"""The onboard estimators (what the controller runs at the policy rate) beat the raw
measurements against ground truth on noisy data: flipper angle and rate, roll and
pitch, track odometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flipperctl.hardware.virtual import NumpyPlant, NumpyPlantConfig, PlantCommand
from flipperctl.onboard.config import CONTROL_HZ, CYCLE_HZ
from flipperctl.onboard.estimation import EstimatorConfig, StateEstimator
from flipperctl.robot import DEFAULT_ROBOT


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


@pytest.fixture(scope="module")
def run() -> dict[str, np.ndarray]:
    """20 s of a rocking, turning robot with moving flippers, sampled at the policy rate."""
    nominal = EstimatorConfig()
    cfg = NumpyPlantConfig(gyro_noise=nominal.gyro_std, accel_noise=0.1, encoder_noise=nominal.flipper_encoder_std,
                           track_noise=nominal.track_position_std, seed=7)

    def attitude(t: float) -> tuple[float, float]:
        return 0.15 * math.sin(2 * math.pi * 0.3 * t), 0.2 * math.sin(2 * math.pi * 0.2 * t + 1.0)

    plant = NumpyPlant(DEFAULT_ROBOT, cfg, attitude=attitude)
    dt, decimation = 1.0 / CYCLE_HZ, int(round(CYCLE_HZ / CONTROL_HZ))
    est = StateEstimator(1.0 / CONTROL_HZ, DEFAULT_ROBOT)
    rows = {k: [] for k in ("q_true", "q_raw", "q_est", "dq_true", "dq_est", "rp_true", "rp_raw", "rp_est", "v_true", "s_raw", "v_est")}
    first = True
    for k in range(int(20.0 / dt)):
        t = k * dt
        q_sp = 0.6 * np.sin(2 * math.pi * 0.25 * t + np.arange(4))
        dq_sp = 0.6 * 2 * math.pi * 0.25 * np.cos(2 * math.pi * 0.25 * t + np.arange(4))
        v = 0.3 + 0.05 * math.sin(0.5 * t)
        plant.apply(PlantCommand(flipper_position=q_sp, flipper_velocity=dq_sp, flipper_torque_limit=np.full(4, 80.0), track_velocity=np.array([v - 0.05, v + 0.05])))
        plant.step(dt)
        if k % decimation:
            continue
        truth, reading = plant.truth(), plant.read()
        e = est.reset(reading) if first else est.update(reading)
        first = False
        a = reading.accel
        rows["q_true"].append(truth.flipper_position)
        rows["q_raw"].append(reading.flipper_position)
        rows["q_est"].append(e.flipper_position)
        rows["dq_true"].append(truth.flipper_velocity)
        rows["dq_est"].append(e.flipper_velocity)
        rows["rp_true"].append(truth.orientation_rpy[:2])
        rows["rp_raw"].append([math.atan2(a[1], a[2]), math.atan2(-a[0], math.hypot(a[1], a[2]))])
        rows["rp_est"].append([e.roll, e.pitch])
        rows["v_true"].append(np.mean(truth.track_velocity))
        rows["s_raw"].append(np.mean(reading.track_position))
        rows["v_est"].append(e.forward_speed)
    out = {k: np.asarray(v) for k, v in rows.items()}
    out["dt"] = np.array(1.0 / CONTROL_HZ)
    return out


WARMUP = 40  # 2 s at 20 Hz


def test_flipper_position_filtered_beats_raw(run):
    raw = _rms(run["q_raw"][WARMUP:] - run["q_true"][WARMUP:])
    filt = _rms(run["q_est"][WARMUP:] - run["q_true"][WARMUP:])
    assert filt < raw, (filt, raw)


def test_flipper_velocity_filtered_beats_finite_differences(run):
    dt = float(run["dt"])
    raw_dq = np.diff(run["q_raw"], axis=0) / dt
    raw = _rms(raw_dq[WARMUP:] - run["dq_true"][WARMUP + 1:])
    filt = _rms(run["dq_est"][WARMUP + 1:] - run["dq_true"][WARMUP + 1:])
    assert filt < 0.9 * raw, (filt, raw)


def test_roll_pitch_ekf_beats_accelerometer_angles(run):
    raw = _rms(run["rp_raw"][WARMUP:] - run["rp_true"][WARMUP:])
    filt = _rms(run["rp_est"][WARMUP:] - run["rp_true"][WARMUP:])
    assert filt < 0.9 * raw, (filt, raw)
    assert filt < 0.03  # rad


def test_track_odometry_filtered_beats_finite_differences(run):
    dt = float(run["dt"])
    raw_v = np.diff(run["s_raw"]) / dt
    raw = _rms(raw_v[WARMUP:] - run["v_true"][WARMUP + 1:])
    filt = _rms(run["v_est"][WARMUP + 1:] - run["v_true"][WARMUP + 1:])
    assert filt < 0.5 * raw, (filt, raw)
