"""robot/: one description, a URDF generated from it, loaded by pybullet."""

import dataclasses

import pybullet as p
import pytest

from flipperctl.robot import DEFAULT_ROBOT, FLIPPER_NAMES, BodySpec, FlipperSpec, RobotDescriptionError
from flipperctl.robot.urdf import URDF_PATH, flipper_mesh_obj, generate_urdf


def test_shipped_urdf_matches_the_description():
    assert URDF_PATH.read_text() == generate_urdf(DEFAULT_ROBOT)
    assert (URDF_PATH.parent / "flipper.obj").read_text() == flipper_mesh_obj(DEFAULT_ROBOT)


def test_pybullet_loads_it_with_the_joint_names_order_and_limits():
    c = p.connect(p.DIRECT)
    try:
        rid = p.loadURDF(str(URDF_PATH), physicsClientId=c)
        joints = [p.getJointInfo(rid, j, physicsClientId=c) for j in range(p.getNumJoints(rid, physicsClientId=c))]
        revolute = [j for j in joints if j[2] == p.JOINT_REVOLUTE]
        assert [j[1].decode() for j in revolute] == list(DEFAULT_ROBOT.flipper_joint_names)
        f = DEFAULT_ROBOT.flipper
        for j in revolute:
            assert j[8] == pytest.approx(f.lower_limit) and j[9] == pytest.approx(f.upper_limit)
            assert j[10] == pytest.approx(f.max_torque) and j[11] == pytest.approx(f.max_velocity)
        total = sum(p.getDynamicsInfo(rid, k, physicsClientId=c)[0] for k in range(-1, len(joints)))
        assert total == pytest.approx(DEFAULT_ROBOT.total_mass)
        assert 30.0 <= total <= 38.0
    finally:
        p.disconnect(c)


def test_positive_flipper_angle_lifts_the_tip_on_all_four():
    c = p.connect(p.DIRECT)
    try:
        rid = p.loadURDF(str(URDF_PATH), useFixedBase=True, physicsClientId=c)
        for j in range(2, 6):
            p.resetJointState(rid, j, 0.5, physicsClientId=c)
        for j, name in zip(range(2, 6), FLIPPER_NAMES):
            state = p.getLinkState(rid, j, computeForwardKinematics=1, physicsClientId=c)
            rot = p.getMatrixFromQuaternion(state[5])
            assert rot[6] > 0.4, name  # the link x axis (along the flipper) points up: sin(0.5) = 0.48
    finally:
        p.disconnect(c)


def test_invalid_description_values_name_the_field():
    with pytest.raises(RobotDescriptionError, match="body.mass"):
        BodySpec(mass=-1.0)
    with pytest.raises(RobotDescriptionError, match="soft_lower_limit"):
        FlipperSpec(soft_lower_limit=-10.0)
    with pytest.raises(RobotDescriptionError, match="unknown flipper"):
        DEFAULT_ROBOT.flipper_pivot("middle")
    changed = dataclasses.replace(DEFAULT_ROBOT, body=BodySpec(mass=25.0))
    assert changed.description_hash() != DEFAULT_ROBOT.description_hash()
