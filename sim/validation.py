"""Physical laws the simulator is judged against.

Each law sets up a world, runs a scripted drive (DIRECT mode, short courses) and
returns a LawResult: the law's name, the value physics expects with its
derivation from robot/'s numbers, the simulated value, the tolerance and whether
the simulator meets it.  ``flipper validate-sim`` prints them as a table;
tests/sim/test_physical_laws.py asserts each.

Slopes are made by tilting the gravity vector over flat ground: mechanically the
same as a rigid ramp of that angle, with no transition onto the ramp and a tilt
that can be raised quasi-statically.

The belts get no engine friction (sim.world): their tangential forces come from
the belt traction of sim.tracks, limited by ``traction.mu_long`` along a belt and
``traction.mu_lat`` across it on a friction ellipse.  pybullet's own friction
(``traction.terrain_friction``) acts only where the body box touches the ground.
So every friction law of a robot on its belts expects the belt coefficients, not
pybullet's.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace

import numpy as np
import pybullet as p

from ..onboard.operator import HeadingHoldOperator
from ..robot import DEFAULT_ROBOT, RobotDescription
from .config import PhysicsConfig, TractionConfig
from .terrain import GENERATORS, Course, CourseBuilder, build_course
from .world import TrackedRobotSim

__all__ = ["LawResult", "LAWS", "run_laws", "format_table"]

# Postures (flipper angles in degrees, FLIPPER_NAMES order).
FOLDED = (170.0, 170.0, 170.0, 170.0)  # all four flippers folded back over the body
ALONG = (0.0, 0.0, 0.0, 0.0)  # flippers straight out along the track: clear of flat ground
FRONT_UP = (40.0, 40.0, 0.0, 0.0)  # the climbing posture of tests/sim/test_physics.py
FRONT_UP_REAR_DOWN = (40.0, 40.0, -20.0, -20.0)
HOLD_MU = 6.0  # belt friction for the tipping laws: the robot must tip before it slides (atan 6 = 80.5 deg)


@dataclass
class LawResult:
    """One law checked: ``passed`` is whether ``simulated`` meets ``expected`` within ``tolerance``."""

    law: str
    expected: float
    simulated: float
    tolerance: float
    passed: bool
    unit: str
    derivation: str
    detail: str = ""

    def to_dict(self) -> dict:
        return asdict(self)


# -- worlds and scripted drives ---------------------------------------------------
def _world(robot: RobotDescription, traction: TractionConfig | None = None, physics_hz: float | None = None) -> TrackedRobotSim:
    physics = PhysicsConfig() if physics_hz is None else PhysicsConfig(physics_hz=physics_hz)
    return TrackedRobotSim(robot, physics=physics, traction=traction)


def _flat(length: float = 3.0, width: float = 3.0) -> Course:
    b = CourseBuilder(width=width)
    b.floor(length)
    return b.course


def _step(height: float) -> Course:
    b = CourseBuilder(width=2.0)
    b.floor(0.4)  # the edge at x = 1.4 m
    b.z += height
    b.floor(1.5)
    return b.course


def _stairs(rise: float, angle_deg: float, steps: int = 6, approach: float = 0.5) -> Course:
    b = CourseBuilder(width=3.0)
    b.floor(approach)
    run = rise / math.tan(math.radians(angle_deg))
    for _ in range(steps):
        b.floor(run, b.z + rise)
    b.floor(2.0)
    return b.course


def _start(world: TrackedRobotSim, course: Course, flippers_deg: Sequence[float], mu: float | None = None) -> None:
    """Fresh world on ``course``, robot settled with its flippers at ``flippers_deg``; belt friction ``mu`` if given."""
    world.reset_world(course, world.dynamics)
    if mu is not None:
        world.traction.set_params(replace(world.traction.params, mu_long=mu, mu_lat=mu))
    world.reset_robot(np.radians(np.asarray(flippers_deg, dtype=float)))


def _set_tilt(world: TrackedRobotSim, pitch: float = 0.0, roll: float = 0.0) -> None:
    """Gravity of a slope: ``pitch`` > 0 puts +x uphill, ``roll`` > 0 puts -y downhill (rad)."""
    g = world.physics.gravity
    gz = -g * math.cos(pitch) * math.cos(roll)
    p.setGravity(-g * math.sin(pitch), -g * math.cos(pitch) * math.sin(roll), gz, physicsClientId=world.client)


def _run(world: TrackedRobotSim, seconds: float, speed: float = 0.0, each: Callable[[int], None] | None = None) -> None:
    for i in range(int(round(seconds / world.dt))):
        if each is not None:
            each(i)
        world.set_track_speeds(speed, speed)
        world.step()


def _centre_of_mass(world: TrackedRobotSim) -> np.ndarray:
    """World position of the robot's centre of mass from pybullet's link masses and link frames."""
    c, rid = world.client, world.robot_id
    total, moment = 0.0, np.zeros(3)
    pos, _ = p.getBasePositionAndOrientation(rid, physicsClientId=c)  # the base's centre of mass
    m = p.getDynamicsInfo(rid, -1, physicsClientId=c)[0]
    total += m
    moment += m * np.asarray(pos)
    for j in range(p.getNumJoints(rid, physicsClientId=c)):
        m = p.getDynamicsInfo(rid, j, physicsClientId=c)[0]
        total += m
        moment += m * np.asarray(p.getLinkState(rid, j, physicsClientId=c)[0])  # link centre of mass
    return moment / total


def _contact_points(world: TrackedRobotSim) -> np.ndarray:
    """World positions (on the ground) of the robot's loaded contacts, k x 3."""
    cts = [ct for ct in p.getContactPoints(bodyA=world.robot_id, physicsClientId=world.client) if ct[9] > 0.0]
    return np.array([ct[6] for ct in cts], dtype=float).reshape(-1, 3)


