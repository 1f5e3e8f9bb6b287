"""Write the EDS files and the bus DBC shipped in hardware/data (run after changing
an object list or the PDO layout).

    python -m flipperctl.hardware.eds [--out DIR]

The DBC describes the PDOs, heartbeats and EMCYs for the default node ids and units
in SI (rad, m, N m, rad/s, m/s^2), so that ``cantools decode`` and
``cantools.logreader`` turn a recorded CAN log into readable values.

The files describe what the virtual devices implement and what the controller
expects of a real drive / IMU.  With a vendor's drive, point the controller at the
vendor's EDS instead; it only needs the objects the controller configures
(heartbeats, PDO mapping, 0x6060, 0x6072, 0x6076, 0x607D, 0x607F, 0x6080, 0x6085).
"""

from __future__ import annotations

from pathlib import Path

from . import protocol as p

U8, U16, U32, I8, I16, I32 = 0x5, 0x6, 0x7, 0x2, 0x3, 0x4


def _var(index: int, name: str, dtype: int, access: str, default: object = None, pdo: bool = False, sub: int | None = None) -> str:
    sec = f"{index:04X}" if sub is None else f"{index:04X}sub{sub:X}"
    lines = [f"[{sec}]", f"ParameterName={name}", "ObjectType=0x7", f"DataType=0x{dtype:04X}", f"AccessType={access}"]
    if default is not None:
        lines.append(f"DefaultValue={default}")
    lines.append(f"PDOMapping={1 if pdo else 0}")
    return "\n".join(lines) + "\n"


def _compound(index: int, name: str, object_type: int, subs: list[tuple[str, int, str, object, bool]]) -> str:
    out = [f"[{index:04X}]\nParameterName={name}\nObjectType=0x{object_type:X}\nSubNumber={len(subs)}\n"]
    for i, (sname, dtype, access, default, pdo) in enumerate(subs):
        out.append(_var(index, sname, dtype, access, default, pdo, sub=i))
    return "\n".join(out)


def _pdo_comm(index: int, cob_default: str, trans_type: int, tpdo: bool) -> str:
    subs = [("Highest sub-index supported", U8, "const", 5 if tpdo else 2, False), ("COB-ID", U32, "rw", cob_default, False), ("Transmission type", U8, "rw", trans_type, False)]
    if tpdo:
        subs += [("Inhibit time", U16, "rw", 0, False), ("Reserved", U8, "rw", 0, False), ("Event timer", U16, "rw", 0, False)]
    kind = "TPDO" if tpdo else "RPDO"
    return _compound(index, f"{kind} communication parameter {(index & 0xF) + 1}", 0x9, subs)


def _pdo_map(index: int, entries: tuple[p.PdoEntry, ...], tpdo: bool) -> str:
    subs: list[tuple[str, int, str, object, bool]] = [("Number of mapped objects", U8, "rw", len(entries), False)]
    for i in range(8):
        value = f"0x{entries[i].mapping_value:08X}" if i < len(entries) else "0x00000000"
        subs.append((f"Mapped object {i + 1}", U32, "rw", value, False))
    kind = "TPDO" if tpdo else "RPDO"
    return _compound(index, f"{kind} mapping parameter {(index & 0xF) + 1}", 0x9, subs)


def _header(filename: str, product: str, product_number: int, n_rx: int, n_tx: int, mandatory: list[int], optional: list[int], manufacturer: list[int]) -> str:
    def lst(name: str, idx: list[int]) -> str:
        return f"[{name}]\nSupportedObjects={len(idx)}\n" + "".join(f"{i + 1}=0x{v:04X}\n" for i, v in enumerate(idx))

    return (
        f"[FileInfo]\nFileName={filename}\nFileVersion=1\nFileRevision=0\nEDSVersion=4.0\n"
        f"Description={product} (flipperctl; what the virtual device implements)\n"
        "CreationTime=12:00PM\nCreationDate=01-01-2025\nCreatedBy=flipperctl hardware/eds.py\n\n"
        f"[DeviceInfo]\nVendorName=flipperctl\nVendorNumber=0x00000000\nProductName={product}\n"
        f"ProductNumber=0x{product_number:08X}\nRevisionNumber=0x00000001\nOrderCode=\n"
        "BaudRate_10=0\nBaudRate_20=0\nBaudRate_50=0\nBaudRate_125=1\nBaudRate_250=1\nBaudRate_500=1\nBaudRate_800=0\nBaudRate_1000=1\n"
        "SimpleBootUpMaster=0\nSimpleBootUpSlave=1\nGranularity=8\nDynamicChannelsSupported=0\nGroupMessaging=0\n"
        f"NrOfRXPDO={n_rx}\nNrOfTXPDO={n_tx}\nLSS_Supported=0\n\n"
        "[DummyUsage]\nDummy0001=0\nDummy0002=0\nDummy0003=0\nDummy0004=0\nDummy0005=0\nDummy0006=0\nDummy0007=0\n\n"
        "[Comments]\nLines=0\n\n" + lst("MandatoryObjects", mandatory) + "\n" + lst("OptionalObjects", optional) + "\n" + lst("ManufacturerObjects", manufacturer) + "\n"
    )


