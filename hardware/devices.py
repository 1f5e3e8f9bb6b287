"""Controller-side devices: the drives and the IMU, on canopen's RemoteNode / BaseNode402.

One abstract class per hardware boundary (python-can's BusABC habit): the public
methods are templates (unit conversion, plausibility checks, counters) around
small backend hooks, so that another transport (EtherCAT CoE, a simulator shim)
would implement only the hooks.  The canopen backends do SDO only in
``configure`` and PDOs only in the cycle.
"""

from __future__ import annotations

import abc
import itertools
import logging
import math
import struct
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable

import canopen
import numpy as np
from canopen.emcy import EmcyError

from ..robot import RobotDescription
from . import protocol as p
from .config import HardwareConfig, SafetyConfig
from .errors import BringUpError
from .protocol import DriveUnits, PdoLayout

logger = logging.getLogger(__name__)

TpdoCallback = Callable[[int, float], None]  # (COB-ID, timestamp of the frame)


@dataclass
class DriveSample:
    """The last plausible TPDO values of a drive, in SI units."""

    statusword: int = 0
    state: str = p.UNKNOWN
    position: float = 0.0  # rad or m
    velocity: float = 0.0  # rad/s or m/s (from TPDO2, every n-th cycle)
    torque: float = 0.0  # N m
    time: float = -math.inf  # monotonic time of the TPDO1 it came from
    velocity_time: float = -math.inf
    error_code: int = 0  # 0x603F, from TPDO2 with the velocity


@dataclass
class NodeHealth:
    """What the supervisor checks per node."""

    name: str
    node_id: int
    heartbeat_time: float = -math.inf  # monotonic
    nmt_state: int | None = None
    tpdo_times: dict[int, float] | None = None  # COB-ID -> monotonic time of last accepted frame
    tpdo_periods: dict[int, float] | None = None  # COB-ID -> nominal period (s)
    problem: str | None = None  # a fault the device layer detected in the data itself (a frozen sensor)


class Device(abc.ABC):
    """A CANopen node the controller talks to."""

    def __init__(self, name: str, node_id: int) -> None:
        self.name = name
        self.node_id = node_id
        self.health = NodeHealth(name, node_id, tpdo_times={}, tpdo_periods={})
        self.implausible = 0  # TPDOs dropped for out-of-range values
        self.emcy: deque[EmcyError] = deque()
        self._tpdo_callback: TpdoCallback | None = None

    def on_tpdo(self, callback: TpdoCallback) -> None:
        self._tpdo_callback = callback

    @abc.abstractmethod
    def configure(self) -> None:
        """SDO set-up (heartbeat, modes, limits, PDO mapping).  Raises BringUpError."""

    @abc.abstractmethod
    def required_tpdos(self) -> list[int]:
        """COB-IDs of the TPDOs sent on every SYNC."""


