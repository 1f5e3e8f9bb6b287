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
from ...sim import privileged as sim_privileged


def _check_layout(buffer: ReplayBuffer, builder: ObservationBuilder, privileged: bool) -> None:
    """Refuse a buffer whose shapes are not the observation layout's and the flipper action's."""
    size = builder.size + (sim_privileged.SIZE if privileged else 0)
    if buffer.obs_shape != (size,):
        what = "the builder's layout and the privileged vector" if privileged else "the builder's layout"
        raise ValueError(f"observation shape {buffer.obs_shape} does not match {what} ({size} values)")
    if buffer.action_dim != 5:
        raise ValueError(f"mirroring needs the 5-value flipper action, got {buffer.action_dim} values")


class _Mirror:
    """Mirrors raw observations (the onboard part, and the privileged part of an asymmetric
    critic's, sim.privileged) and actions."""

    def __init__(self, builder: ObservationBuilder, privileged: bool) -> None:
        self.builder, self.mapping, self.privileged = builder, ActionMapping(builder.robot), privileged

    def obs(self, obs: np.ndarray) -> np.ndarray:
        if not self.privileged:
            return self.builder.mirror(obs)
        n = self.builder.size
        return np.concatenate([self.builder.mirror(obs[..., :n]), sim_privileged.mirror(obs[..., n:])], axis=-1)


class MirroredReplayBuffer(ReplayBuffer):
    """A ReplayBuffer that stores every transition twice: as it happened and mirrored."""

    def __init__(self, *args, builder: ObservationBuilder, privileged: bool = False, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        _check_layout(self, builder, privileged)
        self.mirror = _Mirror(builder, privileged)

    def add(self, obs: np.ndarray, next_obs: np.ndarray, action: np.ndarray, reward: np.ndarray, done: np.ndarray, infos: list[dict]) -> None:
        m = self.mirror
        super().add(obs, next_obs, action, reward, done, infos)
        super().add(m.obs(obs), m.obs(next_obs), m.mapping.mirror(action), reward, done, infos)


class MirroredNStepReplayBuffer(NStepReplayBuffer):
    """SB3's n-step replay buffer, storing every transition twice: as it happened, and
    mirrored in a column of its own (2 x n_envs columns, so each column is one
    environment's transitions in order, as the n-step sums need)."""

    def __init__(self, buffer_size: int, observation_space, action_space, device="auto", n_envs: int = 1, *, builder: ObservationBuilder,
                 privileged: bool = False, **kwargs) -> None:
        super().__init__(buffer_size, observation_space, action_space, device, n_envs=2 * n_envs, **kwargs)
        _check_layout(self, builder, privileged)
        self.mirror = _Mirror(builder, privileged)

    def add(self, obs: np.ndarray, next_obs: np.ndarray, action: np.ndarray, reward: np.ndarray, done: np.ndarray, infos: list[dict]) -> None:
        m = self.mirror
        super().add(
            np.concatenate([obs, m.obs(obs)]),
            np.concatenate([next_obs, m.obs(next_obs)]),
            np.concatenate([action, m.mapping.mirror(action)]),
            np.concatenate([reward, reward]),
            np.concatenate([done, done]),
            list(infos) + list(infos),
        )
