"""The simulator behind the virtual CAN devices.

SimPlant implements the hardware layer's Plant interface with the pybullet
world: each drive's position, velocity and torque and the IMU's readings come
from the simulated robot, and the set-points the drives receive move it.
SimPerception hands the simulator's heightmap to the controller through the
hardware layer's PerceptionSource interface, as a real robot's mapping
pipeline would.  It joins the two layers here, in integration: neither the
simulator nor the hardware layer imports this module, nor each other.

A SimPlant builds its course, randomisation and start pose through
FlipperEnv.reset with the same seed as a simulator-only evaluation, so the two
can be compared episode by episode.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from ..hardware.perception import PerceptionSource
from ..hardware.virtual.plant import Plant, PlantCommand
from ..onboard.state import SensorReading
from ..sim.env import FlipperEnv


class SimPlant(Plant):
    """pybullet physics as the plant of the virtual robot."""

    def __init__(self, terrain: str = "mixed", difficulty: float | tuple[float, float] = (0.0, 1.0), seed: int = 0, config: dict | None = None, randomize: bool | None = None) -> None:
        d = (difficulty, difficulty) if isinstance(difficulty, (int, float)) else tuple(difficulty)
        self.env = FlipperEnv(config=config or {}, terrain=terrain, difficulty=d, randomize=randomize)
        self.seed = seed
        self.world = self.env.world
        self.physics_dt = self.env.physics_dt
        self._time_debt = 0.0
        self._queue: deque = deque()
        self.time = 0.0
        self.keep_open = False  # set to replay or inspect the world after the run
        self.reset()

    # -- Plant ------------------------------------------------------------------
    def reset(self, flipper_position: np.ndarray | None = None) -> SensorReading:
        """A fresh episode for ``self.seed``: course, randomisation, start pose.

        The start pose is the one FlipperEnv.reset draws for this seed (so a
        simulator-only run with the same seed starts identically);
        ``flipper_position`` overrides the flipper angles.
        """
        _, info = self.env.reset(seed=self.seed)
        self.info = info
        if flipper_position is not None:
            self.world.reset_robot(np.asarray(flipper_position, dtype=float))
        st = self.world.true_state()
        self.start_x = float(st.position[0])
        self._best_x, self._last_progress, self.time = self.start_x, 0.0, 0.0
        self.episode_start = 0.0
        self._time_debt = 0.0
        self._queue.clear()
        # The deploy loop already delays new targets by one cycle (the policy runs after
        # the RPDOs are written); the plant adds only the rest of the sampled latency, so
        # both paths see the same total.
        self._latency_steps = max(0, int(round(self.env.sample.latency / self.physics_dt)) - 1)
        self.command = PlantCommand(flipper_position=st.flipper_position.copy())
        self.trace: list[dict] = []
        self._tipped = False
        return self.read()

    def apply(self, command: PlantCommand) -> None:
        # Actuation latency (a randomisation term; the shifted plant has 60 ms)
        # acts behind the drives, as a slow motor controller would.
        self._queue.append((self._latency_steps, command))

    def step(self, dt: float) -> None:
        self._time_debt += dt
        w = self.world
        while self._time_debt >= 0.5 * self.physics_dt:
            self._time_debt -= self.physics_dt
            q = self._queue
            for i in range(len(q)):
                q[i] = (q[i][0] - 1, q[i][1])
            while q and q[0][0] < 0:
                self.command = q.popleft()[1]
            c = self.command
            limit = np.asarray(c.flipper_torque_limit, dtype=float) * self.env.sample.compliance_scale
            w.set_flipper_setpoints(c.flipper_position.tolist(), c.flipper_velocity.tolist(), limit.tolist())
            w.set_track_speeds(float(c.track_velocity[0]), float(c.track_velocity[1]))
            w.step()
            self.time += self.physics_dt
        self._bookkeeping()

    def read(self) -> SensorReading:
        return self.env.sensors.read(self.env.np_random)

    def close(self) -> None:
        if not self.keep_open:  # the virtual robot closes its plant when it stops
            self.env.close()

    def release(self) -> None:
        """Close the simulator even if ``keep_open`` kept it alive past the run."""
        self.env.close()

    # -- ground truth for evaluation ------------------------------------------------
    def _bookkeeping(self) -> None:
        st = self.world.true_state()
        x = float(st.position[0])
        if x > self._best_x + 0.05:
            self._best_x, self._last_progress = x, self.time
        task = self.env.config.task
        roll, pitch = float(st.rpy[0]), float(st.rpy[1])
        up = float(self.world.rotation()[2, 2])
        if abs(roll) > task.tip_roll or abs(pitch) > task.tip_pitch or up < 0.0:
            self._tipped = True
        self.last_state = st

    def begin_episode(self) -> None:
        """Start the episode clock now (after the controller's bring-up)."""
        self.episode_start = self.time
        self._last_progress = self.time
        self._best_x = float(self.world.true_state().position[0])

    def status(self) -> dict:
        """Where the episode stands, judged exactly as FlipperEnv judges it."""
        st = self.last_state if hasattr(self, "last_state") else self.world.true_state()
        x = float(st.position[0])
        goal = x >= self.env.course.goal_x
        stuck = (self.time - self._last_progress) > self.env.config.task.stuck_seconds
        return {
            "x": x,
            "time": self.time - self.episode_start,
            "goal_reached": bool(goal),
            "tipped": self._tipped,
            "stuck": bool(stuck),
            "done": bool(goal or self._tipped or stuck),
            "roll": float(st.rpy[0]),
            "pitch": float(st.rpy[1]),
            "flipper_position": st.flipper_position.copy(),
            "goal_x": self.env.course.goal_x,
            "terrain": self.env.course.name,
            "difficulty": self.info["difficulty"],
            "speed_command": self.info["speed_command"],
        }


def status_with_pose(plant: SimPlant) -> dict:
    """SimPlant.status plus the base frame's pose in the world (``base_position``, and
    ``base_orientation`` as a quaternion x, y, z, w): what the virtual robot process
    publishes, so that the controller's side can draw the robot."""
    import pybullet as pb

    w = plant.world
    _, orn = pb.getBasePositionAndOrientation(w.robot_id, physicsClientId=w.client)
    return plant.status() | {"base_position": [float(v) for v in w.base_frame_position()], "base_orientation": [float(v) for v in orn]}


class SimPerception(PerceptionSource):
    """The simulator's heightmap, refreshed at the mapping rate of the sensor config."""

    def __init__(self, plant: SimPlant) -> None:
        self.plant = plant
        self.period = 1.0 / plant.env.config.sensors.heightmap_hz
        self._map: np.ndarray | None = None
        self._at = -1e9

    def heightmap(self) -> np.ndarray | None:
        t = self.plant.time
        if self._map is None or t - self._at >= self.period - 1e-9:
            self._map = self.plant.env.sensors.heightmap(self.plant.env.np_random)
            self._at = t
        return self._map


class PoseRecorder:
    """The simulated robot's pose every ``every`` s of plant time, for a video rendered
    afterwards (integration.virtual_demo replays it): base position and orientation,
    flipper angles; written as JSON."""

    def __init__(self, plant: SimPlant, every: float = 0.1) -> None:
        self.plant, self.every = plant, every
        self.poses: list[tuple[list[float], list[float], list[float]]] = []
        self._next = 0.0

    def tick(self) -> None:
        import pybullet as pb

        if self.plant.time + 1e-9 < self._next:
            return
        self._next = self.plant.time + self.every
        w = self.plant.world
        pos, orn = pb.getBasePositionAndOrientation(w.robot_id, physicsClientId=w.client)
        joints = [s[0] for s in pb.getJointStates(w.robot_id, w.flipper_joints, physicsClientId=w.client)]
        self.poses.append((list(pos), list(orn), [float(q) for q in joints]))

    def write(self, path) -> None:
        import json
        from pathlib import Path

        Path(path).write_text(json.dumps({"every_s": self.every, "poses": self.poses}))
