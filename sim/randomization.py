"""Domain randomisation as declarative named terms (Isaac Lab's EventTerm habit).

A term draws values from the environment's RNG within the range the config
gives it and writes them into an EpisodeSample.  Terms come in a few families,
each built by one small constructor: a scale or value of the dynamics, a value
of the episode, a scale of sensor noise, a bias of random direction.  A term
whose range is a single point has no effect beyond that value; with
randomisation disabled every term sits at its nominal value.
"""

from __future__ import annotations

import math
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
    values: dict[str, float] = field(default_factory=dict)  # every term's first drawn value, for logs


Apply = Callable[[EpisodeSample, tuple[float, ...], np.random.Generator], None]


@dataclass(frozen=True)
class Term:
    """One randomisation term: how many values it draws from its range, and where they go."""

    apply: Apply
    draws: int = 1

    def sample(self, s: EpisodeSample, rng: np.random.Generator, r: tuple[float, float]) -> float:
        # Draws even for a single-point range: every config consumes the same numbers, so a
        # seed gives the same course under nominal and under shifted dynamics.
        values = tuple(float(rng.uniform(r[0], r[1])) for _ in range(self.draws))
        self.apply(s, values, rng)
        return values[0]


def dynamics(attr: str) -> Term:
    """A DynamicsSample field set to the drawn value."""
    return Term(lambda s, v, rng: setattr(s.dynamics, attr, v[0]))


def episode(attr: str) -> Term:
    """An EpisodeSample field set to the drawn value."""
    return Term(lambda s, v, rng: setattr(s, attr, v[0]))


def noise_scale(*attrs: str, cap: float = math.inf) -> Term:
    """SensorNoise levels multiplied by the drawn value (a probability is capped at 1)."""

    def apply(s: EpisodeSample, v: tuple[float, ...], rng: np.random.Generator) -> None:
        for a in attrs:
            setattr(s.noise, a, min(cap, getattr(s.noise, a) * v[0]))

    return Term(apply)


def bias(*attrs: str) -> Term:
    """SensorNoise biases of random direction per axis, up to the drawn scale of the
    configured bias; the directions are drawn after the scale, one attribute at a time."""

    def apply(s: EpisodeSample, v: tuple[float, ...], rng: np.random.Generator) -> None:
        for a in attrs:
            setattr(s.noise, a, rng.uniform(-1.0, 1.0, 3) * v[0] * getattr(s.sensors, a))

    return Term(apply)


def _com_offset(s: EpisodeSample, v: tuple[float, ...], rng: np.random.Generator) -> None:
    # Rounded to the mm: the offset is written into the URDF the episode loads.
    s.dynamics.com_offset = (round(v[0], 3), round(v[1], 3))


TERMS: dict[str, Term] = {
    "mass": dynamics("mass_scale"),
    "com": Term(_com_offset, draws=2),  # x then y
    "inertia": dynamics("inertia_scale"),
    "ground_friction": dynamics("ground_friction"),
    "track_traction": dynamics("track_traction"),
    "flipper_strength": dynamics("flipper_strength"),
    "compliance": episode("compliance_scale"),
    "latency": episode("latency"),
    "control_jitter": episode("control_jitter"),
    "imu_noise": noise_scale("gyro_noise", "accel_noise", "orientation_noise"),
    "imu_bias": bias("gyro_bias", "accel_bias"),
    "encoder_noise": noise_scale("encoder_noise", "torque_noise", "track_speed_noise"),
    "heightmap_noise": noise_scale("heightmap_noise"),
    "heightmap_dropout": noise_scale("heightmap_dropout", cap=1.0),
    "terrain": episode("terrain_scale"),
}
assert set(TERMS) == set(DEFAULT_RANDOMIZATION)


def sample_episode(config: RandomizationConfig, sensors: SensorConfig, rng: np.random.Generator) -> EpisodeSample:
    """Draw one episode's parameters; all randomness comes from ``rng``."""
    s = EpisodeSample(noise=nominal_noise(sensors), sensors=sensors)
    if not config.enabled:
        return s
    for name in DEFAULT_RANDOMIZATION:  # fixed order: the same seed gives the same draws
        s.values[name] = TERMS[name].sample(s, rng, config.terms.get(name, DEFAULT_RANDOMIZATION[name]))
    if config.com_centre != (0.0, 0.0):
        cx, cy = config.com_centre
        s.dynamics.com_offset = (round(s.dynamics.com_offset[0] + cx, 3), round(s.dynamics.com_offset[1] + cy, 3))
    return s
