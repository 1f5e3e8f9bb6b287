"""Each stage of the control cycle on its own: read -> update -> write, then the policy step.

Every test runs against the in-process virtual robot (lockstep) on a channel of its
own (conftest's ``bus_config``); a sniffer on that channel sees what each stage sends.
"""

from __future__ import annotations

import dataclasses
import time

import can
import numpy as np
import pytest
from hw_helpers import wait_for

from flipperctl.hardware import SafetyState
from flipperctl.hardware import protocol as p
from flipperctl.hardware.errors import BusError
from flipperctl.policies.runtime.simple import ConstantPolicy, HoldPolicy
from flipperctl.robot import FLIPPER_NAMES, TRACK_NAMES

DRIVES = (*FLIPPER_NAMES, *TRACK_NAMES)
RPDO_IDS = {base + n for base in p.RPDO_BASE for n in range(1, 128)}


def _drain(bus: can.BusABC, seconds: float = 0.1) -> list[can.Message]:
    """Every frame the sniffer receives within ``seconds`` (the nodes' heartbeats never
    leave the bus quiet for long, so the wait is bounded by time, not by a silence)."""
    frames = []
    deadline = time.monotonic() + seconds
    while (left := deadline - time.monotonic()) > 0:
        if (m := bus.recv(timeout=left)) is not None:
            frames.append(m)
    return frames


def _rpdos(frames: list[can.Message]) -> list[can.Message]:
    return [m for m in frames if m.arbitration_id in RPDO_IDS]


def _armed(make_controller, policy):
    ctl = make_controller(policy)
    ctl.configure()
    ctl.activate()
    return ctl


def test_read_sends_one_sync_and_returns_the_robot_its_tpdos_show(robot, make_controller, sniffer):
    ctl = make_controller(HoldPolicy())
    ctl.configure()
    pose = np.array([0.3, -0.2, 0.1, -0.4])
    robot.reset_plant(pose)
    _drain(sniffer)
    syncs = robot.sync_count
    sample = ctl.read()
    frames = _drain(sniffer)
    assert robot.sync_count == syncs + 1
    assert [m.arbitration_id for m in frames].count(p.SYNC_COB) == 1
    assert _rpdos(frames) == []  # reading sends no set-point
    assert set(sample.drives) == set(DRIVES)
    assert all(s.state == p.SWITCH_ON_DISABLED for s in sample.drives.values())
    assert np.allclose(sample.reading.flipper_position, pose, atol=1e-3)
    assert sample.reading is ctl.reading
    assert sample.emcy == []


def test_read_collects_the_emcys_and_leaves_the_decision_to_update(robot, make_controller):
    ctl = _armed(make_controller, HoldPolicy())
    robot.drive("rear_right").inject_fault(p.EMCY_OVERCURRENT, "test")
    emcy: list = []
    assert wait_for(lambda: bool(emcy), 2.0, step=lambda: emcy.extend(ctl.read().emcy))
    assert emcy[0][:2] == ("rear_right", p.EMCY_OVERCURRENT)
    assert ctl.supervisor.state == SafetyState.ARMED  # read() decides nothing
    command = ctl.update(dataclasses.replace(ctl.read(), emcy=emcy))
    assert command.safety in (SafetyState.FAULT, SafetyState.QUICK_STOP)
    assert set(command.controlwords.values()) == {int(p.Controlword.QUICK_STOP)}


def test_update_holds_a_disarmed_robot_and_sends_nothing(robot, make_controller, sniffer):
    ctl = make_controller(HoldPolicy())
    ctl.configure()
    sample = ctl.read()
    _drain(sniffer)
    command = ctl.update(sample)
    assert _rpdos(_drain(sniffer)) == []
    assert command.safety == SafetyState.DISARMED
    assert set(command.controlwords) == set(DRIVES)
    assert set(command.controlwords.values()) == {int(p.Controlword.DISABLE_VOLTAGE)}
    assert np.allclose(command.flipper_setpoint, sample.reading.flipper_position)
    assert np.array_equal(command.track_command, np.zeros(2))
    assert np.array_equal(ctl.setpoint, command.flipper_setpoint)


def test_update_keeps_an_armed_robot_enabled_and_stops_it_on_a_faulted_drive(robot, make_controller):
    ctl = _armed(make_controller, HoldPolicy())
    sample = ctl.read()
    command = ctl.update(sample)
    assert command.safety == SafetyState.ARMED
    enable = p.controlword_towards(p.OPERATION_ENABLED, p.OPERATION_ENABLED)
    assert set(command.controlwords.values()) == {enable}
    f = ctl.robot.flipper
    assert np.all((command.flipper_setpoint >= f.soft_lower_limit) & (command.flipper_setpoint <= f.soft_upper_limit))
    # The same sample with one drive in FAULT: the decision is made on the sample given.
    faulted = dict(sample.drives, front_left=dataclasses.replace(sample.drives["front_left"], state=p.FAULT))
    stopped = ctl.update(dataclasses.replace(sample, drives=faulted))
    assert stopped.safety != SafetyState.ARMED and ctl.supervisor.stopped
    assert set(stopped.controlwords.values()) == {int(p.Controlword.QUICK_STOP)}
    assert np.array_equal(stopped.track_command, np.zeros(2))
    assert np.allclose(stopped.flipper_setpoint, sample.reading.flipper_position)


