"""The simulated world: one pybullet client with the robot and a course.

TrackedRobotSim knows physics only: it takes flipper set-points (position,
velocity, torque limit) and belt speed commands once per physics step, exactly
what the drives receive on the robot, and reports the true state.  The
controller-side pipeline (trajectory generation, estimation, observations)
lives in the environment, or on the other side of a CAN bus.
"""

from __future__ import annotations

import math
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pybullet as p

from ..robot import DEFAULT_ROBOT, FLIPPER_NAMES, RobotDescription
from ..robot.urdf import DATA_DIR, generate_urdf, urdf_path
from .config import PhysicsConfig, TractionConfig
from .bullet_mesh import create_mesh_shape
from .terrain import Course
from .tracks import TractionParams, TrackTraction

TERRAIN_GROUP, ROBOT_GROUP = 1, 2  # collision groups: heightmap rays see the terrain only
# Gains of pybullet's constraint-based position motor (dimensionless), a stiff
# CSP loop whose torque is capped by the compliance limit.
_POSITION_GAINS = [0.4] * 4
_MAX_COMPOUND = 16
_VELOCITY_GAINS = [1.0] * 4
# pybullet keeps every URDF a client loaded, by path, until the client disconnects (about
# 8 kB each): after this many centre-of-mass files the physics client is connected afresh.
_URDFS_PER_CLIENT = 100


@dataclass
class DynamicsSample:
    """Per-episode physical parameters drawn by the randomisation terms."""

    mass_scale: float = 1.0
    com_offset: tuple[float, float] = (0.0, 0.0)
    inertia_scale: float = 1.0
    ground_friction: float = 1.0
    track_traction: float = 1.0
    flipper_strength: float = 1.0


@dataclass
class TrueState:
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    orientation: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    rpy: np.ndarray = field(default_factory=lambda: np.zeros(3))
    linear_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))  # world frame
    angular_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))  # world frame
    flipper_position: np.ndarray = field(default_factory=lambda: np.zeros(4))
    flipper_velocity: np.ndarray = field(default_factory=lambda: np.zeros(4))
    flipper_torque: np.ndarray = field(default_factory=lambda: np.zeros(4))
    track_velocity: np.ndarray = field(default_factory=lambda: np.zeros(2))  # actual belt speeds
    track_position: np.ndarray = field(default_factory=lambda: np.zeros(2))  # belt travel
    track_torque: np.ndarray = field(default_factory=lambda: np.zeros(2))  # N m at the sprocket: the ground's pull on each belt


@dataclass(frozen=True)
class WorldState:
    """A saved world (TrackedRobotSim.save_state): the engine's state id and the Python side."""

    bullet_id: int
    python: tuple