class CanopenDevice(Device):
    """Common canopen plumbing: node, heartbeat, EMCY, TPDO bookkeeping."""

    def __init__(self, network: canopen.Network, name: str, node_id: int, node: canopen.RemoteNode, config: HardwareConfig) -> None:
        super().__init__(name, node_id)
        self.config = config
        self.node = node
        node.sdo.RESPONSE_TIMEOUT = config.timing.sdo_timeout
        network.add_node(node)
        node.nmt.add_heartbeat_callback(self._on_heartbeat)
        node.emcy.add_callback(self._on_emcy)
        self._tpdo_layouts: list[PdoLayout] = []

    # -- receive-thread callbacks -----------------------------------------------
    def _on_heartbeat(self, state: int) -> None:
        self.health.heartbeat_time = time.monotonic()
        self.health.nmt_state = state

    def _on_emcy(self, entry: EmcyError) -> None:
        self.emcy.append(entry)

    def _on_tpdo_map(self, pdo_map: canopen.pdo.PdoMap) -> None:
        """A TPDO arrived (canopen stored it in the map): decode and check it here, so
        that the cycle only ever sees plausible values; drop and count the rest."""
        now = time.monotonic()
        try:
            ok = self._accept(pdo_map.cob_id, pdo_map.data, now)
        except struct.error:
            ok = False
        if not ok:
            self.implausible += 1
            return
        self.health.tpdo_times[pdo_map.cob_id] = now  # type: ignore[index]
        if self._tpdo_callback is not None:
            self._tpdo_callback(pdo_map.cob_id, pdo_map.timestamp or 0.0)

    def _accept(self, cob_id: int, data: bytes, now: float) -> bool:
        """Decode one TPDO; False if its values are implausible (receive thread)."""
        return True

    # -- configure helpers -----------------------------------------------------------
    def _sdo(self, index: int, sub: int | None, value: int | None = None) -> int:
        """SDO read (value None) or write; failures become BringUpError naming the node and object."""
        try:
            var = self.node.sdo[index] if sub is None else self.node.sdo[index][sub]
            if value is None:
                return int(var.raw)
            var.raw = value
            return value
        except (canopen.SdoAbortedError, canopen.SdoCommunicationError, KeyError) as exc:
            what = f"0x{index:04X}" + ("" if sub is None else f":{sub}")
            action = "read" if value is None else f"write {value}"
            raise BringUpError(f"{self.name} (node {self.node_id}): SDO {action} {what} failed: {exc}", (self.name,)) from exc

    def _configure_pdos(self, tpdos: list[PdoLayout], rpdos: list[PdoLayout]) -> None:
        """Map and enable the given PDOs, disable the others (all by SDO)."""
        node = self.node
        try:
            for pdo_set, layouts, base, comm in ((node.tpdo, tpdos, p.TPDO_BASE, p.TPDO_COMM), (node.rpdo, rpdos, p.RPDO_BASE, p.RPDO_COMM)):
                wanted = {layout.number: layout for layout in layouts}
                for number in list(pdo_set.map):
                    pdo = pdo_set[number]
                    if number in wanted:
                        layout = wanted[number]
                        pdo.clear()
                        for e in layout.entries:
                            pdo.add_variable(e.index, e.subindex, e.bits)
                        pdo.cob_id = base[number - 1] + self.node_id
                        pdo.trans_type = layout.transmission_type
                        pdo.enabled = True
                        pdo.save()
                    else:
                        pdo.enabled = False
                        pdo.cob_id = base[number - 1] + self.node_id
                        self._sdo(comm + number - 1, 1, 0x80000000 | pdo.cob_id)
        except (canopen.SdoAbortedError, canopen.SdoCommunicationError) as exc:
            raise BringUpError(f"{self.name} (node {self.node_id}): PDO mapping failed: {exc}", (self.name,)) from exc
        self._tpdo_layouts = tpdos
        period = self.config.timing.period
        for layout in tpdos:
            cob = p.tpdo_cob_id(layout.number, self.node_id)
            self.health.tpdo_periods[cob] = layout.transmission_type * period  # type: ignore[index]

    def _watch_tpdos(self) -> None:
        """Register for TPDO arrivals (last callback: canopen's own decoding runs first)."""
        for layout in self._tpdo_layouts:
            self.node.tpdo[layout.number].add_callback(self._on_tpdo_map)

    def _configure_heartbeat(self) -> None:
        t = self.config.timing
        self._sdo(p.PRODUCER_HEARTBEAT, None, int(round(t.heartbeat_period * 1000)))

    def _check_device_type(self, expected_profile: int | None) -> None:
        device_type = self._sdo(p.DEVICE_TYPE, None)
        if expected_profile is not None and device_type & 0xFFFF != expected_profile:
            raise BringUpError(f"{self.name} (node {self.node_id}): device type 0x{device_type:08X} is not CiA {expected_profile}", (self.name,))

    def required_tpdos(self) -> list[int]:
        return [p.tpdo_cob_id(layout.number, self.node_id) for layout in self._tpdo_layouts if layout.transmission_type == 1]

    def unconfigure(self) -> None:
        """Undo what configure changed that would outlive us (heartbeats)."""
        self._sdo(p.PRODUCER_HEARTBEAT, None, 0)


