"""Typed configuration of the hardware layer, grouped by concern.

Robot numbers (joint limits, speeds, torques) are never repeated here: the
configuration carries the :class:`RobotDescription` and derives every limit
from it.  What lives here is what belongs to the installation: which bus, which
node ids, how often things happen, the drives' units.

Every field's type and range are declared with it and checked by the one checker
every config kind uses (onboard.schema); ``validate()`` and ``from_dict``/``load``
raise :class:`HardwareConfigError` naming the field (``timing.heartbeat_timeout``,
``nodes.flippers`` ...) and what is allowed.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from ..onboard.config import CONTROL_HZ, CYCLE_HZ
from ..onboard.schema import Checked, build, load, setting
from ..robot import DEFAULT_ROBOT, FLIPPER_NAMES, TRACK_NAMES, RobotDescription
from .errors import HardwareConfigError
from .protocol import ACCEL_FULL_SCALE


def _check(cond: bool, field_name: str, message: str) -> None:
    if not cond:
        raise HardwareConfigError(field_name, message)


class _Group(Checked):
    """A hardware settings group: its errors are HardwareConfigErrors."""

    error = HardwareConfigError


NODE_ID = {"low": 1, "high": 127}  # CANopen node ids


@dataclass(frozen=True)
class BusConfig(_Group):
    """Which python-can bus.  ``socketcan``/``can0`` on the robot, ``virtual`` in-process,
    ``remote``/``ws://127.0.0.1:PORT/`` for a virtual robot in another process (hardware.remote)."""

    interface: str = "virtual"
    channel: str = "flipper0"
    bitrate: int = setting(1_000_000, low=10_000, high=1_000_000)  # bit/s (classic CAN); socketcan takes it from `ip link`, others from here
    # Echo our own frames back to our receive path; switched on automatically when
    # a CAN log is recorded (the log must hold every frame sent, too).
    receive_own_messages: bool = False

    def relations(self) -> None:
        _check(bool(self.interface), "interface", f"must be a python-can interface name, got {self.interface!r}")
        _check(bool(self.channel), "channel", f"must be a non-empty channel name, got {self.channel!r}")
        if self.interface == "remote":
            from .remote import loopback_url

            try:
                loopback_url(self.channel)
            except can.CanError as exc:
                _check(False, "channel", str(exc))


@dataclass(frozen=True)
class NodeConfig(_Group):
    """CANopen node ids.  ``flippers`` in FLIPPER_NAMES order, ``tracks`` in TRACK_NAMES order."""

    flippers: tuple[int, ...] = setting((1, 2, 3, 4), length=len(FLIPPER_NAMES), **NODE_ID)  # FLIPPER_NAMES order
    tracks: tuple[int, ...] = setting((5, 6), length=len(TRACK_NAMES), **NODE_ID)  # TRACK_NAMES order
    imu: int = setting(10, **NODE_ID)
    # The controller is no CANopen slave, but it produces a heartbeat the drives consume
    # (COB-ID 0x700 + controller); this id must not clash with a node.
    controller: int = setting(100, **NODE_ID)

    def relations(self) -> None:
        all_ids = [*self.flippers, *self.tracks, self.imu, self.controller]
        dup = sorted({i for i in all_ids if all_ids.count(i) > 1})
        _check(not dup, "", f"node ids must be unique, duplicated: {dup}")

    @property
    def drives(self) -> dict[str, int]:
        """Drive name -> node id, flippers first (the order used everywhere)."""
        return {**dict(zip(FLIPPER_NAMES, self.flippers)), **dict(zip(TRACK_NAMES, self.tracks))}


POLICY_RUNNERS = ("process", "thread")


