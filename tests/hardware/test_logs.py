"""The CAN log holds every frame sent and received; the telemetry file every cycle."""

from __future__ import annotations

import time
from collections import Counter

import can
import pytest

from flipperctl.hardware.telemetry import read_telemetry
from flipperctl.policies.runtime.simple import SweepPolicy

CONTROLLER_IDS = lambda cob: cob == 0x000 or cob == 0x080 or 0x200 <= cob < 0x280 or 0x600 <= cob < 0x680 or cob == 0x700 + 100  # noqa: E731


def _frames(msgs) -> Counter:
    return Counter((m.arbitration_id, bytes(m.data), m.is_remote_frame) for m in msgs if not m.is_error_frame)


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".log"])
def test_can_log_has_every_frame_sent_and_received(robot, sniffer, make_controller, tmp_path, suffix):
    path = tmp_path / f"run{suffix}"
    ctl = make_controller(SweepPolicy(), speed=0.1, can_log=path)
    ctl.configure()
    ctl.activate()
    for _ in range(60):
        ctl.step()
    ctl.deactivate()
    ctl.cleanup()  # heartbeats off everywhere, then the bus closes: the channel goes quiet
    time.sleep(0.15)
    seen = []
    while (m := sniffer.recv(0)) is not None:
        seen.append(m)
    logged = list(can.LogReader(str(path)))
    assert len(seen) > 60 * 15  # SDO set-up, NMT, SYNC, TPDOs, RPDOs, heartbeats
    assert _frames(logged) == _frames(seen)
    assert ctl.report()["can_log_frames"] == len(logged)
    # kinds of traffic that must be there
    ids = {m.arbitration_id for m in logged}
    assert {0x000, 0x080, 0x181, 0x201, 0x285, 0x18A, 0x28A, 0x38A, 0x601, 0x581, 0x764, 0x701}.issubset(ids)
    if suffix in (".asc", ".blf"):  # formats that keep the direction
        for m in logged:
            assert m.is_rx != CONTROLLER_IDS(m.arbitration_id), hex(m.arbitration_id)


def test_log_convertible_between_formats(robot, make_controller, tmp_path):
    """What can_logconvert does: read one format, write another, same frames."""
    src = tmp_path / "run.blf"
    ctl = make_controller(SweepPolicy(), can_log=src)
    ctl.configure()
    ctl.activate()
    for _ in range(20):
        ctl.step()
    ctl.cleanup()
    dst = tmp_path / "run.log"
    with can.Logger(str(dst)) as writer:
        for m in can.LogReader(str(src)):
            writer.on_message_received(m)
    assert _frames(can.LogReader(str(src))) == _frames(can.LogReader(str(dst)))


@pytest.mark.parametrize("suffix", [".csv", ".jsonl"])
def test_telemetry_has_every_cycle(robot, make_controller, tmp_path, suffix):
    path = tmp_path / f"telemetry{suffix}"
    ctl = make_controller(SweepPolicy(), telemetry=path)
    ctl.configure()
    ctl.activate()
    ctl.run(cycles=50)
    n, steps = ctl.cycle_index, ctl.policy_steps
    ctl.cleanup()
    rows = read_telemetry(path)
    start = max(i for i, r in enumerate(rows) if r["cycle"] == 0)  # cycles count from arming
    assert [r["cycle"] for r in rows[start:start + n]] == list(range(n))  # one record per cycle
    armed = [r for r in rows if r["safety"] == "armed"]
    assert len(armed) >= 50
    r = armed[-1]
    for key in ("q_0", "q_setpoint_3", "torque_limit", "track_command_1", "gyro_2", "action_4", "latency_ms", "drive_states"):
        assert key in r
    policy_cycles = [r["cycle"] for r in rows if r["policy_step"] in (True, "True")]
    assert len(policy_cycles) == steps == 10
    assert all(b - a == 5 for a, b in zip(policy_cycles, policy_cycles[1:]))


def test_cantools_reads_the_candump_log_with_the_shipped_dbc(robot, make_controller, tmp_path):
    import cantools
    import cantools.logreader

    from flipperctl.hardware import protocol as p

    path = tmp_path / "run.log"
    ctl = make_controller(SweepPolicy(), can_log=path)
    ctl.configure()
    ctl.activate()
    for _ in range(40):
        ctl.step()
    position = ctl.reading.flipper_position[0]
    torque_limit = ctl.torque_limit_sent
    ctl.cleanup()
    db = cantools.database.load_file(str(p.data_file(p.BUS_DBC)))
    decoded: dict[str, list[dict]] = {}
    with open(path) as f:
        for frame in cantools.logreader.Parser(f):
            try:
                msg = db.get_message_by_frame_id(frame.frame_id)
            except KeyError:
                continue  # SDO, NMT: not in the DBC
            decoded.setdefault(msg.name, []).append(msg.decode(frame.data))
    assert len(decoded["SYNC"]) >= 40
    positions = [d["PositionActual"] for d in decoded["TPDO1_front_left"]]
    assert any(abs(x - position) < 1e-3 for x in positions)  # the reading the loop used, in rad
    limits = [d["MaxTorque"] for d in decoded["RPDO_front_left"]]
    assert any(abs(x - torque_limit) < 0.1 for x in limits)  # N m
    assert all(abs(d["AccelZ"] - 9.81) < 0.1 for d in decoded["IMU_Accel"])