def _common(device_type: int) -> list[str]:
    return [
        _var(p.DEVICE_TYPE, "Device type", U32, "ro", f"0x{device_type:08X}"),
        _var(p.ERROR_REGISTER, "Error register", U8, "ro", 0, pdo=True),
        _var(p.PRODUCER_HEARTBEAT, "Producer heartbeat time", U16, "rw", 0),
        _compound(p.IDENTITY, "Identity object", 0x9, [
            ("Highest sub-index supported", U8, "const", 4, False),
            ("Vendor-ID", U32, "ro", "0x00000000", False),
            ("Product code", U32, "ro", "0x00000000", False),
            ("Revision number", U32, "ro", "0x00000001", False),
            ("Serial number", U32, "ro", "0x00000000", False),
        ]),
    ]


def drive_eds() -> str:
    tpdos = [p.DRIVE_TPDO1.entries, p.drive_tpdo2(1).entries, (), ()]
    rpdos = [p.FLIPPER_RPDO.entries, (), (), ()]
    sections = _common(p.DEVICE_TYPE_SERVO)
    sections.append(_compound(p.CONSUMER_HEARTBEAT, "Consumer heartbeat time", 0x8, [("Highest sub-index supported", U8, "const", 1, False), ("Consumer heartbeat time 1", U32, "rw", "0x00000000", False)]))
    for i in range(4):
        cob = f"$NODEID+0x{p.RPDO_BASE[i]:X}" if i == 0 else f"0x{0x80000000 | p.RPDO_BASE[i]:08X}"
        sections.append(_pdo_comm(p.RPDO_COMM + i, cob, 1, tpdo=False))
    for i in range(4):
        sections.append(_pdo_map(p.RPDO_MAP + i, rpdos[i], tpdo=False))
    for i in range(4):
        cob = f"$NODEID+0x{p.TPDO_BASE[i]:X}" if i < 2 else f"0x{0x80000000 | p.TPDO_BASE[i]:08X}"
        sections.append(_pdo_comm(p.TPDO_COMM + i, cob, 1, tpdo=True))
    for i in range(4):
        sections.append(_pdo_map(p.TPDO_MAP + i, tpdos[i], tpdo=True))
    sections += [
        _var(p.ABORT_CONNECTION, "Abort connection option code", I16, "rw", 1),
        _var(p.ERROR_CODE, "Error code", U16, "ro", 0, pdo=True),
        _var(p.CONTROLWORD, "Controlword", U16, "rw", 0, pdo=True),
        _var(p.STATUSWORD, "Statusword", U16, "ro", 0, pdo=True),
        _var(p.MODES_OF_OPERATION, "Modes of operation", I8, "rw", 0, pdo=True),
        _var(p.MODES_DISPLAY, "Modes of operation display", I8, "ro", 0, pdo=True),
        _var(p.POSITION_ACTUAL, "Position actual value", I32, "ro", 0, pdo=True),
        _var(p.FOLLOWING_ERROR_WINDOW, "Following error window", U32, "rw", "0xFFFFFFFF"),
        _var(p.VELOCITY_ACTUAL, "Velocity actual value", I32, "ro", 0, pdo=True),
        _var(p.MAX_TORQUE, "Max torque", U16, "rw", 1000, pdo=True),
        _var(p.RATED_TORQUE, "Motor rated torque", U32, "rw", 1000),
        _var(p.TORQUE_ACTUAL, "Torque actual value", I16, "ro", 0, pdo=True),
        _var(p.TARGET_POSITION, "Target position", I32, "rw", 0, pdo=True),
        _compound(p.SOFTWARE_POSITION_LIMIT, "Software position limit", 0x8, [("Highest sub-index supported", U8, "const", 2, False), ("Min position limit", I32, "rw", "-2147483648", False), ("Max position limit", I32, "rw", "2147483647", False)]),
        _var(p.MAX_PROFILE_VELOCITY, "Max profile velocity", U32, "rw", "0xFFFFFFFF"),
        _var(p.MAX_MOTOR_SPEED, "Max motor speed", U32, "rw", "0xFFFFFFFF"),
        _var(p.QUICK_STOP_DECELERATION, "Quick stop deceleration", U32, "rw", "0xFFFFFFFF"),
        _var(p.TARGET_VELOCITY, "Target velocity", I32, "rw", 0, pdo=True),
        _var(p.SUPPORTED_DRIVE_MODES, "Supported drive modes", U32, "ro", f"0x{p.SUPPORTED_MODES_BITS[p.Mode.CYCLIC_SYNCHRONOUS_POSITION] | p.SUPPORTED_MODES_BITS[p.Mode.CYCLIC_SYNCHRONOUS_VELOCITY]:08X}"),
    ]
    optional = [p.PRODUCER_HEARTBEAT, p.CONSUMER_HEARTBEAT, *[p.RPDO_COMM + i for i in range(4)], *[p.RPDO_MAP + i for i in range(4)],
                *[p.TPDO_COMM + i for i in range(4)], *[p.TPDO_MAP + i for i in range(4)],
                p.ABORT_CONNECTION, p.ERROR_CODE, p.CONTROLWORD, p.STATUSWORD, p.MODES_OF_OPERATION, p.MODES_DISPLAY, p.POSITION_ACTUAL,
                p.FOLLOWING_ERROR_WINDOW, p.VELOCITY_ACTUAL, p.MAX_TORQUE, p.RATED_TORQUE, p.TORQUE_ACTUAL, p.TARGET_POSITION,
                p.SOFTWARE_POSITION_LIMIT, p.MAX_PROFILE_VELOCITY, p.MAX_MOTOR_SPEED, p.QUICK_STOP_DECELERATION, p.TARGET_VELOCITY, p.SUPPORTED_DRIVE_MODES]
    head = _header(p.DRIVE_EDS, "CiA 402 servo drive, CSP/CSV", 0x402, 4, 4, [p.DEVICE_TYPE, p.ERROR_REGISTER, p.IDENTITY], optional, [])
    return head + "\n".join(sections)


