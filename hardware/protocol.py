"""CANopen / CiA 402 facts used by the controller and by the virtual devices.

Object indices, controlword commands, statusword decoding (canopen's own
``State402`` tables), the PDO layouts the controller configures, unit
conversions, the shipped EDS files, and CAN frame bit counts for bus load.

PDO layout (default node ids 1-4 flippers, 5-6 tracks, 10 IMU):

=========  ===========  ======================================================  ==========
COB-ID     direction    content                                                 every
=========  ===========  ======================================================  ==========
0x080      controller   SYNC (no data)                                          cycle
0x180+id   drive        TPDO1: statusword 0x6041, position 0x6064, torque 0x6077 SYNC
0x280+id   drive        TPDO2: velocity actual 0x606C, error code 0x603F         n-th SYNC
0x200+id   controller   RPDO1 flipper: controlword, target position 0x607A,     cycle
                        max torque 0x6072 / track: controlword, target
                        velocity 0x60FF
0x18A      IMU          TPDO1 gyro xyz, 0x28A accel xyz, 0x38A roll pitch yaw   SYNC
0x700+id   all          heartbeat                                               100 ms
0x080+id   nodes        EMCY                                                    on error
=========  ===========  ======================================================  ==========
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from importlib import resources
from pathlib import Path

from canopen.profiles.p402 import State402

# -- object dictionary ---------------------------------------------------------
DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
CONSUMER_HEARTBEAT = 0x1016
PRODUCER_HEARTBEAT = 0x1017
IDENTITY = 0x1018
RPDO_COMM, RPDO_MAP = 0x1400, 0x1600
TPDO_COMM, TPDO_MAP = 0x1800, 0x1A00

ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
ABORT_CONNECTION = 0x6007
MODES_OF_OPERATION = 0x6060
MODES_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
FOLLOWING_ERROR_WINDOW = 0x6065
VELOCITY_ACTUAL = 0x606C
MAX_TORQUE = 0x6072
RATED_TORQUE = 0x6076
TORQUE_ACTUAL = 0x6077
TARGET_POSITION = 0x607A
SOFTWARE_POSITION_LIMIT = 0x607D
MAX_PROFILE_VELOCITY = 0x607F
MAX_MOTOR_SPEED = 0x6080
QUICK_STOP_DECELERATION = 0x6085
TARGET_VELOCITY = 0x60FF
SUPPORTED_DRIVE_MODES = 0x6502

IMU_GYRO = 0x2100  # ARRAY of 3 INTEGER16, GYRO_LSB rad/s, body frame
IMU_ACCEL = 0x2101  # ARRAY of 3 INTEGER16, ACCEL_LSB m/s^2 specific force, body frame
IMU_ORIENTATION = 0x2102  # ARRAY of 3 INTEGER16, ANGLE_LSB rad: roll, pitch, yaw

DEVICE_TYPE_SERVO = 0x00020192  # CiA 402, servo drive
DEVICE_TYPE_IMU = 0x00000000  # no standard profile: manufacturer-specific objects

# -- COB-IDs -----------------------------------------------------------------
NMT_COB = 0x000
SYNC_COB = 0x080
EMCY_BASE = 0x080
TPDO_BASE = (0x180, 0x280, 0x380, 0x480)
RPDO_BASE = (0x200, 0x300, 0x400, 0x500)
SDO_TX_BASE = 0x580  # node -> controller
SDO_RX_BASE = 0x600  # controller -> node
HEARTBEAT_BASE = 0x700

NMT_OPERATIONAL = 0x05
NMT_PRE_OPERATIONAL = 0x7F
NMT_STOPPED = 0x04
NMT_BOOTUP = 0x00
NMT_STATES = {NMT_BOOTUP, NMT_STOPPED, NMT_OPERATIONAL, NMT_PRE_OPERATIONAL}

# -- IMU scaling ----------------------------------------------------------------
GYRO_LSB = 1e-3  # rad/s per count: +-32.7 rad/s
ACCEL_LSB = 2e-3  # m/s^2 per count: +-65.5 m/s^2 (6.7 g)
ANGLE_LSB = 1e-4  # rad per count: +-3.2767 rad covers +-pi
# What an INTEGER16 carries: the IMU saturates here (the virtual one too, through to_int16).
ACCEL_FULL_SCALE = 32768 * ACCEL_LSB  # m/s^2

# -- EMCY codes used by the virtual drives (CiA 301 / CiA 402) --------------------
EMCY_NO_ERROR = 0x0000
EMCY_OVERCURRENT = 0x2310
EMCY_HEARTBEAT = 0x8130  # life guard or heartbeat error
EMCY_FOLLOWING_ERROR = 0x8611
EMCY_REFERENCE_LIMIT = 0x8612  # a command outside the drive's limits
EMCY_PARAMETER = 0x6320  # e.g. enabling in an unsupported mode

# canopen's EmcyError.get_desc() names only the class ("Monitoring" for both
# 0x8130 and 0x8611): a stop message should say which.
ERROR_NAMES = {
    EMCY_OVERCURRENT: "over-current",
    EMCY_HEARTBEAT: "heartbeat lost (life guard or heartbeat error)",
    EMCY_FOLLOWING_ERROR: "following error",
    EMCY_REFERENCE_LIMIT: "reference limit",
    EMCY_PARAMETER: "parameter error",
}


def describe_error(code: int) -> str:
    """A CiA 301 / 402 error code (EMCY or 0x603F) in words."""
    if code in ERROR_NAMES:
        return ERROR_NAMES[code]
    from canopen.emcy import EmcyError

    return EmcyError(code, 0, b"", 0.0).get_desc() or "unknown error"


class Mode(IntEnum):
    """Modes of operation (0x6060) used here."""

    CYCLIC_SYNCHRONOUS_POSITION = 8
    CYCLIC_SYNCHRONOUS_VELOCITY = 9
    CYCLIC_SYNCHRONOUS_TORQUE = 10


class Controlword(IntEnum):
    """Device control commands (0x6040); FAULT_RESET acts on a rising edge of bit 7."""

    DISABLE_VOLTAGE = 0x00
    QUICK_STOP = 0x02
    SHUTDOWN = 0x06
    SWITCH_ON = 0x07
    ENABLE_OPERATION = 0x0F
    FAULT_RESET = 0x80


SUPPORTED_MODES_BITS = {Mode.CYCLIC_SYNCHRONOUS_POSITION: 0x80, Mode.CYCLIC_SYNCHRONOUS_VELOCITY: 0x100, Mode.CYCLIC_SYNCHRONOUS_TORQUE: 0x200}

# State names are canopen's (``BaseNode402.state``); the masks are its SW_MASK.
OPERATION_ENABLED = "OPERATION ENABLED"
QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
READY_TO_SWITCH_ON = "READY TO SWITCH ON"
SWITCHED_ON = "SWITCHED ON"
FAULT = "FAULT"
FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
NOT_READY_TO_SWITCH_ON = "NOT READY TO SWITCH ON"
UNKNOWN = "UNKNOWN"


def decode_state(statusword: int) -> str:
    """CiA 402 state from a statusword, with canopen's State402 masks."""
    for state, (mask, bits) in State402.SW_MASK.items():
        if statusword & mask == bits:
            return state
    return UNKNOWN


