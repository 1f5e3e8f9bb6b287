"""A drive fault's cause is named even when the drive's EMCY frame is lost: from a later
EMCY, from the error code in TPDO2, or by an SDO read of 0x603F beside the cycle."""

from __future__ import annotations

import time

import pytest

from flipperctl.hardware import SafetyState
from flipperctl.hardware import protocol as p
from flipperctl.hardware.devices import DriveSample
from flipperctl.hardware.safety import SafetySupervisor, stop_events, stop_message
from flipperctl.hardware.virtual import NumpyPlant, VirtualRobot
from flipperctl.hardware.virtual.faults import FaultRelay, FaultSpec
from flipperctl.policies.runtime.simple import HoldPolicy

FRONT_LEFT = 1  # node id (HardwareConfig's default nodes)


@pytest.fixture
def relayed(config):
    """A lockstep virtual robot on a channel of its own, joined to the controller's by a
    FaultRelay (its spec is set by each test)."""
    dev = config.bus.channel + "_dev"
    with VirtualRobot("virtual", dev, NumpyPlant(), mode="lockstep", config=config) as robot, \
            FaultRelay(config.bus.channel, dev, FaultSpec(direction="both")) as relay:
        yield robot, relay


def _armed(make_controller):
    ctl = make_controller(HoldPolicy(), speed=0.2)
    ctl.configure()
    ctl.activate()
    for _ in range(10):
        ctl.step()
    assert ctl.supervisor.state == SafetyState.ARMED
    return ctl


def _fault_stop(ctl):
    return next(e for e in ctl.supervisor.events if e.state == SafetyState.FAULT)


def test_a_fault_whose_emcy_and_tpdo2_are_lost_is_named_by_an_sdo_read(relayed, make_controller):
    robot, relay = relayed
    ctl = _armed(make_controller)
    # The relay loses every EMCY and TPDO2 (velocity, error code) of the drive: only SDO is left.
    relay.spec = FaultSpec(direction="to_controller", drop_ids=(p.EMCY_BASE + FRONT_LEFT, p.tpdo_cob_id(2, FRONT_LEFT)))
    robot.drive("front_left").inject_fault(p.EMCY_OVERCURRENT, "test over-current")
    for _ in range(5):
        ctl.step()
    stop = _fault_stop(ctl)
    assert stop.node == "front_left" and stop.reason.startswith("drive")
    ctl.deactivate()  # waits for the read: a run that ends at the stop still names the cause
    stop = _fault_stop(ctl)
    assert stop.cause == "error code 0x2310: over-current", stop
    report = ctl.report()
    assert not [e for e in report["safety"]["emcy"] if e["node"] == "front_left"]  # the EMCY never arrived
    reads = report["safety"]["fault_cause_reads"]
    assert [(r["node"], r["code"]) for r in reads] == [("front_left", "0x2310")], reads
    assert relay.counts.dropped_by_id >= 1
    assert "over-current" in stop_message(stop_events([e.as_dict() for e in ctl.supervisor.events])[0])


def test_lost_sdo_requests_and_answers_are_tried_again(relayed, make_controller):
    robot, relay = relayed
    ctl = _armed(make_controller)
    relay.spec = FaultSpec(direction="both", drop_ids=(p.EMCY_BASE + FRONT_LEFT, p.tpdo_cob_id(2, FRONT_LEFT)))
    robot.drive("front_left").inject_fault(p.EMCY_FOLLOWING_ERROR, "test following error")
    # The first read request is lost, and the first answer to the second: the third try gets through.
    upload = 0x40  # SDO command byte: initiate upload
    seen = {p.SDO_RX_BASE + FRONT_LEFT: 0, p.SDO_TX_BASE + FRONT_LEFT: 0}
    apply = relay._apply

    def lose_the_first_request_and_answer(msg, direction):
        cob = msg.arbitration_id
        if cob in seen and (cob == p.SDO_TX_BASE + FRONT_LEFT or msg.data[0] == upload):
            seen[cob] += 1
            if seen[cob] == 1:
                return []
        return apply(msg, direction)

    relay._apply = lose_the_first_request_and_answer
    for _ in range(5):
        ctl.step()
    ctl.deactivate()
    assert _fault_stop(ctl).cause == "error code 0x8611: following error"
    (read,) = ctl.report()["safety"]["fault_cause_reads"]
    assert read["tries"] == 3 and read["code"] == "0x8611", read


def test_a_drive_that_never_answers_leaves_the_cause_open_and_the_stop_bounded(relayed, make_controller):
    robot, relay = relayed
    ctl = _armed(make_controller)
    ctl.fault_causes.patience = 0.3
    relay.spec = FaultSpec(direction="both", drop_ids=(p.EMCY_BASE + FRONT_LEFT, p.tpdo_cob_id(2, FRONT_LEFT), p.SDO_TX_BASE + FRONT_LEFT))
    robot.drive("front_left").inject_fault()
    for _ in range(5):
        ctl.step()
    t0 = time.monotonic()
    ctl.deactivate()
    assert time.monotonic() - t0 < ctl.config.safety.stop_hold_time + 0.3 + 1.5
    assert _fault_stop(ctl).cause is None
    (read,) = ctl.report()["safety"]["fault_cause_reads"]
    assert read["code"] is None and read["tries"] >= 2 and "SdoCommunicationError" in read["error"], read


def test_a_late_emcy_names_the_cause_of_a_drive_fault_stop(config):
    sup = SafetySupervisor(config)
    sup.arm()
    drives = {"right": DriveSample(state=p.FAULT)}
    sup.check(0.0, [], drives, [])
    assert sup.state == SafetyState.FAULT and sup.events[-1].cause is None
    assert [e.node for _, e in sup.causes_wanted()] == ["right"]
    sup.check(0.01, [], drives, [("right", p.EMCY_HEARTBEAT, p.describe_error(p.EMCY_HEARTBEAT))])
    assert sup.events[-1].cause == "error code 0x8130: heartbeat lost (life guard or heartbeat error)"
    assert sup.causes_wanted() == []
