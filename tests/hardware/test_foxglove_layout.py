"""The shipped Foxglove layout names topics and fields that the telemetry files hold."""

from __future__ import annotations

import json
import re
from pathlib import Path

from flipperctl.onboard.mcap_channels import McapRecorder, foxglove_layout, read_mcap

LAYOUT = Path(__file__).resolve().parents[2] / "docs" / "foxglove_layout.json"


def _resolve(message, fields: str):
    """The value a Foxglove message path such as ``.joints[0].position`` names in a decoded message."""
    value = message
    for name, index in re.findall(r"\.(\w+)|\[(\d+)\]", fields):
        if name:
            value = value[name] if isinstance(value, dict) else getattr(value, name)
        else:
            value = value[int(index)]
    return value


def test_shipped_layout_is_the_generated_one():
    assert json.loads(LAYOUT.read_text()) == foxglove_layout()


def test_every_plotted_path_resolves_to_a_number_in_a_recording(tmp_path):
    path = tmp_path / "r.mcap"
    with McapRecorder(path) as r:
        r.scene(0.0, [((0.0, 0.0, -0.25), (1.0, 1.0, 0.25), 0.0)])
        r.imu(0.0, [0.0, 0.1, 0.0], [0.0, 0.0, 9.81], [0.01, 0.02, 0.0])
        r.joints(0.0, [0.1, 0.2, 0.3, 0.4], [0.0] * 4, [1.0] * 4, [0.0, 0.0], [0.1, 0.1])
        r.command(0.0, [0.1, 0.2, 0.3, 0.4], [0.5] * 4, 40.0, [0.1, 0.1], [0.0] * 5, True)
        r.estimate(0.0, 0.01, 0.02, 0.2)
        r.log(0.0, "warning", "safety: armed -> quick_stop")
    latest = {topic: msg for topic, _, _, msg in read_mcap(path)}
    layout = foxglove_layout()
    paths = [p["value"] for cfg in layout["configById"].values() for p in cfg.get("paths", [])]
    assert len(paths) >= 12
    for p in paths:
        topic, fields = re.match(r"(/\w+)(.*)", p).groups()
        assert topic in latest, p
        assert isinstance(_resolve(latest[topic], fields), float), p
    three_d = layout["configById"]["3D!course"]
    assert set(three_d["topics"]) <= set(latest) and three_d["followTf"] == "base_link"
    assert layout["configById"]["RawMessages!safety"]["topicPath"] in latest
