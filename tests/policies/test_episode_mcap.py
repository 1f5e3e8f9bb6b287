"""`flipper eval --mcap`: a simulated episode as an MCAP file with the course scene, read back with mcap's reader."""

from __future__ import annotations

from collections import Counter

import pytest
from mcap.reader import make_reader

from flipperctl.onboard.mcap_channels import read_mcap
from flipperctl.policies.learning.episode_mcap import parse_episodes, write_episode_mcaps
from flipperctl.policies.learning.evaluation import evaluate
from flipperctl.tools.cli import build_parser

SUITE = {"name": "mcap_check", "seed": 7, "episodes": 1, "entry": [{"name": "step_up", "terrain": "step_up", "difficulty": [0.2, 0.2]}]}


def test_episode_mcap_has_the_course_the_pose_and_one_message_per_step(tmp_path):
    result = evaluate("baseline", SUITE)
    rec = result["episodes"][0]
    [written] = write_episode_mcaps("baseline", SUITE, parse_episodes("all", result["episodes"]), tmp_path)
    assert written["matches_record"] is True  # the re-run is the evaluated episode
    assert rec["mcap"] == written["path"] == str(tmp_path / "episode_0.mcap")

    with open(written["path"], "rb") as f:
        summary = make_reader(f).get_summary()
    names = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert names["/course"] == "foxglove.SceneUpdate" and names["/tf"] == "foxglove.FrameTransforms"
    assert names["/joint_states"] == "foxglove.JointStates" and names["/safety"] == "foxglove.Log"
    assert names["/imu"] == "flipperctl.Imu" and names["/estimate"] == "flipperctl.Estimate"

    msgs = read_mcap(written["path"])
    count = Counter(topic for topic, *_ in msgs)
    steps = rec["steps"]
    for topic in ("/imu", "/joint_states", "/flipper_command", "/estimate"):
        assert count[topic] == steps + 1, topic  # the start and every control step
    [scene] = [m for topic, _, _, m in msgs if topic == "/course"]
    course = next(e for e in scene.entities if e.id == "course")
    assert len(course.cubes) >= 4  # start pad, the step, its exit floor, the end pad
    tops = sorted(round(c.pose.position.z + c.size.z / 2, 3) for c in course.cubes)
    assert tops[-1] - tops[0] > 0.05  # a step up of difficulty 0.2 stands out of the floor
    course_end = max(c.pose.position.x + c.size.x / 2 for c in course.cubes)
    # The robot drives along +x to the goal: world -> base_link moves forward, at the sim's time.
    poses = [(t, m.transforms[0]) for topic, _, t, m in msgs if topic == "/tf" and m.transforms[0].parent_frame_id == "world"]
    assert len(poses) == steps + 1
    assert poses[0][1].translation.x + 1.0 < poses[-1][1].translation.x < course_end
    assert poses[-1][0] == pytest.approx(rec["time_to_goal"] * 1e9, abs=1e6)
    end = [m.message for topic, _, _, m in msgs if topic == "/safety"][-1]
    assert "reached the goal" in end


def test_mcap_episode_choice():
    recs = [{"episode": i, "success": i != 1} for i in range(3)]
    assert [r["episode"] for r in parse_episodes("failures", recs)] == [1]
    assert [r["episode"] for r in parse_episodes("0,2", recs)] == [0, 2]
    with pytest.raises(ValueError, match="no episode 5"):
        parse_episodes("5", recs)
    args = build_parser().parse_args(["eval", "--policy", "baseline", "--mcap", "out/x", "--mcap-episodes", "failures"])
    assert str(args.mcap) == "out/x" and args.mcap_episodes == "failures"
