"""The virtual robot in another process: the loopback bridge (hardware.remote), the robot
process (hardware.virtual.process, `flipper virtual-robot`) and the controller over
interface `remote`."""

from __future__ import annotations

import shutil
import signal
import subprocess
import threading
import time

import can
import pytest

from flipperctl.hardware import FlipperController, HardwareConfig
from flipperctl.hardware import protocol as p
from flipperctl.hardware.canbus import open_bus
from flipperctl.hardware.errors import BusError, HardwareConfigError
from flipperctl.hardware.remote import LoopbackRemoteBus, RemotePerception, RobotServer, link, loopback_url, watch_link
from flipperctl.hardware.virtual import VirtualRobot
from flipperctl.integration.robot_process import RobotProcess
from flipperctl.policies.runtime.simple import HoldPolicy


@pytest.fixture
def served(config: HardwareConfig):
    """A virtual robot (lockstep) on a virtual channel of this process, served on 127.0.0.1."""
    channel = config.bus.channel
    with VirtualRobot("virtual", channel, mode="lockstep", config=config) as vr, RobotServer(channel) as server:
        yield vr, server, config.with_bus(interface="remote", channel=server.url).validate()


def _listening(port: int) -> list[str]:
    out = subprocess.run(["ss", "-tln"], capture_output=True, text=True, check=True).stdout
    return [line.split()[3] for line in out.splitlines()[1:] if line.split()[3].rsplit(":", 1)[-1] == str(port)]


@pytest.mark.skipif(shutil.which("ss") is None, reason="needs ss (iproute2)")
def test_bridge_listens_on_loopback_only(served):
    _, server, _ = served
    assert server.address[0] == "127.0.0.1"
    assert _listening(server.port) == [f"127.0.0.1:{server.port}"]


def test_nothing_but_loopback_is_accepted():
    with pytest.raises(ValueError, match="loopback"):
        RobotServer("x", host="0.0.0.0")
    for bad in ("ws://10.0.0.1:54701/", "ws://example.org:54701/", "wss://127.0.0.1:54701/", "ws://127.0.0.1/"):
        with pytest.raises(can.CanError):
            loopback_url(bad)
        with pytest.raises(HardwareConfigError, match="bus.channel"):
            HardwareConfig().with_bus(interface="remote", channel=bad).validate()
    assert loopback_url("127.0.0.1:5") == "ws://127.0.0.1:5/"


def test_open_bus_names_an_unreachable_robot():
    with socket_port() as port:
        pass  # closed again: nobody listens there
    cfg = HardwareConfig().with_bus(interface="remote", channel=f"ws://127.0.0.1:{port}/")
    with pytest.raises(BusError, match=f"127.0.0.1:{port}"):
        open_bus(cfg.bus)


class socket_port:
    """A free TCP port on 127.0.0.1 (bound while inside the block)."""

    def __enter__(self) -> int:
        import socket

        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        return self.sock.getsockname()[1]

    def __exit__(self, *exc: object) -> None:
        self.sock.close()


def test_controller_over_the_bridge_counts_every_frame_on_both_ends(served, tmp_path):
    vr, server, cfg = served
    ctl = FlipperController(cfg, HoldPolicy(), realtime=False, can_log=tmp_path / "run.blf")
    try:
        ctl.configure()
        ctl.activate()
        bus = ctl.network.bus
        assert isinstance(bus, LoopbackRemoteBus)
        report = ctl.run(cycles=50)
        ctl.deactivate()
    finally:
        ctl.cleanup()
    assert report["timing"]["cycles"] == 50 and not ctl.supervisor.stopped
    # Own frames come back as own (is_rx False), never as another node's unknown ids.
    assert ctl.stats.own > 0 and ctl.stats.unknown_id == 0 and ctl.stats.malformed == 0
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline and server.clients:
        time.sleep(0.01)
    conn = server.connections[-1].as_dict()
    assert conn["closed"] is not None
    assert (conn["rx_frames"], conn["tx_frames"]) == (bus.tx_frames, bus.rx_frames)
    assert bus.tx_frames > 50 * 7  # SYNC and six RPDOs a cycle, at least


def test_robot_events_reach_the_controller_side(served):
    vr, server, cfg = served
    bus = open_bus(cfg.bus)
    stop = threading.Event()
    try:
        watch_link(cfg.bus.channel, stop, silent_after=5.0)
        deadline = time.monotonic() + 2.0
        while not server.clients and time.monotonic() < deadline:
            time.sleep(0.01)
        server.publish("heightmap", {"shape": [2, 3], "cells": [0.1, None, 0.3, 0.4, 0.5, 0.6]})
        server.publish("status", {"done": True, "outcome": "goal_reached"})
        deadline = time.monotonic() + 2.0
        while not stop.is_set() and time.monotonic() < deadline:
            bus.recv(0.05)
        hm = RemotePerception(cfg.bus.channel).heightmap()
    finally:
        bus.shutdown()
    assert stop.is_set() and "goal_reached" in link(cfg.bus.channel).reason
    assert hm is not None and hm.shape == (2, 3) and abs(hm[1, 2] - 0.6) < 1e-6 and hm[0, 1] != hm[0, 1]  # null is NaN


def test_a_dropped_bridge_stops_the_drives_and_tells_the_controller(served):
    """The connection goes: the bridge stops the controller's heartbeat at once, the drives'
    consumers stop them within the heartbeat timeout, and the controller's link says why."""
    vr, server, cfg = served
    ctl = FlipperController(cfg, HoldPolicy(), realtime=False)
    stop = threading.Event()
    try:
        ctl.configure()
        ctl.activate()
        watch_link(cfg.bus.channel, stop, silent_after=5.0)
        assert all(d.state == p.OPERATION_ENABLED for d in vr.drives.values())
        t0 = time.monotonic()
        assert server.drop_clients() == 1
        while not stop.is_set() and time.monotonic() - t0 < 2.0:
            time.sleep(0.01)
        while time.monotonic() - t0 < 3 * cfg.timing.heartbeat_period:
            time.sleep(0.01)
        states = {n: d.state for n, d in vr.drives.items()}
        faults = [why for d in vr.drives.values() for _, why, t in d.faults if t >= t0]
    finally:
        ctl.cleanup()
    assert stop.is_set() and "lost" in link(cfg.bus.channel).reason
    assert all(s != p.OPERATION_ENABLED for s in states.values()), states
    assert any("heartbeat of node 100 lost" in w for w in faults), faults


@pytest.mark.realtime
def test_virtual_robot_process_serves_a_deploy_in_another_process(tmp_path):
    """`flipper virtual-robot` in one process, `flipper deploy --interface remote` in another."""
    import json
    import sys

    with RobotProcess() as robot:
        port = int(robot.url.rstrip("/").rsplit(":", 1)[1])
        if shutil.which("ss"):
            assert _listening(port) == [f"127.0.0.1:{port}"]  # the robot process too listens on loopback only
        out = subprocess.run([sys.executable, "-m", "flipperctl.tools.hardware_commands", "deploy", "--interface", "remote",
                              "--channel", robot.url, "--policy", "hold", "--duration", "2", "--json", str(tmp_path / "r.json")],
                             capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stdout + out.stderr
        report = json.loads((tmp_path / "r.json").read_text())
        status = robot.status()
    assert report["config"]["interface"] == "remote" and not report["config"]["virtual_robot"]
    assert report["timing"]["cycles"] >= 150
    conn = status["connections"][-1]
    assert conn["rx_frames"] > 0 and conn["tx_frames"] > 0
    assert robot.proc.returncode == 0 or robot.proc.returncode == -signal.SIGTERM