class TrackedRobotSim:
    """pybullet physics of one tracked robot on one course."""

    def __init__(
        self,
        robot: RobotDescription = DEFAULT_ROBOT,
        physics: PhysicsConfig | None = None,
        traction: TractionConfig | None = None,
    ) -> None:
        self.robot = robot
        self.physics = physics or PhysicsConfig()
        self.traction_config = traction or TractionConfig()
        self.dt = 1.0 / self.physics.physics_hz
        self.client = p.connect(p.DIRECT)
        # The heightmap's rays are cast in a second client that holds only the terrain:
        # in the physics client they would pass the robot's links, which pybullet
        # tests (and masks out) at as much cost as the terrain itself.  There the
        # terrain is a triangle mesh of the same boxes (_build_ray_terrain).
        self.ray_client = p.connect(p.DIRECT)
        self.robot_id = -1
        self.terrain_ids: list[int] = []
        self.course: Course | None = None
        self.dynamics = DynamicsSample()
        self._urdf_dir = Path(tempfile.mkdtemp(prefix="flipperctl_urdf_"))
        self._urdfs_loaded = 0  # centre-of-mass URDFs loaded into this physics client
        self._exact_restore = False  # set by the first save_state (a planner drives this world)
        self._new_world()
        self._load_robot(DynamicsSample())
        self.time = 0.0
        # Belt command, speed and travel, left and right: plain floats, as they are
        # updated before every physics step.
        self._track_cmd = [0.0, 0.0]
        self._track_vel = [0.0, 0.0]
        self._track_pos = [0.0, 0.0]
        self._prev_lin_vel = self._lin_vel = (0.0, 0.0, 0.0)
        self._torque_limit = -1.0
        self._flipper_force = [robot.flipper.max_torque] * 4

    # -- set-up -------------------------------------------------------------
    def _new_world(self) -> None:
        # A fresh engine state: no contact caches or body ids survive from the last
        # episode, so the same seed replays the same episode exactly.
        if self._urdfs_loaded >= _URDFS_PER_CLIENT:
            p.disconnect(physicsClientId=self.client)
            self.client = p.connect(p.DIRECT)
            self._urdfs_loaded = 0
        c = self.client
        p.resetSimulation(physicsClientId=c)
        p.setGravity(0, 0, -self.physics.gravity, physicsClientId=c)
        p.setTimeStep(self.dt, physicsClientId=c)
        p.setPhysicsEngineParameter(numSolverIterations=self.physics.solver_iterations, physicsClientId=c)
        if self._exact_restore:
            p.setPhysicsEngineParameter(deterministicOverlappingPairs=1, physicsClientId=c)
        p.resetSimulation(physicsClientId=self.ray_client)
        self.robot_id = -1
        self.terrain_ids: list[int] = []
        self._ray_terrain_ids: list[int] = []

    def reset_world(self, course: Course, dyn: DynamicsSample) -> None:
        """Rebuild the world: fresh engine, robot with ``dyn`` applied, terrain ``course``."""
        self._new_world()
        self._load_robot(dyn)
        self.set_course(course)
        self.apply_dynamics(dyn)

    def _load_robot(self, dyn: DynamicsSample) -> None:
        c = self.client
        if self.robot_id >= 0:
            p.removeBody(self.robot_id, physicsClientId=c)
        if dyn.com_offset == (0.0, 0.0):
            path = urdf_path(self.robot)
        else:
            # A centre-of-mass offset needs a different inertial origin in the URDF.
            # pybullet caches a URDF by its path for the life of the process (through
            # resetSimulation), so each offset gets its own file name.
            path = self._urdf_dir / "robot_com_{:+.6f}_{:+.6f}.urdf".format(*dyn.com_offset)
            path.write_text(generate_urdf(self.robot, mesh_dir=str(DATA_DIR) + "/", com_offset=dyn.com_offset))
            self._urdfs_loaded += 1
        self.robot_id = p.loadURDF(str(path), [0, 0, 1.0], physicsClientId=c)
        if path.parent == self._urdf_dir:
            path.unlink()
        rid = self.robot_id
        names = {p.getJointInfo(rid, j, physicsClientId=c)[12].decode(): j for j in range(p.getNumJoints(rid, physicsClientId=c))}
        self.track_links = [names["left_track"], names["right_track"]]
        self.flipper_joints = [names[f"{n}_flipper"] for n in FLIPPER_NAMES]
        link_side = {self.track_links[0]: 0, self.track_links[1]: 1}
        for name, j in zip(FLIPPER_NAMES, self.flipper_joints):
            link_side[j] = 0 if name.endswith("left") else 1
        self.belt_links = sorted(link_side)
        for link in [-1] + list(range(p.getNumJoints(rid, physicsClientId=c))):
            p.setCollisionFilterGroupMask(rid, link, ROBOT_GROUP, TERRAIN_GROUP, physicsClientId=c)
            p.changeDynamics(rid, link, activationState=p.ACTIVATION_STATE_DISABLE_SLEEPING, physicsClientId=c)
        # The belts get no engine friction: sim.tracks supplies their tangential forces.
        for link in self.belt_links:
            p.changeDynamics(rid, link, lateralFriction=0.0, spinningFriction=0.0, rollingFriction=0.0, physicsClientId=c)
        p.changeDynamics(rid, -1, lateralFriction=self.traction_config.terrain_friction, physicsClientId=c)
        # Free the joints from pybullet's default velocity motors before position control.
        p.setJointMotorControlArray(
            rid, self.flipper_joints, p.VELOCITY_CONTROL, forces=[0.0] * 4, physicsClientId=c
        )
        self._base_masses = {}
        self._base_inertia = {}
        for link in [-1] + list(range(p.getNumJoints(rid, physicsClientId=c))):
            info = p.getDynamicsInfo(rid, link, physicsClientId=c)
            self._base_masses[link] = info[0]
            self._base_inertia[link] = info[2]
        self._loaded_com = dyn.com_offset
        # pybullet reports the base's centre of mass; the URDF base frame sits this far from it.
        self._base_inertial_pos = np.asarray(p.getDynamicsInfo(rid, -1, physicsClientId=c)[3])
        total = sum(self._base_masses.values())
        self.traction = TrackTraction(c, rid, link_side, total, self.dt)

    def set_course(self, course: Course) -> None:
        """Replace the terrain with ``course``, in the physics client and the ray client."""
        for tid in self.terrain_ids:
            p.removeBody(tid, physicsClientId=self.client)
        for tid in self._ray_terrain_ids:
            p.removeBody(tid, physicsClientId=self.ray_client)
        self.terrain_ids = _build_terrain(course, self.client, visual=True)
        self._ray_terrain_ids = [_build_ray_terrain(course, self.ray_client)]
        self.course = course

    def apply_dynamics(self, dyn: DynamicsSample) -> None:
        """Apply one episode's physical parameters (domain randomisation)."""
        if dyn.com_offset != self._loaded_com:
            raise ValueError("a centre-of-mass change needs reset_world(course, dynamics)")
        self.dynamics = dyn
        c, rid = self.client, self.robot_id
        for link, m in self._base_masses.items():
            inertia = [v * dyn.inertia_scale * dyn.mass_scale for v in self._base_inertia[link]]
            p.changeDynamics(rid, link, mass=m * dyn.mass_scale, localInertiaDiagonal=inertia, physicsClientId=c)
        t = self.traction_config
        self.traction.total_mass = sum(self._base_masses.values()) * dyn.mass_scale
        self.traction.set_params(
            TractionParams(
                mu_long=t.mu_long * dyn.ground_friction,
                mu_lat=t.mu_lat * dyn.ground_friction,
                damping_ratio=t.damping_ratio,
                bristle_hz=t.bristle_hz,
                traction_scale=dyn.track_traction,
            )
        )
        p.changeDynamics(rid, -1, lateralFriction=t.terrain_friction * dyn.ground_friction, physicsClientId=c)

    def reset_robot(self, flipper_angles: np.ndarray, x: float = 0.0, yaw: float = 0.0) -> None:
        """Place the robot at rest on the course at ``x``, flippers at ``flipper_angles``."""
        c, rid = self.client, self.robot_id
        z = (self.course.start_z if self.course else 0.0) + self.robot.track.wheel_radius + 0.003
        com = np.array([x, 0.0, z]) + self._base_inertial_pos  # robot level: no rotation of the offset
        p.resetBasePositionAndOrientation(rid, com.tolist(), p.getQuaternionFromEuler((0.0, 0.0, yaw)), physicsClientId=c)
        p.resetBaseVelocity(rid, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        for j, q in zip(self.flipper_joints, flipper_angles):
            p.resetJointState(rid, j, float(q), 0.0, physicsClientId=c)
        self.traction.reset()
        self._track_cmd[:] = [0.0, 0.0]
        self._track_vel[:] = [0.0, 0.0]
        self._track_pos[:] = [0.0, 0.0]
        self._prev_lin_vel = self._lin_vel = (0.0, 0.0, 0.0)
        self.time = 0.0
        self._torque_limit = -1.0  # dynamics may have changed: recompute the motor force
        self.set_flipper_setpoints([float(q) for q in flipper_angles], [0.0] * 4, self.robot.flipper.max_torque)
        # Let it settle onto the ground with the tracks stopped.
        for _ in range(int(0.3 / self.dt)):
            self.step()
        self.time = 0.0
        self._track_pos[:] = [0.0, 0.0]

    # -- commands (what the drives receive) ---------------------------------
    def set_flipper_setpoints(self, position, velocity, torque_limit) -> None:
        """Cyclic synchronous position set-points with a torque limit (compliance):
        one value for all four flippers or one per flipper (N m).

        Called once per physics step, so it takes plain sequences and does no array work.
        """
        key = torque_limit if isinstance(torque_limit, (int, float)) else tuple(torque_limit)
        if key != self._torque_limit:
            top, k = self.robot.flipper.max_torque, self.dynamics.flipper_strength
            limits = [key] * 4 if isinstance(key, (int, float)) else list(key)
            self._flipper_force = [min(max(float(t), 0.0), top) * k for t in limits]
            self._torque_limit = key
        p.setJointMotorControlArray(
            self.robot_id,
            self.flipper_joints,
            p.POSITION_CONTROL,
            targetPositions=position,
            targetVelocities=velocity,
            forces=self._flipper_force,
            positionGains=_POSITION_GAINS,
            velocityGains=_VELOCITY_GAINS,
            physicsClientId=self.client,
        )

    def set_track_speeds(self, left: float, right: float) -> None:
        """Belt speed commands (cyclic synchronous velocity), clipped to the robot's limit."""
        v = self.robot.track.max_speed
        self._track_cmd[0] = min(max(float(left), -v), v)
        self._track_cmd[1] = min(max(float(right), -v), v)

    # -- stepping -----------------------------------------------------------
    def step(self) -> None:
        """One physics step: belt motors, belt traction, engine step."""
        dt = self.dt
        dv = self.robot.track.max_acceleration * dt
        vel, cmd, pos = self._track_vel, self._track_cmd, self._track_pos
        for k in (0, 1):  # belt motors: acceleration-limited speed tracking
            vel[k] += min(max(cmd[k] - vel[k], -dv), dv)
            pos[k] += vel[k] * dt
        self.traction.set_track_speeds(vel[0], vel[1])
        self.traction.apply()
        p.stepSimulation(physicsClientId=self.client)
        self._prev_lin_vel, self._lin_vel = self._lin_vel, p.getBaseVelocity(self.robot_id, physicsClientId=self.client)[0]
        self.time += dt

    # -- saving and going back (for planners) ---------------------------------
    def save_state(self) -> WorldState:
        """The engine's state (pybullet saveState, in memory) and this object's own: belt
        motors, bristles, the last velocity, the clock.  Free it with :meth:`discard_state`.

        The first save switches this world's engine to a fixed order of contact pairs, for
        the rest of its life: with it and the contact caches dropped on every restore
        (:meth:`restore_state`), every restore of a saved world steps the same, bit for bit.
        A world that is never saved keeps the engine's default order."""
        if not self._exact_restore:
            self._exact_restore = True
            p.setPhysicsEngineParameter(deterministicOverlappingPairs=1, physicsClientId=self.client)
        return WorldState(bullet_id=p.saveState(physicsClientId=self.client), python=self._python_state())

    def restore_state(self, state: WorldState) -> None:
        """Go back to a :meth:`save_state` of this world (the same course and robot)."""
        p.restoreState(stateId=state.bullet_id, physicsClientId=self.client)
        self._drop_contact_caches()
        self._set_python_state(state.python)

    def discard_state(self, state: WorldState) -> None:
        p.removeState(state.bullet_id, physicsClientId=self.client)

    def copy_state_from(self, other: "TrackedRobotSim") -> None:
        """Take ``other``'s world as it stands, to step on from there in this one: the same
        course and dynamics (rebuilt here when they differ), the robot's pose, velocities and
        joint states, and the Python side.  ``other`` is only read: its engine keeps its
        contact caches, so the episode it drives goes on exactly as if never copied.  This
        world starts with empty caches, so its steps stay close to ``other``'s, not equal.

        (Through the body state rather than a .bullet file: pybullet caches a restored file
        by its name for the life of the process.)"""
        if self.robot is not other.robot:
            raise ValueError("copy_state_from needs a world of the same robot description")
        if self.course is not other.course or self.dynamics != other.dynamics:
            self.reset_world(other.course, other.dynamics)
        c, rid, oc, orid = self.client, self.robot_id, other.client, other.robot_id
        pos, orn = p.getBasePositionAndOrientation(orid, physicsClientId=oc)
        lin, ang = p.getBaseVelocity(orid, physicsClientId=oc)
        p.resetBasePositionAndOrientation(rid, pos, orn, physicsClientId=c)
        p.resetBaseVelocity(rid, lin, ang, physicsClientId=c)
        joints = range(p.getNumJoints(orid, physicsClientId=oc))
        for j, (q, qd, *_) in zip(joints, p.getJointStates(orid, joints, physicsClientId=oc)):
            p.resetJointState(rid, j, q, qd, physicsClientId=c)
        self._drop_contact_caches()
        self._set_python_state(other._python_state())

    def _python_state(self) -> tuple:
        return (
            list(self._track_cmd), list(self._track_vel), list(self._track_pos), self._prev_lin_vel, self._lin_vel,
            self.time, self._torque_limit, list(self._flipper_force), self.traction.state(),
        )

    def _set_python_state(self, state: tuple) -> None:
        cmd, vel, pos, prev_lin, lin, t, limit, force, traction = state
        self._track_cmd[:], self._track_vel[:], self._track_pos[:] = cmd, vel, pos
        self._prev_lin_vel, self._lin_vel, self.time = prev_lin, lin, t
        self._torque_limit, self._flipper_force = limit, list(force)
        self.traction.restore(traction)

    def _drop_contact_caches(self) -> None:
        # A restored state has no contact manifolds (whose cached impulses warm-start the
        # solver) but the engine keeps the stale ones: re-adding the terrain to the
        # broadphase drops them, so that every restore, the first as well, starts from the
        # same (empty) caches.
        for tid in self.terrain_ids:
            p.setCollisionFilterGroupMask(tid, -1, TERRAIN_GROUP, ROBOT_GROUP | TERRAIN_GROUP, physicsClientId=self.client)

    @property
    def linear_acceleration(self) -> np.ndarray:
        """World-frame acceleration of the base over the last physics step."""
        return (np.asarray(self._lin_vel) - np.asarray(self._prev_lin_vel)) / self.dt

    # -- state --------------------------------------------------------------
    def true_state(self) -> TrueState:
        c, rid = self.client, self.robot_id
        pos, orn = p.getBasePositionAndOrientation(rid, physicsClientId=c)
        lin, ang = p.getBaseVelocity(rid, physicsClientId=c)
        js = p.getJointStates(rid, self.flipper_joints, physicsClientId=c)
        return TrueState(
            position=np.asarray(pos),
            orientation=np.asarray(orn),
            rpy=np.asarray(p.getEulerFromQuaternion(orn)),
            linear_velocity=np.asarray(lin),
            angular_velocity=np.asarray(ang),
            flipper_position=np.array([s[0] for s in js]),
            flipper_velocity=np.array([s[1] for s in js]),
            flipper_torque=np.array([s[3] for s in js]),
            track_velocity=np.array(self._track_vel),
            track_position=np.array(self._track_pos),
            track_torque=self.traction.last_belt_force * self.robot.track.wheel_radius,
        )

    def base_frame_position(self) -> np.ndarray:
        """World position of the URDF base frame (axle height, between the wheel axes)."""
        pos, orn = p.getBasePositionAndOrientation(self.robot_id, physicsClientId=self.client)
        rot = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        return np.asarray(pos) - rot @ self._base_inertial_pos

    def rotation(self) -> np.ndarray:
        _, orn = p.getBasePositionAndOrientation(self.robot_id, physicsClientId=self.client)
        return np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)

    def body_contacts(self) -> tuple[float, np.ndarray]:
        """The terrain's push on the body box (not belts or flippers): the sum of its normal
        forces (N) and their resultant in the robot's frame (N; +z lifts the belly, -x pushes the
        front face back), which tells a high-centred robot from one that ran into a face."""
        cts = p.getContactPoints(bodyA=self.robot_id, linkIndexA=-1, physicsClientId=self.client)
        if not cts:
            return 0.0, np.zeros(3)
        forces = np.array([ct[9] for ct in cts])
        normals = np.array([ct[7] for ct in cts], dtype=float)  # normalOnB: from the ground into the robot
        return float(forces.sum()), self.rotation().T @ (forces @ normals)

    def contact_normals(self) -> tuple[np.ndarray, np.ndarray]:
        """The robot's contacts with the terrain now: unit normals into the robot (k x 3) and normal forces (k, N).

        For diagnosing traction: where the engine's normals lean off a belt's own normal,
        the normal forces push along the belt (docs/track_model.md, "Limits").
        """
        cts = [ct for ct in p.getContactPoints(bodyA=self.robot_id, physicsClientId=self.client) if ct[9] > 0.0]
        normals = np.array([ct[7] for ct in cts], dtype=float).reshape(-1, 3)  # normalOnB: from the ground into the robot
        return normals, np.array([ct[9] for ct in cts], dtype=float)

    @property
    def total_mass(self) -> float:
        """Mass of the robot as loaded (randomised mass scale included), kg: the traction model's."""
        return self.traction.total_mass

    def raycast_heights(self, xy_world: np.ndarray, z_from: float, z_to: float) -> np.ndarray:
        """Terrain height under each (x, y) point, NaN where a ray hit nothing."""
        n = len(xy_world)
        frm = np.column_stack([xy_world, np.full(n, z_from)])
        to = np.column_stack([xy_world, np.full(n, z_to)])
        hits = p.rayTestBatch(frm.tolist(), to.tolist(), collisionFilterMask=TERRAIN_GROUP, physicsClientId=self.ray_client)
        nan = math.nan
        return np.array([h[3][2] if h[0] >= 0 else nan for h in hits])

    def render(self, width: int = 480, height: int = 320) -> np.ndarray:
        """A chase-camera RGB image (pybullet's CPU renderer)."""
        c = self.client
        pos, orn = p.getBasePositionAndOrientation(self.robot_id, physicsClientId=c)
        yaw = p.getEulerFromQuaternion(orn)[2]
        target = [pos[0] + 0.3 * math.cos(yaw), pos[1] + 0.3 * math.sin(yaw), pos[2]]
        view = p.computeViewMatrixFromYawPitchRoll(target, 2.2, math.degrees(yaw) - 60.0, -22.0, 0.0, 2)
        proj = p.computeProjectionMatrixFOV(55.0, width / height, 0.05, 30.0)
        _, _, rgb, _, _ = p.getCameraImage(width, height, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=c)
        return np.reshape(np.asarray(rgb, dtype=np.uint8), (height, width, 4))[:, :, :3].copy()

    def close(self) -> None:
        if self.client >= 0:
            for client in (self.client, self.ray_client):
                try:
                    p.disconnect(physicsClientId=client)
                except p.error:
                    pass
            self.client = self.ray_client = -1
            shutil.rmtree(self._urdf_dir, ignore_errors=True)


