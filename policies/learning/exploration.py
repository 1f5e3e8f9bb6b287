"""TD3's exploration noise, chosen by config (``action_noise_sigma``,
``action_noise_correlation_steps``)."""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise, OrnsteinUhlenbeckActionNoise


class StationaryOUNoise(OrnsteinUhlenbeckActionNoise):
    """Ornstein-Uhlenbeck noise with dt = 1 control step, stationary standard
    deviation ``sigma`` and correlation time ``correlation_steps``. Each episode
    starts at a draw of the stationary distribution, not at zero (SB3's reset),
    so the first seconds of an episode are explored as much as the rest."""

    def __init__(self, sigma: float, correlation_steps: int, size: int) -> None:
        self.stationary_sigma = float(sigma)
        self.size = int(size)
        # x' = (1 - theta) x + s e has stationary variance s^2 / (1 - (1 - theta)^2).
        theta = 1.0 / correlation_steps
        step_sigma = sigma * np.sqrt(1.0 - (1.0 - theta) ** 2)
        super().__init__(np.zeros(size), step_sigma * np.ones(size), theta=theta, dt=1.0)

    def reset(self) -> None:
        self.noise_prev = np.random.normal(0.0, self.stationary_sigma, self.size)


def make_action_noise(sigma: float, correlation_steps: int = 1, size: int = 5) -> ActionNoise:
    """Noise of standard deviation ``sigma`` on every action, in the policy's [-1, 1] units.

    ``correlation_steps`` 1 is white noise (a new draw every control step). More
    makes a deviation persist for about that many steps. Why: the flippers
    low-pass their commands, so a residual policy's white noise averages out
    before it moves the robot, while a persistent offset changes how an obstacle
    is taken (constant offsets of the baseline cross episodes it fails).
    """
    if sigma < 0:
        raise ValueError(f"action_noise_sigma must be >= 0; got {sigma}")
    if correlation_steps < 1:
        raise ValueError(f"action_noise_correlation_steps must be >= 1; got {correlation_steps}")
    if correlation_steps == 1:
        return NormalActionNoise(np.zeros(size), sigma * np.ones(size))
    return StationaryOUNoise(sigma, correlation_steps, size)
