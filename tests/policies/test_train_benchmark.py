"""`flipper bench train`: env capacity and training rate of a config, side by side, in one run."""

import argparse

import pytest

from flipperctl.policies.learning import train_benchmark

TINY = """
algo = "td3"
env = "Flipper-Flat-v0"
n_envs = 1
vec_env = "dummy"
eval_every = 150
eval_episodes = 1
checkpoint_every = 150
# Standing still, an episode ends after 1 s (stuck): the test is about the accounting, not the course.
env_kwargs = { config = { task = { speed = [0.0, 0.0], stuck_seconds = 1.0 } } }
[hyperparams]
batch_size = 16
buffer_size = 2000
learning_starts = 50
action_noise_sigma = 0.2
policy_kwargs = { net_arch = [16, 16] }
"""


def test_bench_train_measures_capacity_and_training_rate_with_the_evaluations_in_it(tmp_path):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    args = argparse.Namespace(config=[str(cfg)], periods=1, capacity_seconds=1.0)
    [row] = train_benchmark.measure(args)
    assert row["timesteps"] == 150 and row["evaluations"] == 1
    assert row["env_capacity_steps_per_s"] > 0 and row["steps_per_s"] > 0
    # Training steps the same envs and learns and evaluates besides: it cannot outrun them by much.
    assert row["rate_over_capacity"] < 1.5
    assert row["training_over_env_step"] == pytest.approx(row["ms_per_env_step_training"] / row["ms_per_env_step_envs_alone"], abs=0.01)
    assert 0 < row["eval_share"] < 1
    assert row["target"].startswith("training_over_env_step")


def test_bench_train_refuses_a_run_without_an_evaluation_period():
    with pytest.raises(ValueError, match="--periods"):
        train_benchmark.measure(argparse.Namespace(config=["td3"], periods=0, capacity_seconds=1.0))
