"""The virtual drives behave like CiA 402 drives on the bus (probed with a bare canopen master)."""

from __future__ import annotations

import time

import can
import canopen
import pytest
from hw_helpers import wait_for

from flipperctl.hardware import protocol as p
from flipperctl.robot import DEFAULT_ROBOT


@pytest.fixture
def master(robot, config):
    net = canopen.Network(can.Bus(interface=config.bus.interface, channel=config.bus.channel, bitrate=config.bus.bitrate, receive_own_messages=False))
    net.NOTIFIER_CYCLE = 0.05
    net.connect()
    nodes = {}
    for nid in (1, 5):
        node = canopen.BaseNode402(nid, str(p.data_file(p.DRIVE_EDS)))
        net.add_node(node)
        nodes[nid] = node
    yield net, nodes
    net.disconnect()


def _sync(net, robot, n: int = 1) -> None:
    """Send ``n`` SYNCs; after each, wait until the robot has acted on it and sent its
    answers (a fixed sleep alone lost that race on a loaded machine), then give the
    master's receive thread a moment to take the answers in."""
    for _ in range(n):
        expected = robot.sync_count + 1
        net.sync.transmit()
        assert wait_for(lambda: robot.sync_count >= expected, 2.0), "the virtual robot did not answer a SYNC within 2 s"
        time.sleep(0.003)


def _enable(net, robot, node, mode: int) -> None:
    """Set up by SDO like the controller does (default mapping from the EDS), then enable."""
    node.sdo[p.MODES_OF_OPERATION].raw = mode
    node.tpdo.read(from_od=True)
    node.rpdo.read(from_od=True)
    if node.id == 5:  # track: RPDO1 = controlword + target velocity
        rpdo = node.rpdo[1]
        rpdo.clear()
        rpdo.add_variable(p.CONTROLWORD)
        rpdo.add_variable(p.TARGET_VELOCITY)
        rpdo.save()
    node.setup_pdos(upload=False)
    net.nmt.state = "OPERATIONAL"
    time.sleep(0.01)
    for _ in range(6):
        _sync(net, robot)
        node.rpdo_pointers[p.CONTROLWORD].raw = p.controlword_towards(node.state, p.OPERATION_ENABLED)
        if p.TARGET_POSITION in node.rpdo_pointers:
            node.rpdo_pointers[p.TARGET_POSITION].raw = node.tpdo_values.get(p.POSITION_ACTUAL, 0)
            node.rpdo_pointers[p.MAX_TORQUE].raw = 1000
        node.rpdo[1].transmit()
    _sync(net, robot, 2)


def _flipper_vmax_counts() -> int:
    """The flipper speed limit in encoder counts per second (65536 counts per turn)."""
    return round(DEFAULT_ROBOT.flipper.max_velocity * 65536 / 6.283185307)


def test_identity_and_sdo_aborts(master, robot):
    net, nodes = master
    n = nodes[1]
    assert n.sdo[p.DEVICE_TYPE].raw == p.DEVICE_TYPE_SERVO
    assert n.sdo[p.RATED_TORQUE].raw == round(DEFAULT_ROBOT.flipper.max_torque * 1000)
    with pytest.raises(canopen.SdoAbortedError) as err:
        n.sdo[p.MODES_OF_OPERATION].raw = 1  # profile position: not supported
    assert err.value.code == 0x06090030
    with pytest.raises(canopen.SdoAbortedError) as err:
        n.sdo[p.TPDO_MAP][1].raw = (p.PRODUCER_HEARTBEAT << 16) | 16  # not mappable
    assert err.value.code == 0x06040041
    assert n.sdo[p.STATUSWORD].raw & 0x4F == 0x40  # switch on disabled, read live over SDO


def test_state_machine_walk_and_statusword(master, robot):
    net, nodes = master
    _enable(net, robot, nodes[1], p.Mode.CYCLIC_SYNCHRONOUS_POSITION)
    assert robot.drive("front_left").state == p.OPERATION_ENABLED
    assert nodes[1].state == p.OPERATION_ENABLED
    assert [s for _, s in robot.drive("front_left").state_times][-3:] == [p.READY_TO_SWITCH_ON, p.SWITCHED_ON, p.OPERATION_ENABLED]