def test_write_sends_the_command_as_one_rpdo_per_drive(robot, make_controller, sniffer):
    ctl = _armed(make_controller, HoldPolicy())
    sample = ctl.read()
    command = ctl.update(sample)
    setpoint = np.asarray(command.flipper_setpoint) + np.array([0.01, -0.01, 0.02, -0.02])
    tracks = np.array([0.05, -0.05])
    command = dataclasses.replace(command, flipper_setpoint=setpoint, track_command=tracks, torque_limit=20.0)
    _drain(sniffer)
    latencies = len(ctl.timing.latency)
    ctl.write(command)
    rpdos = _rpdos(_drain(sniffer))
    assert sorted(m.arbitration_id for m in rpdos) == sorted(p.RPDO_BASE[0] + ctl.drives[n].node_id for n in DRIVES)
    assert len(ctl.timing.latency) == latencies + 1
    ctl.read()  # a drive acts on its latched RPDO at the next SYNC
    for i, name in enumerate(FLIPPER_NAMES):
        vd = robot.drive(name)
        assert vd.units.from_counts(vd.target_position) == pytest.approx(setpoint[i], abs=1e-4)
        assert vd.units.from_permille(vd.max_torque) == pytest.approx(20.0, rel=0.01)
    for i, name in enumerate(TRACK_NAMES):
        vd = robot.drive(name)
        assert vd.units.from_counts(vd.target_velocity) == pytest.approx(tracks[i], abs=1e-4)


def test_write_that_fails_on_the_bus_quick_stops_naming_the_drive(robot, make_controller):
    ctl = _armed(make_controller, HoldPolicy())
    command = ctl.update(ctl.read())

    def broken(*args, **kwargs):
        raise BusError("transmit queue full")

    ctl.drives["rear_left"].write = broken
    ctl.write(command)
    assert ctl.supervisor.state == SafetyState.QUICK_STOP
    event = ctl.supervisor.events[-1]
    assert event.node == "rear_left" and "RPDO not sent" in event.reason


def test_step_policy_observes_every_nth_cycle_and_maps_the_answer(robot, make_controller, sniffer):
    action = np.array([0.4, -0.4, 0.2, -0.2, 0.5], dtype=np.float32)
    ctl = _armed(make_controller, ConstantPolicy(action))
    assert ctl.decimation == 5 and ctl.cycle_index == 0
    ctl.read()
    _drain(sniffer)
    step = ctl.step_policy(ctl.reading, SafetyState.ARMED)
    assert step.due and step.invalid is None
    assert ctl.policy_steps == 1 and ctl.policy_answers == 1
    assert np.allclose(ctl.action, action)
    cmd = ctl.mapping.to_command(action)
    assert np.allclose(ctl.trajectory.target, cmd.targets)
    assert ctl.torque_limit == pytest.approx(cmd.torque_limit)
    assert ctl.last_observation is not None and ctl.last_observation.shape == (ctl.builder.size,)
    for k in range(1, ctl.decimation):  # not due again until the n-th cycle
        ctl.cycle_index = k
        assert not ctl.step_policy(ctl.reading, SafetyState.ARMED).due
    assert ctl.policy_steps == 1
    assert _rpdos(_drain(sniffer)) == []  # the policy step sends nothing
    ctl.cycle_index = ctl.decimation
    assert not ctl.step_policy(ctl.reading, SafetyState.QUICK_STOP).due  # never while not armed
    assert ctl.policy_steps == 1


def test_a_cycle_is_read_update_write_then_the_policy(robot, make_controller):
    ctl = _armed(make_controller, HoldPolicy())
    calls: list[str] = []
    for stage in ("read", "update", "write", "step_policy"):
        original = getattr(ctl, stage)

        def traced(*args, _stage=stage, _original=original):
            calls.append(_stage)
            return _original(*args)

        setattr(ctl, stage, traced)
    index = ctl.cycle_index
    ctl.step()
    assert calls == ["read", "update", "write", "step_policy"]
    assert ctl.cycle_index == index + 1


def test_a_policy_without_the_interface_is_refused(config):
    from flipperctl.hardware import FlipperController

    class Bare:
        blind = True
        control_hz = 20.0

        def __call__(self, obs):
            return np.zeros(5, dtype=np.float32)

    with pytest.raises(TypeError, match="Bare is not a policy"):
        FlipperController(config, Bare())


def test_the_controller_uses_the_policys_own_layout_and_mapping(config):
    from flipperctl.hardware import FlipperController
    from flipperctl.onboard import ActionMapping, ActionSpec, HeightmapSpec, ObservationBuilder
    from flipperctl.policies.runtime.interface import Policy

    spec = HeightmapSpec(length=1.0, width=0.6)
    narrow = ActionSpec(target_low=-0.5, target_high=0.5)

    class Seeing(Policy):
        blind = False
        control_hz = 10.0

        @property
        def heightmap_spec(self):
            return spec

        def action_mapping(self, robot):
            return ActionMapping(robot, narrow)

        def observation_builder(self, robot):
            return ObservationBuilder(robot, spec, 5)

        def __call__(self, obs):
            return np.zeros(5, dtype=np.float32)

    ctl = FlipperController(config, Seeing(), realtime=False)
    assert ctl.decimation == 10
    assert ctl.mapping.spec == narrow
    assert ctl.builder.heightmap == spec and ctl.builder.size == ObservationBuilder(ctl.robot, spec, 5).size
    assert ctl.perception.heightmap().shape == spec.shape