@dataclass(frozen=True)
class TimingConfig(_Group):
    """Rates and timeouts.  Defaults: 100 Hz bus cycle, 20 Hz policy, 100 ms heartbeats."""

    cycle_hz: float = setting(CYCLE_HZ, above=0.0, high=1000.0)
    control_hz: float = setting(CONTROL_HZ, above=0.0)
    heartbeat_period: float = setting(0.1, above=0.0, high=65.535)  # s, produced by every node and by the controller (0x1017: <= 65.535 s)
    # A heartbeat older than this is lost (controller side and drive side alike).  It
    # must stay below three periods so that a lost node is stopped within three.
    heartbeat_timeout: float = setting(0.25, above=0.0)
    tpdo_timeout_cycles: int = setting(4, low=1)  # a TPDO older than this many of its periods is stale (data never 50 ms old)
    tpdo_wait: float = setting(0.004, above=0.0)  # s: how long a cycle waits after SYNC for the TPDOs
    # TPDO2 (velocity actual, error code) on every n-th SYNC (a synchronous transmission type): bus load
    velocity_tpdo_every: int = setting(5, low=1, high=240)
    bring_up_timeout: float = setting(2.0, above=0.0)  # s for NMT, heartbeats and enabling the drives
    sdo_timeout: float = setting(0.3, above=0.0)  # s per SDO response
    spin: float = setting(0.0004, low=0.0)  # s: busy-wait this long before each cycle instead of sleeping
    # Where a real-time controller runs the policy (lockstep runs call it in the cycle):
    # "process" (a process of its own, normal scheduling: however long it computes, it
    # never holds the cycle's GIL and the kernel preempts it for the cycle) or "thread"
    # (no start-up cost, but a CPU-bound pure-Python policy takes the GIL from the cycle:
    # a policy busy for 60 ms per call made 247 of 2500 cycles overrun).
    policy_runner: str = setting("process", choices=POLICY_RUNNERS)
    # How many nice levels below the controller the policy process runs (0-19). SCHED_FIFO
    # puts the cycle first where it is granted; this does where it is not (a test machine,
    # an unprivileged user): a late policy is held and counted, a late cycle is a stop.
    policy_nice: int = setting(10, low=0, high=19)
    # s: how long a cycle waits, after its RPDOs, for the policy's answer. A policy that
    # answers within it is used from the next cycle on (as if it ran in the cycle); a
    # slower one from the cycle that finds its answer. Policy work never sits between
    # the TPDOs and the RPDOs.
    policy_wait: float = setting(0.003, low=0.0)
    # Move every object alive at configure() out of the garbage collector's reach
    # (gc.freeze; undone at cleanup). A full automatic collection then scans only what
    # the loop allocated, instead of the whole heap of modules, torch, the policy and the
    # simulator: 100-900 ms measured (flipper bench gc), longer than the heartbeat timeout.
    freeze_gc: bool = True

    def relations(self) -> None:
        ratio = self.cycle_hz / self.control_hz
        _check(abs(ratio - round(ratio)) < 1e-9 and round(ratio) >= 1, "control_hz", f"cycle_hz ({self.cycle_hz}) must be an integer multiple of control_hz ({self.control_hz})")
        _check(self.heartbeat_period < self.heartbeat_timeout < 3.0 * self.heartbeat_period, "heartbeat_timeout",
               f"must lie between one and three heartbeat periods ({self.heartbeat_period} s), got {self.heartbeat_timeout}")
        _check(self.tpdo_wait < 0.8 / self.cycle_hz, "tpdo_wait", f"must be well inside one cycle ({1.0 / self.cycle_hz} s), got {self.tpdo_wait}")
        _check(self.spin < 0.5 / self.cycle_hz, "spin", f"must be in [0, half a cycle), got {self.spin}")
        _check(self.policy_wait < 0.5 / self.cycle_hz, "policy_wait", f"must be in [0, half a cycle), got {self.policy_wait}")

    @property
    def period(self) -> float:
        return 1.0 / self.cycle_hz

    @property
    def decimation(self) -> int:
        """Cycles per policy step (5 by default)."""
        return int(round(self.cycle_hz / self.control_hz))


