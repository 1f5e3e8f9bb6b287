"""Malformed frames and failing listeners must never stop the loop or reception."""

from __future__ import annotations

import struct
import threading
import time

import can
import numpy as np
import pytest

from flipperctl.hardware import SafetyState
from flipperctl.hardware import protocol as p
from flipperctl.policies.runtime.simple import ConstantPolicy


def _armed(make_controller, policy):
    ctl = make_controller(policy)
    ctl.configure()
    ctl.activate()
    return ctl


def _msg(cob: int, data: bytes, **kw) -> can.Message:
    return can.Message(arbitration_id=cob, data=data, is_extended_id=kw.pop("extended", False), **kw)


def test_malformed_frames_are_counted_dropped_and_survived(robot, make_controller, sniffer):
    action = [0.4, 0.4, -0.4, -0.4, 1.0]
    ctl = _armed(make_controller, ConstantPolicy(action))
    for _ in range(10):
        ctl.step()
    counts = ctl.stats.as_dict()
    bad_position = struct.pack("<HiH", 0x1237, ctl.drives["front_left"].units.to_counts(10.0), 0)  # 10 rad: impossible
    attack = [
        _msg(0x181, b"\x01\x02\x03"),  # TPDO1 of node 1, wrong length
        _msg(0x555, bytes(8)),  # nobody's id
        _msg(0x18FF0001, bytes(8), extended=True),  # extended id
        _msg(0x701, b"\x42"),  # heartbeat with an impossible NMT state
        _msg(0x702, b"\x05\x00"),  # heartbeat, wrong length
        _msg(0x081, b"\x10\x23"),  # EMCY of node 1, wrong length
        _msg(0x181, b"", is_remote_frame=True),  # remote frame
        _msg(0x181, struct.pack("<HiH", 0xFFFF, 0, 0)),  # statusword that is no CiA 402 state
        _msg(0x181, bad_position),
        _msg(0x18A, struct.pack("<hhh", 32767, 0, 0)),  # gyro at 32.8 rad/s: out of range
    ]
    for k in range(20):
        for m in attack:
            sniffer.send(m)
        for _ in range(2):
            ctl.step()
    for _ in range(60):
        ctl.step()
    after = ctl.stats.as_dict()
    assert after["malformed"] - counts["malformed"] >= 20 * 4
    assert after["unknown_id"] - counts["unknown_id"] >= 20 * 2
    assert after["remote_frames"] - counts["remote_frames"] >= 20
    assert ctl.drives["front_left"].implausible >= 20  # right length, impossible values
    assert ctl.imu.implausible >= 1
    assert after["listener_errors"] == 0 and after["receive_errors"] == 0
    # the loop kept running and the robot kept doing what it was told
    assert ctl.supervisor.state == SafetyState.ARMED
    assert all(d.state == p.OPERATION_ENABLED for d in robot.drives.values())
    targets = ctl.mapping.to_command(np.array(action)).targets
    assert np.allclose(ctl.reading.flipper_position, targets, atol=0.02)
    assert abs(ctl.reading.gyro[0]) < 1.0
    assert not any(m.startswith("0x18A") for m in after["malformed_ids"])


class _Boom(can.Listener):
    def __init__(self, every: int) -> None:
        self.every, self.n = every, 0

    def on_message_received(self, msg: can.Message) -> None:
        self.n += 1
        if self.n % self.every == 0:
            raise RuntimeError("listener bug")


def test_listener_exception_does_not_kill_reception(robot, make_controller):
    ctl = _armed(make_controller, ConstantPolicy([0.3, 0.3, 0.3, 0.3, 1.0]))
    notifier = ctl.network.notifier
    boom = _Boom(every=7)
    notifier.add_listener(boom)  # a raw listener: its exceptions reach the Notifier itself
    t_before = ctl.drives["front_left"].sample.time
    for _ in range(100):
        ctl.step()
    assert boom.n > 300 and ctl.stats.receive_errors >= boom.n // 7 - 1
    assert ctl.drives["front_left"].sample.time > t_before  # still receiving
    assert ctl.supervisor.state == SafetyState.ARMED
    assert notifier.exception is None
    ctl.network.check()  # canopen would re-raise a stored exception here
    assert all(t.is_alive() for t in notifier._readers)


def test_failing_log_writer_does_not_starve_the_other_listeners(robot, make_controller, tmp_path):
    ctl = make_controller(ConstantPolicy([0.2, 0.2, 0.2, 0.2, 1.0]), can_log=tmp_path / "run.log")
    ctl.configure()
    ctl.activate()

    def disk_full(msg):
        raise OSError("No space left on device")

    ctl._recorder.writer = disk_full  # the first listener now raises on every frame
    before = ctl.drives["front_left"].sample.time
    for _ in range(50):
        ctl.step()
    assert ctl.stats.listener_errors >= 50 * 14
    assert ctl.drives["front_left"].sample.time > before
    assert ctl.supervisor.state == SafetyState.ARMED


def test_receive_errors_are_handled(robot, make_controller):
    ctl = _armed(make_controller, ConstantPolicy([0.2, 0.2, 0.2, 0.2, 1.0]))
    bus = ctl.network.bus
    original = bus._recv_internal
    calls = {"n": 0}

    def flaky(timeout):
        calls["n"] += 1
        if calls["n"] % 25 == 0:
            raise can.CanOperationError("transient controller error")
        return original(timeout)

    bus._recv_internal = flaky
    for _ in range(100):
        ctl.step()
    assert ctl.stats.receive_errors >= 10
    assert ctl.supervisor.state == SafetyState.ARMED
    ctl.network.check()


