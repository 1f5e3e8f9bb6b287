"""Held-out evaluation during training, spread over worker processes.

While a held-out evaluation runs, the training envs and the learner wait for it.
With several cores its episodes are split over worker processes, one env each, so
it takes its sequential time divided by the workers.  The workers receive the
policy network and the observation normaliser as they are at that step, and run
the same episodes on the same seeds as a sequential evaluation: the records are
the same, value for value (tested for TD3, and for A2C with gSDE).
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import gymnasium as gym
import numpy as np

from .evaluation import Policy, run_episode


def held_out_policy(predictor: Any, vec_normalize: Any, env: gym.Env, residual_scale: float = 0.0, residual_gate: str | None = None,
                    belly_push: bool = False) -> Policy:
    """obs -> deterministic action of a training run's policy (an sb3 model or its ``policy``), with the
    run's observation normaliser and, for a residual policy, the baseline it corrects."""

    from .asymmetric import full_observation

    size = int(predictor.observation_space.shape[0])  # more than the onboard observation's with a privileged critic

    def act(obs: np.ndarray) -> np.ndarray:
        obs = full_observation(obs, size)
        o = vec_normalize.normalize_obs(obs) if vec_normalize is not None else obs
        action, _ = predictor.predict(o, deterministic=True)
        return action

    if residual_scale <= 0:
        return act
    from ..runtime.gates import gated_correction
    from .residual import BaselineController, combine

    u = env.unwrapped
    base = BaselineController(u.builder, u.mapping, belly_push=belly_push)
    return lambda obs: combine(base(obs), gated_correction(residual_gate, base, obs, act(obs)), residual_scale)


def eval_worker_count(requested: int, episodes: int) -> int:
    """Workers for ``episodes`` held-out episodes: ``requested``, or one per core when 0; never more than the episodes."""
    n = requested if requested > 0 else (os.cpu_count() or 1)
    return max(1, min(n, episodes))


# -- worker side --------------------------------------------------------------------------
_worker_env: gym.Env | None = None


def _start_worker(env_id: str, env_kwargs: dict) -> None:
    global _worker_env
    import torch

    import flipperctl.sim  # noqa: F401  (registers the envs)

    torch.set_num_threads(1)  # one core per worker, as the learner's process
    _worker_env = gym.make(env_id, **env_kwargs)


def _policy_state(policy: Any) -> tuple[type, dict, dict]:
    """What rebuilds an sb3 policy in another process, as sb3's own policy files hold it: its class,
    constructor arguments and weights (plain tensors: gSDE's noise tensors cannot cross processes)."""
    return type(policy), policy._get_constructor_parameters(), {k: v.detach().clone() for k, v in policy.state_dict().items()}


def _rebuilt_policy(state: tuple[type, dict, dict]) -> Any:
    cls, params, weights = state
    policy = cls(**params)
    policy.load_state_dict(weights)
    policy.set_training_mode(False)
    return policy


def _run_seeds(state: tuple[type, dict, dict], vec_normalize: Any, seeds: list[int], residual: tuple[float, str | None, bool]) -> list[dict]:
    act = held_out_policy(_rebuilt_policy(state), vec_normalize, _worker_env, *residual)
    return [run_episode(_worker_env, act, s) for s in seeds]


class EvalWorkers:
    """A pool of worker processes, each with one env of the held-out evaluation, kept for the whole run."""

    def __init__(self, env_id: str, env_kwargs: dict, workers: int, residual_scale: float = 0.0, residual_gate: str | None = None,
                 belly_push: bool = False) -> None:
        self.workers = workers
        self.residual = (residual_scale, residual_gate, belly_push)
        self._pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=_start_worker, initargs=(env_id, env_kwargs))

    def episodes(self, model: Any, vec_normalize: Any, seeds: list[int]) -> list[dict]:
        """The records of ``seeds`` in order, the episodes run by the workers in contiguous chunks."""
        size = -(-len(seeds) // self.workers)
        chunks = [seeds[i : i + size] for i in range(0, len(seeds), size)]
        state = _policy_state(model.policy)
        futures = [self._pool.submit(_run_seeds, state, vec_normalize, chunk, self.residual) for chunk in chunks]
        return [rec for f in futures for rec in f.result()]

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
