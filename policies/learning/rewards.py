"""Reward shaping: named, weighted terms, each a small function of the env's info.

Presets (``RewardConfig.preset``):

- ``sparse``: goal reached, tipped over, stuck.
- ``dense``: sparse plus forward progress, pitch and roll, their rates,
  body-terrain collisions, flipper effort and flipper torque.
- ``shaped``: sparse plus potential-based shaping F = gamma * Phi(s') - Phi(s)
  with Phi(s) = -(distance to the goal), which leaves the optimal policy
  unchanged (Ng, Harada, Russell 1999) when gamma is the algorithm's gamma.
- ``custom``: only the weights given.

``residual_size`` is in no preset: only a residual policy's environment
reports it, so a config names its weight (with ``residual_scale`` > 0).

Weights given with a preset override the preset's.  Zero-weight terms drop
out.  Every term's weighted value is reported in ``info["reward_terms"]``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym

from ...onboard.schema import Checked, setting

TermFn = Callable[[dict], float]


def goal(info: dict) -> float:
    return 1.0 if info["goal_reached"] else 0.0


def tipped(info: dict) -> float:
    return 1.0 if info["tipped"] else 0.0


def stuck(info: dict) -> float:
    return 1.0 if info["stuck"] else 0.0


def progress(info: dict) -> float:
    return info["progress"]  # m moved along the course this step


def pitch_roll(info: dict) -> float:
    return info["pitch"] ** 2 + info["roll"] ** 2


def pitch_roll_rate(info: dict) -> float:
    return info["pitch_rate"] ** 2 + info["roll_rate"] ** 2


def body_collision(info: dict) -> float:
    return 1.0 if info["body_collision"] else 0.0


def flipper_effort(info: dict) -> float:
    return info["flipper_effort"]


def residual_size(info: dict) -> float:
    # Mean squared output of a residual policy's network (policies.learning.residual reports it):
    # a price on leaving the baseline controller, so the correction grows only where it pays.
    return info["residual_size"]


def flipper_torque(info: dict) -> float:
    return info["flipper_torque"]


TERMS: dict[str, TermFn] = {
    "goal": goal,
    "tipped": tipped,
    "stuck": stuck,
    "progress": progress,
    "pitch_roll": pitch_roll,
    "pitch_roll_rate": pitch_roll_rate,
    "body_collision": body_collision,
    "flipper_effort": flipper_effort,
    "flipper_torque": flipper_torque,
    "residual_size": residual_size,
}
# Terms that only a residual policy's environment reports (policies.learning.residual.ResidualActionWrapper).
RESIDUAL_TERMS = ("residual_size",)
SHAPING = "shaping"  # the potential-based term, computed by the wrapper

_SPARSE = {"goal": 10.0, "tipped": -10.0, "stuck": -5.0}
PRESETS: dict[str, dict[str, float]] = {
    "sparse": dict(_SPARSE),
    "dense": {
        **_SPARSE,
        "progress": 10.0,
        "pitch_roll": -0.5,
        "pitch_roll_rate": -0.02,
        "body_collision": -0.2,
        "flipper_effort": -0.02,
        "flipper_torque": -0.05,
    },
    "shaped": {**_SPARSE, SHAPING: 10.0},
    "custom": {},
}


@dataclass
class RewardConfig(Checked):
    """A preset and the weights that override its own; checked (onboard.schema) when resolved."""

    preset: str = setting("dense", choices=PRESETS)
    weights: dict[str, float] = setting(factory=dict, keys=(*TERMS, SHAPING))  # by term name
    gamma: float = setting(0.99, above=0.0, high=1.0)  # must be the learning algorithm's gamma for the shaping term

    def resolved(self) -> dict[str, float]:
        """The weight of every term that counts (non-zero); ConfigError names a bad field and what is allowed."""
        self.validate()
        w = dict(PRESETS[self.preset])
        for name, value in self.weights.items():
            w[name] = float(value)
        return {k: v for k, v in w.items() if v != 0.0}


def potential(info: dict) -> float:
    """Phi(s) = -(distance left to the goal), in metres."""
    return -max(info["goal_x"] - info["x"], 0.0)


class RewardWrapper(gym.Wrapper):
    """Replaces the env's reward with the weighted sum of the configured terms."""

    def __init__(self, env: gym.Env, config: RewardConfig | None = None) -> None:
        super().__init__(env)
        self.config = config or RewardConfig()
        self.weights = self.config.resolved()
        self.gamma = self.config.gamma
        self._phi = 0.0

    def set_weight(self, term: str, weight: float) -> None:
        """Change one term's weight from the next step on (a constraint's multiplier moves it)."""
        if term not in TERMS:
            raise ValueError(f"unknown reward term {term!r}; allowed: {', '.join(TERMS)}")
        self.weights[term] = float(weight)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._phi = potential(info)
        return obs, info

    def step(self, action):
        obs, _, terminated, truncated, info = self.env.step(action)
        terms: dict[str, float] = {}
        total = 0.0
        for name, w in self.weights.items():
            if name == SHAPING:
                # Phi of a terminal state is 0, so the shaping cannot change which terminal is best.
                phi_next = 0.0 if terminated else potential(info)
                value = w * (self.gamma * phi_next - self._phi)
                self._phi = phi_next
            else:
                value = w * TERMS[name](info)
            terms[name] = value
            total += value
        info["reward_terms"] = terms
        return obs, total, terminated, truncated, info
