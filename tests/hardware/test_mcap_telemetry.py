"""Telemetry as MCAP: Foxglove's schemas, one message per topic per cycle, every CAN frame of the log."""

from __future__ import annotations

import json
from collections import Counter

import can
import pytest
from mcap.reader import make_reader

from flipperctl.hardware import mcap_telemetry
from flipperctl.hardware.telemetry import TelemetryWriter
from flipperctl.onboard.mcap_channels import read_mcap
from flipperctl.policies.runtime.simple import SweepPolicy
from flipperctl.robot import FLIPPER_NAMES


def _schemas(path) -> dict[str, tuple[str, str]]:
    """topic -> (schema name, schema encoding), from the file's summary."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return {c.topic: (summary.schemas[c.schema_id].name, summary.schemas[c.schema_id].encoding) for c in summary.channels.values()}


def test_deploy_loop_writes_mcap_with_foxglove_schemas_and_every_frame(robot, make_controller, tmp_path):
    path, log = tmp_path / "run.mcap", tmp_path / "run.blf"
    mcap_telemetry.include_can_log(path, log)
    ctl = make_controller(SweepPolicy(), speed=0.1, telemetry=path, can_log=log)
    ctl.configure()
    ctl.activate()
    ctl.run(cycles=60)
    ctl.deactivate()
    assert mcap_telemetry.recording(path) is not None  # open until clean-up
    ctl.cleanup()
    assert mcap_telemetry.recording(path) is None

    schemas = _schemas(path)
    assert schemas["/joint_states"] == ("foxglove.JointStates", "protobuf")
    assert schemas["/safety"] == ("foxglove.Log", "protobuf")
    assert schemas["/tf"] == ("foxglove.FrameTransforms", "protobuf")
    assert schemas["/course"] == ("foxglove.SceneUpdate", "protobuf")
    for topic, name in (("/imu", "flipperctl.Imu"), ("/flipper_command", "flipperctl.FlipperCommand"),
                        ("/estimate", "flipperctl.Estimate"), ("/can", "flipperctl.CanFrames")):
        assert schemas[topic] == (name, "jsonschema")

    msgs = read_mcap(path)
    count = Counter(topic for topic, *_ in msgs)
    cycles = count["/imu"]
    assert cycles >= 60 + 1  # run() plus the bring-up and shut-down cycles
    for topic in ("/joint_states", "/flipper_command", "/estimate"):
        assert count[topic] == cycles, topic  # one message per cycle on every per-cycle topic
    assert count["/tf"] == cycles  # the flipper frames and the IMU attitude, one message each cycle
    tf = next(m for topic, _, _, m in msgs if topic == "/tf")
    assert [x.child_frame_id for x in tf.transforms] == ["base_link"] + [f"{n}_flipper" for n in FLIPPER_NAMES]

    # The CAN frames are those of the log, at the frames' own times.
    logged = list(can.LogReader(str(log)))
    frames = [(t / 1e9 + f["t"], f) for topic, _, t, m in msgs if topic == "/can" for f in m["frames"]]
    assert len(frames) == len(logged) == ctl.report()["can_log_frames"] > 60 * 15
    assert Counter((f["id"], f["data"]) for _, f in frames) == Counter((m.arbitration_id, bytes(m.data).hex()) for m in logged)
    assert sorted(t for t, _ in frames) == pytest.approx(sorted(m.timestamp for m in logged), abs=2e-6)  # each at its own time
    assert {f["id"] for _, f in frames if not f["rx"]} >= {0x080, 0x201}  # SYNC and RPDOs, sent by the controller
    assert count["/can"] < len(logged) / 5  # one message per FRAME_WINDOW, not per frame

    # Per-cycle values round-trip; the flippers are named; records and frames share one clock.
    js = [m for topic, _, _, m in msgs if topic == "/joint_states"]
    assert [j.name for j in js[-1].joints][:4] == list(FLIPPER_NAMES)
    cmd = [m for topic, _, _, m in msgs if topic == "/flipper_command"]
    assert len(cmd[-1]["setpoint"]) == 4 and cmd[-1]["torque_limit"] > 0
    assert sum(c["policy_step"] for c in cmd) == ctl.policy_steps
    imu = [t / 1e9 for tp, _, t, _ in msgs if tp == "/imu"]
    frame_times = sorted(t for t, _ in frames)  # each frame's own time (a /can message holds a window of them)
    assert frame_times[0] < imu[0] < imu[-1] < frame_times[-1]  # bring-up frames before, shut-down after
    assert all(b > a for a, b in zip(imu, imu[1:]))

    # Safety: the state changes of the run (disarmed -> armed -> disarmed) are on /safety.
    lines = [m.message for topic, _, _, m in msgs if topic == "/safety"]
    assert any("-> armed" in s for s in lines) and any("armed -> disarmed" in s for s in lines)


def test_safety_stop_reason_is_logged(robot, make_controller, tmp_path):
    path = tmp_path / "stop.mcap"
    ctl = make_controller(SweepPolicy(), telemetry=path)
    ctl.configure()
    ctl.activate()
    ctl.run(cycles=10)
    ctl.estop("operator pressed the e-stop")
    ctl.run(cycles=5)
    ctl.cleanup()
    lines = [(m.level, m.message) for topic, _, _, m in read_mcap(path) if topic == "/safety"]
    assert any("operator pressed the e-stop" in text for _, text in lines), lines  # the reason, from the supervisor's log
    assert any(text.startswith("safety: armed -> ") and "stop" in text for _, text in lines)


def test_writer_without_can_log_has_no_frames_and_csv_jsonl_still_work(tmp_path):
    record = {"t": 0.0, "cycle": 0, "safety": "armed", "drive_states": "|".join(["operation_enabled"] * 6),
              "q": [0.1] * 4, "dq": [0.0] * 4, "tau": [1.0] * 4, "q_setpoint": [0.1] * 4, "q_target": [0.2] * 4,
              "torque_limit": 40.0, "track_position": [0.0, 0.0], "track_velocity": [0.0, 0.0], "track_command": [0.0, 0.0],
              "gyro": [0.0, 0.0, float("nan")], "accel": [0.0, 0.0, 9.81], "rpy": [0.0, 0.1, 0.0], "roll_estimate": 0.0,
              "pitch_estimate": 0.1, "action": [0.0] * 5, "policy_step": True, "invalid_action": "", "latency_ms": float("nan")}
    for suffix in (".mcap", ".csv", ".jsonl"):
        w = TelemetryWriter(tmp_path / f"t{suffix}")
        for k in range(3):
            w.write(dict(record, t=0.01 * k, cycle=k))
        w.close()
        assert w.records == 3
    msgs = read_mcap(tmp_path / "t.mcap")
    assert Counter(t for t, *_ in msgs)["/imu"] == 3 and not any(t == "/can" for t, *_ in msgs)
    imu = next(m for t, _, _, m in msgs if t == "/imu")
    assert imu["angular_velocity"]["z"] is None  # NaN is no JSON: a missing value is null
    assert json.loads((tmp_path / "t.jsonl").read_text().splitlines()[0])["q_0"] == 0.1
    with pytest.raises(ValueError, match="suffix"):
        TelemetryWriter(tmp_path / "t.txt")


def test_flipper_deploy_telemetry_mcap_holds_every_frame_without_a_log_option(tmp_path, bus_config):
    from flipperctl.tools.hardware_commands import main

    _, channel = bus_config
    path, report = tmp_path / "x.mcap", tmp_path / "report.json"
    assert main(["deploy", "--policy", "hold", "--channel", channel, "--duration", "0.5", "--telemetry", str(path), "--json", str(report)]) == 0
    rep = json.loads(report.read_text())
    count = Counter(topic for topic, *_ in read_mcap(path))
    assert rep["can_log"] is None  # no log asked for: the frames went through a scratch log into the MCAP file
    frames = sum(len(m["frames"]) for topic, _, _, m in read_mcap(path) if topic == "/can")
    assert frames >= rep["can_log_frames"] > 0  # the report counts up to the end of the run, the log to clean-up
    assert count["/imu"] >= rep["timing"]["cycles"] >= 40


def test_write_cost_script_times_every_format_on_the_same_records(tmp_path):
    from flipperctl.hardware import mcap_bench

    record = {"t": 0.0, "cycle": 0, "safety": "armed", "drive_states": "|".join(["operation_enabled"] * 6), "torque_limit": 40.0,
              "roll_estimate": 0.0, "pitch_estimate": 0.1, "policy_step": False, "invalid_action": "", "latency_ms": 1.0,
              **{name: [0.01 * i for i in range(n)] for name, n in mcap_bench.ARRAYS.items()}}
    w = TelemetryWriter(tmp_path / "r.csv")
    for k in range(20):
        w.write(dict(record, t=0.01 * k, cycle=k))
    w.close()
    assert mcap_bench.records_from_csv(tmp_path / "r.csv")[5]["q"].tolist() == [0.0, 0.01, 0.02, 0.03]
    out = tmp_path / "bench.json"
    assert mcap_bench.main(["--records", str(tmp_path / "r.csv"), "--rounds", "1", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["records"] == 20 and set(res["formats"]) == {".csv", ".jsonl", ".mcap"}
    assert all(f["median_us"] > 0 and f["bytes_per_1000_records"] > 0 for f in res["formats"].values())