class Drive(CanopenDevice):
    """A CiA 402 drive: a flipper in cyclic synchronous position mode with a torque
    limit, or a track in cyclic synchronous velocity mode."""

    def __init__(self, network: canopen.Network, name: str, node_id: int, kind: str, config: HardwareConfig, eds: str | None = None) -> None:
        if kind not in ("flipper", "track"):
            raise ValueError(f"kind must be 'flipper' or 'track', got {kind!r}")
        node = canopen.BaseNode402(node_id, eds or str(p.data_file(p.DRIVE_EDS)))
        super().__init__(network, name, node_id, node, config)
        self.kind = kind
        self.mode = p.Mode.CYCLIC_SYNCHRONOUS_POSITION if kind == "flipper" else p.Mode.CYCLIC_SYNCHRONOUS_VELOCITY
        u = config.units
        counts = u.flipper_counts_per_rad if kind == "flipper" else u.track_counts_per_m
        self.units = DriveUnits(counts, config.robot.flipper.max_torque if kind == "flipper" else u.track_rated_torque)
        self.sample = DriveSample()
        self._limits = _plausible(config.robot, config.safety, kind)
        self._latest1: tuple[int, str, float, float, float] = (0, p.UNKNOWN, 0.0, 0.0, -math.inf)
        self._latest2: tuple[float, int, float] = (0.0, 0, -math.inf)
        # Positions of the last TPDO1s (receive thread), to judge a velocity reading by.
        self._recent_positions: deque[float] = deque(maxlen=config.timing.velocity_tpdo_every + 1)

    def configure(self) -> None:
        r, t = self.config.robot, self.config.timing
        self._check_device_type(402)
        supported = self._sdo(p.SUPPORTED_DRIVE_MODES, None)
        if not supported & p.SUPPORTED_MODES_BITS[self.mode]:
            raise BringUpError(f"{self.name}: drive does not support {self.mode.name} (0x6502 = 0x{supported:X})", (self.name,))
        rated = self._sdo(p.RATED_TORQUE, None) / 1000.0
        if rated <= 0:
            raise BringUpError(f"{self.name}: rated torque 0x6076 is {rated} N m", (self.name,))
        self.units = DriveUnits(self.units.counts_per_unit, rated)
        self._sdo(p.MODES_OF_OPERATION, None, int(self.mode))
        u = self.units
        if self.kind == "flipper":
            # The drive's own limits are the mechanical ones; the supervisor keeps to the soft ones.
            self._sdo(p.SOFTWARE_POSITION_LIMIT, 1, u.to_counts(r.flipper.lower_limit))
            self._sdo(p.SOFTWARE_POSITION_LIMIT, 2, u.to_counts(r.flipper.upper_limit))
            self._sdo(p.MAX_PROFILE_VELOCITY, None, u.to_counts(r.flipper.max_velocity))
            self._sdo(p.MAX_TORQUE, None, u.to_permille(r.flipper.max_torque))
            rpdo = p.FLIPPER_RPDO
        else:
            self._sdo(p.MAX_MOTOR_SPEED, None, int(math.ceil(u.to_counts(r.track.max_speed) * 1.05)))
            self._sdo(p.QUICK_STOP_DECELERATION, None, u.to_counts(r.track.max_acceleration))
            rpdo = p.TRACK_RPDO
        self._sdo(p.ABORT_CONNECTION, None, 1)  # controller heartbeat lost -> fault
        self._sdo(p.CONSUMER_HEARTBEAT, 1, (self.config.nodes.controller << 16) | int(round(t.heartbeat_timeout * 1000)))
        self._configure_heartbeat()
        self._configure_pdos([p.DRIVE_TPDO1, p.drive_tpdo2(t.velocity_tpdo_every)], [rpdo])
        node = self.node
        self._rpdo = node.rpdo[1]
        self._tpdo1 = node.tpdo[1]
        self._tpdo2 = node.tpdo[2]
        self._rx1, self._rx1_keys = pdo_struct(self._tpdo1)
        self._rx2, self._rx2_keys = pdo_struct(self._tpdo2)
        self._tx, self._tx_keys = pdo_struct(self._rpdo)
        self._watch_tpdos()

    def unconfigure(self) -> None:
        self._sdo(p.CONSUMER_HEARTBEAT, 1, 0)
        super().unconfigure()

    # -- receive thread: decode and check ----------------------------------------
    def _accept(self, cob_id: int, data: bytes, now: float) -> bool:
        if cob_id == self._tpdo1.cob_id:
            v = dict(zip(self._rx1_keys, self._rx1.unpack_from(data)))
            sw = v.get(p.STATUSWORD, 0)
            pos = self.units.from_counts(v.get(p.POSITION_ACTUAL, 0))
            tq = self.units.from_permille(v.get(p.TORQUE_ACTUAL, 0))
            state = p.decode_state(sw)
            lo, hi, _ = self._limits
            if state == p.UNKNOWN or not lo <= pos <= hi or abs(tq) > self.config.safety.torque_margin * self.units.rated_torque:
                return False
            self._latest1 = (sw, state, pos, tq, now)
            self._recent_positions.append(pos)
            return True
        if cob_id == self._tpdo2.cob_id:
            v = dict(zip(self._rx2_keys, self._rx2.unpack_from(data)))
            vel = self.units.from_counts(v.get(p.VELOCITY_ACTUAL, 0))
            if abs(vel) > self.velocity_limit():
                return False
            self._latest2 = (vel, int(v.get(p.ERROR_CODE, 0)), now)
            return True
        return False

    def velocity_limit(self) -> float:
        """The largest |velocity| reading that is plausible now: ``velocity_margin`` x the
        rated speed, or, if the drive's positions moved faster than that over the last
        TPDO2 period (a back-driven flipper), ``velocity_consistency`` x their fastest
        change per SYNC.  A lost TPDO1 makes one change span two SYNCs, and a corrupted
        position that passed its own check widens the bound too: more lenient, never a
        false drop, and the control does not use velocity readings (the state estimator
        works from the positions)."""
        q = self._recent_positions
        fastest = max((abs(b - a) for a, b in zip(q, itertools.islice(q, 1, None))), default=0.0) * self.config.timing.cycle_hz
        return max(self._limits[2], self.config.safety.velocity_consistency * fastest)

    # -- cycle: read ------------------------------------------------------------
    def read(self) -> DriveSample:
        """The last plausible TPDO values (decoded in the receive thread with one
        struct per PDO, built from canopen's map: cheap on the TPDO-to-RPDO path)."""
        s = self.sample
        sw, state, pos, tq, t = self._latest1
        if t > s.time:
            s.statusword, s.state, s.position, s.torque, s.time = sw, state, pos, tq, t
        vel, code, t2 = self._latest2
        if t2 > s.velocity_time:
            s.velocity, s.error_code, s.velocity_time = vel, code, t2
        return s

    # -- cycle: write -----------------------------------------------------------
    def write(self, controlword: int, target: float, torque_limit: float | None = None) -> None:
        """Send RPDO1: controlword plus target position (rad, flipper) or target
        velocity (m/s, track) and, for flippers, the torque limit (N m)."""
        u = self.units
        values = {p.CONTROLWORD: int(controlword)}
        if self.kind == "flipper":
            values[p.TARGET_POSITION] = u.to_counts(target)
            values[p.MAX_TORQUE] = max(0, min(0xFFFF, u.to_permille(torque_limit if torque_limit is not None else 0.0)))
        else:
            values[p.TARGET_VELOCITY] = u.to_counts(target)
        self._rpdo.data[:] = self._tx.pack(*(values.get(k, 0) for k in self._tx_keys))
        self._rpdo.transmit()


