"""Residual policies: the learned network corrects the baseline controller.

action = clip(baseline(obs) + scale * gate(obs) * network(obs), -1, 1)

Residual reinforcement learning (Johannink et al., ICRA 2019; Silver et al.,
2018) starts from the hand-made controller's behaviour instead of from random
flailing, which matters with a one-hour training budget on two cores.  The
network sees the same observation; the baseline is a fixed, numpy-only
function of it, so the exported policy stays a pure function of the
observation and the runtime computes both parts.

A gate (policies.runtime.gates; none by default) shuts the correction off where the
baseline is to act alone.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from ..runtime.baseline import BaselineController
from ..runtime.gates import check_gate, gated_correction

DEFAULT_SCALE = 0.4


class ResidualActionWrapper(gym.Wrapper):
    """Adds the baseline's action to the agent's (scaled) action."""

    def __init__(self, env: gym.Env, scale: float = DEFAULT_SCALE, gate: str | None = None, belly_push: bool = False) -> None:
        super().__init__(env)
        check_gate(gate)
        u = env.unwrapped
        self.baseline = BaselineController(u.builder, u.mapping, u.config.physics.control_hz, belly_push=belly_push)
        self.scale = scale
        self.gate = gate
        self._obs = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        return obs, info

    def step(self, action):
        correction = gated_correction(self.gate, self.baseline, self._obs, action)
        obs, r, term, trunc, info = self.env.step(combine(self.baseline(self._obs), correction, self.scale))
        self._obs = obs
        # For the reward term residual_size (policies.learning.rewards): how far the network pulls.
        info["residual_size"] = float(np.mean(np.square(np.clip(correction, -1.0, 1.0))))
        return obs, r, term, trunc, info


def combine(base: np.ndarray, residual: np.ndarray, scale: float) -> np.ndarray:
    return np.clip(np.asarray(base, dtype=np.float32) + scale * np.asarray(residual, dtype=np.float32), -1.0, 1.0)
