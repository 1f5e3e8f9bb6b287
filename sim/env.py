"""Gymnasium environment: the operator drives, the policy moves the flippers.

One control step (20 Hz by default) runs the same pipeline as the robot:
action -> flipper command (onboard.ActionMapping) -> actuation latency ->
jerk-limited set-points (onboard.FlipperTrajectory) at the physics rate ->
physics -> raw sensors -> filters (onboard.StateEstimator) -> observation
(onboard.ObservationBuilder).  The forward speed is the task's, as an operator
would command it, with a heading hold on the IMU yaw.

The reward returned here is simple progress; policies/learning/rewards.py wraps the
environment with the named, weighted reward terms, reading the quantities
this environment reports in ``info``.
"""

from __future__ import annotations

import copy
import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from ..onboard import (
    ActionMapping,
    FlipperTrajectory,
    HeightmapSpec,
    ObservationBuilder,
    StateEstimator,
)
from ..onboard.operator import HeadingHoldOperator
from .config import ConfigError, EnvConfig
from .randomization import EpisodeSample, sample_episode
from .sensors import SimSensors
from .terrain import Course, build_course
from .world import TrackedRobotSim, WorldState

INITIAL_FLIPPERS = (-0.2, 0.6)  # rad, range of the flipper angles an episode starts with
# What a step changes besides the world, the profile, the filters and the random stream
# (copied one level deep: the values are numbers, arrays, a deque of tuples, and readings
# that a step replaces rather than changes).
_STEP_FIELDS = (
    "_pending", "_physics_step", "_torque_limit", "_prev_action", "_step_count", "_best_x", "_last_progress_time", "_x",
    "_heightmap", "estimate", "_reading",
)


@dataclass(frozen=True)
class EnvState:
    """A saved episode (FlipperEnv.save_state)."""

    world: WorldState
    trajectory: tuple
    estimator: StateEstimator
    rng: dict
    fields: dict[str, Any]