def _ellipse_limit(mu: float) -> float:
    """sin of the steepest direction a contact force (normal plus traction up to mu times it) can lean off its normal."""
    return mu / math.sqrt(1.0 + mu * mu)


def _result(law: str, expected: float, simulated: float, tolerance: float, unit: str, derivation: str, detail: str = "") -> LawResult:
    return LawResult(law, float(expected), float(simulated), float(tolerance), bool(abs(simulated - expected) <= tolerance), unit, derivation, detail)


# -- Coulomb slope limit -----------------------------------------------------------
def _climbs_slope(world: TrackedRobotSim, angle_deg: float, speed: float = 0.2) -> float:
    """Metres the robot makes up a slope of ``angle_deg`` in 2 s of driving at ``speed`` (negative: slid back)."""
    _start(world, _flat(), ALONG)
    theta = math.radians(angle_deg)
    n = int(round(0.5 / world.dt))
    _run(world, 0.5, 0.0, lambda i: _set_tilt(world, pitch=theta * (i + 1) / n))
    x0 = world.base_frame_position()[0]
    _run(world, 2.0, speed)
    return float(world.base_frame_position()[0] - x0)


def coulomb_slope_limit(mu: float, robot: RobotDescription = DEFAULT_ROBOT) -> LawResult:
    """Below atan(mu) the robot drives up a slope; above it, it slides back.

    Flippers along the track (clear of the ground; their pivot disks have the end
    wheels' radius), so the main tracks carry the robot over their whole length.
    The belt traction holds along a belt up to ``mu_long`` times each contact's
    normal force, so with ``mu_long = mu`` the limit is tan(theta) = mu whatever the
    load distribution: expected atan(mu).  A slope "holds" a drive at 0.2 m/s when
    the robot makes more than half the belt travel up it in 2 s; the limit is
    bracketed to 1 deg by bisection.
    """
    world = _world(robot, TractionConfig(mu_long=mu, mu_lat=mu, terrain_friction=mu))
    try:
        expected = math.degrees(math.atan(mu))
        climbs = lambda a: _climbs_slope(world, a) > 0.5 * 0.2 * 1.8  # noqa: E731
        lo, hi = math.floor(expected) - 6.0, math.ceil(expected) + 6.0
        while lo > 0.0 and not climbs(lo):
            lo -= 6.0
        while hi < 85.0 and climbs(hi):
            hi += 6.0
        while hi - lo > 1.0:
            mid = round(0.5 * (lo + hi))
            if climbs(mid):
                lo = mid
            else:
                hi = mid
        back = _climbs_slope(world, hi + 2.0)
        simulated = 0.5 * (lo + hi)
        return _result(
            f"Coulomb slope limit, mu={mu:g}",
            expected,
            simulated,
            2.0,
            "deg",
            f"atan(mu_long) = atan({mu:g}); belts carry all traction (zero engine friction on belt links)",
            f"drives up at {lo:g} deg, not at {hi:g} deg; at {hi + 2.0:g} deg it moves {back:+.2f} m in 2 s",
        )
    finally:
        world.close()


