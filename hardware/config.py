"""Typed configuration of the hardware layer, grouped by concern.

Robot numbers (joint limits, speeds, torques) are never repeated here: the
configuration carries the :class:`RobotDescription` and derives every limit
from it.  What lives here is what belongs to the installation: which bus, which
node ids, how often things happen, the drives' units.

Every ``validate()`` raises :class:`HardwareConfigError` naming the field
(``timing.heartbeat_timeout``, ``nodes.flippers`` ...).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from ..onboard.config import CONTROL_HZ, CYCLE_HZ
from ..robot import DEFAULT_ROBOT, FLIPPER_NAMES, TRACK_NAMES, RobotDescription
from .errors import HardwareConfigError
from .protocol import ACCEL_FULL_SCALE


def _check(cond: bool, field_name: str, message: str) -> None:
    if not cond:
        raise HardwareConfigError(field_name, message)


def _finite_positive(value: float, field_name: str) -> None:
    _check(isinstance(value, (int, float)) and not isinstance(value, bool), field_name, f"must be a number, got {value!r}")
    _check(math.isfinite(value) and value > 0, field_name, f"must be finite and > 0, got {value!r}")


@dataclass(frozen=True)
class BusConfig:
    """Which python-can bus.  ``socketcan``/``can0`` on the robot, ``virtual`` in-process."""

    interface: str = "virtual"
    channel: str = "flipper0"
    bitrate: int = 1_000_000  # bit/s; socketcan takes it from `ip link`, others from here
    # Echo our own frames back to our receive path; switched on automatically when
    # a CAN log is recorded (the log must hold every frame sent, too).
    receive_own_messages: bool = False

    def validate(self) -> None:
        _check(isinstance(self.interface, str) and bool(self.interface), "bus.interface", f"must be a python-can interface name, got {self.interface!r}")
        _check(isinstance(self.channel, str) and bool(self.channel), "bus.channel", f"must be a non-empty channel name, got {self.channel!r}")
        _check(isinstance(self.bitrate, int) and 10_000 <= self.bitrate <= 1_000_000, "bus.bitrate", f"must be an int in [10000, 1000000] bit/s (classic CAN), got {self.bitrate!r}")


@dataclass(frozen=True)
class NodeConfig:
    """CANopen node ids.  ``flippers`` in FLIPPER_NAMES order, ``tracks`` in TRACK_NAMES order."""

    flippers: tuple[int, ...] = (1, 2, 3, 4)
    tracks: tuple[int, ...] = (5, 6)
    imu: int = 10
    # The controller is no CANopen slave, but it produces a heartbeat the drives consume
    # (COB-ID 0x700 + controller); this id must not clash with a node.
    controller: int = 100

    def validate(self) -> None:
        _check(len(self.flippers) == len(FLIPPER_NAMES), "nodes.flippers", f"needs {len(FLIPPER_NAMES)} ids ({', '.join(FLIPPER_NAMES)}), got {self.flippers!r}")
        _check(len(self.tracks) == len(TRACK_NAMES), "nodes.tracks", f"needs {len(TRACK_NAMES)} ids ({', '.join(TRACK_NAMES)}), got {self.tracks!r}")
        for name, ids in (("nodes.flippers", self.flippers), ("nodes.tracks", self.tracks), ("nodes.imu", (self.imu,)), ("nodes.controller", (self.controller,))):
            for i in ids:
                _check(isinstance(i, int) and not isinstance(i, bool) and 1 <= i <= 127, name, f"node ids must be ints in [1, 127], got {i!r}")
        all_ids = [*self.flippers, *self.tracks, self.imu, self.controller]
        dup = sorted({i for i in all_ids if all_ids.count(i) > 1})
        _check(not dup, "nodes", f"node ids must be unique, duplicated: {dup}")

    @property
    def drives(self) -> dict[str, int]:
        """Drive name -> node id, flippers first (the order used everywhere)."""
        return {**dict(zip(FLIPPER_NAMES, self.flippers)), **dict(zip(TRACK_NAMES, self.tracks))}


POLICY_RUNNERS = ("process", "thread")


@dataclass(frozen=True)
class TimingConfig:
    """Rates and timeouts.  Defaults: 100 Hz bus cycle, 20 Hz policy, 100 ms heartbeats."""

    cycle_hz: float = CYCLE_HZ
    control_hz: float = CONTROL_HZ
    heartbeat_period: float = 0.1  # s, produced by every node and by the controller
    # A heartbeat older than this is lost (controller side and drive side alike).  It
    # must stay below three periods so that a lost node is stopped within three.
    heartbeat_timeout: float = 0.25
    tpdo_timeout_cycles: int = 4  # a TPDO older than this many of its periods is stale (data never 50 ms old)
    tpdo_wait: float = 0.004  # s: how long a cycle waits after SYNC for the TPDOs
    velocity_tpdo_every: int = 5  # TPDO2 (velocity actual, error code) on every n-th SYNC: bus load
    bring_up_timeout: float = 2.0  # s for NMT, heartbeats and enabling the drives
    sdo_timeout: float = 0.3  # s per SDO response
    spin: float = 0.0004  # s: busy-wait this long before each cycle instead of sleeping
    # Where a real-time controller runs the policy (lockstep runs call it in the cycle):
    # "process" (a process of its own, normal scheduling: however long it computes, it
    # never holds the cycle's GIL and the kernel preempts it for the cycle) or "thread"
    # (no start-up cost, but a CPU-bound pure-Python policy takes the GIL from the cycle:
    # a policy busy for 60 ms per call made 247 of 2500 cycles overrun).
    policy_runner: str = "process"
    # How many nice levels below the controller the policy process runs (0-19). SCHED_FIFO
    # puts the cycle first where it is granted; this does where it is not (a test machine,
    # an unprivileged user): a late policy is held and counted, a late cycle is a stop.
    policy_nice: int = 10
    # s: how long a cycle waits, after its RPDOs, for the policy's answer. A policy that
    # answers within it is used from the next cycle on (as if it ran in the cycle); a
    # slower one from the cycle that finds its answer. Policy work never sits between
    # the TPDOs and the RPDOs.
    policy_wait: float = 0.003
    # Move every object alive at configure() out of the garbage collector's reach
    # (gc.freeze; undone at cleanup). A full automatic collection then scans only what
    # the loop allocated, instead of the whole heap of modules, torch, the policy and the
    # simulator: 100-900 ms measured (tools/gc_pause.py), longer than the heartbeat timeout.
    freeze_gc: bool = True

    def validate(self) -> None:
        for name in ("cycle_hz", "control_hz", "heartbeat_period", "heartbeat_timeout", "tpdo_wait", "bring_up_timeout", "sdo_timeout"):
            _finite_positive(getattr(self, name), f"timing.{name}")
        ratio = self.cycle_hz / self.control_hz
        _check(abs(ratio - round(ratio)) < 1e-9 and round(ratio) >= 1, "timing.control_hz", f"cycle_hz ({self.cycle_hz}) must be an integer multiple of control_hz ({self.control_hz})")
        _check(self.cycle_hz <= 1000.0, "timing.cycle_hz", f"must be <= 1000 Hz, got {self.cycle_hz}")
        _check(self.heartbeat_period <= 65.535, "timing.heartbeat_period", "must fit 0x1017 (<= 65.535 s)")
        _check(self.heartbeat_period < self.heartbeat_timeout < 3.0 * self.heartbeat_period, "timing.heartbeat_timeout",
               f"must lie between one and three heartbeat periods ({self.heartbeat_period} s), got {self.heartbeat_timeout}")
        _check(isinstance(self.tpdo_timeout_cycles, int) and self.tpdo_timeout_cycles >= 1, "timing.tpdo_timeout_cycles", f"must be an int >= 1, got {self.tpdo_timeout_cycles!r}")
        _check(isinstance(self.velocity_tpdo_every, int) and 1 <= self.velocity_tpdo_every <= 240, "timing.velocity_tpdo_every", f"must be an int in [1, 240] (a synchronous transmission type), got {self.velocity_tpdo_every!r}")
        _check(self.tpdo_wait < 0.8 / self.cycle_hz, "timing.tpdo_wait", f"must be well inside one cycle ({1.0 / self.cycle_hz} s), got {self.tpdo_wait}")
        _check(0.0 <= self.spin < 0.5 / self.cycle_hz, "timing.spin", f"must be in [0, half a cycle), got {self.spin}")
        _check(0.0 <= self.policy_wait < 0.5 / self.cycle_hz, "timing.policy_wait", f"must be in [0, half a cycle), got {self.policy_wait}")
        _check(isinstance(self.policy_nice, int) and 0 <= self.policy_nice <= 19, "timing.policy_nice", f"must be an int in [0, 19], got {self.policy_nice!r}")
        _check(isinstance(self.freeze_gc, bool), "timing.freeze_gc", f"must be true or false, got {self.freeze_gc!r}")
        _check(self.policy_runner in POLICY_RUNNERS, "timing.policy_runner", f"must be one of {', '.join(POLICY_RUNNERS)}, got {self.policy_runner!r}")

    @property
    def period(self) -> float:
        return 1.0 / self.cycle_hz

    @property
    def decimation(self) -> int:
        """Cycles per policy step (5 by default)."""
        return int(round(self.cycle_hz / self.control_hz))


@dataclass(frozen=True)
class UnitsConfig:
    """The drives' position units.  Velocity units are position units per second;
    torques are per mille of the rated torque (0x6076), which the controller reads
    from each drive at configure time.  Encoder resolutions are properties of the
    installed drives, not of the robot description."""

    flipper_counts_per_rev: int = DEFAULT_ROBOT.flipper.encoder_counts_per_rev  # absolute encoder at the flipper axis
    track_counts_per_m: float = DEFAULT_ROBOT.track.encoder_counts_per_m  # belt travel
    # Rated torque of the track drives (assumed; the flipper drives' rated torque is the
    # robot's flipper max_torque, so that 1000 per mille is the gearbox rating).
    track_rated_torque: float = DEFAULT_ROBOT.track.rated_torque

    def validate(self) -> None:
        _check(isinstance(self.flipper_counts_per_rev, int) and self.flipper_counts_per_rev >= 360, "units.flipper_counts_per_rev", f"must be an int >= 360, got {self.flipper_counts_per_rev!r}")
        _finite_positive(self.track_counts_per_m, "units.track_counts_per_m")
        _finite_positive(self.track_rated_torque, "units.track_rated_torque")

    @property
    def flipper_counts_per_rad(self) -> float:
        return self.flipper_counts_per_rev / (2.0 * math.pi)


@dataclass(frozen=True)
class SafetyConfig:
    """What the supervisor treats as implausible, beyond the robot's own limits."""

    action_tolerance: float = 1e-6  # |a| > 1 + tolerance is an out-of-range action
    position_margin: float = 0.2  # rad beyond the hard limits: a reading is garbage
    torque_margin: float = 1.5  # x rated torque: a torque reading is garbage
    gyro_range: float = 30.0  # rad/s
    # A slam off a step can exceed the accelerometer's 6.7 g: a saturated reading is a
    # reading, not a corrupted frame, so only values beyond full scale are implausible.
    accel_range: float = ACCEL_FULL_SCALE  # m/s^2
    velocity_margin: float = 5.0  # x max flipper / track speed: a velocity reading is garbage
    # ... unless the drive's own position readings moved that fast: a flipper whose torque
    # limit gives way under an impact is back-driven faster than it can drive itself (the
    # simulator read 4-17 rad/s at stair edges, limit 4 rad/s, and stopped on a stale TPDO2).
    # Beyond this many times the fastest change of the last positions it is garbage again.
    velocity_consistency: float = 2.0
    # Seconds the drives hold still (tracks stopped) before voltage is removed on deactivate.
    stop_hold_time: float = 0.3
    # This many IMU samples in a row with bit-identical gyro and accelerometer payloads
    # mean the IMU is frozen (0 switches the check off, e.g. for a noise-free test plant).
    imu_freeze_samples: int = 20

    def validate(self) -> None:
        for name in ("action_tolerance", "position_margin", "gyro_range", "accel_range", "stop_hold_time"):
            _finite_positive(getattr(self, name), f"safety.{name}")
        _check(isinstance(self.imu_freeze_samples, int) and self.imu_freeze_samples >= 0, "safety.imu_freeze_samples", f"must be an int >= 0, got {self.imu_freeze_samples!r}")
        for name in ("torque_margin", "velocity_margin", "velocity_consistency"):
            value = getattr(self, name)
            _check(isinstance(value, (int, float)) and math.isfinite(value) and value >= 1.0, f"safety.{name}", f"must be >= 1, got {value!r}")


