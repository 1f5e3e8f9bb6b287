"""Helpers shared by the hardware tests."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace

from flipperctl.hardware import HardwareConfig


def fast_heartbeats(config: HardwareConfig, period: float = 0.05) -> HardwareConfig:
    """Heartbeats every ``period`` s (timeout 2 periods): heartbeat tests finish sooner."""
    return replace(config, timing=replace(config.timing, heartbeat_period=period, heartbeat_timeout=2.0 * period))


def wait_for(predicate: Callable[[], bool], timeout: float, step: Callable[[], None] | None = None) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if step is not None:
            step()
        else:
            time.sleep(0.002)
        if predicate():
            return True
    return False
