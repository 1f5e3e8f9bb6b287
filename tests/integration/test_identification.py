"""Identification: the routine, its log's checks, the direct estimates, the plant file, and
(slow) the whole fit on the virtual robot against known parameters."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from flipperctl.hardware.config import HardwareConfig
from flipperctl.hardware.deploy import deploy
from flipperctl.hardware.telemetry import read_telemetry
from flipperctl.hardware.virtual import NumpyPlant
from flipperctl.integration.identification import (
    Estimate, Identification, IdentificationError, imu_at_rest, load_log, load_plant, plant_toml, torque_scale,
)
from flipperctl.onboard.estimation import GRAVITY
from flipperctl.policies.runtime.routines import (
    IDENTIFY, RoutineOperator, RoutinePolicy, Segment, duration, segment_times, targets_at,
)
from flipperctl.robot import DEFAULT_ROBOT
from flipperctl.sim.config import EnvConfig
from flipperctl.sim.randomization import sample_episode

PERIOD = 0.01


def test_identification_routine_lasts_under_two_minutes_with_every_segment_kind():
    assert duration(IDENTIFY) <= 120.0
    kinds = {s.name for s in IDENTIFY}
    assert {"still", "sweep", "press", "lift", "lift_front", "lift_rear", "drive", "turn"} <= kinds
    assert segment_times(IDENTIFY)[-1][1] == pytest.approx(duration(IDENTIFY))


def test_routine_policy_and_operator_play_the_segment_table_at_the_control_rate():
    policy, operator = RoutinePolicy(), RoutineOperator()
    mapping = policy.action_mapping(DEFAULT_ROBOT)
    starts = dict((s.name, t0) for s, (t0, _) in reversed(list(zip(IDENTIFY, segment_times(IDENTIFY)))))
    for k in range(int(duration(IDENTIFY) * policy.control_hz)):
        t = k / policy.control_hz
        action = policy(np.zeros(10))
        left, right = operator.track_speeds(0.0)
        targets, limit, speed, yaw_rate = targets_at(IDENTIFY, t)
        cmd = mapping.to_command(action)
        np.testing.assert_allclose(cmd.targets, targets, atol=1e-5)
        assert cmd.torque_limit == pytest.approx(DEFAULT_ROBOT.flipper.max_torque if limit is None else limit, abs=1e-3)
        assert 0.5 * (left + right) == pytest.approx(speed)
        assert (right - left) / DEFAULT_ROBOT.track_separation == pytest.approx(yaw_rate)
    # Spot checks against the table itself.
    assert targets_at(IDENTIFY, starts["press"] + 1.0)[1] == 15.0
    assert targets_at(IDENTIFY, starts["turn"] + 1.0)[3] == 0.5
    assert targets_at(IDENTIFY, starts["drive"] + 1.0)[2] == 0.3


def test_deploy_runs_a_routine_with_its_operator_driving_the_tracks(tmp_path):
    routine = (Segment("still", 0.5, (10.0,) * 4), Segment("drive", 1.0, (10.0,) * 4, speed=0.2),
               Segment("turn", 1.0, (10.0,) * 4, yaw_rate=0.4))
    path = tmp_path / "run.jsonl"
    report = deploy(HardwareConfig(), RoutinePolicy(routine), operator=RoutineOperator(routine), duration=4.0,
                    telemetry=path, robot_mode="lockstep", plant=NumpyPlant(), realtime=False)
    assert report["ok"]
    rows = read_telemetry(path)
    start = next(i for i, r in enumerate(rows) if r["policy_step"])
    # The commanded belt speeds ramp (max track acceleration) to the segment's values.
    drive = rows[start + 130]  # 1.3 s in: the drive segment, ramped up
    turn = rows[start + 230]
    assert 0.5 * (drive["track_command_0"] + drive["track_command_1"]) == pytest.approx(0.2, abs=1e-6)
    assert (turn["track_command_1"] - turn["track_command_0"]) / DEFAULT_ROBOT.track_separation == pytest.approx(0.4, abs=1e-6)


# --- the log's checks, on a synthetic log -------------------------------------------------------

def _synthetic_rows(routine=IDENTIFY, seconds: float | None = None, gyro_bias=(0.0, 0.0, 0.0), accel_bias=(0.0, 0.0, 0.0),
                    pitch: float = 0.0, stall_scale: float = 1.0) -> list[dict]:
    rng = np.random.default_rng(0)
    n = int(round((seconds if seconds is not None else duration(routine)) / PERIOD))
    rows = []
    for c in range(n):
        targets, limit, speed, yaw_rate = targets_at(routine, c * PERIOD)
        lim = 80.0 if limit is None else limit
        half = 0.5 * DEFAULT_ROBOT.track_separation * yaw_rate
        q = targets.copy()
        tau = rng.normal(0.0, 0.5, 4)
        pressed = targets < 0
        if limit is not None:  # pressed flippers stall short of their targets at the scaled limit
            q[pressed] = targets[pressed] + math.radians(20.0)
            tau[pressed] = -stall_scale * lim + rng.normal(0.0, 0.5, int(pressed.sum()))
        g = GRAVITY * np.array([-math.sin(pitch), 0.0, math.cos(pitch)])
        r = {"t": c * PERIOD, "cycle": c, "safety": "armed", "policy_step": c % 5 == 0, "torque_limit": lim,
             "invalid_action": "", "drive_states": ""}
        for key, v in (("q", q), ("tau", tau), ("q_setpoint", targets), ("track_command", [speed - half, speed + half]),
                       ("track_velocity", [speed - half, speed + half]), ("track_position", [0.0, 0.0]),
                       ("track_torque", [-3.0 * np.sign(half), 3.0 * np.sign(half)]),
                       ("gyro", np.asarray(gyro_bias) + rng.normal(0.0, 0.01, 3)),
                       ("accel", g + np.asarray(accel_bias) + rng.normal(0.0, 0.1, 3)), ("rpy", [0.0, pitch, 0.0])):
            for i, x in enumerate(np.asarray(v, dtype=float)):
                r[f"{key}_{i}"] = float(x)
        rows.append(r)
    return rows


def _write(tmp_path: Path, rows: list[dict], name: str = "log.jsonl") -> Path:
    path = tmp_path / name
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


def test_a_complete_synthetic_log_loads_from_its_first_policy_step(tmp_path):
    rows = [dict(r, policy_step=False, safety="disarmed") for r in _synthetic_rows(seconds=1.0)] + _synthetic_rows()
    for i, r in enumerate(rows):
        r["cycle"] = i
    log = load_log(_write(tmp_path, rows))
    assert len(log) == int(round(duration(IDENTIFY) / PERIOD))
    assert log.window("sweep")[0][0] == int(round(segment_times(IDENTIFY)[1][0] / PERIOD))


@pytest.mark.parametrize("damage, message", [
    (lambda rows: rows[: len(rows) // 2], "ends 41.0 s into the routine"),
    (lambda rows: [dict(r, track_command_0=r["track_command_1"]) for r in rows], "never commanded to turn"),
    (lambda rows: [dict(r, track_command_0=0.0, track_command_1=0.0) for r in rows], "never commanded to turn"),
    (lambda rows: [dict(r, gyro_2=float("nan")) if i == 900 else r for i, r in enumerate(rows)], "gyro has values that are not finite"),
    (lambda rows: [dict(r, accel_0=1e4) if i == 900 else r for i, r in enumerate(rows)], "readings outside what the sensors measure"),
    (lambda rows: rows[:500] + rows[520:], "not consecutive after cycle 499"),
    (lambda rows: [dict(r, safety="quick_stop") if 3000 <= i < 3100 else r for i, r in enumerate(rows)], "not armed all through segment 'press'"),
    (lambda rows: [dict(r, policy_step=False) for r in rows], "never started"),
    (lambda rows: [{k: v for k, v in r.items() if k != "tau_2"} for r in rows], "no column tau_2"),
])
def test_a_bad_log_gets_an_error_that_names_what_is_wrong(tmp_path, damage, message):
    path = _write(tmp_path, damage(_synthetic_rows()))
    with pytest.raises(IdentificationError, match=message.replace("(", r"\(").replace(")", r"\)")) as err:
        load_log(path)
    assert str(path) in str(err.value)


def test_a_log_that_is_not_telemetry_is_refused_by_its_suffix(tmp_path):
    path = tmp_path / "run.blf"
    path.write_bytes(b"LOGG")
    with pytest.raises(IdentificationError, match=r"\.jsonl or \.csv"):
        load_log(path)


def test_imu_biases_are_the_readings_at_rest_less_gravity_in_the_body_frame(tmp_path):
    bias_g, bias_a = (0.004, -0.007, 0.002), (0.05, -0.08, 0.03)
    log = load_log(_write(tmp_path, _synthetic_rows(gyro_bias=bias_g, accel_bias=bias_a, pitch=math.radians(3.0))))
    gyro, accel, noise = imu_at_rest(log)
    np.testing.assert_allclose(gyro, bias_g, atol=0.002)  # 400 readings of 0.01 rad/s noise
    np.testing.assert_allclose(accel, bias_a, atol=0.02)
    assert noise["gyro"] == pytest.approx(0.01, rel=0.15)
    assert noise["accel"] == pytest.approx(0.1, rel=0.15)


def test_the_torque_scale_is_the_stall_torque_over_the_commanded_limit(tmp_path):
    log = load_log(_write(tmp_path, _synthetic_rows(stall_scale=0.7)))
    est = torque_scale(log)
    assert est.value == pytest.approx(0.7, abs=0.01)
    assert 0 < est.std < 0.02


def test_pressed_flippers_that_never_stall_leave_the_torque_scale_unidentified(tmp_path):
    rows = _synthetic_rows()
    for r in rows:
        for i in range(4):
            r[f"q_{i}"] = r[f"q_setpoint_{i}"]
    with pytest.raises(IdentificationError, match="never stalled"):
        torque_scale(load_log(_write(tmp_path, rows)))


# --- the plant file ---------------------------------------------------------------------------------

def _identification() -> Identification:
    est = {"flipper_strength": Estimate(0.76, 0.01, ""), "latency": Estimate(0.06, 0.003, ""), "mass": Estimate(1.29, 0.01, ""),
           "com_x": Estimate(0.012, 0.002, ""), "com_y": Estimate(-0.004, 0.002, ""), "ground_friction": Estimate(0.82, 0.03, "")}
    return Identification("ident.jsonl", est, np.array([0.001, -0.002, 0.003]), np.array([0.02, -0.05, 0.01]),
                          {"gyro": 0.03, "accel": 0.3, "torque": 3.0}, {}, {}, {})


def test_the_plant_file_is_an_env_config_centred_on_the_estimates(tmp_path):
    path = tmp_path / "plant.toml"
    path.write_text(plant_toml(_identification(), base="sim/plants/shifted.toml"))
    cfg = EnvConfig.load(path)
    terms = cfg.randomization.terms
    assert terms["mass"] == pytest.approx((1.27, 1.31))
    assert terms["latency"] == pytest.approx((0.054, 0.066))
    assert terms["ground_friction"] == pytest.approx((0.76, 0.88))
    assert terms["compliance"] == (1.0, 1.0)
    assert terms["heightmap_dropout"] == (5.0, 5.0)  # not fitted: the base plant's
    assert cfg.randomization.com_centre == pytest.approx((0.012, -0.004))
    assert cfg.sensors.gyro_bias == pytest.approx(0.003) and cfg.sensors.accel_bias == pytest.approx(0.05)
    # Its episodes' centre of mass lies within the interval around the estimate.
    for seed in range(20):
        s = sample_episode(cfg.randomization, cfg.sensors, np.random.default_rng(seed))
        assert abs(s.dynamics.com_offset[0] - 0.012) <= 0.004 + 5e-4
        assert 1.27 <= s.dynamics.mass_scale <= 1.31


def test_a_centre_of_mass_at_the_origin_leaves_every_draw_as_it_was():
    cfg = EnvConfig()
    for seed in range(10):
        a = sample_episode(cfg.randomization, cfg.sensors, np.random.default_rng(seed))
        b = sample_episode(EnvConfig.from_dict({"randomization": {"com_centre": [0.0, 0.0]}}).randomization, cfg.sensors, np.random.default_rng(seed))
        assert a.dynamics == b.dynamics and a.values == b.values


# --- the whole fit -------------------------------------------------------------------------------------

@pytest.mark.slow
def test_identification_on_the_virtual_robot_finds_a_shifted_plant_within_tolerance(tmp_path):
    from flipperctl.integration.identification import identify, record_routine
    from flipperctl.integration.identification_benchmark import within

    truth = record_routine("shifted", tmp_path / "ident.jsonl")
    ident = identify(tmp_path / "ident.jsonl")
    for name, est in ident.estimates.items():
        assert within(name, truth[name], est.value), (name, truth[name], est.value)
    for ch, fitted in ident.residual_fitted.items():
        assert fitted < ident.residual_nominal[ch]


def test_flipper_identify_stops_on_a_bad_log_with_the_reason(tmp_path, capsys):
    from flipperctl.tools.cli import main

    rows = _synthetic_rows(seconds=20.0)
    assert main(["identify", str(_write(tmp_path, rows))]) == 2
    assert "the log ends 20.0 s into the routine" in capsys.readouterr().err
    assert main(["identify", str(tmp_path / "ident.blf")]) == 2
    assert "give the routine's telemetry as .jsonl or .csv" in capsys.readouterr().err
