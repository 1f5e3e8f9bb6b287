"""The hardware layer's exception hierarchy (python-can's can/exceptions.py habit).

Every error the layer raises on purpose derives from :class:`HardwareError`, so a
caller can catch one type; the subclasses say which boundary failed.
"""

from __future__ import annotations

from ..onboard.schema import ConfigError


class HardwareError(Exception):
    """Base class of every error raised on purpose by flipperctl.hardware."""


class HardwareConfigError(HardwareError, ConfigError):
    """A configuration value is invalid; the message names the field (``bus.bitrate`` ...) and
    what is allowed (a :class:`~flipperctl.onboard.schema.ConfigError`, as every config kind raises)."""


class BusError(HardwareError):
    """The CAN bus could not be opened, or sending on it failed."""


class BringUpError(HardwareError):
    """A node did not answer, or did not reach the state asked for, while configuring or activating."""

    def __init__(self, message: str, nodes: tuple[str, ...] = ()) -> None:
        super().__init__(message)
        self.nodes = nodes


class LifecycleError(HardwareError):
    """A lifecycle method was called in the wrong state (activate before configure, ...)."""


class ArmingError(HardwareError):
    """The safety supervisor refused to arm; ``reasons`` lists why."""

    def __init__(self, reasons: list[str]) -> None:
        super().__init__("cannot arm: " + "; ".join(reasons))
        self.reasons = reasons
