"""Tracks and flippers behave like the real robot's: speed, turning, climbing, tipping, compliance."""

import math

import numpy as np
import pybullet as p
import pytest

from flipperctl.onboard.operator import HeadingHoldOperator
from flipperctl.robot import DEFAULT_ROBOT
from flipperctl.sim.env import FlipperEnv
from flipperctl.sim.terrain import CourseBuilder, ramp
from flipperctl.sim.world import TrackedRobotSim

R = DEFAULT_ROBOT


def flat_course():
    b = CourseBuilder(width=6.0)
    b.floor(8.0)
    return b.course


def step_course(height):
    b = CourseBuilder(width=3.0)
    b.floor(0.5)
    b.z += height
    b.floor(3.0)
    return b.course


def stairs_course(rise, angle_deg, steps=6):
    b = CourseBuilder(width=3.0)
    b.floor(0.5)
    run = rise / math.tan(math.radians(angle_deg))
    for _ in range(steps):
        b.floor(run, b.z + rise)
    b.floor(2.0)
    return b.course


@pytest.fixture
def world():
    w = TrackedRobotSim(R)
    yield w
    w.close()


def drive(world, course, flippers_deg, seconds, speed=0.3, left=None, right=None, heading_hold=True):
    """Drive with fixed flipper angles; returns the list of true states once per 0.05 s."""
    world.reset_world(course, world.dynamics)
    q = np.radians(flippers_deg)
    world.reset_robot(q)
    op = HeadingHoldOperator(speed)
    states = []
    for i in range(int(seconds / world.dt)):
        if left is not None:
            world.set_track_speeds(left, right)
        elif heading_hold:
            world.set_track_speeds(*op.track_speeds(float(world.true_state().rpy[2])))
        world.set_flipper_setpoints(q.tolist(), [0.0] * 4, R.flipper.max_torque)
        world.step()
        if i % 5 == 0:
            states.append(world.true_state())
    return states


def test_straight_driving_speed_within_10_percent(world):
    for v in (0.15, 0.3):
        states = drive(world, flat_course(), [20] * 4, 5.0, left=v, right=v)
        x0, x1 = states[20].position[0], states[-1].position[0]  # skip the 1 s acceleration
        dt = (len(states) - 1 - 20) * 0.05
        measured = (x1 - x0) / dt
        assert abs(measured - v) / v < 0.10, (v, measured)


def test_yaw_rate_within_20_percent_of_skid_steer_model(world):
    for vl, vr in ((-0.2, 0.2), (0.1, 0.3)):
        states = drive(world, flat_course(), [20] * 4, 4.0, left=vl, right=vr)
        yaw = np.unwrap([s.rpy[2] for s in states])
        measured = (yaw[-1] - yaw[20]) / ((len(yaw) - 1 - 20) * 0.05)
        model = (vr - vl) / R.track_separation
        assert abs(measured - model) / model < 0.20, (vl, vr, measured, model)


def test_flippers_up_climb_a_20cm_step_that_folded_or_down_fail(world):
    course = step_course(0.20)
    top = 0.20 + R.track.wheel_radius
    results = {}
    for name, front in (("up40", 40), ("up35", 35), ("folded", 170), ("down", -30)):
        states = drive(world, course, [front, front, 0, 0], 14.0)
        final = states[-1]
        results[name] = final.position[0] > 2.0 and final.position[2] > top - 0.03
    assert results["up40"] and results["up35"], results
    assert not results["folded"] and not results["down"], results


def reaches_top_landing(states, rise, angle_deg, steps=6):
    """The base got the full stair height up and past the last nosing (later it may drive off the course)."""
    x_top = 0.5 + steps * rise / math.tan(math.radians(angle_deg)) + 0.3
    return any(s.position[0] > x_top and s.position[2] > steps * rise for s in states)


@pytest.mark.parametrize("angle_deg", [30.0, 33.0])
def test_climbs_stairs_of_17cm_rise_at_30_and_33_degrees(world, angle_deg):
    rise, steps = 0.17, 6
    states = drive(world, stairs_course(rise, angle_deg, steps), [40, 40, 0, 0], 16.0)
    assert reaches_top_landing(states, rise, angle_deg, steps), max(s.position[2] for s in states)


def ramp_course(angle_deg):
    b = CourseBuilder(width=3.0)
    b.floor(0.5)
    ramp(b, (angle_deg - 5.0) / 30.0, np.random.default_rng(0), 1.0)  # the ramp generator's angle is 5-35 deg
    b.floor(2.0)
    return b.course