def imu_eds() -> str:
    sections = _common(p.DEVICE_TYPE_IMU)
    for i in range(3):
        sections.append(_pdo_comm(p.TPDO_COMM + i, f"$NODEID+0x{p.TPDO_BASE[i]:X}", 1, tpdo=True))
    for i, layout in enumerate(p.IMU_TPDOS):
        sections.append(_pdo_map(p.TPDO_MAP + i, layout.entries, tpdo=True))
    for index, name, unit in ((p.IMU_GYRO, "Angular rate", "rad/s x GYRO_LSB"), (p.IMU_ACCEL, "Specific force", "m/s^2 x ACCEL_LSB"), (p.IMU_ORIENTATION, "Orientation roll pitch yaw", "rad x ANGLE_LSB")):
        axes = ("roll", "pitch", "yaw") if index == p.IMU_ORIENTATION else ("x", "y", "z")
        sections.append(_compound(index, f"{name} ({unit})", 0x8, [("Highest sub-index supported", U8, "const", 3, False)] + [(f"{name} {a}", I16, "ro", 0, True) for a in axes]))
    optional = [p.PRODUCER_HEARTBEAT, *[p.TPDO_COMM + i for i in range(3)], *[p.TPDO_MAP + i for i in range(3)]]
    head = _header(p.IMU_EDS, "IMU (gyro, accelerometer, orientation)", 0x1, 0, 3, [p.DEVICE_TYPE, p.ERROR_REGISTER, p.IDENTITY], optional, [p.IMU_GYRO, p.IMU_ACCEL, p.IMU_ORIENTATION])
    return head + "\n".join(sections)


