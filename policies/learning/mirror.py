"""Left-right mirror augmentation of TD3's replay buffer.

The robot, its sensors and the rewards are left-right symmetric, so every transition
has a mirror image that is just as real: the world reflected (y -> -y), the left and
right flippers swapped (onboard.ObservationBuilder.mirror, ActionMapping.mirror).
Storing both doubles what each simulated step teaches and gives the critic and actor
no reason to treat a symmetric flight of stairs asymmetrically (TD3 trained without it
does).  The buffer stores raw observations (SB3 normalises them on sampling when
VecNormalize is used), and mirroring acts on raw observations.

With n-step returns (MirroredNStepReplayBuffer) a sample sums the rewards of the rows
that follow it in its column, so a mirror image cannot sit in the row after its
original: the mirror images get columns of their own.
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer

from ...onboard import ActionMapping, ObservationBuilder


def _check_layout(buffer: ReplayBuffer, builder: ObservationBuilder) -> None:
    """Refuse a buffer whose shapes are not the observation layout's and the flipper action's."""
    if buffer.obs_shape != (builder.size,):
        raise ValueError(f"observation shape {buffer.obs_shape} does not match the builder's layout ({builder.size} values)")
    if buffer.action_dim != 5:
        raise ValueError(f"mirroring needs the 5-value flipper action, got {buffer.action_dim} values")


class MirroredReplayBuffer(ReplayBuffer):
    """A ReplayBuffer that stores every transition twice: as it happened and mirrored."""

    def __init__(self, *args, builder: ObservationBuilder, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        _check_layout(self, builder)
        self.builder, self.mapping = builder, ActionMapping(builder.robot)

    def add(self, obs: np.ndarray, next_obs: np.ndarray, action: np.ndarray, reward: np.ndarray, done: np.ndarray, infos: list[dict]) -> None:
        super().add(obs, next_obs, action, reward, done, infos)
        super().add(self.builder.mirror(obs), self.builder.mirror(next_obs), self.mapping.mirror(action), reward, done, infos)


class MirroredNStepReplayBuffer(NStepReplayBuffer):
    """SB3's n-step replay buffer, storing every transition twice: as it happened, and
    mirrored in a column of its own (2 x n_envs columns, so each column is one
    environment's transitions in order, as the n-step sums need)."""

    def __init__(self, buffer_size: int, observation_space, action_space, device="auto", n_envs: int = 1, *, builder: ObservationBuilder, **kwargs) -> None:
        super().__init__(buffer_size, observation_space, action_space, device, n_envs=2 * n_envs, **kwargs)
        _check_layout(self, builder)
        self.builder, self.mapping = builder, ActionMapping(builder.robot)

    def add(self, obs: np.ndarray, next_obs: np.ndarray, action: np.ndarray, reward: np.ndarray, done: np.ndarray, infos: list[dict]) -> None:
        super().add(
            np.concatenate([obs, self.builder.mirror(obs)]),
            np.concatenate([next_obs, self.builder.mirror(next_obs)]),
            np.concatenate([action, self.mapping.mirror(action)]),
            np.concatenate([reward, reward]),
            np.concatenate([done, done]),
            list(infos) + list(infos),
        )
