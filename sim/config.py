"""Typed simulator configuration, grouped by concern (Isaac Lab's configclass habit).

Every default lives here once.  ``EnvConfig.from_dict`` builds a config from
plain data (a TOML table, command-line overrides, gymnasium kwargs) and
``EnvConfig.load`` from a TOML file; both check it with the one checker every
config file kind uses (onboard.schema), so a bad field stops with a ConfigError
naming the field and its allowed values (and the file).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

from ..onboard.config import CONTROL_HZ, CYCLE_HZ
from ..onboard.observation import HeightmapSpec
from ..onboard.schema import Checked, ConfigError, build, load, named_file, read_toml, setting
from ..robot import DEFAULT_ROBOT, RobotDescription

__all__ = ["ConfigError", "EnvConfig", "PLANTS_DIR", "TERRAIN_FAMILIES", "load_plant", "plant_file"]

# Plant files: EnvConfig fragments that describe one robot (its dynamics and sensors) rather
# than a training distribution; `flipper identify` writes them, sim/plants/ ships a few.
PLANTS_DIR = Path(__file__).resolve().parent / "plants"


def plant_file(name_or_path: str | Path) -> Path:
    """A plant file by path, or a shipped plant by name (``shifted`` is sim/plants/shifted.toml)."""
    return named_file(name_or_path, PLANTS_DIR, "plant")


def load_plant(name_or_path: str | Path) -> dict:
    """A plant file's EnvConfig overrides as plain data (what ``config=`` of FlipperEnv and a
    suite entry's ``config`` take), checked: a bad field stops with its name and the file's."""
    path = plant_file(name_or_path)
    data = read_toml(path)
    EnvConfig.load(path)
    return data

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


OBSTACLE_FAMILIES = tuple(f for f in TERRAIN_FAMILIES if f not in ("flat", "mixed"))


@dataclass
class PhysicsConfig(Checked):
    # Set-points are generated once per physics step, as once per bus cycle on the robot.
    physics_hz: float = setting(CYCLE_HZ, low=10.0, high=2000.0)
    control_hz: float = setting(CONTROL_HZ, low=1.0, high=2000.0)
    solver_iterations: int = setting(10, low=1, high=500)
    gravity: float = setting(9.81, low=0.0, high=50.0)

    def relations(self) -> None:
        ratio = self.physics_hz / self.control_hz
        if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
            raise ConfigError("control_hz", f"must make physics_hz ({self.physics_hz}) an integer multiple of it, got {self.control_hz}")

    @property
    def substeps(self) -> int:
        return int(round(self.physics_hz / self.control_hz))


@dataclass
class TractionConfig(Checked):
    """Belt contact model (sim.tracks); the randomisation terms scale these."""

    mu_long: float = setting(0.95, low=0.0, high=3.0)
    mu_lat: float = setting(0.5, low=0.0, high=3.0)
    damping_ratio: float = setting(0.5, low=0.0, high=1.0)
    bristle_hz: float = setting(4.0, low=0.1, high=10.0)
    terrain_friction: float = setting(0.8, low=0.0, high=3.0)  # bullet friction of the terrain against the body


@dataclass
class TerrainConfig(Checked):
    family: str = setting("mixed", choices=TERRAIN_FAMILIES)
    difficulty: tuple[float, float] = setting((0.0, 1.0), low=0.0, high=1.0, ordered=True)  # sampled uniformly per episode
    mixed_segments: int = setting(2, low=1, high=8)  # sub-terrains in a mixed course
    # Every family with an obstacle (all but flat and mixed itself). Each segment picks an
    # entry uniformly, so a family listed twice is drawn twice as often.
    mixed_families: tuple[str, ...] = setting(OBSTACLE_FAMILIES, choices=[f for f in TERRAIN_FAMILIES if f != "mixed"], min_length=1)
    width: float = setting(3.0, low=1.0, high=20.0)  # m across the course


@dataclass
class SensorConfig(Checked):
    """Sensor noise at nominal (randomisation scales it per episode)."""

    gyro_noise: float = setting(0.01, low=0.0)  # rad/s std
    gyro_bias: float = setting(0.01, low=0.0)  # rad/s, max |bias| per axis
    accel_noise: float = setting(0.1, low=0.0)  # m/s^2 std
    accel_bias: float = setting(0.1, low=0.0)  # m/s^2 max |bias|
    orientation_noise: float = setting(0.005, low=0.0)  # rad std of the IMU's own orientation output
    flipper_encoder_noise: float = setting(0.002, low=0.0)  # rad std
    torque_noise: float = setting(1.0, low=0.0)  # N m std (from motor current)
    track_speed_noise: float = setting(0.005, low=0.0)  # m/s std
    heightmap_noise: float = setting(0.01, low=0.0)  # m std per cell
    heightmap_dropout: float = setting(0.02, low=0.0, high=1.0)  # probability a cell is missing
    # A mapping pipeline (lidar + elevation map) refreshes at a lower rate than the
    # control loop; the policy sees the latest map in between, as on the robot.
    heightmap_hz: float = setting(10.0, low=0.1)
    heightmap: HeightmapSpec = field(default_factory=HeightmapSpec)

    def relations(self) -> None:
        hm = self.heightmap
        for name in ("length", "width", "resolution"):
            if getattr(hm, name) < 1e-3:
                raise ConfigError(f"heightmap.{name}", f"must be >= 0.001 m, got {getattr(hm, name)!r}")
        if hm.resolution > min(hm.length, hm.width):
            raise ConfigError("heightmap.resolution", f"must not exceed its length or width, got {hm.resolution}")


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
# Terms that multiply a physical quantity (a zero would remove it) and terms that cannot be negative.
POSITIVE_TERMS = ("mass", "inertia", "ground_friction", "track_traction", "flipper_strength", "compliance")
NON_NEGATIVE_TERMS = ("latency", "control_jitter", "imu_noise", "imu_bias", "encoder_noise", "heightmap_noise", "heightmap_dropout")


@dataclass
class RandomizationConfig(Checked):
    enabled: bool = True
    terms: dict[str, tuple[float, float]] = setting(factory=lambda: dict(DEFAULT_RANDOMIZATION), keys=DEFAULT_RANDOMIZATION, ordered=True)
    # m: where the "com" term's x and y offsets are centred (an identified plant's centre of mass).
    com_centre: tuple[float, float] = setting((0.0, 0.0), low=-0.1, high=0.1, length=2)

    def relations(self) -> None:
        for name, (low, high) in self.terms.items():
            if name in POSITIVE_TERMS and low <= 0:
                raise ConfigError(f"terms.{name}", f"is a scale and must be > 0, got {[low, high]}")
            if name in NON_NEGATIVE_TERMS and low < 0:
                raise ConfigError(f"terms.{name}", f"must be >= 0, got {[low, high]}")
            if name == "control_jitter" and high > 1:
                raise ConfigError(f"terms.{name}", f"is a probability in [0, 1], got {[low, high]}")


@dataclass
class TaskConfig(Checked):
    """What the operator asks for and when an episode ends."""

    # m/s forward speed command, drawn per episode
    speed: tuple[float, float] = setting((0.2, 0.3), low=0.0, high=DEFAULT_ROBOT.track.max_speed, ordered=True)
    heading_gain: float = setting(2.0, low=0.0, high=20.0)  # operator keeps the heading: yaw-rate command per rad of error
    tip_roll: float = setting(math.radians(60.0), low=0.1, high=math.pi)  # |roll| beyond this is a tip-over
    tip_pitch: float = setting(math.radians(65.0), low=0.1, high=math.pi)
    stuck_seconds: float = setting(8.0, low=0.5)  # no 5 cm of progress for this long ends the episode
    episode_seconds: float = setting(60.0, low=1.0)


@dataclass
class EnvConfig(Checked):
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    traction: TractionConfig = field(default_factory=TractionConfig)
    terrain: TerrainConfig = field(default_factory=TerrainConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    task: TaskConfig = field(default_factory=TaskConfig)
    blind: bool = False  # proprioception only: no heightmap in the observation
    robot: RobotDescription = field(default_factory=lambda: DEFAULT_ROBOT)

    # -- plain data in and out ------------------------------------------------
    @classmethod
    def from_dict(cls, data: dict | None = None, base: "EnvConfig | None" = None) -> "EnvConfig":
        """A checked config from nested plain data, starting from ``base`` (defaults if None)."""
        return build(cls, data or {}, base if base is not None else cls()).validate()

    @classmethod
    def load(cls, path: str | Path) -> "EnvConfig":
        """A checked config from a TOML file of EnvConfig tables (``[terrain]``, ``[randomization.terms]`` ...)."""
        return load(cls, path)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def with_overrides(self, **sections: dict) -> "EnvConfig":
        return EnvConfig.from_dict(sections, base=self)