def controlword_towards(state: str, target: str) -> int:
    """The controlword that moves a drive one transition from ``state`` towards ``target``
    (OPERATION ENABLED, READY TO SWITCH ON or SWITCH ON DISABLED), from canopen's
    State402 transition table.

    A drive in FAULT gets DISABLE_VOLTAGE: leaving a fault needs an explicit fault
    reset (a rising edge of bit 7), which is never sent implicitly.  Stopping is
    not a walk: send ``Controlword.QUICK_STOP`` directly.
    """
    if state in (FAULT, FAULT_REACTION_ACTIVE, NOT_READY_TO_SWITCH_ON, UNKNOWN) or target == SWITCH_ON_DISABLED:
        return Controlword.DISABLE_VOLTAGE
    if state == target:
        return State402.CW_COMMANDS_CODE[target]
    if (state, target) in State402.TRANSITIONTABLE:
        return State402.TRANSITIONTABLE[(state, target)]
    nxt = State402.next_state_indirect(state)
    if nxt is None or (state, nxt) not in State402.TRANSITIONTABLE:
        return Controlword.DISABLE_VOLTAGE
    return State402.TRANSITIONTABLE[(state, nxt)]


# -- PDO layouts ----------------------------------------------------------------
@dataclass(frozen=True)
class PdoEntry:
    index: int
    subindex: int
    bits: int

    @property
    def mapping_value(self) -> int:
        """The 32-bit value written to a 0x16xx / 0x1Axx mapping sub-index."""
        return (self.index << 16) | (self.subindex << 8) | self.bits


@dataclass(frozen=True)
class PdoLayout:
    """One PDO: its number (1-4), what it carries, and its transmission type
    (1..240: synchronous, on every n-th SYNC)."""

    number: int
    entries: tuple[PdoEntry, ...]
    transmission_type: int = 1

    @property
    def size(self) -> int:
        """Payload length in bytes."""
        return sum(e.bits for e in self.entries) // 8


