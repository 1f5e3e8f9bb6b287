"""Training: seeded reproducibility, --resume after a kill, and what a training config may hold."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from flipperctl.onboard.schema import ConfigError
from flipperctl.policies.learning.training import CONFIG_DIR, TrainConfig, train

TINY = """
algo = "td3"
env = "Flipper-Flat-v0"
reward = "dense"
n_envs = 1
vec_env = "dummy"
normalize_obs = true
eval_every = 1000
eval_episodes = 1
eval_seed = 10000
checkpoint_every = 500
[hyperparams]
gamma = 0.98
learning_rate = 7e-4
batch_size = 32
buffer_size = 5000
learning_starts = 100
action_noise_sigma = 0.2
policy_kwargs = { net_arch = [32, 32] }
"""


def _config(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    return path


def test_seeded_runs_are_reproducible(tmp_path):
    cfg_path = _config(tmp_path)
    weights = []
    for k in range(2):
        cfg = TrainConfig.load(cfg_path)
        train(cfg, tmp_path / f"run{k}", seed=3, timesteps=400, progress_bar=False)
        from stable_baselines3 import TD3

        m = TD3.load(str(tmp_path / f"run{k}" / "final_model.zip"), device="cpu")
        weights.append([p.detach().clone() for p in m.policy.actor.parameters()])
    for a, b in zip(*weights):
        assert torch.equal(a, b)


@pytest.mark.slow  # two training processes, one killed and one resumed: half a minute of CPU
def test_resume_continues_from_the_last_checkpoint_after_a_kill(tmp_path):
    cfg_path = _config(tmp_path)
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "flipperctl.tools.cli", "train", "--algo", "td3", "--config", str(cfg_path),
           "--timesteps", "2000", "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    ckpt = out / "checkpoints" / "model_1000_steps.zip"
    deadline = time.time() + 240
    while not ckpt.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
    assert ckpt.exists(), proc.stdout.read().decode()[-2000:]
    os.killpg(proc.pid, signal.SIGKILL)  # no clean shutdown: as if the machine went away
    proc.wait()
    assert not (out / "final_model.zip").exists()

    res = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    assert "resuming from model_" in res.stdout
    from stable_baselines3 import TD3

    final = TD3.load(str(out / "final_model.zip"), device="cpu")
    assert final.num_timesteps == 2000
    resumed_at = int(res.stdout.split("resuming from model_")[1].split("_steps")[0])
    assert resumed_at >= 1000
    assert (out / "learning_curve.png").exists()


def test_bad_train_config_is_rejected(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('algo = "ppo"\n')
    with pytest.raises(ValueError, match="algo"):
        TrainConfig.load(p)
    p.write_text('algo = "td3"\nlearning_rate = 3\n')
    with pytest.raises(ConfigError, match="learning_rate: unknown field; allowed: algo, env"):
        TrainConfig.load(p)
    p.write_text('algo = "td3"\nreward_weights = { pitch = 0.0 }\n')
    with pytest.raises(ConfigError, match="reward_weights.pitch: unknown key; allowed: goal, "):
        TrainConfig.load(p)


@pytest.mark.parametrize("name", sorted(path.stem for path in CONFIG_DIR.glob("*.toml")))
def test_every_versioned_config_loads(name):
    cfg = TrainConfig.load(name)  # by name, as `flipper train --config NAME` does
    assert cfg.algo in ("a2c", "td3") and cfg.hyperparams


def test_reward_weights_in_the_config_reach_the_training_reward(tmp_path):
    cfg_path = tmp_path / "tiny.toml"
    cfg_path.write_text(TINY.replace('reward = "dense"', 'reward = "dense"\nreward_weights = { pitch_roll = 0.0, stuck = -7.0 }'))
    train(TrainConfig.load(cfg_path), tmp_path / "run", seed=0, timesteps=150, progress_bar=False)
    import json

    weights = json.loads((tmp_path / "run" / "run.json").read_text())["reward_weights"]
    assert "pitch_roll" not in weights and weights["stuck"] == -7.0 and weights["progress"] == 10.0


@pytest.mark.parametrize("algo", ["td3", "a2c"])
def test_zero_init_output_makes_a_residual_policy_start_as_the_baseline(algo):
    import gymnasium as gym
    import numpy as np
    from stable_baselines3 import A2C, TD3

    import flipperctl.sim  # noqa: F401  (registers the ids)
    from flipperctl.policies.learning.training import zero_output_layer

    env = gym.make("Flipper-Flat-v0")
    try:
        model = {"td3": TD3, "a2c": A2C}[algo]("MlpPolicy", env, seed=0, device="cpu", policy_kwargs={"net_arch": [16, 16]})
        obs, _ = env.reset(seed=1)
        before, _ = model.predict(obs, deterministic=True)
        zero_output_layer(model)
        after, _ = model.predict(obs, deterministic=True)
        assert np.abs(before).max() > 1e-3  # a fresh network's output is not zero ...
        np.testing.assert_array_equal(after, np.zeros(5, dtype=np.float32))  # ... and zeroed it is
        if algo == "td3":
            for a, b in zip(model.actor.parameters(), model.actor_target.parameters()):
                assert torch.equal(a, b)
    finally:
        env.close()


def test_actor_warmup_trains_only_the_critic_until_its_step():
    import gymnasium as gym
    from stable_baselines3 import A2C

    import flipperctl.sim  # noqa: F401  (registers the ids)
    from flipperctl.policies.learning.callbacks import ActorWarmupCallback
    from flipperctl.policies.learning.training import zero_output_layer

    env = gym.make("Flipper-Flat-v0")
    try:
        model = A2C("MlpPolicy", env, seed=0, device="cpu", n_steps=8, use_sde=True, policy_kwargs={"net_arch": [16, 16]})
        zero_output_layer(model)
        policy = model.policy
        actor = lambda: [t.detach().clone() for t in [*policy.action_net.parameters(), *policy.mlp_extractor.policy_net.parameters(), policy.log_std]]
        critic = lambda: [t.detach().clone() for t in [*policy.value_net.parameters(), *policy.mlp_extractor.value_net.parameters()]]
        actor0, critic0 = actor(), critic()
        model.learn(40, callback=ActorWarmupCallback(1000))
        assert all(torch.equal(a, b) for a, b in zip(actor(), actor0))
        assert not all(torch.equal(a, b) for a, b in zip(critic(), critic0))

        warmup = ActorWarmupCallback(56)  # the continued run passes step 56 halfway
        model.learn(40, callback=warmup, reset_num_timesteps=False)
        assert not warmup.frozen
        assert not all(torch.equal(a, b) for a, b in zip(actor(), actor0))
        assert all(t.requires_grad for t in policy.parameters())
    finally:
        env.close()


def test_train_env_kwargs_reach_only_the_training_envs(tmp_path, monkeypatch):
    """A harder training range must not move the held-out evaluation that picks checkpoints."""
    from flipperctl.policies.learning import callbacks, training

    seen = {"train": [], "eval": []}
    make_env_fn = training.make_env_fn
    held_out = callbacks.HeldOutEvalCallback

    def recording_make_env_fn(env_id, seed, rank, reward, env_kwargs, **kw):
        seen["train"].append(dict(env_kwargs))
        return make_env_fn(env_id, seed, rank, reward, env_kwargs, **kw)

    def recording_held_out(env_id, env_kwargs, *args, **kw):
        seen["eval"].append(dict(env_kwargs))
        return held_out(env_id, env_kwargs, *args, **kw)

    monkeypatch.setattr(training, "make_env_fn", recording_make_env_fn)
    monkeypatch.setattr(callbacks, "HeldOutEvalCallback", recording_held_out)
    cfg_path = tmp_path / "tiny.toml"
    cfg_path.write_text(TINY.replace('env = "Flipper-Flat-v0"', 'env = "Flipper-Mixed-v0"\nenv_kwargs = { randomize = false }\ntrain_env_kwargs = { difficulty = [0.9, 1.0] }'))
    train(TrainConfig.load(cfg_path), tmp_path / "run", seed=0, timesteps=120, progress_bar=False)
    assert seen["train"] == [{"randomize": False, "difficulty": [0.9, 1.0]}]
    assert seen["eval"] == [{"randomize": False}]

    import gymnasium as gym

    import flipperctl.sim  # noqa: F401

    env = gym.make("Flipper-Mixed-v0", **seen["train"][0])
    difficulties = [env.reset(seed=s)[1]["difficulty"] for s in range(5)]
    assert all(0.9 <= d <= 1.0 for d in difficulties)


def test_correlated_action_noise_has_the_asked_std_and_correlation_time():
    import numpy as np

    from flipperctl.policies.learning.exploration import StationaryOUNoise, make_action_noise

    np.random.seed(0)
    white = make_action_noise(0.3, 1, size=5)
    ou = make_action_noise(0.3, 50, size=5)
    assert isinstance(ou, StationaryOUNoise) and not isinstance(white, StationaryOUNoise)
    for noise, lag1 in ((white, 0.0), (ou, 1.0 - 1.0 / 50)):
        chains = []
        for _ in range(40):  # episodes: reset starts each at a stationary draw
            noise.reset()
            chains.append(np.array([noise() for _ in range(250)]))
        x = np.concatenate(chains)
        assert abs(x.std() - 0.3) < 0.03
        first = np.array([c[0] for c in chains])
        assert abs(first.std() - 0.3) < 0.1  # the first step is explored too, not zero
        a = np.concatenate([c[:-1] for c in chains]).ravel()
        b = np.concatenate([c[1:] for c in chains]).ravel()
        assert abs(np.corrcoef(a, b)[0, 1] - lag1) < 0.05
    with pytest.raises(ValueError, match="correlation_steps"):
        make_action_noise(0.3, 0)


def test_pre_tanh_penalty_adds_its_term_to_the_td3_actor_loss_and_nothing_else():
    import gymnasium as gym
    from stable_baselines3 import TD3

    import flipperctl.sim  # noqa: F401  (registers the ids)
    from flipperctl.policies.learning.training import actor_pre_tanh, add_pre_tanh_penalty

    env = gym.make("Flipper-Flat-v0")
    try:
        model = TD3("MlpPolicy", env, seed=0, device="cpu", policy_kwargs={"net_arch": [16, 16]})
        with torch.no_grad():  # push the actor into tanh's tails, where the term matters
            model.actor.mu[-2].weight.mul_(40.0)
        weight = 0.3
        obs = torch.as_tensor(np_obs(env, 64))

        def actor_grads(extra_loss):
            model.actor.zero_grad()
            loss = -model.critic.q1_forward(obs, model.actor(obs)).mean() + extra_loss()
            loss.backward()
            return [p.grad.clone() for p in model.actor.parameters()]

        explicit = actor_grads(lambda: weight * actor_pre_tanh(model, obs).pow(2).mean())
        without = actor_grads(lambda: 0.0)
        with torch.no_grad():
            acting = model.actor(obs)
        add_pre_tanh_penalty(model, weight)
        hooked = actor_grads(lambda: 0.0)
        for e, h in zip(explicit, hooked):
            torch.testing.assert_close(h, e, rtol=1e-5, atol=1e-6)  # float32 sums in another order
        assert any((e - w).abs().max() > 1e-3 for e, w in zip(explicit, without))  # the term is not negligible here
        with torch.no_grad():  # acting and target actions: the same outputs, and no hook fires
            torch.testing.assert_close(model.actor(obs), acting)
    finally:
        env.close()


def np_obs(env, n):
    import numpy as np

    env.reset(seed=0)
    return np.stack([env.observation_space.sample() for _ in range(n)]).astype(np.float32)


def test_pre_tanh_penalty_is_refused_for_a2c_and_below_zero(tmp_path):
    path = tmp_path / "pen.toml"
    path.write_text(TINY.replace('reward = "dense"', 'reward = "dense"\npre_tanh_penalty = -0.1'))
    with pytest.raises(ValueError, match="pre_tanh_penalty: must be >= 0.0"):
        TrainConfig.load(path)
    path.write_text(TINY.replace('algo = "td3"', 'algo = "a2c"').replace('reward = "dense"', 'reward = "dense"\npre_tanh_penalty = 0.1').split("[hyperparams]")[0])
    with pytest.raises(ValueError, match="pre_tanh_penalty: is for algo 'td3'"):
        TrainConfig.load(path)


@pytest.mark.slow  # a training run long enough for the effect to show
def test_a_td3_run_with_the_pre_tanh_penalty_ends_with_smaller_pre_tanh_outputs(tmp_path):
    import numpy as np
    from stable_baselines3 import TD3

    from flipperctl.policies.learning.training import actor_pre_tanh

    def pre_tanh_size(weight):
        path = tmp_path / f"pen{weight}.toml"
        path.write_text(TINY.replace('reward = "dense"', f'reward = "dense"\npre_tanh_penalty = {weight}'))
        out = tmp_path / f"run{weight}"
        train(TrainConfig.load(path), out, seed=1, timesteps=400, progress_bar=False)
        model = TD3.load(str(out / "final_model.zip"), device="cpu")
        env = _flat_env()
        obs = torch.as_tensor(np_obs(env, 256))
        env.close()
        with torch.no_grad():
            u = actor_pre_tanh(model, obs)
        return float(np.mean(np.abs(u.numpy())))

    plain, penalised = pre_tanh_size(0.0), pre_tanh_size(5.0)
    print(f"mean |u| after 400 steps: {plain:.3f} without the penalty, {penalised:.3f} with it")
    assert penalised < 0.5 * plain, (plain, penalised)


def _flat_env():
    import gymnasium as gym

    import flipperctl.sim  # noqa: F401  (registers the ids)

    return gym.make("Flipper-Flat-v0")


def test_bench_td3_learner_times_gradient_steps_and_refuses_zero_threads_or_width(capsys):
    from flipperctl.policies.learning import learner_benchmark as bench_td3_learner

    ms = bench_td3_learner.time_gradient_steps(threads=1, steps=2, repeats=2, obs_dim=8, act_dim=2, width=16, batch=32)
    # The defaults are the shipped TD3's, read from its files rather than written here.
    assert bench_td3_learner.shipped_sizes() == {"obs_dim": 224, "act_dim": 5, "width": 256, "batch": 256}
    assert len(ms) == 2 and all(m > 0 for m in ms)
    assert bench_td3_learner.main(["--threads", "0"]) == 2
    assert "must be >= 1" in capsys.readouterr().err
    assert bench_td3_learner.main(["--width", "0"]) == 2
    assert "must be >= 1" in capsys.readouterr().err


def test_mirror_augment_stores_every_transition_and_its_mirror_image(tmp_path):
    import pickle

    import numpy as np

    from flipperctl.onboard import ActionMapping, ObservationBuilder

    path = tmp_path / "mirror.toml"
    path.write_text(TINY.replace('reward = "dense"', 'reward = "dense"\nmirror_augment = true'))
    out = tmp_path / "run"
    train(TrainConfig.load(path), out, seed=2, timesteps=500, progress_bar=False)
    with open(out / "checkpoints" / "replay_buffer_500_steps.pkl", "rb") as f:  # (written by this test's run)
        buf = pickle.load(f)
    n = buf.pos
    assert n % 2 == 0 and 990 <= n <= 1000  # two rows per step (the checkpoint is saved around step 500)
    builder, mapping = ObservationBuilder(), ActionMapping()
    obs, mirrored = buf.observations[0:n:2, 0], buf.observations[1:n:2, 0]
    np.testing.assert_array_equal(mirrored, builder.mirror(obs))
    np.testing.assert_array_equal(buf.next_observations[1:n:2, 0], builder.mirror(buf.next_observations[0:n:2, 0]))
    np.testing.assert_array_equal(buf.actions[1:n:2, 0], mapping.mirror(buf.actions[0:n:2, 0]))
    np.testing.assert_array_equal(buf.rewards[1:n:2], buf.rewards[0:n:2])
    # Raw observations, not VecNormalize's (SB3 normalises on sampling): the forward speed
    # command is the operator's, a fraction of the top speed, one value per episode
    # (normalised, it would spread around 0).
    speed = obs[:, builder.slices["commanded_speed"]]
    assert np.all((speed > 0.3) & (speed <= 1)) and len(np.unique(speed)) <= 10


def test_mirror_augment_with_n_step_returns_keeps_each_column_in_order(tmp_path):
    import pickle

    import numpy as np

    from flipperctl.onboard import ActionMapping, ObservationBuilder
    from flipperctl.policies.learning.mirror import MirroredNStepReplayBuffer

    path = tmp_path / "mirror_nstep.toml"
    path.write_text(TINY.replace('reward = "dense"', 'reward = "dense"\nmirror_augment = true').replace("[hyperparams]", "[hyperparams]\nn_steps = 3"))
    out = tmp_path / "run"
    train(TrainConfig.load(path), out, seed=2, timesteps=500, progress_bar=False)
    with open(out / "checkpoints" / "replay_buffer_500_steps.pkl", "rb") as f:  # (written by this test's run)
        buf = pickle.load(f)
    assert isinstance(buf, MirroredNStepReplayBuffer) and buf.n_steps == 3 and buf.gamma == 0.98
    assert buf.n_envs == 2 and 495 <= buf.pos <= 500  # one row per step, the mirror image beside it
    n, builder, mapping = buf.pos, ObservationBuilder(), ActionMapping()
    np.testing.assert_array_equal(buf.observations[:n, 1], builder.mirror(buf.observations[:n, 0]))
    np.testing.assert_array_equal(buf.next_observations[:n, 1], builder.mirror(buf.next_observations[:n, 0]))
    np.testing.assert_array_equal(buf.actions[:n, 1], mapping.mirror(buf.actions[:n, 0]))
    np.testing.assert_array_equal(buf.rewards[:n, 1], buf.rewards[:n, 0])
    # Each column holds consecutive steps of one episode: a row's next observation is the next row's observation.
    cont = ~buf.dones[: n - 1, 0].astype(bool)
    np.testing.assert_array_equal(buf.next_observations[: n - 1, :][cont], buf.observations[1:n, :][cont])

    # A sample's reward is the discounted sum over the next 3 rows of its own column, original or mirrored.
    rows = np.arange(0, n - 3, 7)
    np.random.seed(0)
    s = buf._get_samples(rows)  # env=None: raw observations, so a sample's observation and action name its column
    seen = set()
    for k, i in enumerate(rows):
        same = (buf.observations[i] == s.observations[k].numpy()).all(axis=1) & (buf.actions[i] == s.actions[k].numpy()).all(axis=1)
        (col,) = np.flatnonzero(same)
        seen.add(col)
        m = 3
        for j in range(3):
            if buf.dones[i + j, col] or buf.timeouts[i + j, col]:
                m = j + 1
                break
        expected = sum(0.98**j * buf.rewards[i + j, col] for j in range(m))
        assert float(s.rewards[k]) == pytest.approx(expected, rel=1e-5)
        assert float(s.discounts[k]) == pytest.approx(0.98**m, rel=1e-6)
        np.testing.assert_array_equal(s.next_observations[k].numpy(), buf.next_observations[i + m - 1, col])
    assert seen == {0, 1}


def test_mirror_augment_is_refused_for_a2c(tmp_path):
    path = tmp_path / "a2c.toml"
    path.write_text('algo = "a2c"\nmirror_augment = true\n')
    with pytest.raises(ValueError, match="mirror_augment: is for algo 'td3'"):
        TrainConfig.load(path)
    path.write_text('algo = "td3"\nmirror_augment = true\n[hyperparams]\nn_steps = 0\n')
    with pytest.raises(ValueError, match="hyperparams.n_steps: .* must be an integer >= 1; got 0"):
        TrainConfig.load(path)


def test_a_gated_residual_environment_applies_the_baseline_alone_on_stairs_up():
    """With residual_gate "stairs_up" the training environment drives the baseline's action where
    the baseline sees a flight of stairs up, whatever the agent asks, and prices no correction there
    (residual_size 0); elsewhere baseline + scale * action, as without a gate."""
    import numpy as np

    from flipperctl.policies.learning.residual import ResidualActionWrapper, combine
    from flipperctl.sim.env import FlipperEnv

    env = FlipperEnv(terrain="stairs_up", difficulty=0.5, randomize=False)
    applied = []
    inner_step = env.step
    env.step = lambda a: (applied.append(np.array(a)), inner_step(a))[1]
    wrapped = ResidualActionWrapper(env, 0.4, "stairs_up")
    try:
        obs, _ = wrapped.reset(seed=0)
        agent = np.full(5, 0.7, dtype=np.float32)
        shut = opened = 0
        for _ in range(200):
            flagged = wrapped.baseline.stairs_up_ahead(obs)
            base = wrapped.baseline(obs)
            obs, _, terminated, truncated, info = wrapped.step(agent)
            if flagged:
                np.testing.assert_array_equal(applied[-1], combine(base, np.zeros(5), 0.4))
                assert info["residual_size"] == 0.0
                shut += 1
            else:
                np.testing.assert_array_equal(applied[-1], combine(base, agent, 0.4))
                assert info["residual_size"] > 0.4
                opened += 1
            if terminated or truncated:
                break
    finally:
        wrapped.close()
    assert shut > 20 and opened > 20


def test_config_refuses_an_unknown_gate_and_a_gate_without_a_residual():
    with pytest.raises(ValueError, match="residual_gate: must be one of stairs_up, none; got 'ramps'"):
        TrainConfig(algo="td3", residual_scale=0.4, residual_gate="ramps").validate()
    with pytest.raises(ValueError, match="needs a residual policy"):
        TrainConfig(algo="td3", residual_gate="stairs_up").validate()
    TrainConfig(algo="td3", residual_scale=0.4, residual_gate="stairs_up").validate()


def test_config_belly_push_baseline_is_for_a_residual_and_reaches_the_training_wrapper():
    from flipperctl.policies.learning.residual import ResidualActionWrapper
    from flipperctl.sim.env import FlipperEnv

    with pytest.raises(ValueError, match="baseline_belly_push: is for a residual policy"):
        TrainConfig(algo="td3", baseline_belly_push=True).validate()
    with pytest.raises(ValueError, match="baseline_belly_push: must be true or false"):
        TrainConfig(algo="td3", residual_scale=0.4, baseline_belly_push="yes").validate()
    TrainConfig(algo="td3", residual_scale=0.4, baseline_belly_push=True).validate()
    env = FlipperEnv(terrain="flat")
    try:
        assert ResidualActionWrapper(env, 0.4, None, belly_push=True).baseline.belly_push
        assert not ResidualActionWrapper(env, 0.4).baseline.belly_push
    finally:
        env.close()


TINY_A2C = """
algo = "a2c"
env = "Flipper-Flat-v0"
reward = "dense"
n_envs = 2
vec_env = "dummy"
normalize_obs = true
eval_every = 1000000
eval_episodes = 1
eval_seed = 10000
checkpoint_every = 1000000
[hyperparams]
n_steps = 16
policy_kwargs = { net_arch = [32, 32] }
"""


@pytest.mark.slow  # two training runs to compare, weight for weight
def test_a_run_stopped_at_the_step_its_time_limit_stopped_it_ends_with_the_same_weights(tmp_path):
    """The exact reproduction of a shipped final model from a capped run (--stop-at-step)."""
    import pickle

    from stable_baselines3 import A2C

    path = tmp_path / "tiny_a2c.toml"
    path.write_text(TINY_A2C)
    capped_cfg = TrainConfig.load(path)
    capped_cfg.max_minutes = 0.05  # 3 s: the clock stops it, at a step no one chose
    capped = train(capped_cfg, tmp_path / "capped", seed=5, timesteps=10**6, progress_bar=False)
    steps = capped["timesteps"]
    assert 0 < steps < 10**6
    again = train(TrainConfig.load(path), tmp_path / "stopped", seed=5, timesteps=10**6, progress_bar=False, stop_at_step=steps)
    assert again["timesteps"] == steps
    models = [A2C.load(str(tmp_path / run / "final_model.zip"), device="cpu") for run in ("capped", "stopped")]
    for a, b in zip(*(m.policy.parameters() for m in models)):
        assert torch.equal(a, b)
    # The observation statistics include the rollout the limit cut short, the weights do not.
    rms = [pickle.loads((tmp_path / run / "final_vecnormalize.pkl").read_bytes()).obs_rms for run in ("capped", "stopped")]
    assert rms[0].count == rms[1].count
    assert np.array_equal(rms[0].mean, rms[1].mean) and np.array_equal(rms[0].var, rms[1].var)