# -- static stability ---------------------------------------------------------------
def _tip_angle(world: TrackedRobotSim, axis: str, start_deg: float, stop_deg: float, step_deg: float = 0.5, hold_s: float = 0.6) -> tuple[float, str]:
    """Raise the tilt about ``axis`` ('roll' or 'pitch') from ``start_deg`` in steps, each held ``hold_s``.

    Returns the tilt at which something happened and what: 'tipped' (rotated 6 deg
    off the ground), 'slid' (moved 10 cm downhill, turned less than 2 deg; the
    bristles of sim.tracks creep a few cm while the robot rests on one edge) or 'stood' (NaN: neither
    up to ``stop_deg``).
    """
    k = 0 if axis == "roll" else 1
    rest = float(world.true_state().rpy[k])

    def tilt(a: float) -> None:
        r = math.radians(a)
        _set_tilt(world, pitch=r if axis == "pitch" else 0.0, roll=r if axis == "roll" else 0.0)

    n = int(round(1.5 / world.dt))
    _run(world, 1.5, 0.0, lambda i: tilt(start_deg * (i + 1) / n))
    origin = world.base_frame_position()
    a = start_deg
    while a <= stop_deg:
        tilt(a)
        for _ in range(int(round(hold_s / world.dt))):
            world.step()
            turned = abs(float(world.true_state().rpy[k]) - rest)
            if turned > math.radians(6.0):
                return a, "tipped"
            moved = world.base_frame_position() - origin
            if (-moved[1] if axis == "roll" else -moved[0]) > 0.10 and turned < math.radians(2.0):
                return a, "slid"
        a += step_deg
    return math.nan, "stood"


def static_roll_limit(robot: RobotDescription = DEFAULT_ROBOT) -> LawResult:
    """On a side slope the robot at rest tips where its centre of mass passes over the downhill edge.

    The downhill edge is the outer face of the downhill belts: the main track's at
    y = track.y_offset + track.width / 2, or, because the flipper's pivot disk has the
    end wheel's radius (flipper.pivot_radius >= track.wheel_radius), the flipper's
    at y = flipper_y_offset + flipper.width / 2.  Expected tilt atan(edge / h) with h
    the centre of mass's height above the ground from pybullet's link masses at the
    settled pose (flippers along the track).  Belt friction is raised to HOLD_MU so the
    robot tips before it slides.
    """
    t, f = robot.track, robot.flipper
    world = _world(robot)
    try:
        _start(world, _flat(), ALONG, mu=HOLD_MU)
        com = _centre_of_mass(world)
        track_edge = t.y_offset + 0.5 * t.width
        flipper_edge = robot.flipper_y_offset + 0.5 * f.width
        edge = flipper_edge if f.pivot_radius >= t.wheel_radius - 1e-9 else track_edge
        d = edge + com[1]  # downhill is -y
        expected = math.degrees(math.atan2(d, com[2] - world.course.start_z))
        simulated, event = _tip_angle(world, "roll", expected - 6.0, expected + 8.0)
        return _result(
            "static stability, side slope (roll)",
            expected,
            simulated,
            2.0,
            "deg",
            f"atan(edge / h_com) = atan({d:.3f} / {com[2]:.3f}); edge = flipper outer face {flipper_edge:.3f} m "
            f"(track outer face {track_edge:.3f} m: atan = {math.degrees(math.atan2(track_edge, com[2])):.1f} deg)",
            f"{event} at {simulated:.1f} deg (0.5 deg steps held 0.6 s; belt mu {HOLD_MU:g})",
        )
    finally:
        world.close()


