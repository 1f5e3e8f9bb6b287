"""Configuration errors name the field; shipped EDS files; CAN bit counting; state tables."""

from __future__ import annotations

import canopen
import pytest

from flipperctl.hardware import HardwareConfig, HardwareConfigError
from flipperctl.hardware import protocol as p
from flipperctl.hardware.virtual.drive import STATUS_BITS


@pytest.mark.parametrize("override, field", [
    ({"bus": {"bitrate": 5}}, "bus.bitrate"),
    ({"bus": {"interface": ""}}, "bus.interface"),
    ({"nodes": {"imu": 200}}, "nodes.imu"),
    ({"nodes": {"flippers": [1, 2, 3]}}, "nodes.flippers"),
    ({"nodes": {"tracks": [5, 1]}}, "nodes"),
    ({"timing": {"heartbeat_timeout": 0.5}}, "timing.heartbeat_timeout"),
    ({"timing": {"control_hz": 30.0}}, "timing.control_hz"),
    ({"timing": {"velocity_tpdo_every": 0}}, "timing.velocity_tpdo_every"),
    ({"timing": {"tpdo_wait": 0.02}}, "timing.tpdo_wait"),
    ({"units": {"track_counts_per_m": -1.0}}, "units.track_counts_per_m"),
    ({"safety": {"torque_margin": 0.5}}, "safety.torque_margin"),
    ({"timing": {"no_such_thing": 1}}, "timing.no_such_thing"),
    ({"timing": {"freeze_gc": "yes"}}, "timing.freeze_gc"),
    ({"sensors": {}}, "sensors"),
])
def test_config_errors_name_the_field(override, field):
    with pytest.raises(HardwareConfigError) as err:
        HardwareConfig.from_dict(override)
    assert err.value.field == field and str(err.value).startswith(field)


def test_config_from_dict_overrides():
    cfg = HardwareConfig.from_dict({"bus": {"interface": "socketcan", "channel": "can0"}, "nodes": {"flippers": [11, 12, 13, 14]}})
    assert cfg.bus.channel == "can0" and cfg.nodes.flippers == (11, 12, 13, 14)
    assert cfg.nodes.drives["rear_right"] == 14 and cfg.nodes.drives["left"] == 5
    assert cfg.timing.decimation == 5


@pytest.mark.parametrize("eds, objects", [
    (p.DRIVE_EDS, [p.DEVICE_TYPE, p.CONSUMER_HEARTBEAT, p.PRODUCER_HEARTBEAT, p.CONTROLWORD, p.STATUSWORD, p.MODES_OF_OPERATION,
                   p.POSITION_ACTUAL, p.VELOCITY_ACTUAL, p.TORQUE_ACTUAL, p.MAX_TORQUE, p.RATED_TORQUE, p.TARGET_POSITION,
                   p.TARGET_VELOCITY, p.SOFTWARE_POSITION_LIMIT, p.MAX_PROFILE_VELOCITY, p.MAX_MOTOR_SPEED, p.QUICK_STOP_DECELERATION,
                   p.ABORT_CONNECTION, p.SUPPORTED_DRIVE_MODES, *range(0x1400, 0x1404), *range(0x1600, 0x1604), *range(0x1800, 0x1804), *range(0x1A00, 0x1A04)]),
    (p.IMU_EDS, [p.DEVICE_TYPE, p.PRODUCER_HEARTBEAT, p.IMU_GYRO, p.IMU_ACCEL, p.IMU_ORIENTATION, 0x1800, 0x1801, 0x1802, 0x1A00, 0x1A01, 0x1A02]),
])
def test_shipped_eds_files_parse_and_hold_the_objects(eds, objects):
    od = canopen.import_od(str(p.data_file(eds)), 7)
    missing = [hex(i) for i in objects if i not in od]
    assert not missing
    assert od[0x1800][1].default == 0x180 + 7  # $NODEID resolved
    for obj in (p.CONTROLWORD, p.TARGET_POSITION, p.STATUSWORD) if eds == p.DRIVE_EDS else ():
        assert od[obj].pdo_mappable