class FlipperEnv(gym.Env):
    """Flipper control on a course of the configured terrain family."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        config: EnvConfig | dict | None = None,
        render_mode: str | None = None,
        terrain: str | None = None,
        difficulty: tuple[float, float] | float | None = None,
        blind: bool | None = None,
        randomize: bool | None = None,
    ) -> None:
        if isinstance(config, EnvConfig):
            cfg = config
        else:
            cfg = EnvConfig.from_dict(config or {})
        over: dict[str, Any] = {}
        if terrain is not None:
            over.setdefault("terrain", {})["family"] = terrain
        if difficulty is not None:
            d = (difficulty, difficulty) if isinstance(difficulty, (int, float)) else tuple(difficulty)
            over.setdefault("terrain", {})["difficulty"] = d
        if blind is not None:
            over["blind"] = bool(blind)
        if randomize is not None:
            over["randomization"] = {"enabled": bool(randomize)}
        self.config = cfg = EnvConfig.from_dict(over, base=cfg) if over else cfg.validate()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        self.metadata = dict(self.metadata, render_fps=int(cfg.physics.control_hz))

        self.robot = cfg.robot
        self.world = TrackedRobotSim(cfg.robot, cfg.physics, cfg.traction)
        self.sensors = SimSensors(self.world, cfg.sensors)
        self.mapping = ActionMapping(cfg.robot)
        hm: HeightmapSpec | None = None if cfg.blind else cfg.sensors.heightmap
        self.builder = ObservationBuilder(cfg.robot, hm, self.mapping.size)
        self.control_dt = 1.0 / cfg.physics.control_hz
        self.physics_dt = 1.0 / cfg.physics.physics_hz
        self.trajectory = FlipperTrajectory(self.physics_dt, cfg.robot)
        self.estimator = StateEstimator(self.control_dt, cfg.robot)

        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(self.mapping.size,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(self.builder.size,), dtype=np.float32)

        self.course: Course | None = None
        self.sample = EpisodeSample()
        self.operator = HeadingHoldOperator(0.25, cfg.task.heading_gain, robot=cfg.robot)
        self._pending: deque = deque()
        self._physics_step = 0
        self._torque_limit = cfg.robot.flipper.max_torque
        self._prev_action = np.zeros(self.mapping.size, dtype=np.float32)
        self._step_count = 0
        self._heightmap: np.ndarray | None = None
        self._heightmap_every = max(1, int(round(cfg.physics.control_hz / cfg.sensors.heightmap_hz)))

    # -- gymnasium API ----------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Options: ``terrain``, ``difficulty``, ``difficulty_range``, ``speed``, ``flippers``
        (four start angles, rad, FLIPPER_NAMES order) override the draws; ``noise_seed``
        keeps the seed's course, dynamics and start but gives the sensor noise and timing
        jitter a stream of their own (the same episode, re-run as another robot's sensors
        would see it)."""
        super().reset(seed=seed)
        rng = self.np_random
        cfg = self.config
        options = options or {}
        self.sample = sample_episode(cfg.randomization, cfg.sensors, rng)
        lo, hi = options.get("difficulty_range", cfg.terrain.difficulty)
        difficulty = float(options["difficulty"]) if "difficulty" in options else float(rng.uniform(lo, hi))
        family = options.get("terrain", cfg.terrain.family)
        course = build_course(family, difficulty, rng, cfg.terrain, self.sample.terrain_scale)
        self.course = course
        self.world.reset_world(course, self.sample.dynamics)
        flippers = rng.uniform(*INITIAL_FLIPPERS, size=4)  # (drawn even when overridden: the stream stays the same)
        if "flippers" in options:
            flippers = np.asarray(options["flippers"], dtype=float).reshape(4)
        self.world.reset_robot(flippers)
        self.sensors.noise = self.sample.noise
        speed = float(options.get("speed", rng.uniform(*cfg.task.speed)))
        if "noise_seed" in options:
            self.np_random = rng = np.random.default_rng(int(options["noise_seed"]))
        self.operator = HeadingHoldOperator(speed, cfg.task.heading_gain, robot=self.robot)

        st = self.world.true_state()
        self.trajectory.reset(st.flipper_position)
        reading = self.sensors.read(rng, st)
        self.estimate = self.estimator.reset(reading)
        self._reading = reading
        self._pending.clear()
        self._physics_step = 0
        self._torque_limit = self.robot.flipper.max_torque
        self._prev_action = self.mapping.to_action(np.clip(st.flipper_position, self.mapping.spec.target_low, self.mapping.spec.target_high), self._torque_limit)
        self._step_count = 0
        self._best_x = float(st.position[0])
        self._last_progress_time = 0.0
        self._x = float(st.position[0])
        self._latency_steps = int(round(self.sample.latency / self.physics_dt))
        self._heightmap = None
        obs = self._observe(st)
        info = {
            "terrain": course.name,
            "difficulty": difficulty,
            "speed_command": speed,
            "goal_x": course.goal_x,
            "x": float(st.position[0]),
            "randomization": dict(self.sample.values),
        }
        return obs, info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        a = np.asarray(action, dtype=np.float32).reshape(-1)
        invalid = a.shape != (self.mapping.size,) or not np.all(np.isfinite(a))
        if a.shape != (self.mapping.size,):
            raise ValueError(f"action must have shape ({self.mapping.size},), got {np.shape(action)}")
        if invalid:
            a = self._prev_action.copy()  # as on the robot: a non-finite action is replaced by a hold
        cmd = self.mapping.to_command(a)
        torque = min(cmd.torque_limit * self.sample.compliance_scale, self.robot.flipper.max_torque)
        self._pending.append((self._physics_step + self._latency_steps, cmd.targets, torque))

        rng = self.np_random
        n = self.config.physics.substeps
        if self.sample.control_jitter > 0 and rng.random() < self.sample.control_jitter:
            n = max(1, n + (1 if rng.random() < 0.5 else -1))
        left, right = self.operator.track_speeds(float(self._reading.orientation_rpy[2]))
        self.world.set_track_speeds(left, right)
        energy = 0.0
        world, traj = self.world, self.trajectory
        for _ in range(n):
            self._apply_due_commands()
            pos, vel = traj.step()
            world.set_flipper_setpoints(pos, vel, self._torque_limit)
            world.step()
            self._physics_step += 1
        st = world.true_state()
        energy = float(np.abs(st.flipper_torque * st.flipper_velocity).sum()) * n * self.physics_dt
        body_force, body_push = world.body_contacts()
        self._step_count += 1

        self._reading = self.sensors.read(rng, st)
        self.estimate = self.estimator.update(self._reading)
        effort = float(np.abs(a[:4] - self._prev_action[:4]).sum())
        self._prev_action = a.copy()
        obs = self._observe(st)

        x = float(st.position[0])
        progress = x - self._x
        self._x = x
        t = self._step_count * self.control_dt
        if x > self._best_x + 0.05:
            self._best_x = x
            self._last_progress_time = t
        roll, pitch = float(st.rpy[0]), float(st.rpy[1])
        task = self.config.task
        # Upside down also counts, whatever the Euler angles say.
        rot = world.rotation()
        up_z = float(rot[2, 2])
        tipped = abs(roll) > task.tip_roll or abs(pitch) > task.tip_pitch or up_z < 0.0
        goal = x >= self.course.goal_x
        stuck = (t - self._last_progress_time) > task.stuck_seconds
        terminated = bool(tipped or goal or stuck)
        reward = 10.0 * progress + (10.0 if goal else 0.0) - (10.0 if tipped else 0.0)
        body_rates = rot.T @ st.angular_velocity
        info = {
            "x": x,
            "progress": progress,
            "goal_reached": bool(goal),
            "tipped": bool(tipped),
            "stuck": bool(stuck),
            "roll": roll,
            "pitch": pitch,
            "roll_rate": float(body_rates[0]),
            "pitch_rate": float(body_rates[1]),
            "body_contact_force": body_force,
            "body_contact_push": body_push,  # the same contacts' resultant, robot frame (N)
            "body_collision": body_force > 1.0,
            "flipper_effort": effort,
            "flipper_torque": float(np.abs(st.flipper_torque).sum() / (4 * self.robot.flipper.max_torque)),
            "flipper_energy": energy,
            "flipper_position": st.flipper_position.copy(),
            "torque_limit": self._torque_limit,
            "invalid_action": bool(invalid),
            "time": t,
            "goal_x": self.course.goal_x,
            # Read by stable-baselines3's Monitor at the end of an episode, which may be a
            # truncation by the TimeLimit wrapper: so it is in every step's info.
            "is_success": bool(goal),
        }
        return obs, reward, terminated, False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode == "rgb_array":
            return self.world.render()
        return None

    def close(self) -> None:
        self.world.close()

    @property
    def step_count(self) -> int:
        """Control steps since the episode's reset."""
        return self._step_count

    @property
    def robot_x(self) -> float:
        """The robot's position along the course (m), as of the last step: what progress is measured on."""
        return self._x

    # -- saving and going back (for planners that try actions in this simulator) --
    def save_state(self) -> EnvState:
        """Everything a step reads or changes: the world (engine and belts), the pending
        commands, the set-point profile, the filters, the episode's clocks and counters, and
        the random stream.  :meth:`restore_state` goes back to it (any number of times);
        :meth:`discard_state` frees the engine's copy."""
        return EnvState(
            world=self.world.save_state(),
            trajectory=self.trajectory.state(),
            estimator=copy.deepcopy(self.estimator, {id(self.robot): self.robot}),
            rng=copy.deepcopy(self.np_random.bit_generator.state),
            fields={name: copy.copy(getattr(self, name)) for name in _STEP_FIELDS},
        )

    def restore_state(self, state: EnvState) -> None:
        """Go back to a :meth:`save_state` of this episode: the steps that follow are, bit for
        bit, those that followed every other restore of it."""
        self.world.restore_state(state.world)
        self._take_step_state(state.trajectory, state.estimator, state.rng, state.fields, self.robot)

    def discard_state(self, state: EnvState) -> None:
        """Free the engine's copy of a :meth:`save_state` (the state cannot be restored after)."""
        self.world.discard_state(state.world)

    def continue_from(self, other: "FlipperEnv") -> None:
        """Make this env's episode ``other``'s, as it stands now: its course, dynamics,
        sensor noise and operator, its world (TrackedRobotSim.copy_state_from), the profile,
        the filters, the random stream and the counters.  ``other`` is only read, so a planner
        can try actions here while ``other`` drives on untouched.  Both envs must share a config."""
        if other.config != self.config:
            raise ValueError("continue_from needs an env of the same config")
        self.world.copy_state_from(other.world)
        self.course, self.sample = other.course, other.sample
        self.sensors.noise = other.sensors.noise
        self.operator = copy.copy(other.operator)
        self._latency_steps = other._latency_steps
        self._take_step_state(other.trajectory.state(), other.estimator, other.np_random.bit_generator.state,
                              {name: getattr(other, name) for name in _STEP_FIELDS}, other.robot)

    # -- internals ------------------------------------------------------------
    def _take_step_state(self, trajectory: tuple, estimator: StateEstimator, rng: dict, fields: dict[str, Any], robot) -> None:
        # Copies, so that the source (a saved state, another env) stays as it was; ``robot`` is
        # the estimator's, which this env's own replaces in the copy.
        self.trajectory.restore(trajectory)
        self.estimator = copy.deepcopy(estimator, {id(robot): self.robot})
        self.np_random.bit_generator.state = copy.deepcopy(rng)
        for name, value in fields.items():
            setattr(self, name, copy.copy(value))

    def _apply_due_commands(self) -> None:
        # Each queued command carries the physics step at which its latency has passed.
        q = self._pending
        while q and q[0][0] <= self._physics_step:
            _, targets, torque = q.popleft()
            self.trajectory.set_target(targets)
            self._torque_limit = torque

    def _observe(self, st) -> np.ndarray:
        hm = None
        if not self.builder.blind:
            if self._step_count % self._heightmap_every == 0 or self._heightmap is None:
                self._heightmap = self.sensors.heightmap(self.np_random, st)
            hm = self._heightmap
        return self.builder.build(self.estimate, self.operator.speed, self._prev_action, hm)
