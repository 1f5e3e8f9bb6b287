"""Typed simulator configuration, grouped by concern (Isaac Lab's configclass habit).

Every default lives here once.  ``EnvConfig.from_dict`` builds a config from
plain data (a TOML file, command-line overrides, gymnasium kwargs) and stops
with a ConfigError naming the field and its allowed values on any bad input.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from ..onboard.config import CONTROL_HZ, CYCLE_HZ
from ..onboard.observation import HeightmapSpec
from ..robot import DEFAULT_ROBOT, RobotDescription, RobotDescriptionError

TERRAIN_FAMILIES = (
    "flat",
    "step_up",
    "step_down",
    "stairs_up",
    "stairs_down",
    "pallet",
    "ramp",
    "trench",
    "rough",
    "mixed",
)


class ConfigError(ValueError):
    """A configuration value is invalid; the message names the field and what is allowed."""


def _check_range(name: str, value: Any, low: float | None = None, high: float | None = None) -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise ConfigError(f"{name} must be a finite number, got {value!r}")
    if low is not None and value < low:
        raise ConfigError(f"{name} must be >= {low}, got {value!r}")
    if high is not None and value > high:
        raise ConfigError(f"{name} must be <= {high}, got {value!r}")


def _check_interval(name: str, value: Any, low: float | None = None, high: float | None = None) -> None:
    if not isinstance(value, (tuple, list)) or len(value) != 2:
        raise ConfigError(f"{name} must be a [low, high] pair, got {value!r}")
    _check_range(f"{name}[0]", value[0], low, high)
    _check_range(f"{name}[1]", value[1], low, high)
    if value[0] > value[1]:
        raise ConfigError(f"{name} must have low <= high, got {list(value)}")


@dataclass
class PhysicsConfig:
    # Set-points are generated once per physics step, as once per bus cycle on the robot.
    physics_hz: float = CYCLE_HZ
    control_hz: float = CONTROL_HZ
    solver_iterations: int = 10
    gravity: float = 9.81

    def validate(self) -> None:
        _check_range("physics.physics_hz", self.physics_hz, 10.0, 2000.0)
        _check_range("physics.control_hz", self.control_hz, 1.0, self.physics_hz)
        ratio = self.physics_hz / self.control_hz
        if abs(ratio - round(ratio)) > 1e-6:
            raise ConfigError(
                f"physics.physics_hz ({self.physics_hz}) must be an integer multiple of physics.control_hz ({self.control_hz})"
            )
        _check_range("physics.solver_iterations", self.solver_iterations, 1, 500)
        _check_range("physics.gravity", self.gravity, 0.0, 50.0)

    @property
    def substeps(self) -> int:
        return int(round(self.physics_hz / self.control_hz))


@dataclass
class TractionConfig:
    """Belt contact model (sim.tracks); the randomisation terms scale these."""

    mu_long: float = 0.95
    mu_lat: float = 0.5
    damping_ratio: float = 0.5
    bristle_hz: float = 4.0
    terrain_friction: float = 0.8  # bullet friction of the terrain against the body
    # Main-track contacts on a flat run take the track's normal (sim.tracks.TractionParams says why);
    # off: every shipped policy and figure was measured without it.
    flat_belt_normals: bool = False

    def validate(self) -> None:
        _check_range("traction.mu_long", self.mu_long, 0.0, 3.0)
        _check_range("traction.mu_lat", self.mu_lat, 0.0, 3.0)
        _check_range("traction.damping_ratio", self.damping_ratio, 0.0, 1.0)
        _check_range("traction.bristle_hz", self.bristle_hz, 0.1, 10.0)
        _check_range("traction.terrain_friction", self.terrain_friction, 0.0, 3.0)
        if not isinstance(self.flat_belt_normals, bool):
            raise ConfigError(f"traction.flat_belt_normals must be true or false, got {self.flat_belt_normals!r}")


@dataclass
class TerrainConfig:
    family: str = "mixed"
    difficulty: tuple[float, float] = (0.0, 1.0)  # sampled uniformly per episode
    mixed_segments: int = 2  # sub-terrains in a mixed course
    # Every family with an obstacle (all but flat and mixed itself). Each segment picks an
    # entry uniformly, so a family listed twice is drawn twice as often.
    mixed_families: tuple[str, ...] = tuple(f for f in TERRAIN_FAMILIES if f not in ("flat", "mixed"))
    width: float = 3.0  # m across the course

    def validate(self) -> None:
        if self.family not in TERRAIN_FAMILIES:
            raise ConfigError(f"terrain.family must be one of {', '.join(TERRAIN_FAMILIES)}; got {self.family!r}")
        _check_interval("terrain.difficulty", self.difficulty, 0.0, 1.0)
        _check_range("terrain.mixed_segments", self.mixed_segments, 1, 8)
        for fam in self.mixed_families:
            if fam not in TERRAIN_FAMILIES or fam == "mixed":
                allowed = ", ".join(f for f in TERRAIN_FAMILIES if f != "mixed")
                raise ConfigError(f"terrain.mixed_families entries must be among {allowed}; got {fam!r}")
        _check_range("terrain.width", self.width, 1.0, 20.0)


@dataclass
class SensorConfig:
    """Sensor noise at nominal (randomisation scales it per episode)."""

    gyro_noise: float = 0.01  # rad/s std
    gyro_bias: float = 0.01  # rad/s, max |bias| per axis
    accel_noise: float = 0.1  # m/s^2 std
    accel_bias: float = 0.1  # m/s^2 max |bias|
    orientation_noise: float = 0.005  # rad std of the IMU's own orientation output
    flipper_encoder_noise: float = 0.002  # rad std
    torque_noise: float = 1.0  # N m std (from motor current)
    track_speed_noise: float = 0.005  # m/s std
    heightmap_noise: float = 0.01  # m std per cell
    heightmap_dropout: float = 0.02  # probability a cell is missing
    # A mapping pipeline (lidar + elevation map) refreshes at a lower rate than the
    # control loop; the policy sees the latest map in between, as on the robot.
    heightmap_hz: float = 10.0
    heightmap: HeightmapSpec = field(default_factory=HeightmapSpec)

    def validate(self) -> None:
        for f in dataclasses.fields(self):
            if f.name in ("heightmap",):
                continue
            _check_range(f"sensors.{f.name}", getattr(self, f.name), 0.0)
        _check_range("sensors.heightmap_dropout", self.heightmap_dropout, 0.0, 1.0)
        _check_range("sensors.heightmap_hz", self.heightmap_hz, 0.1)
        hm = self.heightmap
        for name in ("length", "width", "resolution"):
            _check_range(f"sensors.heightmap.{name}", getattr(hm, name), 1e-3)
        if hm.resolution > min(hm.length, hm.width):
            raise ConfigError("sensors.heightmap.resolution must not exceed its length or width")


# Randomisation terms, each a named range applied by sim.randomization.  A
# range [1, 1] (for scales) or [0, 0] (for offsets) switches a term off.
DEFAULT_RANDOMIZATION: dict[str, tuple[float, float]] = {
    "mass": (0.9, 1.1),  # scale of every link mass (Tan et al. use 0.8-1.2)
    "com": (-0.03, 0.03),  # m, body centre-of-mass offset along x and y
    "inertia": (0.7, 1.3),  # scale of every link inertia
    "ground_friction": (0.9, 1.15),  # scale of belt and terrain friction
    "track_traction": (0.95, 1.05),  # extra scale of the belt's friction along the belt
    "flipper_strength": (0.8, 1.2),  # scale of the torque the flipper motors reach
    "compliance": (0.9, 1.1),  # scale of the commanded flipper torque limit
    "latency": (0.01, 0.04),  # s, actuation latency (the deploy loop adds one 10 ms cycle: never less)
    "control_jitter": (0.0, 0.1),  # probability a control period is one physics step longer or shorter
    "imu_noise": (0.5, 1.5),  # scale of IMU white noise
    "imu_bias": (0.0, 1.0),  # scale of the IMU bias drawn per episode
    "encoder_noise": (0.5, 1.5),  # scale of encoder and torque noise
    "heightmap_noise": (0.5, 2.0),  # scale of heightmap noise
    "heightmap_dropout": (0.0, 3.0),  # scale of the heightmap dropout probability
    "terrain": (0.9, 1.1),  # scale of obstacle dimensions around the sampled difficulty
}


@dataclass
class RandomizationConfig:
    enabled: bool = True
    terms: dict[str, tuple[float, float]] = field(default_factory=lambda: dict(DEFAULT_RANDOMIZATION))

    def validate(self) -> None:
        for name, rng in self.terms.items():
            if name not in DEFAULT_RANDOMIZATION:
                raise ConfigError(
                    f"randomization.terms has unknown term {name!r}; allowed: {', '.join(DEFAULT_RANDOMIZATION)}"
                )
            _check_interval(f"randomization.terms.{name}", rng)
            if name in ("mass", "inertia", "ground_friction", "track_traction", "flipper_strength", "compliance") and rng[0] <= 0:
                raise ConfigError(f"randomization.terms.{name} is a scale and must be > 0, got {list(rng)}")
            if name in ("latency", "control_jitter", "imu_noise", "imu_bias", "encoder_noise", "heightmap_noise", "heightmap_dropout") and rng[0] < 0:
                raise ConfigError(f"randomization.terms.{name} must be >= 0, got {list(rng)}")
            if name == "control_jitter" and rng[1] > 1:
                raise ConfigError(f"randomization.terms.control_jitter is a probability in [0, 1], got {list(rng)}")


@dataclass
class TaskConfig:
    """What the operator asks for and when an episode ends."""

    speed: tuple[float, float] = (0.2, 0.3)  # m/s forward speed command, drawn per episode
    heading_gain: float = 2.0  # operator keeps the heading: yaw-rate command per rad of error
    tip_roll: float = math.radians(60.0)  # |roll| beyond this is a tip-over
    tip_pitch: float = math.radians(65.0)
    stuck_seconds: float = 8.0  # no 5 cm of progress for this long ends the episode
    episode_seconds: float = 60.0

    def validate(self) -> None:
        _check_interval("task.speed", self.speed, 0.0, DEFAULT_ROBOT.track.max_speed)
        _check_range("task.heading_gain", self.heading_gain, 0.0, 20.0)
        _check_range("task.tip_roll", self.tip_roll, 0.1, math.pi)
        _check_range("task.tip_pitch", self.tip_pitch, 0.1, math.pi)
        _check_range("task.stuck_seconds", self.stuck_seconds, 0.5)
        _check_range("task.episode_seconds", self.episode_seconds, 1.0)


@dataclass
class EnvConfig:
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    traction: TractionConfig = field(default_factory=TractionConfig)
    terrain: TerrainConfig = field(default_factory=TerrainConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    task: TaskConfig = field(default_factory=TaskConfig)
    blind: bool = False  # proprioception only: no heightmap in the observation
    robot: RobotDescription = field(default_factory=lambda: DEFAULT_ROBOT)

    def validate(self) -> "EnvConfig":
        self.physics.validate()
        self.traction.validate()
        self.terrain.validate()
        self.sensors.validate()
        self.randomization.validate()
        self.task.validate()
        return self

    # -- plain data in and out ------------------------------------------------
    @classmethod
    def from_dict(cls, data: dict | None = None, base: "EnvConfig | None" = None) -> "EnvConfig":
        """A config from nested plain data, starting from ``base`` (defaults if None)."""
        cfg = dataclasses.replace(base) if base is not None else cls()
        cfg = _merge(cfg, data or {}, "")
        return cfg.validate()

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def with_overrides(self, **sections: dict) -> "EnvConfig":
        return EnvConfig.from_dict(sections, base=self)


def _merge(obj: Any, data: dict, prefix: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix.rstrip('.') or 'config'} must be a table/dict, got {data!r}")
    names = {f.name: f for f in dataclasses.fields(obj)}
    changes = {}
    for key, value in data.items():
        if key not in names:
            allowed = ", ".join(names)
            raise ConfigError(f"unknown config field {prefix}{key!r}; allowed: {allowed}")
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current) and isinstance(value, dict):
            changes[key] = _merge(dataclasses.replace(current), value, f"{prefix}{key}.")
        elif key == "terms" and isinstance(value, dict):
            merged = dict(current)
            for term, rng in value.items():
                merged[term] = tuple(rng) if isinstance(rng, (list, tuple)) else rng
            changes[key] = merged
        elif isinstance(current, tuple) and isinstance(value, (list, tuple)):
            changes[key] = tuple(value)
        else:
            changes[key] = value
    try:
        return dataclasses.replace(obj, **changes)
    except RobotDescriptionError as exc:
        raise ConfigError(f"robot.{exc}" if prefix.startswith("robot") else str(exc)) from None
