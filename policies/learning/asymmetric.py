"""Asymmetric actor-critic for TD3: the critic sees the simulator's true state, the actor does not.

Training envs append the privileged vector (sim.privileged) to the onboard observation.
The actor's features are the onboard part alone (OnboardFeatures), so it is exactly the
network that exports and runs on the robot, and it can start as an imitation student of
the same shape; the critics see everything.  The privileged values are scaled to order
one by sim.privileged itself, so the observation normalisation they pass through may stay
at mean 0 and variance 1 for them (a fine-tuning run keeps the student's statistics for
the onboard part).

Where only the actor runs (held-out evaluation, export, the policy anchor), the
observation is the onboard one: ``full_observation`` pads it with zeros, which the actor
never reads.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.td3.policies import TD3Policy

from ...sim import privileged


class PrivilegedObservation(gym.ObservationWrapper):
    """Appends the privileged vector of the unwrapped FlipperEnv to each observation."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        inner = env.observation_space
        if not isinstance(inner, gym.spaces.Box) or len(inner.shape) != 1:
            raise TypeError(f"expected a flat Box observation, got {inner}")
        self.onboard_size = int(inner.shape[0])
        low = np.concatenate([inner.low, np.full(privileged.SIZE, -np.inf, dtype=np.float32)])
        high = np.concatenate([inner.high, np.full(privileged.SIZE, np.inf, dtype=np.float32)])
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return np.concatenate([np.asarray(observation, dtype=np.float32), privileged.privileged_vector(self.env.unwrapped)])


class OnboardFeatures(BaseFeaturesExtractor):
    """The first ``onboard_size`` values of a flat observation: the actor's view."""

    def __init__(self, observation_space: gym.spaces.Box, onboard_size: int) -> None:
        if not 0 < onboard_size <= observation_space.shape[0]:
            raise ValueError(f"onboard_size must be in 1..{observation_space.shape[0]}, got {onboard_size}")
        super().__init__(observation_space, onboard_size)
        self.onboard_size = onboard_size

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return observations[..., : self.onboard_size].float()


class AsymmetricTD3Policy(TD3Policy):
    """TD3's policy with actors on the onboard observation and critics on the whole one."""

    def __init__(self, *args: Any, onboard_size: int, **kwargs: Any) -> None:
        self.onboard_size = int(onboard_size)  # (make_actor runs inside the base constructor)
        super().__init__(*args, **kwargs)

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None):
        return super().make_actor(features_extractor or OnboardFeatures(self.observation_space, self.onboard_size))

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "onboard_size": self.onboard_size}


def onboard_size(model_or_policy: Any) -> int | None:
    """The actor's observation size of an asymmetric TD3 model or policy; None for any other."""
    policy = getattr(model_or_policy, "policy", model_or_policy)
    return policy.onboard_size if isinstance(policy, AsymmetricTD3Policy) else None


def full_observation(obs: np.ndarray, size: int) -> np.ndarray:
    """An onboard observation (or batch) padded with zeros to ``size`` values, where only the actor reads it."""
    obs = np.asarray(obs, dtype=np.float32)
    missing = size - obs.shape[-1]
    if missing < 0:
        raise ValueError(f"observation of {obs.shape[-1]} values is longer than the model's {size}")
    return np.concatenate([obs, np.zeros((*obs.shape[:-1], missing), dtype=np.float32)], axis=-1) if missing else obs