@dataclass(frozen=True)
class HardwareConfig:
    """Everything the controller needs; ``robot`` supplies every robot number."""

    bus: BusConfig = field(default_factory=BusConfig)
    nodes: NodeConfig = field(default_factory=NodeConfig)
    timing: TimingConfig = field(default_factory=TimingConfig)
    units: UnitsConfig = field(default_factory=UnitsConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    robot: RobotDescription = DEFAULT_ROBOT

    def validate(self) -> "HardwareConfig":
        self.bus.validate()
        self.nodes.validate()
        self.timing.validate()
        self.units.validate()
        self.safety.validate()
        _check(isinstance(self.robot, RobotDescription), "robot", f"must be a RobotDescription, got {type(self.robot).__name__}")
        return self

    def with_bus(self, **changes: Any) -> "HardwareConfig":
        """A copy with some bus fields changed (``interface``, ``channel``, ``bitrate`` ...)."""
        return dataclasses.replace(self, bus=dataclasses.replace(self.bus, **changes))

    @classmethod
    def from_dict(cls, data: dict[str, Any], base: "HardwareConfig | None" = None) -> "HardwareConfig":
        """Nested overrides, e.g. ``{"bus": {"channel": "can0"}, "timing": {"cycle_hz": 50}}``."""
        base = base or cls()
        groups = {f.name for f in dataclasses.fields(cls)} - {"robot"}
        changes: dict[str, Any] = {}
        for key, value in data.items():
            if key not in groups:
                raise HardwareConfigError(key, f"unknown group; allowed: {', '.join(sorted(groups))}")
            current = getattr(base, key)
            allowed = {f.name for f in dataclasses.fields(current)}
            for sub in value:
                if sub not in allowed:
                    raise HardwareConfigError(f"{key}.{sub}", f"unknown field; allowed: {', '.join(sorted(allowed))}")
            tuples = {k: tuple(v) if isinstance(v, list) else v for k, v in value.items()}
            changes[key] = dataclasses.replace(current, **tuples)
        return dataclasses.replace(base, **changes).validate()
