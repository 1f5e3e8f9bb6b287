"""Bring-up and control: the controller against the virtual robot (lockstep)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flipperctl.hardware import Lifecycle, LifecycleError, SafetyState
from flipperctl.hardware import protocol as p
from flipperctl.hardware.errors import BringUpError
from flipperctl.onboard.action import ActionMapping
from flipperctl.policies.runtime.simple import ConstantPolicy, HoldPolicy
from flipperctl.robot import DEFAULT_ROBOT, FLIPPER_NAMES, TRACK_NAMES


def test_bring_up_reaches_operation_enabled(robot, make_controller, config):
    ctl = make_controller(HoldPolicy())
    ctl.configure()
    assert ctl.lifecycle == Lifecycle.INACTIVE
    # SDO set-up landed in the devices' object dictionaries.
    for name, nid in config.nodes.drives.items():
        d = robot.drive(name)
        assert d.node.nmt.state == "OPERATIONAL"
        assert int(d.node.sdo[p.PRODUCER_HEARTBEAT].raw) == round(config.timing.heartbeat_period * 1000)
        consumer = int(d.node.sdo[p.CONSUMER_HEARTBEAT][1].raw)
        assert consumer >> 16 == config.nodes.controller and consumer & 0xFFFF == round(config.timing.heartbeat_timeout * 1000)
        expected_mode = p.Mode.CYCLIC_SYNCHRONOUS_POSITION if name in FLIPPER_NAMES else p.Mode.CYCLIC_SYNCHRONOUS_VELOCITY
        assert d.mode == expected_mode
    assert robot.drive("front_left").state == p.SWITCH_ON_DISABLED  # nothing enabled before activate
    ctl.activate()
    assert ctl.lifecycle == Lifecycle.ACTIVE and ctl.supervisor.state == SafetyState.ARMED
    for _ in range(3):
        ctl.step()
    assert all(d.state == p.OPERATION_ENABLED for d in robot.drives.values())
    assert all(d.sample.state == p.OPERATION_ENABLED for d in ctl.drives.values())
    assert robot.imu.operational
    ctl.deactivate()
    assert all(d.state == p.SWITCH_ON_DISABLED for d in robot.drives.values())
    ctl.cleanup()
    assert ctl.lifecycle == Lifecycle.FINALIZED
    # cleanup undid the heartbeats and left the nodes pre-operational
    assert all(n.node.nmt.state == "PRE-OPERATIONAL" for n in robot.nodes)
    assert all(int(d.node.sdo[p.CONSUMER_HEARTBEAT][1].raw) == 0 for d in robot.drives.values())


def test_lifecycle_order_is_enforced(robot, make_controller):
    ctl = make_controller()
    with pytest.raises(LifecycleError):
        ctl.activate()
    with pytest.raises(LifecycleError):
        ctl.step()


def test_missing_node_fails_bring_up_naming_it(robot, make_controller, config):
    from dataclasses import replace

    cfg = replace(config, nodes=replace(config.nodes, imu=42), timing=replace(config.timing, sdo_timeout=0.05))
    ctl = make_controller(cfg=cfg)
    with pytest.raises(BringUpError) as err:
        ctl.configure()
    assert "imu" in str(err.value) and "node 42" in str(err.value)
    assert ctl.network is None  # bus closed again


def test_commanded_positions_are_reached_within_limits(robot, make_controller):
    action = np.array([0.6, -0.4, 0.3, -0.8, 1.0])
    ctl = make_controller(ConstantPolicy(action))
    ctl.configure()
    ctl.activate()
    targets = ActionMapping(DEFAULT_ROBOT).to_command(action).targets
    f = DEFAULT_ROBOT.flipper
    dt = ctl.config.timing.period
    setpoints, measured = [], []
    for _ in range(400):  # 4 s of robot time
        ctl.step()
        setpoints.append(ctl.setpoint.copy())
        measured.append(ctl.reading.flipper_position.copy())
    q = np.array(measured)
    assert np.allclose(q[-1], targets, atol=0.01), (q[-1], targets)
    sp = np.array(setpoints)
    vel = np.diff(sp, axis=0) / dt
    acc = np.diff(vel, axis=0) / dt
    assert np.max(np.abs(vel)) <= f.max_velocity * 1.001
    assert np.max(np.abs(acc)) <= f.max_acceleration * 1.01
    # it moved at the flipper speed limit, not instantly
    assert np.max(np.abs(vel)) > 0.9 * f.max_velocity
    assert ctl.supervisor.state == SafetyState.ARMED


def test_tracks_follow_operator_speed_with_acceleration_limit(robot, make_controller):
    ctl = make_controller(HoldPolicy(), speed=0.3)
    ctl.configure()
    ctl.activate()
    cmds = []
    for _ in range(150):
        ctl.step()
        cmds.append(ctl.track_command.copy())
    c = np.array(cmds)
    dt = ctl.config.timing.period
    assert np.max(np.abs(np.diff(c, axis=0))) <= DEFAULT_ROBOT.track.max_acceleration * dt + 1e-9
    assert np.allclose(ctl.reading.track_velocity, 0.3, atol=0.02)
    assert ctl.reading.track_position[0] > 0.2  # belts moved: odometry through TPDOs
    assert ctl.estimate.forward_speed == pytest.approx(0.3, abs=0.03)


def test_hold_policy_holds_measured_position(robot, make_controller):
    robot.reset_plant(np.array([0.3, -0.2, 0.5, 0.1]))
    ctl = make_controller(HoldPolicy())
    ctl.configure()
    ctl.activate()
    for _ in range(100):
        ctl.step()
    assert np.allclose(ctl.reading.flipper_position, [0.3, -0.2, 0.5, 0.1], atol=0.01)
    assert np.allclose(ctl.trajectory.target, [0.3, -0.2, 0.5, 0.1], atol=0.005)  # the pose at arming (sagged a little)


def test_lockstep_runs_are_deterministic(config, make_controller):
    from dataclasses import replace

    from flipperctl.hardware.virtual import NumpyPlant, VirtualRobot

    finals = []
    for k in range(2):
        cfg = config.with_bus(channel=config.bus.channel + f"_{k}") if config.bus.interface == "virtual" else config
        with VirtualRobot(cfg.bus.interface, cfg.bus.channel, NumpyPlant(), mode="lockstep", config=cfg):
            ctl = make_controller(ConstantPolicy([0.5, 0.2, -0.3, 0.1, -0.5]), cfg=replace(cfg))
            ctl.configure()
            ctl.activate()
            trace = []
            for _ in range(60):
                ctl.step()
                trace.append(ctl.reading.flipper_position.copy())
            ctl.cleanup()
            finals.append(np.array(trace))
    assert np.array_equal(finals[0], finals[1])


def test_torque_reading_and_units(robot, make_controller):
    ctl = make_controller(HoldPolicy())
    ctl.configure()
    # rated torque read back from the drives over SDO
    for name in FLIPPER_NAMES:
        assert ctl.drives[name].units.rated_torque == pytest.approx(DEFAULT_ROBOT.flipper.max_torque)
    for name in TRACK_NAMES:
        assert ctl.drives[name].units.rated_torque == pytest.approx(ctl.config.units.track_rated_torque)
    ctl.activate()
    for _ in range(50):
        ctl.step()
    # flippers straight out: the servo carries the flipper's weight (m g l/2 ~ 1.3 N m)
    f = DEFAULT_ROBOT.flipper
    weight = f.mass * 9.81 * 0.5 * f.length
    assert np.allclose(np.abs(ctl.reading.flipper_torque), weight, atol=0.15)
    assert math.isfinite(ctl.estimate.roll) and abs(ctl.estimate.roll) < 0.01