def static_pitch_limit(posture: str, robot: RobotDescription = DEFAULT_ROBOT) -> LawResult:
    """On a forward slope (nose up) the robot at rest tips backwards where its centre of
    mass passes over the rearmost support.

    ``posture`` 'folded': all flippers folded over the body, the rearmost support is
    the rear end wheel's ground line at x = -track.wheel_x in the base frame.
    'spread': the rear flippers pressed down behind the robot onto the ground
    (angle -asin((wheel_radius - tip_radius) / flipper.length) - 0.5 deg at full
    torque), front flippers folded, the rearmost support is the rear tip wheels'
    ground line at about x = -(wheel_x + flipper.length * cos(angle)).  Expected
    tilt atan((x_com - x_support) / h_com), x_support the rearmost loaded contact at
    the settled pose and x_com, h_com the centre of mass from pybullet's link masses.
    """
    t, f = robot.track, robot.flipper
    if posture == "folded":
        q = FOLDED
    elif posture == "spread":
        down = -math.degrees(math.asin((t.wheel_radius - f.tip_radius) / f.length)) - 0.5
        q = (170.0, 170.0, down, down)
    else:
        raise ValueError(f"posture must be 'folded' or 'spread', got {posture!r}")
    world = _world(robot)
    try:
        _start(world, _flat(), q, mu=HOLD_MU)
        com = _centre_of_mass(world)
        pts = _contact_points(world)
        x_support = float(pts[:, 0].min())
        base_x = float(world.base_frame_position()[0])
        h = com[2] - world.course.start_z
        expected = math.degrees(math.atan2(com[0] - x_support, h))
        simulated, event = _tip_angle(world, "pitch", expected - 12.0, expected + 8.0)
        return _result(
            f"static stability, forward slope (pitch), flippers {posture}",
            expected,
            simulated,
            2.0,
            "deg",
            f"atan((x_com - x_support) / h_com) = atan({com[0] - x_support:.3f} / {h:.3f}); "
            f"x_support {x_support - base_x:+.3f} m from the base frame (geometry: {-(t.wheel_x if posture == 'folded' else t.wheel_x + f.length * math.cos(math.radians(q[2]))):+.3f} m)",
            f"{event} at {simulated:.1f} deg (0.5 deg steps held 0.6 s; belt mu {HOLD_MU:g})",
        )
    finally:
        world.close()


def rest_on_flipper_tips(robot: RobotDescription = DEFAULT_ROBOT) -> LawResult:
    """A robot standing on its four flipper tips (each pressed 3 deg past touching the floor, full
    torque), tracks stopped, on flat ground stays where it is: expected yaw change 0 in 3 s.

    The static friction of sim.tracks' bristles holds any contact whose tangential load is
    below mu times its normal force; on flat ground at rest the tangential load is zero.
    """
    t, f = robot.track, robot.flipper
    down = -math.degrees(math.asin((t.wheel_radius - f.tip_radius) / f.length)) - 3.0
    world = _world(robot)
    try:
        _start(world, _flat(), (down,) * 4)
        p0, yaw0 = world.base_frame_position(), float(world.true_state().rpy[2])
        _run(world, 3.0)
        moved = float(np.linalg.norm((world.base_frame_position() - p0)[:2]))
        yaw = math.degrees(float(world.true_state().rpy[2]) - yaw0)
        return _result(
            "at rest on four pressed flipper tips: yaw change in 3 s",
            0.0,
            yaw,
            0.5,
            "deg",
            "static friction: zero tangential load on flat ground, no motion",
            f"flippers at {down:.1f} deg; base moved {moved * 1000:.1f} mm",
        )
    finally:
        world.close()


# -- step and stairs limits -------------------------------------------------------------
def _drive_course(world: TrackedRobotSim, course: Course, flippers_deg: Sequence[float], seconds: float, speed: float = 0.3) -> np.ndarray:
    """Drive with heading hold and fixed flippers; the final base-frame position."""
    _start(world, course, flippers_deg)
    op = HeadingHoldOperator(speed)
    for _ in range(int(round(seconds / world.dt))):
        world.set_track_speeds(*op.track_speeds(float(world.true_state().rpy[2])))
        world.step()
    return world.base_frame_position()