def bus_dbc():
    """A cantools Database of the bus for the default configuration."""
    from cantools.database import Database
    from cantools.database.can import Message, Signal
    from cantools.database.conversion import BaseConversion

    from .config import HardwareConfig

    cfg = HardwareConfig()
    u = cfg.units
    names = {p.STATUSWORD: "Statusword", p.POSITION_ACTUAL: "PositionActual", p.TORQUE_ACTUAL: "TorqueActual", p.VELOCITY_ACTUAL: "VelocityActual",
             p.CONTROLWORD: "Controlword", p.TARGET_POSITION: "TargetPosition", p.MAX_TORQUE: "MaxTorque", p.TARGET_VELOCITY: "TargetVelocity",
             p.ERROR_CODE: "ErrorCode"}
    signed = {p.POSITION_ACTUAL, p.TORQUE_ACTUAL, p.VELOCITY_ACTUAL, p.TARGET_POSITION, p.TARGET_VELOCITY}

    def signals(layout: p.PdoLayout, counts: float, rated: float) -> list:
        out, start = [], 0
        for e in layout.entries:
            scale, unit = 1.0, None
            if e.index in (p.POSITION_ACTUAL, p.TARGET_POSITION, p.VELOCITY_ACTUAL, p.TARGET_VELOCITY):
                scale = 1.0 / counts
            if e.index in (p.TORQUE_ACTUAL, p.MAX_TORQUE):
                scale, unit = rated / 1000.0, "N m"
            out.append(Signal(names[e.index], start, e.bits, is_signed=e.index in signed, conversion=BaseConversion.factory(scale), unit=unit))
            start += e.bits
        return out

    messages = [Message(p.SYNC_COB, "SYNC", 0, [])]
    for name, nid in cfg.nodes.drives.items():
        flipper = nid in cfg.nodes.flippers
        counts = u.flipper_counts_per_rad if flipper else u.track_counts_per_m
        rated = cfg.robot.flipper.max_torque if flipper else u.track_rated_torque
        rx = p.FLIPPER_RPDO if flipper else p.TRACK_RPDO
        for layout, cob in ((p.DRIVE_TPDO1, p.tpdo_cob_id(1, nid)), (p.drive_tpdo2(1), p.tpdo_cob_id(2, nid)), (rx, p.rpdo_cob_id(1, nid))):
            kind = "RPDO" if cob == p.rpdo_cob_id(1, nid) else f"TPDO{layout.number}"
            messages.append(Message(cob, f"{kind}_{name}", layout.size, signals(layout, counts, rated)))
    imu = cfg.nodes.imu
    for layout, (label, lsb, axes) in zip(p.IMU_TPDOS, (("Gyro", p.GYRO_LSB, "xyz"), ("Accel", p.ACCEL_LSB, "xyz"), ("Orientation", p.ANGLE_LSB, ("Roll", "Pitch", "Yaw")))):
        sigs = [Signal(f"{label}{a.upper() if len(a) == 1 else a}", 16 * k, 16, is_signed=True, conversion=BaseConversion.factory(lsb)) for k, a in enumerate(axes)]
        messages.append(Message(p.tpdo_cob_id(layout.number, imu), f"IMU_{label}", 6, sigs))
    nodes = {**cfg.nodes.drives, "imu": imu}
    for name, nid in nodes.items():
        messages.append(Message(p.HEARTBEAT_BASE + nid, f"Heartbeat_{name}", 1, [Signal("NmtState", 0, 7), Signal("Toggle", 7, 1)]))
        messages.append(Message(p.EMCY_BASE + nid, f"EMCY_{name}", 8, [Signal("ErrorCode", 0, 16), Signal("ErrorRegister", 16, 8), Signal("Manufacturer", 24, 40)]))
    messages.append(Message(p.HEARTBEAT_BASE + cfg.nodes.controller, "Heartbeat_controller", 1, [Signal("NmtState", 0, 7), Signal("Toggle", 7, 1)]))
    return Database(messages)


DATA_DIR = Path(__file__).resolve().parent / "data"  # hardware/data of the checkout


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m flipperctl.hardware.eds",
                                 description=f"Write {p.DRIVE_EDS}, {p.IMU_EDS} and {p.BUS_DBC} from the protocol tables.")
    ap.add_argument("--out", default=str(DATA_DIR), metavar="DIR", help=f"folder to write them to (default: {DATA_DIR})")
    args = ap.parse_args(argv)

    import cantools

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / p.DRIVE_EDS).write_text(drive_eds())
    (out / p.IMU_EDS).write_text(imu_eds())
    cantools.database.dump_file(bus_dbc(), str(out / p.BUS_DBC))
    print(f"wrote {out / p.DRIVE_EDS}, {out / p.IMU_EDS} and {out / p.BUS_DBC}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
