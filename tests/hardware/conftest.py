"""Fixtures for the hardware tests.

Every test gets its own python-can ``virtual`` channel and shuts its buses down.
Set FLIPPER_TEST_CAN_CHANNEL (and optionally FLIPPER_TEST_CAN_INTERFACE, default
socketcan) to run the same tests over a kernel bus, e.g. a ``vcan0``: the virtual
robot then reaches the controller through the kernel, as a real one would.
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Callable, Iterator

import can
import pytest

from flipperctl.hardware import FlipperController, HardwareConfig
from flipperctl.hardware.virtual import NumpyPlant, VirtualRobot

REAL_CHANNEL = os.environ.get("FLIPPER_TEST_CAN_CHANNEL")
REAL_INTERFACE = os.environ.get("FLIPPER_TEST_CAN_INTERFACE", "socketcan")


@pytest.fixture
def bus_config(request: pytest.FixtureRequest) -> tuple[str, str]:
    """(interface, channel) for this test: a fresh virtual channel, or the real one."""
    if REAL_CHANNEL:
        return REAL_INTERFACE, REAL_CHANNEL
    name = re.sub(r"[^A-Za-z0-9_]", "_", request.node.nodeid)[-80:]
    return "virtual", f"vcan_{name}_{time.monotonic_ns()}"


@pytest.fixture
def config(bus_config: tuple[str, str]) -> HardwareConfig:
    interface, channel = bus_config
    return HardwareConfig().with_bus(interface=interface, channel=channel)


@pytest.fixture
def plant() -> NumpyPlant:
    return NumpyPlant()


@pytest.fixture
def robot(config: HardwareConfig, plant: NumpyPlant) -> Iterator[VirtualRobot]:
    with VirtualRobot(config.bus.interface, config.bus.channel, plant, mode="lockstep", config=config) as r:
        yield r


@pytest.fixture
def make_controller(config: HardwareConfig) -> Iterator[Callable[..., FlipperController]]:
    """Factory: FlipperController(config, policy, realtime=False, ...); always cleaned up."""
    made: list[FlipperController] = []

    def factory(policy=None, cfg: HardwareConfig | None = None, **kwargs) -> FlipperController:
        kwargs.setdefault("realtime", False)
        ctl = FlipperController(cfg or config, policy, **kwargs)
        made.append(ctl)
        return ctl

    yield factory
    for ctl in made:
        ctl.cleanup()


@pytest.fixture
def sniffer(config: HardwareConfig) -> Iterator[can.BusABC]:
    """A passive extra bus on the test channel (sees every frame anyone sends)."""
    bus = can.Bus(interface=config.bus.interface, channel=config.bus.channel, bitrate=config.bus.bitrate)
    yield bus
    bus.shutdown()