_STRUCT_CHARS = {0x1: "?", 0x2: "b", 0x3: "h", 0x4: "i", 0x5: "B", 0x6: "H", 0x7: "I"}


def pdo_struct(pdo_map: canopen.pdo.PdoMap) -> tuple[struct.Struct, tuple[int, ...]]:
    """A struct for a byte-aligned PDO map and the object index of each field, in order."""
    fmt, keys, offset = "<", [], 0
    for var in pdo_map.map:
        if var.offset != offset or var.length % 8 or var.od.data_type not in _STRUCT_CHARS or var.length != len(var.od):
            raise BringUpError(f"PDO 0x{pdo_map.cob_id:03X}: only whole, byte-aligned integer objects are supported ({var.name})")
        fmt += _STRUCT_CHARS[var.od.data_type]
        keys.append(var.index)
        offset += var.length
    return struct.Struct(fmt), tuple(keys)


def _plausible(robot: RobotDescription, safety: SafetyConfig, kind: str) -> tuple[float, float, float]:
    """(position low, position high, |velocity| max) a reading may have."""
    if kind == "flipper":
        f, m = robot.flipper, safety.position_margin
        return f.lower_limit - m, f.upper_limit + m, safety.velocity_margin * f.max_velocity
    return -math.inf, math.inf, safety.velocity_margin * robot.track.max_speed