def _climbs_step(world: TrackedRobotSim, height: float, flippers_deg: Sequence[float]) -> bool:
    pos = _drive_course(world, _step(height), flippers_deg, 10.0)
    return bool(pos[0] > 1.4 + 0.5 and pos[2] > height + world.robot.track.wheel_radius - 0.03)


def step_reach_bound(
    robot: RobotDescription, flippers_deg: Sequence[float], base_pitch: float = 0.0, base_z: float | None = None, mu: float | None = None
) -> float:
    """Highest step edge the robot's foremost belt can meet with a force that lifts it (m).

    The foremost belt surface is the front end wheel (radius R = track.wheel_radius,
    axle at height z_a = z_base - track.wheel_x * sin(pitch)) or, when the front
    flippers are raised above the track, their tip wheel (radius r =
    flipper.tip_radius, axle at z_a + flipper.length * sin(angle - pitch)); z_base is
    the base frame's height (default: the wheel radius, level on flat ground), pitch
    pybullet's (positive nose down).  An edge below the axle
    pushes the belt up and back; above it, up to the angle where the normal plus the
    full belt traction (mu_long on the friction ellipse) still leans upward:
    h_max = z_a + radius * mu / sqrt(1 + mu^2).  The robot cannot climb a step it
    cannot put a lifting contact on, so this is an upper bound of the step it climbs.
    ``mu`` defaults to the default traction's mu_long.
    """
    t, f = robot.track, robot.flipper
    mu = TractionConfig().mu_long if mu is None else mu
    z_base = t.wheel_radius if base_z is None else base_z
    front = math.radians(min(flippers_deg[0], flippers_deg[1]))
    z_front_axle = z_base + t.wheel_x * math.sin(-base_pitch)
    tip_angle = front + (-base_pitch)
    if 0.0 < tip_angle < math.pi / 2:
        z_tip = z_front_axle + f.length * math.sin(tip_angle)
        if z_tip + f.tip_radius * _ellipse_limit(mu) > z_front_axle + t.wheel_radius * _ellipse_limit(mu):
            return z_tip + f.tip_radius * _ellipse_limit(mu)
    return z_front_axle + t.wheel_radius * _ellipse_limit(mu)


def step_limit(posture: str, robot: RobotDescription = DEFAULT_ROBOT) -> LawResult:
    """The highest step climbed with a posture (1 cm bisection), against step_reach_bound's geometric bound.

    Postures: 'folded' (all flippers over the body), 'front up' (front flippers at
    40 deg, rear along the track), 'front up + rear down' (front 40 deg, rear
    pressed 20 deg below the track).  Passes when the climbed height does not exceed
    the bound by more than the 1 cm resolution; the detail gives the ratio to the bound.
    """
    q = {"folded": FOLDED, "front up": FRONT_UP, "front up + rear down": FRONT_UP_REAR_DOWN}[posture]
    world = _world(robot)
    try:
        _start(world, _flat(), q)
        st = world.true_state()
        base = world.base_frame_position()
        bound = step_reach_bound(robot, q, float(st.rpy[1]), float(base[2] - world.course.start_z), world.traction_config.mu_long)
        lo, hi = 0.02, 0.02
        while hi < 0.6 and _climbs_step(world, hi, q):
            lo, hi = hi, hi + 0.08
        if hi == 0.02:
            lo = 0.0
        while hi - lo > 0.0101:
            mid = round(0.5 * (lo + hi), 2)
            if _climbs_step(world, mid, q):
                lo = mid
            else:
                hi = mid
        simulated = lo
        passed = simulated <= bound + 0.01
        return LawResult(
            f"highest step climbed, flippers {posture}",
            bound,
            simulated,
            0.01,
            passed,
            "m",
            "upper bound: axle of the foremost belt wheel + its radius * mu/sqrt(1+mu^2), mu = mu_long",
            f"climbs {lo:.2f} m, not {hi:.2f} m ({simulated / bound:.0%} of the bound)",
        )
    finally:
        world.close()


