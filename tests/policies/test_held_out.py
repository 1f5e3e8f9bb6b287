"""Held-out evaluation during training: spread over worker processes, it gives the records of a
sequential evaluation, value for value."""

import gymnasium as gym
import numpy as np
import pytest

import flipperctl.sim  # noqa: F401  (registers the envs)
from flipperctl.policies.learning.evaluation import run_episode
from flipperctl.policies.learning.held_out import EvalWorkers, eval_worker_count, held_out_policy


@pytest.mark.slow  # worker processes that each import the simulator and torch
def test_held_out_episodes_in_worker_processes_are_those_of_a_sequential_evaluation():
    from stable_baselines3 import A2C, TD3
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    venv = VecNormalize(DummyVecEnv([lambda: gym.make("Flipper-Flat-v0")]))
    models = [TD3("MlpPolicy", venv, policy_kwargs={"net_arch": [32, 32]}, seed=0, device="cpu"),
              # gSDE, as the A2C configs explore: its noise tensors cannot cross processes
              A2C("MlpPolicy", venv, use_sde=True, policy_kwargs={"net_arch": [32, 32]}, seed=0, device="cpu")]
    venv.reset()
    for _ in range(30):  # statistics of the normaliser that are not its initial ones
        venv.step(np.random.default_rng(0).uniform(-1, 1, (1, 5)).astype(np.float32))
    seeds = [10_000, 10_001, 10_002]
    short = {"max_episode_steps": 80}  # 4 s episodes: the test is about the records, not the course
    env = gym.make("Flipper-Flat-v0", **short)
    residual = (0.4, None, True)  # a correction of the belly-push baseline, as shipped policies are trained
    pool = EvalWorkers("Flipper-Flat-v0", short, 2, *residual)
    try:
        for model in models:
            sequential = [run_episode(env, held_out_policy(model, venv, env, *residual), s) for s in seeds]
            parallel = pool.episodes(model, venv, seeds)
            assert [r["seed"] for r in parallel] == seeds
            assert parallel == sequential, type(model).__name__
    finally:
        pool.close()


def test_eval_workers_default_to_one_per_core_and_never_exceed_the_episodes(monkeypatch):
    monkeypatch.setattr("os.cpu_count", lambda: 2)
    assert eval_worker_count(0, 30) == 2
    assert eval_worker_count(0, 1) == 1
    assert eval_worker_count(4, 3) == 3
    assert eval_worker_count(1, 30) == 1