def _e(index: int, bits: int, sub: int = 0) -> PdoEntry:
    return PdoEntry(index, sub, bits)


FLIPPER_RPDO = PdoLayout(1, (_e(CONTROLWORD, 16), _e(TARGET_POSITION, 32), _e(MAX_TORQUE, 16)))
TRACK_RPDO = PdoLayout(1, (_e(CONTROLWORD, 16), _e(TARGET_VELOCITY, 32)))
DRIVE_TPDO1 = PdoLayout(1, (_e(STATUSWORD, 16), _e(POSITION_ACTUAL, 32), _e(TORQUE_ACTUAL, 16)))


def drive_tpdo2(every: int) -> PdoLayout:
    """Velocity actual and error code on every ``every``-th SYNC (velocity feeds
    telemetry and the over-speed check, not the estimators, so it need not cost
    bus load every cycle).  The error code names a fault's cause even when the
    drive's EMCY frame was lost."""
    return PdoLayout(2, (_e(VELOCITY_ACTUAL, 32), _e(ERROR_CODE, 16)), transmission_type=every)


IMU_TPDOS = (
    PdoLayout(1, tuple(_e(IMU_GYRO, 16, s) for s in (1, 2, 3))),
    PdoLayout(2, tuple(_e(IMU_ACCEL, 16, s) for s in (1, 2, 3))),
    PdoLayout(3, tuple(_e(IMU_ORIENTATION, 16, s) for s in (1, 2, 3))),
)


def tpdo_cob_id(number: int, node_id: int) -> int:
    return TPDO_BASE[number - 1] + node_id


def rpdo_cob_id(number: int, node_id: int) -> int:
    return RPDO_BASE[number - 1] + node_id


# -- units ----------------------------------------------------------------------
@dataclass(frozen=True)
class DriveUnits:
    """SI <-> drive units for one drive: position counts and per-mille torque."""

    counts_per_unit: float  # counts per rad (flipper) or per m (track)
    rated_torque: float  # N m that 1000 per mille stands for

    def to_counts(self, x: float) -> int:
        return int(round(x * self.counts_per_unit))

    def from_counts(self, counts: int) -> float:
        return counts / self.counts_per_unit

    def to_permille(self, torque: float) -> int:
        return int(round(1000.0 * torque / self.rated_torque))

    def from_permille(self, permille: int) -> float:
        return permille * self.rated_torque / 1000.0


def to_int16(value: float, lsb: float) -> int:
    """Scale and saturate a float into an INTEGER16."""
    if not math.isfinite(value):
        return 0
    return max(-32768, min(32767, int(round(value / lsb))))


# -- files -----------------------------------------------------------------------
def data_file(name: str) -> Path:
    """Path of a file shipped in hardware/data (EDS, DBC)."""
    return Path(str(resources.files(__package__).joinpath("data", name)))


DRIVE_EDS = "cia402_drive.eds"
IMU_EDS = "flipper_imu.eds"
BUS_DBC = "flipper_bus.dbc"  # PDOs, heartbeats, EMCYs of the default configuration in SI units (for cantools)


# -- bus load -----------------------------------------------------------------------
def frame_bits(dlc: int, extended: bool = False) -> tuple[int, int]:
    """Bit times of one classic CAN data frame, nominal and with worst-case stuffing.

    Standard id: 47 + 8 * dlc bits (SOF, id, control, CRC, ACK, EOF and the
    3-bit interframe space), 111 for 8 bytes.  Stuff bits are inserted in the
    34 + 8 * dlc bits from SOF to CRC, at worst one per four after the first:
    135 bits for 8 bytes.  Extended ids add 20 bits (and 5 stuffable ones).
    """
    if not 0 <= dlc <= 8:
        raise ValueError(f"dlc must be in [0, 8], got {dlc}")
    nominal = (67 if extended else 47) + 8 * dlc
    stuffable = (54 if extended else 34) + 8 * dlc
    return nominal, nominal + (stuffable - 1) // 4


def bus_load(dlc_counts: dict[int, int], duration: float, bitrate: int = 1_000_000) -> dict[str, float]:
    """Bus load (fraction of ``bitrate``) from frame counts by data length over ``duration`` s."""
    if duration <= 0:
        return {"frames_per_s": 0.0, "load_nominal": 0.0, "load_worst_case": 0.0}
    nominal = worst = frames = 0
    for dlc, n in dlc_counts.items():
        b, w = frame_bits(dlc)
        nominal += b * n
        worst += w * n
        frames += n
    return {
        "frames_per_s": frames / duration,
        "load_nominal": nominal / duration / bitrate,
        "load_worst_case": worst / duration / bitrate,
    }