STAIRS_APPROACHES = (0.3, 0.4, 0.5, 0.6, 0.7)  # m of floor before the first riser: where the robot meets the nosings


def _climbs_stairs(world: TrackedRobotSim, rise: float, angle_deg: float, approaches: Sequence[float] = STAIRS_APPROACHES, steps: int = 6) -> list[float]:
    """Height reached (m above the floor) on six stairs from each approach distance, in 18 s with the front flippers at 40 deg."""
    out = []
    for approach in approaches:
        pos = _drive_course(world, _stairs(rise, angle_deg, steps, approach), FRONT_UP, 18.0)
        out.append(float(pos[2] - world.robot.track.wheel_radius))
    return out


def stairs_climbed(angle_deg: float, rise: float = 0.17, robot: RobotDescription = DEFAULT_ROBOT) -> LawResult:
    """Six stairs of ``rise`` at ``angle_deg``, climbed with the front flippers at 40 deg from each of five
    approach distances (STAIRS_APPROACHES: the phase at which the tracks meet the nosings).

    Physics expects every approach to reach the top landing for any angle below the
    Coulomb limit of the nosing line, atan(mu_long) (43.5 deg at the default
    mu_long = 0.95): the belts rest on the nosings as on a ramp through them.  The
    value is the fraction of approaches that reached the top landing (1 expected).
    """
    world = _world(robot)
    try:
        heights = _climbs_stairs(world, rise, angle_deg)
        top = 6 * rise - 0.02
        frac = sum(h > top for h in heights) / len(heights)
        limit = math.degrees(math.atan(world.traction_config.mu_long))
        return LawResult(
            f"stairs {rise:.2f} m rise at {angle_deg:g} deg climbed",
            1.0,
            frac,
            0.0,
            frac == 1.0,
            "frac",
            f"{angle_deg:g} deg < atan(mu_long) = {limit:.1f} deg: every approach climbs",
            "height reached of " + f"{6 * rise:.2f} m: " + ", ".join(f"{h:.2f}" for h in heights),
        )
    finally:
        world.close()


def steepest_stairs(rise: float = 0.17, robot: RobotDescription = DEFAULT_ROBOT) -> LawResult:
    """The steepest flight of ``rise`` stairs climbed from three approach distances (0.4, 0.5, 0.6 m) with the
    front flippers at 40 deg, in a 3 deg sweep from 24 deg, against the bound atan(mu_long) of the
    nosing line.  Passes when the steepest climbed is no more than 6 deg below the bound (the sweep's
    step plus the flipper posture's reach) and not above it."""
    world = _world(robot)
    try:
        bound = math.degrees(math.atan(world.traction_config.mu_long))
        best, a = 0.0, 24.0
        while a <= bound + 3.0:
            if not all(h > 6 * rise - 0.02 for h in _climbs_stairs(world, rise, a, (0.4, 0.5, 0.6))):
                break
            best, a = a, a + 3.0
        return LawResult(
            f"steepest stairs climbed, {rise:.2f} m rise",
            bound,
            best,
            6.0,
            bool(bound - 6.0 <= best <= bound + 1.0),
            "deg",
            "upper bound atan(mu_long): the belts on the nosing line as on a ramp",
            f"climbs {best:g} deg, not {a:g} deg (3 deg sweep)" if best else f"does not climb {a:g} deg",
        )
    finally:
        world.close()


# -- belt slip under a drawbar load -------------------------------------------------------
def _drawbar(world: TrackedRobotSim, force: float, belt: float = 0.2) -> tuple[float, float]:
    """Over the last second of 2.5 s driving at ``belt`` against a backward pull ``force`` (N):
    the metres advanced and the mean of the belts' summed torque (N m)."""
    _start(world, _flat(4.0), ALONG)
    c, rid = world.client, world.robot_id
    r = world.robot.track.wheel_radius
    torques: list[float] = []

    def pull(i: int) -> None:
        pos, _ = p.getBasePositionAndOrientation(rid, physicsClientId=c)
        p.applyExternalForce(rid, -1, (-force, 0.0, 0.0), pos, p.WORLD_FRAME, physicsClientId=c)
        if i > 0:  # the torque of the step before this one
            torques.append(float(world.traction.last_belt_force.sum()) * r)

    _run(world, 1.5, belt, pull)
    torques.clear()
    x0 = world.base_frame_position()[0]
    _run(world, 1.0, belt, pull)
    return float(world.base_frame_position()[0] - x0), float(np.mean(torques))