def test_eds_default_mapping_is_the_protocol_layout():
    od = canopen.import_od(str(p.data_file(p.DRIVE_EDS)), 1)
    assert [od[0x1A00][k + 1].default for k in range(len(p.DRIVE_TPDO1.entries))] == [e.mapping_value for e in p.DRIVE_TPDO1.entries]
    assert [od[0x1600][k + 1].default for k in range(len(p.FLIPPER_RPDO.entries))] == [e.mapping_value for e in p.FLIPPER_RPDO.entries]
    assert p.DRIVE_TPDO1.size == 8 and p.FLIPPER_RPDO.size == 8 and p.TRACK_RPDO.size == 6


def test_frame_bits_and_design_bus_load():
    assert p.frame_bits(8) == (111, 135)
    assert p.frame_bits(0) == (47, 55)
    with pytest.raises(ValueError):
        p.frame_bits(9)
    # DESIGN.md: six drives with one RPDO and one TPDO each, two IMU frames and SYNC at 100 Hz ~ 20 %.
    load = p.bus_load({8: 100 * (12 + 2), 0: 100}, 1.0)
    assert load["load_nominal"] == pytest.approx(0.1601)
    assert load["load_worst_case"] == pytest.approx(0.1945)


@pytest.mark.parametrize("state", list(STATUS_BITS))
def test_virtual_statuswords_decode_to_their_state(state):
    assert p.decode_state(STATUS_BITS[state] | 0x0200) == state


def test_controlword_walk_reaches_operation_enabled():
    from flipperctl.hardware.virtual.drive import VirtualDrive

    d = VirtualDrive("x", 1, "flipper", 0, p.DriveUnits(1000.0, 80.0), 0.01)
    d.mode = p.Mode.CYCLIC_SYNCHRONOUS_POSITION
    for _ in range(3):
        d._controlword(p.controlword_towards(d.state, p.OPERATION_ENABLED))
    assert d.state == p.OPERATION_ENABLED
    d._controlword(p.Controlword.QUICK_STOP)
    assert d.state == p.QUICK_STOP_ACTIVE
    d._controlword(p.controlword_towards(d.state, p.OPERATION_ENABLED))
    assert d.state == p.OPERATION_ENABLED
    d._controlword(p.controlword_towards(d.state, p.SWITCH_ON_DISABLED))
    assert d.state == p.SWITCH_ON_DISABLED
    d.fault(p.EMCY_OVERCURRENT, "test")
    assert p.controlword_towards(d.state, p.OPERATION_ENABLED) == p.Controlword.DISABLE_VOLTAGE  # never an implicit fault reset


def test_the_generators_help_writes_nothing_and_out_chooses_the_folder(tmp_path, capsys):
    from flipperctl.hardware import eds as make_eds

    shipped = {f: (f.stat().st_mtime_ns, f.read_bytes()) for f in make_eds.DATA_DIR.iterdir()}
    with pytest.raises(SystemExit) as exit_:
        make_eds.main(["--help"])
    assert exit_.value.code == 0
    assert "--out DIR" in capsys.readouterr().out
    assert {f: (f.stat().st_mtime_ns, f.read_bytes()) for f in make_eds.DATA_DIR.iterdir()} == shipped
    assert make_eds.main(["--out", str(tmp_path / "eds")]) == 0
    assert (tmp_path / "eds" / p.DRIVE_EDS).read_text() == p.data_file(p.DRIVE_EDS).read_text()
    assert {f.name for f in (tmp_path / "eds").iterdir()} == {p.DRIVE_EDS, p.IMU_EDS, p.BUS_DBC}
    assert {f: (f.stat().st_mtime_ns, f.read_bytes()) for f in make_eds.DATA_DIR.iterdir()} == shipped


def test_shipped_files_match_the_generator():
    """hardware/data is generated by hardware/eds.py from the protocol tables: no drift."""
    import cantools

    from flipperctl.hardware import eds as make_eds

    assert p.data_file(p.DRIVE_EDS).read_text() == make_eds.drive_eds()
    assert p.data_file(p.IMU_EDS).read_text() == make_eds.imu_eds()
    shipped = cantools.database.load_file(str(p.data_file(p.BUS_DBC)))
    fresh = make_eds.bus_dbc()
    assert sorted((m.frame_id, m.name, m.length, tuple(s.name for s in m.signals)) for m in shipped.messages) == \
        sorted((m.frame_id, m.name, m.length, tuple(s.name for s in m.signals)) for m in fresh.messages)