def _flaky_send(bus, fail, thread_filter):
    original = bus.send
    calls = {"n": 0}

    def send(msg, timeout=None):
        if thread_filter(threading.current_thread()):
            calls["n"] += 1
            if fail(calls["n"]):
                raise can.CanOperationError("transmit buffer full")
        return original(msg, timeout)

    bus.send = send
    return calls


def test_failing_sends_trip_a_quick_stop_and_the_loop_goes_on(robot, make_controller):
    ctl = _armed(make_controller, ConstantPolicy([0.2, 0.2, 0.2, 0.2, 1.0]))
    _flaky_send(ctl.network.bus, lambda n: 30 <= n < 40, lambda t: t is threading.main_thread())
    for _ in range(20):
        ctl.step()
    assert ctl.stats.send_errors == 10
    assert ctl.supervisor.state == SafetyState.QUICK_STOP
    assert "not sent" in ctl.supervisor.events[-1].reason
    assert all(d.state == p.QUICK_STOP_ACTIVE for d in robot.drives.values())  # later quick stops got through


def test_a_failed_heartbeat_send_does_not_silence_the_heartbeat(robot, make_controller):
    ctl = _armed(make_controller, ConstantPolicy([0.2, 0.2, 0.2, 0.2, 1.0]))
    calls = _flaky_send(ctl.network.bus, lambda n: n == 1, lambda t: t is not threading.main_thread())
    end = time.monotonic() + 0.6
    while time.monotonic() < end:
        ctl.step()
        time.sleep(0.01)
    assert calls["n"] >= 5 and ctl.stats.send_errors == 1
    assert ctl._heartbeat_task.thread.is_alive()
    assert ctl.supervisor.state == SafetyState.ARMED  # one lost heartbeat is within the drives' timeout
    assert all(d.state == p.OPERATION_ENABLED for d in robot.drives.values())


def test_a_saturated_accelerometer_is_a_reading_not_garbage(robot, make_controller, sniffer):
    # Impacts saturate the accelerometer; dropping those frames made the IMU look stale.
    ctl = _armed(make_controller, ConstantPolicy([0.0, 0.0, 0.0, 0.0, 1.0]))
    for _ in range(5):
        ctl.step()
    saturated = _msg(0x28A, struct.pack("<hhh", 32767, -32768, 0))
    for _ in range(10):
        sniffer.send(saturated)
        ctl.step()
    assert ctl.imu.implausible == 0
    assert ctl.supervisor.state == SafetyState.ARMED
    beyond = _msg(0x38A, struct.pack("<hhh", 32767, 0, 0))  # roll 3.28 rad: beyond +-pi
    sniffer.send(beyond)
    ctl.step()
    assert ctl.imu.implausible == 1


def _tpdo(drive, pdo: str, **values) -> tuple[int, bytes]:
    """(COB-ID, payload) of a drive's TPDO1 or TPDO2 carrying these values (SI units)."""
    layout, keys, cob = (drive._rx1, drive._rx1_keys, drive._tpdo1.cob_id) if pdo == "tpdo1" else (drive._rx2, drive._rx2_keys, drive._tpdo2.cob_id)
    raw = {p.STATUSWORD: 0x1237, p.POSITION_ACTUAL: drive.units.to_counts(values.get("position", 0.0)),
           p.VELOCITY_ACTUAL: drive.units.to_counts(values.get("velocity", 0.0))}
    return cob, layout.pack(*(raw.get(k, 0) for k in keys))


def test_a_back_driven_flipper_velocity_is_a_reading_when_its_positions_agree(robot, make_controller):
    # A flipper whose torque limit gives way at a stair edge moved 0.13 rad in one 10 ms
    # step in the simulator: 13 rad/s, 16x its own top speed. Its positions show that
    # motion, so the velocity reading is plausible; the same reading with still positions
    # is garbage. Dropping the first kind made TPDO2 stale and stopped the robot.
    ctl = make_controller(ConstantPolicy([0.0, 0.0, 0.0, 0.0, 1.0]))
    ctl.configure()
    drive = ctl.drives["front_right"]
    rated = ctl.config.safety.velocity_margin * ctl.config.robot.flipper.max_velocity
    assert drive.velocity_limit() == rated  # no positions yet: the rated bound alone

    def feed(positions, velocity):
        for q in positions:
            drive._accept(*_tpdo(drive, "tpdo1", position=q), 0.0)
        return drive._accept(*_tpdo(drive, "tpdo2", velocity=velocity), 0.0)

    still = [-1.0] * 6
    bounced = [-1.005, -1.005, -0.874, -0.883, -0.949, -0.988]  # the simulator's readings, one per SYNC
    assert not feed(still, 13.1)
    assert feed(still, 0.95 * rated)  # within the rated bound, whatever the positions
    assert feed(bounced, 13.1) and feed(bounced, -13.1)
    assert drive.velocity_limit() == pytest.approx(2.0 * 13.1, rel=0.01)
    assert not feed(bounced, 30.0)  # beyond twice the fastest position change: garbage again
    assert not feed(still, 13.1)  # the bounce has left the window