def drawbar_pull(robot: RobotDescription = DEFAULT_ROBOT) -> list[LawResult]:
    """Belt slip under a horizontal backward pull at the centre of mass while the belts run at 0.2 m/s.

    Below mu_long * m * g the bristles stick and the robot keeps the belt speed;
    the slip ratio 1 - v / v_belt rises with the load, and the robot stalls
    (stops advancing) at the pull the saturated belt traction balances:
    expected stall force mu_long * m * g (the normal force is the weight on flat
    ground).  The stall force is bracketed to 1% of it by bisection.
    """
    world = _world(robot)
    try:
        mu = world.traction_config.mu_long
        weight = world.total_mass * world.physics.gravity
        stall = mu * weight
        fractions = (0.0, 0.3, 0.6, 0.9, 0.97, 1.03)
        slips = [1.0 - _drawbar(world, k * stall)[0] / 0.2 for k in fractions]
        rises = all(b >= a - 0.02 for a, b in zip(slips, slips[1:])) and slips[-1] > slips[0] + 0.5
        lo, hi = 0.5 * stall, 1.5 * stall
        while hi - lo > 0.01 * stall:
            mid = 0.5 * (lo + hi)
            if _drawbar(world, mid)[0] > 0.02:
                lo = mid
            else:
                hi = mid
        simulated = 0.5 * (lo + hi)
        table = ", ".join(f"{k:.2f}:{s:.2f}" for k, s in zip(fractions, slips))
        r = robot.track.wheel_radius
        torque = _drawbar(world, 0.6 * stall)[1]
        return [
            LawResult(
                "belt slip ratio rises with drawbar load",
                1.0,
                1.0 if rises else 0.0,
                0.0,
                rises,
                "bool",
                "slip 1 - v/v_belt non-decreasing in the load, near 0 unloaded and >= 0.5 past the stall",
                f"load / stall force : slip ratio  {table}",
            ),
            _result(
                "drawbar stall force",
                stall,
                simulated,
                0.05 * stall,
                "N",
                f"mu_long * m * g = {mu:g} * {world.total_mass:.1f} kg * {world.physics.gravity:g}",
                "stall: less than 2 cm of advance in 1 s",
            ),
            _result(
                "belt torque balances the drawbar pull",
                0.6 * stall * r,
                torque,
                0.05 * 0.6 * stall * r,
                "N m",
                f"steady speed: the belts' torques sum to the pull times the sprocket radius, 0.6 stall * {r:g} m",
                "what the track drives report (0x6077), summed over both belts",
            ),
        ]
    finally:
        world.close()


# -- convergence in the time step -----------------------------------------------------------
CONVERGENCE_X_TOL = 0.05  # m
CONVERGENCE_PITCH_TOL = 3.0  # deg


def _scripted_outcome(family: str, physics_hz: float, robot: RobotDescription) -> tuple[float, float]:
    world = _world(robot, physics_hz=physics_hz)
    try:
        course = build_course(family, 0.4, np.random.default_rng(3))
        pos = _drive_course(world, course, FRONT_UP, 10.0)
        return float(pos[0]), math.degrees(float(world.true_state().rpy[1]))
    finally:
        world.close()


