"""Asymmetric actor-critic: critics on the simulator's true state, the actor on the onboard observation."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

import flipperctl.sim  # noqa: F401  (registers the ids)
from flipperctl.onboard.schema import ConfigError
from flipperctl.policies.learning.asymmetric import AsymmetricTD3Policy, PrivilegedObservation, full_observation, onboard_size
from flipperctl.policies.learning.export import export_model
from flipperctl.policies.learning.training import TrainConfig, train
from flipperctl.policies.runtime.exported import load_policy
from flipperctl.sim import privileged
from flipperctl.sim.env import FlipperEnv

from test_finetune import student_dir  # noqa: F401  (the fixture)
from test_training import TINY


def test_privileged_vector_reads_the_true_state_scaled():
    env = FlipperEnv(terrain="step_up", difficulty=0.5, randomize=False)
    try:
        env.reset(seed=3)
        for _ in range(70):  # 3.5 s at the operator's speed, flippers as they are: the step is in view ahead
            env.step(np.zeros(5, dtype=np.float32))
        v = privileged.privileged_vector(env)
        sl = privileged.SLICES
        assert v.shape == (privileged.SIZE,) and v.dtype == np.float32 and np.isfinite(v).all()
        st = env.world.true_state()
        assert v[sl["linear_velocity"]][0] * 0.5 == pytest.approx(float(st.linear_velocity[0]), abs=1e-3)
        assert st.linear_velocity[0] > 0.1
        # The ground along the track: the floor (the axle is a wheel radius above it), then the step.
        edge = env.course.segments[0].x_start + 0.8  # after the approach floor (sim.terrain.APPROACH)
        height = env.course.segments[0].params["height"]
        radius = env.robot.track.wheel_radius
        x = env.world.base_frame_position()[0] + np.asarray(privileged.PROFILE_X)
        profile = v[sl["profile"]] * 0.3
        assert (x < edge - 0.02).any() and (x > edge + 0.02).any()
        np.testing.assert_allclose(profile[x < edge - 0.02], -radius, atol=0.01)
        np.testing.assert_allclose(profile[x > edge + 0.02], height - radius, atol=0.01)
        assert np.array_equal(v[sl["dynamics"]], np.zeros(6, dtype=np.float32))  # nominal dynamics, no latency
    finally:
        env.close()


def test_mirror_reflects_the_privileged_vector_left_to_right():
    v = np.arange(privileged.SIZE, dtype=np.float32) + 1.0
    m = privileged.mirror(v)
    sl = privileged.SLICES
    lin, ang, rp = m[sl["linear_velocity"]], m[sl["angular_velocity"]], m[sl["roll_pitch"]]
    assert list(lin) == [v[0], -v[1], v[2]] and list(ang) == [-v[3], v[4], -v[5]] and list(rp) == [-v[6], v[7]]
    ft = v[sl["flipper_torque"]]
    assert list(m[sl["flipper_torque"]]) == [ft[1], ft[0], ft[3], ft[2]]
    assert list(m[sl["track_torque"]]) == list(v[sl["track_torque"]][::-1])
    assert np.array_equal(m[sl["profile"]], v[sl["profile"]]) and np.array_equal(m[sl["dynamics"]], v[sl["dynamics"]])
    assert np.array_equal(privileged.mirror(m), v)
    batch = np.stack([v, 2 * v])
    assert np.array_equal(privileged.mirror(batch)[1], privileged.mirror(2 * v))


def test_mirrored_replay_buffer_mirrors_both_parts_of_a_privileged_observation():
    from flipperctl.policies.learning.mirror import MirroredReplayBuffer

    env = PrivilegedObservation(gym.make("Flipper-Flat-v0"))
    builder = env.unwrapped.builder
    buf = MirroredReplayBuffer(10, env.observation_space, env.action_space, device="cpu", builder=builder, privileged=True)
    obs, _ = env.reset(seed=6)
    action = np.array([0.5, -0.2, 0.1, 0.0, 0.3], dtype=np.float32)
    nxt = env.step(action)[0]
    buf.add(obs[None], nxt[None], action[None], np.zeros(1), np.zeros(1), [{}])
    n = builder.size
    assert buf.pos == 2
    np.testing.assert_array_equal(buf.observations[1, 0, :n], builder.mirror(obs[:n]))
    np.testing.assert_array_equal(buf.observations[1, 0, n:], privileged.mirror(obs[n:]))
    np.testing.assert_array_equal(buf.next_observations[1, 0, n:], privileged.mirror(nxt[n:]))
    with pytest.raises(ValueError, match="the builder's layout and the privileged vector"):
        MirroredReplayBuffer(10, gym.make("Flipper-Flat-v0").observation_space, env.action_space, device="cpu", builder=builder, privileged=True)
    env.close()


def test_wrapper_appends_the_vector_to_the_onboard_observation():
    inner, plain = gym.make("Flipper-Flat-v0"), gym.make("Flipper-Flat-v0")
    env = PrivilegedObservation(inner)
    try:
        obs, _ = env.reset(seed=4)
        onboard, _ = plain.reset(seed=4)
        n = env.onboard_size
        assert obs.shape == env.observation_space.shape == (n + privileged.SIZE,) and n == onboard.shape[0]
        for _ in range(3):
            assert np.array_equal(obs[:n], onboard)
            assert np.array_equal(obs[n:], privileged.privileged_vector(inner.unwrapped))
            action = np.full(5, 0.3, dtype=np.float32)
            obs, onboard = env.step(action)[0], plain.step(action)[0]
    finally:
        env.close()
        plain.close()


def test_the_actor_reads_the_onboard_part_only_and_the_critics_all_of_it():
    from stable_baselines3 import TD3

    env = PrivilegedObservation(gym.make("Flipper-Flat-v0"))
    n = env.onboard_size
    model = TD3(AsymmetricTD3Policy, env, seed=0, device="cpu", policy_kwargs={"net_arch": [32, 32], "onboard_size": n})
    obs, _ = env.reset(seed=1)
    other = obs.copy()
    other[n:] += 3.0  # another true state behind the same onboard observation
    t, t_other = torch.as_tensor(obs)[None], torch.as_tensor(other)[None]
    with torch.no_grad():
        assert torch.equal(model.actor(t), model.actor(t_other))
        a = model.actor(t)
        assert not torch.equal(model.critic.q1_forward(t, a), model.critic.q1_forward(t_other, a))
    assert model.actor.mu[0].in_features == n and model.critic.qf0[0].in_features == n + privileged.SIZE + 5
    assert onboard_size(model) == n and onboard_size(TD3("MlpPolicy", env, device="cpu")) is None
    np.testing.assert_array_equal(full_observation(obs[:n], n + privileged.SIZE)[n:], 0.0)
    with pytest.raises(ValueError, match="longer than the model's"):
        full_observation(obs, n)
    env.close()


def test_finetuning_with_a_privileged_critic_exports_the_onboard_actor(tmp_path, student_dir):  # noqa: F811
    from stable_baselines3 import TD3

    path = tmp_path / "asym.toml"
    path.write_text(TINY.replace('reward = "dense"', f'reward = "dense"\ninit_policy = "{student_dir}"\nactor_warmup_steps = 150\n'
                                 "privileged_critic = true\nmirror_augment = true\nanchor_alpha = 2.5").replace("eval_every = 1000", "eval_every = 5000"))
    train(TrainConfig.load(path), tmp_path / "run", seed=0, timesteps=220, progress_bar=False)
    model = TD3.load(str(tmp_path / "run" / "final_model.zip"), device="cpu")
    n = len(json.loads((student_dir / "policy.json").read_text())["observation_normalization"]["mean"])  # the onboard observation
    assert onboard_size(model) == n and model.observation_space.shape == (n + privileged.SIZE,)
    evaluations = json.loads((tmp_path / "run" / "evaluations.json").read_text())
    assert [e["timesteps"] for e in evaluations] == [220]  # the final held-out evaluation ran the actor on onboard observations
    out = export_model(tmp_path / "run" / "final_model.zip", tmp_path / "policy", tmp_path / "run" / "final_vecnormalize.pkl", tmp_path / "run" / "run.json")
    policy = load_policy(out)
    meta = json.loads((out / "policy.json").read_text())
    assert len(meta["observation_normalization"]["mean"]) == n
    np.testing.assert_array_equal(meta["observation_normalization"]["mean"], json.loads((student_dir / "policy.json").read_text())["observation_normalization"]["mean"])
    env = gym.make("Flipper-Flat-v0")
    obs, _ = env.reset(seed=2)
    from stable_baselines3.common.vec_env import VecNormalize  # noqa: F401  (the pickle's classes)
    import pickle

    with open(tmp_path / "run" / "final_vecnormalize.pkl", "rb") as fh:
        norm = pickle.load(fh)
    wanted, _ = model.predict(norm.normalize_obs(full_observation(obs, n + privileged.SIZE)), deterministic=True)
    np.testing.assert_allclose(policy(obs), wanted, atol=1e-5)
    env.close()


def test_privileged_critic_is_for_td3():
    with pytest.raises(ConfigError, match="privileged_critic: is for algo 'td3'"):
        TrainConfig(algo="a2c", privileged_critic=True).validate()
