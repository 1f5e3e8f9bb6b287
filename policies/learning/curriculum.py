"""A terrain curriculum for training: each terrain's difficulty rises as the policy crosses it.

As legged_gym's terrain curriculum (Rudin et al., 2022) moves a robot to harder terrain
when it walks far enough and back when it does not, each training env here keeps a level
per terrain family: an episode that reaches the goal raises its terrain's level by
``step``, a tip-over or a stall lowers it.  Episodes draw their difficulty at or below the
level, so what was learnt stays in the data.  The held-out evaluations keep the config's
own terrain (the distribution the policy is measured on).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from ...onboard.schema import Checked, ConfigError, setting


@dataclass
class CurriculumConfig(Checked):
    """TrainConfig.curriculum: each terrain's difficulty level, raised when an episode on it
    reaches the goal and lowered when it tips over or gets stuck (legged_gym's terrain curriculum)."""

    terrains: list[str] = field(default_factory=list)  # empty: no curriculum
    start: float = setting(0.3, low=0.0, high=1.0)
    step: float = setting(0.05, above=0.0, high=1.0)
    # Episodes draw their difficulty from [level - spread, level]: below the level, so what was
    # learnt stays in the data.
    spread: float = setting(0.3, low=0.0, high=1.0)

    def relations(self) -> None:
        from ...sim.config import TERRAIN_FAMILIES

        for name in self.terrains:
            if name not in TERRAIN_FAMILIES:
                raise ConfigError("terrains", f"{name!r} is no terrain family; allowed: {', '.join(TERRAIN_FAMILIES)}")


class TerrainCurriculum(gym.Wrapper):
    """Each reset picks a terrain of the curriculum at random and a difficulty at or below its level."""

    def __init__(self, env: gym.Env, config: CurriculumConfig) -> None:
        super().__init__(env)
        config.validate()
        if not config.terrains:
            raise ValueError("a terrain curriculum needs at least one terrain")
        self.config = config
        self.levels = {name: config.start for name in config.terrains}
        self._rng = np.random.default_rng(0)
        self._terrain = config.terrains[0]

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._rng = np.random.default_rng([seed, 7])  # a stream apart from the env's own
        c = self.config
        self._terrain = c.terrains[int(self._rng.integers(len(c.terrains)))]
        level = self.levels[self._terrain]
        difficulty = float(self._rng.uniform(max(0.0, level - c.spread), level))
        opts = {"terrain": self._terrain, "difficulty": difficulty, **(options or {})}
        obs, info = self.env.reset(seed=seed, options=opts)
        info["curriculum_level"] = level
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if terminated or truncated:
            c, name = self.config, self._terrain
            if info["goal_reached"]:
                self.levels[name] = min(1.0, self.levels[name] + c.step)
            elif info["tipped"] or info["stuck"]:
                self.levels[name] = max(0.0, self.levels[name] - c.step)
            info["curriculum_levels"] = dict(self.levels)
        return obs, reward, terminated, truncated, info