def convergence(family: str, robot: RobotDescription = DEFAULT_ROBOT) -> LawResult:
    """Halving the physics time step changes the outcome of a scripted drive by less than the tolerance.

    The drive: 10 s at 0.3 m/s with heading hold over the family's course at
    difficulty 0.4 (seed 3), front flippers at 40 deg.  The result's value is the
    change of the final x (m); the final pitch must also agree within
    CONVERGENCE_PITCH_TOL deg (detail).
    """
    hz = PhysicsConfig().physics_hz
    x1, pitch1 = _scripted_outcome(family, hz, robot)
    x2, pitch2 = _scripted_outcome(family, 2.0 * hz, robot)
    dx, dpitch = abs(x2 - x1), abs(pitch2 - pitch1)
    return LawResult(
        f"convergence in dt, {family}",
        0.0,
        dx,
        CONVERGENCE_X_TOL,
        bool(dx <= CONVERGENCE_X_TOL and dpitch <= CONVERGENCE_PITCH_TOL),
        "m",
        f"final x at {hz:g} Hz and {2 * hz:g} Hz agree (pitch within {CONVERGENCE_PITCH_TOL:g} deg)",
        f"x {x1:.3f} / {x2:.3f} m, pitch {pitch1:+.1f} / {pitch2:+.1f} deg",
    )


# -- the suite -------------------------------------------------------------------------
def _laws() -> dict[str, Callable[[RobotDescription], list[LawResult]]]:
    laws: dict[str, Callable[[RobotDescription], list[LawResult]]] = {}
    for mu in (0.5, 0.8, 1.0):
        laws[f"coulomb-{mu:g}"] = lambda r, mu=mu: [coulomb_slope_limit(mu, r)]
    laws["tip-roll"] = lambda r: [static_roll_limit(r)]
    laws["tip-pitch-folded"] = lambda r: [static_pitch_limit("folded", r)]
    laws["tip-pitch-spread"] = lambda r: [static_pitch_limit("spread", r)]
    laws["rest-on-flipper-tips"] = lambda r: [rest_on_flipper_tips(r)]
    for posture in ("folded", "front up", "front up + rear down"):
        laws["step-" + posture.replace(" + ", "-").replace(" ", "-")] = lambda r, q=posture: [step_limit(q, r)]
    laws["stairs-30"] = lambda r: [stairs_climbed(30.0, 0.17, r)]
    laws["stairs-33"] = lambda r: [stairs_climbed(33.0, 0.17, r)]
    laws["stairs-steepest"] = lambda r: [steepest_stairs(0.17, r)]
    laws["drawbar"] = lambda r: drawbar_pull(r)
    for family in GENERATORS:
        laws[f"convergence-{family}"] = lambda r, fam=family: [convergence(fam, r)]
    return laws


LAWS = _laws()


def run_laws(names: Sequence[str] | None = None, robot: RobotDescription = DEFAULT_ROBOT) -> list[LawResult]:
    """Run the named laws (all of LAWS when None), in LAWS order."""
    unknown = sorted(set(names or ()) - set(LAWS))
    if unknown:
        raise ValueError(f"unknown law(s) {', '.join(unknown)}; known: {', '.join(LAWS)}")
    out: list[LawResult] = []
    for name, law in LAWS.items():
        if names is None or name in names:
            out.extend(law(robot))
    return out


def _fmt(value: float, unit: str) -> str:
    if unit == "bool":
        return "yes" if value >= 0.5 else "no"
    if unit == "frac":
        return f"{value:.0%}"
    if math.isnan(value):
        return "none"
    return f"{value:.3f} {unit}" if unit in ("m",) else f"{value:.1f} {unit}"


def format_table(results: Sequence[LawResult], details: bool = False) -> str:
    """Plain-text table: law, expected, simulated, tolerance, pass; with ``details``, each law's
    derivation and what the run measured below it."""
    rows = [("law", "expected", "simulated", "tolerance", "pass")]
    for r in results:
        tol = "-" if r.unit in ("bool", "frac") else ("<= bound" if r.law.startswith("highest step") else f"{r.tolerance:.3g} {r.unit}")
        rows.append((r.law, _fmt(r.expected, r.unit), _fmt(r.simulated, r.unit), tol, "PASS" if r.passed else "FAIL"))
    widths = [max(len(row[i]) for row in rows) for i in range(5)]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    if details:
        lines.append("")
        for r in results:
            lines.append(f"{r.law}: expected {r.derivation}; {r.detail}" if r.detail else f"{r.law}: expected {r.derivation}")
    return "\n".join(lines)
