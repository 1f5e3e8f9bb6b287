"""Safety supervisor against the virtual robot: torque limit, lost heartbeats,
stale TPDOs, drive faults, e-stop, invalid actions, soft limits."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from hw_helpers import wait_for

from flipperctl.hardware import ArmingError, SafetyState
from flipperctl.hardware import protocol as p
from flipperctl.hardware.safety import SafetySupervisor
from flipperctl.onboard.action import ActionMapping
from flipperctl.policies.runtime.interface import Policy
from flipperctl.policies.runtime.simple import ConstantPolicy, HoldPolicy
from flipperctl.robot import DEFAULT_ROBOT

F = DEFAULT_ROBOT.flipper


def _paced(ctl):
    """One cycle at the real rate (for wall-clock behaviour: heartbeats)."""

    def step() -> None:
        t0 = time.monotonic()
        ctl.step()
        time.sleep(max(0.0, ctl.config.timing.period - (time.monotonic() - t0)))

    return step


def _armed(make_controller, policy=None, **kw):
    ctl = make_controller(policy or HoldPolicy(), **kw)
    ctl.configure()
    ctl.activate()
    return ctl


@pytest.mark.parametrize("compliance", [-1.0, 1.0])
def test_torque_limit_respected_against_an_obstacle(robot, make_controller, plant, compliance):
    plant.set_obstacle(0, 0.3)  # front_left meets an end stop at 0.3 rad, stiffness 2000 N m/rad
    mapping = ActionMapping(DEFAULT_ROBOT)
    action = mapping.to_action(np.full(4, 0.8), 0.0).copy()
    action[4] = compliance
    limit = mapping.to_command(action).torque_limit
    ctl = _armed(make_controller, ConstantPolicy(action))
    taus, q = [], []
    for _ in range(250):
        ctl.step()
        taus.append(ctl.reading.flipper_torque.copy())
        q.append(ctl.reading.flipper_position.copy())
    tau, q = np.array(taus), np.array(q)
    quantum = F.max_torque / 1000.0  # torque actual is per mille of the rated torque
    assert np.max(np.abs(tau[:, 0])) <= limit + quantum
    assert abs(tau[-1, 0]) >= limit - 1.0  # pressing on the stop with the whole limit
    assert q[-1, 0] == pytest.approx(0.3 + limit / 2000.0, abs=0.005)  # stopped at the obstacle
    assert np.allclose(q[-1, 1:], 0.8, atol=0.01)  # the free flippers got there
    # what reached the drive over RPDO is that limit
    assert robot.drive("front_left").max_torque == round(1000 * limit / F.max_torque)
    assert limit == pytest.approx(F.min_torque if compliance < 0 else F.max_torque)


def test_quick_stop_on_lost_node_heartbeat_within_three_periods(robot, make_controller, config):
    ctl = _armed(make_controller, HoldPolicy(), speed=0.2)
    step = _paced(ctl)
    for _ in range(30):
        step()
    period = config.timing.heartbeat_period
    robot.drive("rear_left").mute_heartbeat()
    assert wait_for(lambda: all(d.state == p.QUICK_STOP_ACTIVE for d in robot.drives.values()), 1.0, step)
    last_heartbeat = ctl.drives["rear_left"].health.heartbeat_time
    stopped_at = max(d.state_times[-1][0] for d in robot.drives.values())
    assert stopped_at - last_heartbeat <= 3 * period, (stopped_at - last_heartbeat)
    assert ctl.supervisor.state == SafetyState.QUICK_STOP
    ev = ctl.supervisor.events[-1]
    assert ev.node == "rear_left" and "heartbeat lost" in ev.reason
    # latched: no re-arming until reset, and the tracks come to rest
    with pytest.raises(ArmingError):
        ctl.supervisor.arm()
    for _ in range(60):
        step()
    assert np.allclose(ctl.reading.track_velocity, 0.0, atol=0.01)


def test_drives_fault_when_controller_heartbeat_is_lost(robot, make_controller, config):
    ctl = _armed(make_controller, HoldPolicy(), speed=0.2)
    step = _paced(ctl)
    for _ in range(30):
        step()
    ctl._heartbeat_task.stop()  # the controller's heartbeat producer dies, SYNCs go on
    assert wait_for(lambda: all(d.state == p.FAULT for d in robot.drives.values()), 1.0, step)
    period = config.timing.heartbeat_period
    for d in robot.drives.values():
        code, why, when = d.faults[-1]
        assert code == p.EMCY_HEARTBEAT
        assert when - d._consumer_last <= 3 * period
    for _ in range(3):
        step()
    assert ctl.supervisor.state == SafetyState.FAULT
    assert any(n == "front_left" and c == p.EMCY_HEARTBEAT for n, c, _ in ctl.supervisor.emcy_received)


def test_stale_tpdo_triggers_quick_stop(robot, make_controller):
    ctl = _armed(make_controller, HoldPolicy())
    for _ in range(20):
        ctl.step()
    robot.drive("front_right").pdos_muted = True  # heartbeat alive, PDOs gone
    assert wait_for(lambda: ctl.supervisor.state == SafetyState.QUICK_STOP, 1.0, _paced(ctl))
    ev = ctl.supervisor.events[-1]
    assert ev.node == "front_right" and "TPDO 0x182 stale" in ev.reason
    for _ in range(3):
        ctl.step()
    others = [d for n, d in robot.drives.items() if n != "front_right"]
    assert all(d.state == p.QUICK_STOP_ACTIVE for d in others)


def test_cycles_the_controller_skipped_do_not_make_the_drives_data_stale(robot, make_controller):
    ctl = _armed(make_controller, HoldPolicy())
    for _ in range(20):
        ctl.step()
    time.sleep(0.15)  # no SYNC for 15 cycles (a loaded machine): no TPDO was due, none is missing
    for _ in range(10):
        ctl.step()
    assert ctl.supervisor.state == SafetyState.ARMED, ctl.supervisor.events[-1]
    robot.drive("front_right").pdos_muted = True  # a drive that stops answering is still caught, in SYNCs
    for k in range(1, 8):
        ctl.step()
        if ctl.supervisor.state == SafetyState.QUICK_STOP:
            break
    assert ctl.supervisor.state == SafetyState.QUICK_STOP and "0x182 stale" in ctl.supervisor.events[-1].reason
    assert k == 5  # TPDO1 unanswered on 4 SYNCs, stale at the 5th


def test_drive_fault_stops_all_drives_and_reports_which_and_why(robot, make_controller):
    ctl = _armed(make_controller, ConstantPolicy([0.5, 0.5, 0.5, 0.5, 1.0]), speed=0.3)
    for _ in range(150):
        ctl.step()
    # (This once failed, 1 run of about 50: what the controller saw then, to find out why.)
    assert np.all(ctl.reading.track_velocity > 0.25), (ctl.reading.track_velocity, ctl.track_command, ctl.supervisor.state,
                                                       [e.as_dict() for e in ctl.supervisor.events], ctl.report()["timing"])
    robot.drive("right").inject_fault(p.EMCY_OVERCURRENT, "overcurrent")
    for _ in range(5):
        ctl.step()
    assert ctl.supervisor.state == SafetyState.FAULT
    ev = [e for e in ctl.supervisor.events if e.state == SafetyState.FAULT][0]
    assert ev.node == "right" and "0x2310" in ev.reason
    assert robot.drive("right").state == p.FAULT
    assert all(d.state == p.QUICK_STOP_ACTIVE for n, d in robot.drives.items() if n != "right")
    held = ctl.reading.flipper_position.copy()
    for _ in range(80):
        ctl.step()
    assert np.allclose(ctl.reading.track_velocity, 0.0, atol=0.01)  # ramped down (left) / braked (right)
    assert np.allclose(ctl.reading.flipper_position, held, atol=0.01)  # flippers hold
    report = ctl.report()
    assert {"node": "right", "code": "0x2310", "description": "over-current"} in report["safety"]["emcy"]
    # recovery is explicit: fault reset, then arm again
    ctl.reset_faults()
    assert ctl.supervisor.state == SafetyState.DISARMED
    assert all(d.state == p.SWITCH_ON_DISABLED for d in robot.drives.values())
    ctl.arm()
    for _ in range(3):
        ctl.step()
    assert ctl.supervisor.state == SafetyState.ARMED
    assert all(d.state == p.OPERATION_ENABLED for d in robot.drives.values())


def test_a_drive_fault_whose_emcy_was_lost_is_named_by_its_error_code(robot, make_controller, config):
    ctl = _armed(make_controller, HoldPolicy(), speed=0.2)
    for _ in range(20):
        ctl.step()
    drive = robot.drive("right")
    drive.emcy = lambda *a, **kw: None  # the EMCY frame is lost on the bus
    drive.inject_fault(p.EMCY_HEARTBEAT, "hb")
    for _ in range(3):
        ctl.step()
    assert ctl.supervisor.state == SafetyState.FAULT and not ctl.report()["safety"]["emcy"]
    stop = [e for e in ctl.supervisor.events if e.state == SafetyState.FAULT][0]
    assert stop.node == "right" and "FAULT" in stop.reason
    for _ in range(2 * config.timing.velocity_tpdo_every):  # the error code comes with TPDO2
        ctl.step()
    stop = [e for e in ctl.supervisor.events if e.state == SafetyState.FAULT][0]
    assert stop.cause is not None and "0x8130" in stop.cause and "heartbeat" in stop.cause
    assert ctl.report()["safety"]["events"][-1]["cause"] == stop.cause


def test_estop_from_another_thread(robot, make_controller):
    ctl = _armed(make_controller, HoldPolicy(), speed=0.2)
    threading.Timer(0.05, ctl.estop, args=("operator pressed e-stop",)).start()
    assert wait_for(lambda: ctl.supervisor.state == SafetyState.ESTOP, 1.0, _paced(ctl))
    for _ in range(3):
        ctl.step()
    assert all(d.state == p.QUICK_STOP_ACTIVE for d in robot.drives.values())
    assert ctl.supervisor.events[-1].reason == "operator pressed e-stop"
    with pytest.raises(ArmingError, match="latched estop"):
        ctl.supervisor.arm()


class _FlakyPolicy(Policy):
    blind = True
    control_hz = 20.0

    def __init__(self, bad, good):
        self.bad, self.good, self.calls = bad, np.asarray(good, dtype=np.float32), 0

    def __call__(self, obs):
        self.calls += 1
        if self.calls >= 3:
            if isinstance(self.bad, Exception):
                raise self.bad
            return self.bad
        return self.good


@pytest.mark.parametrize("bad", [
    np.array([np.nan, 0.0, 0.0, 0.0, 0.0]),
    np.array([0.0, np.inf, 0.0, 0.0, 0.0]),
    np.array([0.0, 0.0, 1.5, 0.0, 0.0]),
    np.array([0.1, 0.2, 0.3]),
    None,
    RuntimeError("policy crashed"),
], ids=["nan", "inf", "out_of_range", "wrong_shape", "none", "exception"])
def test_invalid_action_is_replaced_by_hold(robot, make_controller, bad):
    good = [0.3, -0.3, 0.2, -0.2, 0.5]
    policy = _FlakyPolicy(bad, good)
    ctl = _armed(make_controller, policy)
    decimation = ctl.decimation
    for _ in range(2 * decimation):  # two good policy steps
        ctl.step()
    target = ctl.trajectory.target.copy()
    limit = ctl.torque_limit
    for _ in range(4 * decimation):  # four bad ones
        ctl.step()
    assert policy.calls == 6
    assert ctl.supervisor.invalid_actions == 4
    assert np.array_equal(ctl.trajectory.target, target)
    assert ctl.torque_limit == limit
    assert np.allclose(ctl.action, good)
    assert np.all(np.isfinite(ctl.setpoint))
    assert ctl.supervisor.state == SafetyState.ARMED  # a bad action is held, not a stop


def test_soft_limits_and_torque_limits_enforced_before_sending(config):
    sup = SafetySupervisor(config)
    pos, tl = sup.limit_flippers([F.upper_limit, F.lower_limit, 0.0, np.nan], 500.0)
    assert pos[0] == F.soft_upper_limit and pos[1] == F.soft_lower_limit and pos[2] == 0.0 and np.isfinite(pos[3])
    assert tl == F.max_torque
    assert sup.limit_flippers([0.0] * 4, 1.0)[1] == F.min_torque
    assert sup.limit_flippers([0.0] * 4, float("nan"))[1] == F.min_torque
    assert sup.clamped_setpoints == 3
    tr = DEFAULT_ROBOT.track
    sup.reset_tracks()
    for _ in range(200):
        v = sup.limit_tracks(5.0, -5.0, 0.01)
    assert np.allclose(v, [tr.max_speed, -tr.max_speed])
    assert np.all(np.isfinite(sup.limit_tracks(np.nan, np.inf, 0.01)))


def test_arming_refused_while_a_node_is_missing(robot, make_controller, config):
    from dataclasses import replace

    ctl = make_controller(HoldPolicy(), cfg=replace(config, timing=replace(config.timing, bring_up_timeout=0.5)))
    ctl.configure()
    robot.drive("left").pdos_muted = True
    with pytest.raises(Exception, match="TPDO 0x185"):
        ctl.activate()
    assert all(d.state == p.SWITCH_ON_DISABLED for n, d in robot.drives.items())
    assert ctl.supervisor.state == SafetyState.DISARMED


def test_every_state_change_is_logged(robot, make_controller, caplog):
    import logging

    caplog.set_level(logging.INFO, logger="flipperctl.hardware.safety")
    ctl = _armed(make_controller, HoldPolicy())
    ctl.step()
    ctl.estop("test")
    ctl.step()
    ctl.reset_faults()
    messages = [r.getMessage() for r in caplog.records if r.name == "flipperctl.hardware.safety"]
    transitions = list(ctl.supervisor.events)
    assert len(transitions) == 3 and [e.state for e in transitions] == [SafetyState.ARMED, SafetyState.ESTOP, SafetyState.DISARMED]
    for e in transitions:
        assert any(f"{e.previous.value} -> {e.state.value}" in m for m in messages)


@pytest.mark.realtime
def test_a_policy_answer_asked_before_a_stop_is_not_used_after_re_arming(robot, make_controller, config):
    import dataclasses

    from flipperctl.hardware.virtual.faults import SlowPolicy

    cfg = dataclasses.replace(config, timing=dataclasses.replace(config.timing, policy_runner="thread"))
    action = [0.4, 0.4, 0.4, 0.4, 1.0]
    ctl = _armed(make_controller, SlowPolicy(ConstantPolicy(action), 0.3), cfg=cfg, realtime=True)

    def cycles_while(cond, limit=300):
        for _ in range(limit):
            if not cond():
                return
            ctl.step()
            time.sleep(0.01)
        raise AssertionError("timed out")

    ctl.step()  # a policy step: the call is running
    assert ctl.policy_steps == 1 and ctl._runner.busy
    ctl.estop("test")
    cycles_while(lambda: ctl._runner.busy)  # its answer arrives while stopped
    ctl.reset_faults()
    ctl.arm()
    held = ctl.action.copy()
    ctl.step()  # takes the old answer: not used
    assert ctl.policy_answers == 0 and np.array_equal(ctl.action, held)
    cycles_while(lambda: ctl.policy_answers == 0)  # the call asked after re-arming is used
    assert np.allclose(ctl.action, action)


def test_the_first_safety_stop_is_named_with_its_node():
    from flipperctl.hardware.safety import SafetyEvent, SafetyState, stop_events, stop_message

    arm = SafetyEvent(0.0, SafetyState.DISARMED, SafetyState.ARMED, "armed", None)
    stale = SafetyEvent(7.8, SafetyState.ARMED, SafetyState.QUICK_STOP, "TPDO 0x181 stale", "front_left")
    fault = SafetyEvent(7.9, SafetyState.QUICK_STOP, SafetyState.FAULT, "drive in FAULT", "front_left", cause="error code 0x8611")
    assert stop_events([arm.as_dict()]) == []
    stops = stop_events([e.as_dict() for e in (arm, stale, fault)])
    assert [stop_message(e) for e in stops] == ["TPDO 0x181 stale [front_left]", "drive in FAULT (error code 0x8611) [front_left]"]