@dataclass(frozen=True)
class UnitsConfig(_Group):
    """The drives' position units.  Velocity units are position units per second;
    torques are per mille of the rated torque (0x6076), which the controller reads
    from each drive at configure time.  Encoder resolutions are properties of the
    installed drives, not of the robot description."""

    flipper_counts_per_rev: int = setting(DEFAULT_ROBOT.flipper.encoder_counts_per_rev, low=360)  # absolute encoder at the flipper axis
    track_counts_per_m: float = setting(DEFAULT_ROBOT.track.encoder_counts_per_m, above=0.0)  # belt travel
    # Rated torque of the track drives (assumed; the flipper drives' rated torque is the
    # robot's flipper max_torque, so that 1000 per mille is the gearbox rating).
    track_rated_torque: float = setting(DEFAULT_ROBOT.track.rated_torque, above=0.0)

    @property
    def flipper_counts_per_rad(self) -> float:
        return self.flipper_counts_per_rev / (2.0 * math.pi)


@dataclass(frozen=True)
class SafetyConfig(_Group):
    """What the supervisor treats as implausible, beyond the robot's own limits."""

    action_tolerance: float = setting(1e-6, above=0.0)  # |a| > 1 + tolerance is an out-of-range action
    position_margin: float = setting(0.2, above=0.0)  # rad beyond the hard limits: a reading is garbage
    torque_margin: float = setting(1.5, low=1.0)  # x rated torque: a torque reading is garbage
    gyro_range: float = setting(30.0, above=0.0)  # rad/s
    # A slam off a step can exceed the accelerometer's 6.7 g: a saturated reading is a
    # reading, not a corrupted frame, so only values beyond full scale are implausible.
    accel_range: float = setting(ACCEL_FULL_SCALE, above=0.0)  # m/s^2
    velocity_margin: float = setting(5.0, low=1.0)  # x max flipper / track speed: a velocity reading is garbage
    # ... unless the drive's own position readings moved that fast: a flipper whose torque
    # limit gives way under an impact is back-driven faster than it can drive itself (the
    # simulator read 4-17 rad/s at stair edges, limit 4 rad/s, and stopped on a stale TPDO2).
    # Beyond this many times the fastest change of the last positions it is garbage again.
    velocity_consistency: float = setting(2.0, low=1.0)
    # Seconds the drives hold still (tracks stopped) before voltage is removed on deactivate.
    stop_hold_time: float = setting(0.3, above=0.0)
    # This many IMU samples in a row with bit-identical gyro and accelerometer payloads
    # mean the IMU is frozen (0 switches the check off, e.g. for a noise-free test plant).
    imu_freeze_samples: int = setting(20, low=0)


@dataclass(frozen=True)
class HardwareConfig(_Group):
    """Everything the controller needs; ``robot`` supplies every robot number."""

    bus: BusConfig = field(default_factory=BusConfig)
    nodes: NodeConfig = field(default_factory=NodeConfig)
    timing: TimingConfig = field(default_factory=TimingConfig)
    units: UnitsConfig = field(default_factory=UnitsConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    robot: RobotDescription = DEFAULT_ROBOT

    def with_bus(self, **changes: Any) -> "HardwareConfig":
        """A copy with some bus fields changed (``interface``, ``channel``, ``bitrate`` ...)."""
        return dataclasses.replace(self, bus=dataclasses.replace(self.bus, **changes))

    @classmethod
    def from_dict(cls, data: dict[str, Any], base: "HardwareConfig | None" = None) -> "HardwareConfig":
        """Nested overrides, e.g. ``{"bus": {"channel": "can0"}, "timing": {"cycle_hz": 50}}``, checked."""
        return build(cls, data, base or cls()).validate()

    @classmethod
    def load(cls, path: str | Path) -> "HardwareConfig":
        """A checked config from a TOML file of the installation's groups (``[bus]``, ``[nodes]`` ...)."""
        return load(cls, path)