def _build_terrain(course: Course, client: int, visual: bool) -> list[int]:
    """The course as static bodies of compound box shapes in ``client``; their ids.

    pybullet builds at most 16 children into one compound shape (and silently
    drops the rest), so a course is split into bodies of up to 16 boxes.
    """
    ids = []
    for k in range(0, len(course.boxes), _MAX_COMPOUND):
        boxes = course.boxes[k : k + _MAX_COMPOUND]
        kw = dict(shapeTypes=[p.GEOM_BOX] * len(boxes), halfExtents=[b.half_extents for b in boxes])
        pos = [b.centre for b in boxes]
        orn = [p.getQuaternionFromEuler((0.0, b.pitch, 0.0)) for b in boxes]
        col = p.createCollisionShapeArray(collisionFramePositions=pos, collisionFrameOrientations=orn, physicsClientId=client, **kw)
        vis = -1
        if visual:
            vis = p.createVisualShapeArray(visualFramePositions=pos, visualFrameOrientations=orn, physicsClientId=client, **kw)
        tid = p.createMultiBody(0, col, vis, [0, 0, 0], physicsClientId=client)
        if visual:
            p.changeVisualShape(tid, -1, rgbaColor=[0.62, 0.60, 0.55, 1.0], physicsClientId=client)
        p.setCollisionFilterGroupMask(tid, -1, TERRAIN_GROUP, ROBOT_GROUP | TERRAIN_GROUP, physicsClientId=client)
        # Engine friction is the product of both bodies'; the robot body's value carries it.
        p.changeDynamics(tid, -1, lateralFriction=1.0, physicsClientId=client)
        ids.append(tid)
    return ids


