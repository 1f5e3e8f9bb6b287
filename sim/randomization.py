"""Domain randomisation as declarative named terms (Isaac Lab's EventTerm habit).

Each term is a small function that draws its value from the environment's RNG
within the range the config gives it and writes it into an EpisodeSample.  A
term whose range is a single point has no effect beyond that value; with
randomisation disabled every term sits at its nominal value.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .config import DEFAULT_RANDOMIZATION, RandomizationConfig, SensorConfig
from .sensors import SensorNoise, nominal_noise
from .world import DynamicsSample


@dataclass
class EpisodeSample:
    """Everything random about one episode besides the terrain layout."""

    dynamics: DynamicsSample = field(default_factory=DynamicsSample)
    noise: SensorNoise | None = None
    compliance_scale: float = 1.0
    latency: float = 0.0  # s
    control_jitter: float = 0.0  # probability per control period
    terrain_scale: float = 1.0
    sensors: SensorConfig = field(default_factory=SensorConfig)
    values: dict[str, float] = field(default_factory=dict)  # every term's drawn value, for logs


Term = Callable[[EpisodeSample, np.random.Generator, tuple[float, float]], float]


def _u(rng: np.random.Generator, r: tuple[float, float]) -> float:
    # Draws even for a single-point range: every config consumes the same numbers, so a
    # seed gives the same course under nominal and under shifted dynamics.
    return float(rng.uniform(r[0], r[1]))


def mass(s: EpisodeSample, rng, r) -> float:
    s.dynamics.mass_scale = v = _u(rng, r)
    return v


def com(s: EpisodeSample, rng, r) -> float:
    dx, dy = _u(rng, r), _u(rng, r)
    s.dynamics.com_offset = (round(dx, 3), round(dy, 3))
    return dx


def inertia(s: EpisodeSample, rng, r) -> float:
    s.dynamics.inertia_scale = v = _u(rng, r)
    return v


def ground_friction(s: EpisodeSample, rng, r) -> float:
    s.dynamics.ground_friction = v = _u(rng, r)
    return v


def track_traction(s: EpisodeSample, rng, r) -> float:
    s.dynamics.track_traction = v = _u(rng, r)
    return v


def flipper_strength(s: EpisodeSample, rng, r) -> float:
    s.dynamics.flipper_strength = v = _u(rng, r)
    return v


def compliance(s: EpisodeSample, rng, r) -> float:
    s.compliance_scale = v = _u(rng, r)
    return v


def latency(s: EpisodeSample, rng, r) -> float:
    s.latency = v = _u(rng, r)
    return v


def control_jitter(s: EpisodeSample, rng, r) -> float:
    s.control_jitter = v = _u(rng, r)
    return v


def imu_noise(s: EpisodeSample, rng, r) -> float:
    v = _u(rng, r)
    s.noise.gyro_noise *= v
    s.noise.accel_noise *= v
    s.noise.orientation_noise *= v
    return v


def imu_bias(s: EpisodeSample, rng, r) -> float:
    v = _u(rng, r)
    s.noise.gyro_bias = rng.uniform(-1.0, 1.0, 3) * v * s.sensors.gyro_bias
    s.noise.accel_bias = rng.uniform(-1.0, 1.0, 3) * v * s.sensors.accel_bias
    return v


def encoder_noise(s: EpisodeSample, rng, r) -> float:
    v = _u(rng, r)
    s.noise.encoder_noise *= v
    s.noise.torque_noise *= v
    s.noise.track_speed_noise *= v
    return v


def heightmap_noise(s: EpisodeSample, rng, r) -> float:
    v = _u(rng, r)
    s.noise.heightmap_noise *= v
    return v


def heightmap_dropout(s: EpisodeSample, rng, r) -> float:
    v = _u(rng, r)
    s.noise.heightmap_dropout = min(1.0, s.noise.heightmap_dropout * v)
    return v


def terrain(s: EpisodeSample, rng, r) -> float:
    s.terrain_scale = v = _u(rng, r)
    return v


TERMS: dict[str, Term] = {
    "mass": mass,
    "com": com,
    "inertia": inertia,
    "ground_friction": ground_friction,
    "track_traction": track_traction,
    "flipper_strength": flipper_strength,
    "compliance": compliance,
    "latency": latency,
    "control_jitter": control_jitter,
    "imu_noise": imu_noise,
    "imu_bias": imu_bias,
    "encoder_noise": encoder_noise,
    "heightmap_noise": heightmap_noise,
    "heightmap_dropout": heightmap_dropout,
    "terrain": terrain,
}
assert set(TERMS) == set(DEFAULT_RANDOMIZATION)

def sample_episode(config: RandomizationConfig, sensors: SensorConfig, rng: np.random.Generator) -> EpisodeSample:
    """Draw one episode's parameters; all randomness comes from ``rng``."""
    s = EpisodeSample(noise=nominal_noise(sensors), sensors=sensors)
    if not config.enabled:
        return s
    for name in DEFAULT_RANDOMIZATION:  # fixed order: the same seed gives the same draws
        rng_range = config.terms.get(name, DEFAULT_RANDOMIZATION[name])
        s.values[name] = TERMS[name](s, rng, rng_range)
    return s