def test_target_outside_position_limits_faults_with_emcy(master, robot):
    net, nodes = master
    n = nodes[1]
    n.sdo[p.SOFTWARE_POSITION_LIMIT][2].raw = 20000
    _enable(net, robot, n, p.Mode.CYCLIC_SYNCHRONOUS_POSITION)
    n.rpdo_pointers[p.TARGET_POSITION].raw = 30000
    n.rpdo[1].transmit()
    _sync(net, robot, 2)
    assert robot.drive("front_left").state == p.FAULT
    assert wait_for(lambda: any(e.code == p.EMCY_REFERENCE_LIMIT for e in n.emcy.log), 0.5)
    _sync(net, robot)
    assert n.state == p.FAULT


def test_position_jump_faults(master, robot):
    net, nodes = master
    n = nodes[1]
    vmax = _flipper_vmax_counts()
    n.sdo[p.MAX_PROFILE_VELOCITY].raw = vmax
    _enable(net, robot, n, p.Mode.CYCLIC_SYNCHRONOUS_POSITION)
    here = n.tpdo_values[p.POSITION_ACTUAL]
    n.rpdo_pointers[p.TARGET_POSITION].raw = here + 5 * vmax // 100  # 5x the speed limit in one cycle
    n.rpdo[1].transmit()
    _sync(net, robot, 2)
    assert robot.drive("front_left").state == p.FAULT
    assert robot.drive("front_left").faults[-1][0] == p.EMCY_REFERENCE_LIMIT


def _csp_steps_at_09x(net, robot, n) -> tuple[int, int]:
    """Node ``n`` enabled in CSP with the flipper's speed limit; returns (counts per
    10 ms cycle at 0.9x that limit, its actual position)."""
    vmax = _flipper_vmax_counts()
    n.sdo[p.MAX_PROFILE_VELOCITY].raw = vmax
    _enable(net, robot, n, p.Mode.CYCLIC_SYNCHRONOUS_POSITION)
    return 9 * vmax // 1000, n.tpdo_values[p.POSITION_ACTUAL]


def _send_target(n, target: int) -> None:
    n.rpdo_pointers[p.TARGET_POSITION].raw = target
    n.rpdo[1].transmit()


def test_a_lost_setpoint_is_not_a_jump_but_the_same_step_in_one_cycle_is(master, robot):
    # 0.9x the speed limit per cycle; after a cycle without an RPDO (lost on the bus)
    # the next target covers two cycles' motion: within the limit over the time since
    # the last target, so no fault. The same step in one cycle is 1.8x: a fault.
    net, nodes = master
    n = nodes[1]
    step, target = _csp_steps_at_09x(net, robot, n)

    def send(t: int) -> None:
        _send_target(n, t)
        _sync(net, robot)

    for _ in range(3):
        target += step
        send(target)
    _sync(net, robot)  # this cycle's RPDO was lost
    target += 2 * step
    send(target)
    d = robot.drive("front_left")
    assert d.state == p.OPERATION_ENABLED, d.faults
    target += 2 * step
    send(target)
    _sync(net, robot)
    assert d.state == p.FAULT and d.faults[-1][0] == p.EMCY_REFERENCE_LIMIT


def test_a_lost_sync_is_not_a_jump_whatever_the_drives_clock_says(master, robot):
    # Two RPDOs arrive with no SYNC between them (it was lost): the second target covers
    # two cycles' motion. Sent back to back, the drive's clock sees far less than two
    # cycles, but two RPDO frames since the last SYNC mean two controller cycles.
    net, nodes = master
    n = nodes[1]
    step, target = _csp_steps_at_09x(net, robot, n)
    _send_target(n, target)
    _sync(net, robot)
    for _ in range(2):  # the SYNC between these two was lost
        target += step
        _send_target(n, target)
    _sync(net, robot)
    d = robot.drive("front_left")
    assert d.state == p.OPERATION_ENABLED, d.faults