# Corners of a box as (sx, sy, sz) sign bits (index = 4*[sx>0] + 2*[sy>0] + [sz>0])
# and its six faces, each split into two triangles.
_BOX_CORNERS = [(sx, sy, sz) for sx in (-1.0, 1.0) for sy in (-1.0, 1.0) for sz in (-1.0, 1.0)]
_BOX_FACES = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]


def _build_ray_terrain(course: Course, client: int) -> int:
    """The course as one static triangle mesh in ``client`` (the heightmap's ray
    client); its id.

    Bullet tests a ray against a box shape with a general convex cast (~1e-7 m
    off on a face, up to 1 mm within a few mm of a tilted box's corner) and
    against a mesh with exact ray-triangle tests over a BVH, in less time.  The
    mesh's heights are the boxes' exact surface heights (tested).
    """
    vertices: list[list[float]] = []
    indices: list[int] = []
    for b in course.boxes:
        rot = np.array(p.getMatrixFromQuaternion(p.getQuaternionFromEuler((0.0, b.pitch, 0.0)))).reshape(3, 3)
        base = len(vertices)
        half = np.asarray(b.half_extents)
        vertices += [(np.asarray(b.centre) + rot @ (half * corner)).tolist() for corner in _BOX_CORNERS]
        for a, b1, c1, d in _BOX_FACES:
            indices += [base + a, base + b1, base + c1, base + a, base + c1, base + d]
    col = create_mesh_shape(vertices, indices, client)  # pybullet's own call keeps the lists alive (sim/bullet_mesh.py)
    tid = p.createMultiBody(0, col, -1, [0, 0, 0], physicsClientId=client)
    p.setCollisionFilterGroupMask(tid, -1, TERRAIN_GROUP, ROBOT_GROUP | TERRAIN_GROUP, physicsClientId=client)
    return tid