def test_climbs_a_33_degree_ramp_with_front_flippers_up(world):
    final = drive(world, ramp_course(33.0), [40, 40, 0, 0], 20.0)[-1]
    assert final.position[2] > 1.5 * math.sin(math.radians(33.0)), final.position


def test_climbs_stairs_of_33_degrees_as_it_climbs_a_33_degree_ramp(world):
    rise, steps = 0.16, 6
    states = drive(world, stairs_course(rise, 33.0, steps), [40, 40, 0, 0], 16.0)
    assert reaches_top_landing(states, rise, 33.0, steps), max(s.position[2] for s in states)


def test_stair_nosings_under_a_main_track_push_along_the_belts_normal(world):
    """Between the end wheel axles a belt is flat: the load of the contacts there (nosings
    under the bottom run) lies along the track's own normal, not leaning along the track
    (a road wheel pressed into a nosing leans its normal a few degrees at most)."""
    rise, steps = 0.16, 6
    world.reset_world(stairs_course(rise, 33.0, steps), world.dynamics)
    q = np.radians([40, 40, 0, 0])
    world.reset_robot(q)
    op = HeadingHoldOperator(0.3)
    load = np.zeros(2)  # load within 8 deg of the track's normal, load leaning more
    for _ in range(int(12.0 / world.dt)):
        world.set_track_speeds(*op.track_speeds(float(world.true_state().rpy[2])))
        world.set_flipper_setpoints(q.tolist(), [0.0] * 4, R.flipper.max_torque)
        world.step()
        rot = world.rotation()
        for ct in p.getContactPoints(bodyA=world.robot_id, physicsClientId=world.client):
            if ct[3] not in world.track_links or ct[9] <= 0.0:
                continue
            n_local = rot.T @ np.asarray(ct[7])
            link_pos = np.asarray(p.getLinkState(world.robot_id, ct[3], physicsClientId=world.client)[4])
            x_local = (rot.T @ (np.asarray(ct[5]) - link_pos))[0]
            if abs(n_local[2]) > math.cos(math.radians(30.0)) and abs(x_local) < R.track.wheel_x - 0.01:
                lean = math.degrees(math.atan2(abs(n_local[0]), abs(n_local[2])))
                load[int(lean > 8.0)] += ct[9]
    assert load[0] > 0.0 and load[1] / load.sum() < 0.01, load


def test_contact_normals_of_a_robot_at_rest_on_flat_ground_are_vertical_and_carry_its_weight(world):
    drive(world, flat_course(), [20] * 4, 1.5, left=0.0, right=0.0)
    normals, forces = world.contact_normals()
    assert len(forces) >= 4 and np.allclose(normals, [0.0, 0.0, 1.0], atol=1e-3), normals
    assert world.total_mass == pytest.approx(R.total_mass, rel=1e-6)
    assert forces.sum() == pytest.approx(world.total_mass * world.physics.gravity, rel=0.05)


def test_tips_over_on_an_obstacle_too_steep_and_the_episode_terminates():
    env = FlipperEnv(terrain="stairs_up", difficulty=1.0, randomize=False)
    try:
        env.reset(seed=0)
        action = np.ones(5, dtype=np.float32)  # all flippers fully up: nothing props the robot from behind
        for _ in range(600):
            _, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        assert terminated and info["tipped"], info
        assert abs(info["pitch"]) > env.config.task.tip_pitch or abs(info["roll"]) > env.config.task.tip_roll
    finally:
        env.close()


def test_compliance_caps_flipper_torque(world):
    """Pressing all flippers down onto the floor: a soft limit stalls at the limit
    and cannot lift the robot; the stiff limit lifts it onto the flippers."""
    course = flat_course()
    lifted = {}
    for limit in (20.0, R.flipper.max_torque):
        world.reset_world(course, world.dynamics)
        world.reset_robot(np.zeros(4))
        z0 = world.base_frame_position()[2]
        peak = 0.0
        for _ in range(300):
            world.set_flipper_setpoints([-0.8] * 4, [0.0] * 4, limit)
            world.step()
            tau = np.abs(world.true_state().flipper_torque)
            assert np.all(tau <= limit * 1.001 + 1e-6), (limit, tau)
            peak = max(peak, float(tau.max()))
        lifted[limit] = world.base_frame_position()[2] - z0
        if limit == 20.0:
            assert peak > 0.95 * limit  # it pushes as hard as it is allowed to
    assert lifted[20.0] < 0.02 and lifted[R.flipper.max_torque] > 0.08, lifted