def test_track_overspeed_faults_and_fault_reset_needs_rising_edge(master, robot):
    net, nodes = master
    n = nodes[5]
    n.sdo[p.MAX_MOTOR_SPEED].raw = 8000
    _enable(net, robot, n, p.Mode.CYCLIC_SYNCHRONOUS_VELOCITY)
    assert robot.drive("left").state == p.OPERATION_ENABLED
    n.rpdo_pointers[p.TARGET_VELOCITY].raw = 9000
    n.rpdo[1].transmit()
    _sync(net, robot, 2)
    d = robot.drive("left")
    assert d.state == p.FAULT and d.faults[-1][0] == p.EMCY_REFERENCE_LIMIT
    n.rpdo_pointers[p.TARGET_VELOCITY].raw = 0

    def cw(value: int) -> None:
        n.rpdo_pointers[p.CONTROLWORD].raw = value
        n.rpdo[1].transmit()
        _sync(net, robot, 2)

    cw(0x80)  # 0x0F -> 0x80: rising edge of bit 7
    assert d.state == p.SWITCH_ON_DISABLED
    assert wait_for(lambda: n.emcy.log and n.emcy.log[-1].code == 0, 0.5)  # error reset EMCY
    d.inject_fault()
    cw(0x80)  # bit 7 still set: no edge, no reset
    assert d.state == p.FAULT
    cw(0x00)
    cw(0x80)
    assert d.state == p.SWITCH_ON_DISABLED


def test_enable_in_unsupported_mode_faults(master, robot):
    net, nodes = master
    n = nodes[1]
    n.tpdo.read(from_od=True)
    n.rpdo.read(from_od=True)
    n.setup_pdos(upload=False)
    net.nmt.state = "OPERATIONAL"
    time.sleep(0.01)
    for cw in (0x06, 0x07, 0x0F):
        n.rpdo_pointers[p.CONTROLWORD].raw = cw
        n.rpdo[1].transmit()
        _sync(net, robot, 2)
    d = robot.drive("front_left")
    assert d.state == p.FAULT and d.faults[-1][0] == p.EMCY_PARAMETER  # mode 0 never set


def test_rpdo_of_wrong_length_is_refused_with_emcy(master, robot):
    net, nodes = master
    n = nodes[1]
    _enable(net, robot, n, p.Mode.CYCLIC_SYNCHRONOUS_POSITION)
    net.send_message(0x201, b"\x0f\x00\x00")
    _sync(net, robot)
    assert robot.drive("front_left").rx_length_errors == 1
    assert robot.drive("front_left").state == p.OPERATION_ENABLED
    assert wait_for(lambda: any(e.code == 0x8210 for e in n.emcy.log), 0.5)


def test_tpdo_on_every_nth_sync(master, robot, sniffer):
    net, nodes = master
    n = nodes[1]
    n.tpdo.read(from_od=True)
    n.tpdo[2].trans_type = 5
    n.tpdo[2].save()
    net.nmt.state = "OPERATIONAL"
    time.sleep(0.01)
    while sniffer.recv(0) is not None:
        pass
    _sync(net, robot, 20)
    time.sleep(0.02)
    seen = []
    while (m := sniffer.recv(0)) is not None:
        seen.append(m.arbitration_id)
    assert seen.count(0x080) == 20 and seen.count(0x181) == 20
    assert seen.count(0x281) == 4


def test_nmt_reset_reboots_with_defaults(master, robot, sniffer):
    net, nodes = master
    n = nodes[1]
    n.sdo[p.PRODUCER_HEARTBEAT].raw = 50
    assert wait_for(lambda: n.nmt.state == "PRE-OPERATIONAL" and n.nmt.timestamp is not None, 0.5)
    n.nmt.state = "RESET"
    time.sleep(0.05)
    assert n.sdo[p.PRODUCER_HEARTBEAT].raw == 0
    ids = []
    while (m := sniffer.recv(0)) is not None:
        ids.append((m.arbitration_id, bytes(m.data)))
    assert (0x701, b"\x00") in ids  # boot-up
