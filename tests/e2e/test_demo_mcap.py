"""The demo's telemetry over CAN as MCAP: the controller's topics, the course scene and the
simulated pose, and every frame of the course's CAN log (lockstep, a few seconds of course)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import can

from flipperctl.hardware import mcap_telemetry
from flipperctl.integration.over_can import run_over_can
from flipperctl.integration.virtual_demo import _scene_and_pose
from flipperctl.onboard.mcap_channels import read_mcap


def test_demo_course_mcap_has_scene_pose_and_the_logs_frames(tmp_path):
    tel, log = tmp_path / "course_0_telemetry.mcap", tmp_path / "course_0.blf"
    mcap_telemetry.include_can_log(tel, log, imu_pose=False)
    rec = run_over_can("baseline", "step_up", 0.2, 3, max_seconds=1.0, can_log=log, telemetry=tel, on_cycle=_scene_and_pose(tel))
    msgs = read_mcap(tel)
    count = Counter(topic for topic, *_ in msgs)
    schema = {topic: name for topic, name, _, _ in msgs}
    assert schema["/course"] == "foxglove.SceneUpdate" and schema["/tf"] == "foxglove.FrameTransforms"

    scenes = [m for topic, _, _, m in msgs if topic == "/course"]
    ids = {e.id for s in scenes for e in s.entities}
    assert {"course", "robot", "front_left_flipper"} <= ids
    course = next(e for s in scenes for e in s.entities if e.id == "course")
    assert len(course.cubes) > 3  # start pad, the step, exit floor, end pad
    first = min(t for topic, _, t, _ in msgs if topic == "/imu")
    assert min(t for topic, _, t, _ in msgs if topic == "/course") == first  # the course is there from the first record

    world = [m.transforms[0] for topic, _, _, m in msgs if topic == "/tf" and m.transforms[0].parent_frame_id == "world"]
    assert len(world) == rec["cycles"]  # the simulator's pose once per cycle of the drive loop (no IMU-only attitude)
    assert world[-1].translation.x > world[0].translation.x  # it drove forward
    assert count["/imu"] == count["/joint_states"] >= rec["cycles"]
    frames = sum(len(m["frames"]) for topic, _, _, m in msgs if topic == "/can")
    assert frames == len(list(can.LogReader(str(log)))) > 15 * rec["cycles"]  # every frame of the log (SDO, NMT, PDOs, heartbeats)


def test_demo_telemetry_option_defaults_to_mcap():
    import pytest

    from flipperctl.integration.virtual_demo import demo_over_can
    from flipperctl.tools.cli import build_parser

    assert build_parser().parse_args(["demo"]).telemetry == "mcap"
    assert build_parser().parse_args(["demo", "--telemetry", "csv"]).telemetry == "csv"
    with pytest.raises(ValueError, match="mcap, csv"):
        demo_over_can("baseline", Path("unused"), telemetry="parquet")
