"""`flipper deploy` and `flipper virtual-robot` (through register(), as the main CLI wires them)."""

from __future__ import annotations

import argparse
import json
import signal
import time

import can
import pytest

from flipperctl.tools import hardware_commands as hc


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="flipper")
    hc.register(parser.add_subparsers(dest="command", required=True))
    return parser


@pytest.mark.parametrize("command", ["deploy", "virtual-robot"])
def test_every_option_is_explained(command):
    parser = _parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
    for action in sub._actions:
        if action.dest != "help":
            assert action.help and len(action.help) > 15, action.dest
    text = sub.format_help()
    for action in sub._actions:
        for opt in action.option_strings:
            assert opt in text


def test_deploy_runs_the_virtual_robot_and_writes_report_log_telemetry(tmp_path, bus_config):
    interface, channel = bus_config
    if interface != "virtual":
        pytest.skip("in-process virtual robot only")
    handler = signal.getsignal(signal.SIGINT)
    out, log, tel = tmp_path / "r.json", tmp_path / "r.asc", tmp_path / "t.jsonl"
    rc = hc.main(["deploy", "--policy", "sweep", "--channel", channel, "--duration", "0.5", "--speed", "0.1",
                  "--json", str(out), "--log", str(log), "--telemetry", str(tel)])
    assert rc == 0
    assert signal.getsignal(signal.SIGINT) is handler  # handlers restored
    report = json.loads(out.read_text())
    assert report["ok"] and report["config"]["virtual_robot"] and report["policy_steps"] >= 9
    assert report["timing"]["cycles"] == 50
    for key in ("jitter_p50_ms", "jitter_p99_ms", "latency_p99_ms", "overruns"):
        assert key in report["timing"]
    assert 0.0 < report["bus"]["load_nominal"] < report["bus"]["load_worst_case"] < 0.5
    assert sum(1 for _ in can.LogReader(str(log))) > 1000
    assert len(tel.read_text().splitlines()) >= 50


def test_deploy_reports_bad_configuration(tmp_path, capsys):
    bad = tmp_path / "cfg.json"
    bad.write_text(json.dumps({"timing": {"heartbeat_timeout": 5.0}}))
    assert hc.main(["deploy", "--config", str(bad), "--duration", "0.1"]) == 2
    assert "timing.heartbeat_timeout" in capsys.readouterr().err


def test_deploy_fails_bring_up_without_a_robot(bus_config, capsys, tmp_path):
    interface, channel = bus_config
    if interface != "virtual":
        pytest.skip("needs an empty bus")
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({"timing": {"sdo_timeout": 0.05}}))
    t0 = time.monotonic()
    rc = hc.main(["deploy", "--channel", channel, "--no-virtual-robot", "--duration", "0.1", "--config", str(cfg)])
    assert rc == 2
    assert "front_left" in capsys.readouterr().err  # names the first node that did not answer
    assert time.monotonic() - t0 < 5.0


def test_virtual_robot_command_starts_and_stops(bus_config):
    interface, channel = bus_config
    assert hc.main(["virtual-robot", "--interface", interface, "--channel", channel, "--duration", "0.2"]) == 0


def test_policy_argument():
    from flipperctl.policies.runtime.simple import HoldPolicy, SweepPolicy

    assert isinstance(hc.load_policy_arg("hold"), HoldPolicy)
    assert isinstance(hc.load_policy_arg("sweep"), SweepPolicy)
    with pytest.raises(ValueError, match="/nonexistent/policy"):
        hc.load_policy_arg("/nonexistent/policy")


def test_deploy_refuses_an_unknown_policy_listing_the_names(capsys):
    assert hc.main(["deploy", "--policy", "shipped-tdd3", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "'shipped-tdd3'" in err and "hold" in err and "baseline-belly-push" in err and "shipped-td3" in err


def _export_constant_policy(folder, action, blind: bool):
    """A real exported policy (runtime format): one linear layer, zero weights, bias = action."""
    import numpy as np
    from safetensors.numpy import save_file

    from flipperctl.onboard import ActionSpec, HeightmapSpec, ObservationBuilder
    from flipperctl.policies.runtime.exported import META_NAME, WEIGHTS_NAME, metadata_template
    from flipperctl.robot import DEFAULT_ROBOT

    builder = ObservationBuilder(DEFAULT_ROBOT, None if blind else HeightmapSpec(), 5)
    meta = metadata_template(builder, ActionSpec(), 20.0, DEFAULT_ROBOT)
    meta["network"] = [{"type": "linear", "weight": "w", "bias": "b"}]
    folder.mkdir()
    save_file({"w": np.zeros((5, builder.size), dtype=np.float32), "b": np.asarray(action, dtype=np.float32)}, str(folder / WEIGHTS_NAME))
    (folder / META_NAME).write_text(json.dumps(meta))
    return folder


@pytest.mark.parametrize("blind", [True, False], ids=["blind", "heightmap"])
def test_deploy_runs_an_exported_policy_file(tmp_path, bus_config, blind):
    interface, channel = bus_config
    if interface != "virtual":
        pytest.skip("in-process virtual robot only")
    import numpy as np

    from flipperctl.hardware import HardwareConfig, deploy

    action = [0.3, -0.3, 0.2, -0.2, 0.0]
    folder = _export_constant_policy(tmp_path / "policy", action, blind)
    policy = hc.load_policy_arg(str(folder))
    assert policy.blind is blind
    report = deploy(HardwareConfig().with_bus(channel=channel), policy, duration=1.5, telemetry=tmp_path / "t.jsonl")
    assert report["ok"] and report["policy_steps"] >= 25 and report["perception_missing"] == 0
    last = [json.loads(line) for line in (tmp_path / "t.jsonl").read_text().splitlines() if '"armed"' in line][-1]
    targets = policy.action_mapping().to_command(np.asarray(action)).targets
    assert np.allclose([last[f"q_target_{i}"] for i in range(4)], targets, atol=1e-6)
    assert np.allclose([last[f"q_{i}"] for i in range(4)], targets, atol=0.02)


def test_deploy_runs_the_identification_routine_on_a_plant_file_on_flat_ground(tmp_path, bus_config, capsys, monkeypatch):
    from flipperctl.hardware.telemetry import read_telemetry
    from flipperctl.integration import sim_plant

    interface, channel = bus_config
    if interface != "virtual":
        pytest.skip("in-process virtual robot only")
    terrains = []
    init = sim_plant.SimPlant.__init__
    monkeypatch.setattr(sim_plant.SimPlant, "__init__", lambda self, terrain, *a, **kw: terrains.append(terrain) or init(self, terrain, *a, **kw))
    tel = tmp_path / "ident.jsonl"
    rc = hc.main(["deploy", "--routine", "identify", "--plant", "sim", "--plant-file", "shifted", "--channel", channel,
                  "--duration", "1.0", "--telemetry", str(tel)])
    assert rc == 0 and terrains == ["flat"]
    rows = read_telemetry(tel)
    assert rows and {"track_torque_0", "track_torque_1", "track_command_0"} <= set(rows[0])
    assert hc.main(["deploy", "--routine", "identify", "--plant", "sim", "--plant-file", "nope", "--channel", channel, "--duration", "0.1"]) == 2
    assert "--plant-file nope: no plant nope" in capsys.readouterr().err