class Imu(CanopenDevice):
    """The IMU node: gyro, specific force and orientation as three synchronous TPDOs."""

    def __init__(self, network: canopen.Network, name: str, node_id: int, config: HardwareConfig, eds: str | None = None) -> None:
        node = canopen.RemoteNode(node_id, eds or str(p.data_file(p.IMU_EDS)))
        super().__init__(network, name, node_id, node, config)
        self.gyro = np.zeros(3)
        self.accel = np.array([0.0, 0.0, 9.81])
        self.rpy = np.zeros(3)
        self.time = -math.inf
        self._latest = [self.gyro, self.accel, self.rpy]
        self._latest_time = [-math.inf] * 3
        # A live IMU's gyro and accelerometer never repeat all six raw readings
        # exactly for long (noise, vibration); frames that keep coming with the same
        # payload are a frozen sensor or a stuck gateway, not a robot at rest.
        self._freeze_limit = config.safety.imu_freeze_samples
        self._last_raw: list[bytes | None] = [None, None]
        self._repeats = [0, 0]

    def configure(self) -> None:
        self._check_device_type(None)
        self._configure_heartbeat()
        self._configure_pdos(list(p.IMU_TPDOS), [])
        self._maps = [self.node.tpdo[layout.number] for layout in p.IMU_TPDOS]
        self._structs = [pdo_struct(m)[0] for m in self._maps]
        sc = self.config.safety
        self._lsb = (p.GYRO_LSB, p.ACCEL_LSB, p.ANGLE_LSB)
        self._ranges = (sc.gyro_range, sc.accel_range, math.pi + 1e-3)
        self._watch_tpdos()

    def _accept(self, cob_id: int, data: bytes, now: float) -> bool:
        for k, (m, st, lsb, limit) in enumerate(zip(self._maps, self._structs, self._lsb, self._ranges)):
            if m.cob_id == cob_id:
                values = np.array(st.unpack_from(data), dtype=float) * lsb
                if np.max(np.abs(values)) > limit:
                    return False
                if k < 2 and self._freeze_limit > 0:
                    raw = bytes(data)
                    self._repeats[k] = self._repeats[k] + 1 if raw == self._last_raw[k] else 0
                    self._last_raw[k] = raw
                    if min(self._repeats) >= self._freeze_limit:
                        self.health.problem = f"IMU data frozen ({min(self._repeats)} identical gyro and accelerometer samples)"
                        return False  # frozen data is not fresh data
                    self.health.problem = None
                self._latest[k] = values
                self._latest_time[k] = now
                return True
        return False

    def read(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Gyro (rad/s), specific force (m/s^2), roll/pitch/yaw (rad): the last plausible values."""
        self.gyro, self.accel, self.rpy = self._latest
        self.time = min(self._latest_time)
        return self.gyro, self.accel, self.rpy
