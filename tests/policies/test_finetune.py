"""Fine-tuning from a student: the TD3 actor starts as the student, a terrain curriculum, a tip-over constraint."""

from __future__ import annotations

import json
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch

import flipperctl.sim  # noqa: F401  (registers the ids)
from flipperctl.onboard.schema import ConfigError
from flipperctl.policies.learning.callbacks import TipOverConstraint
from flipperctl.policies.learning.curriculum import CurriculumConfig, TerrainCurriculum
from flipperctl.policies.learning.finetune import initialise_from_policy, student_hidden
from flipperctl.policies.learning.imitation import Student, actor_mlp, export_student
from flipperctl.policies.learning.training import TrainConfig, train
from flipperctl.policies.runtime.exported import load_policy

from test_training import TINY, TINY_A2C  # (pytest puts this folder on the path)


@pytest.fixture(scope="module")
def student_dir(tmp_path_factory):
    """A small student (random weights, statistics of real observations) exported as flipper imitate does."""
    env = gym.make("Flipper-Flat-v0")
    u = env.unwrapped
    obs = np.array([env.reset(seed=s)[0] for s in range(8)])
    torch.manual_seed(123)  # not the TD3 models' seed: their fresh actors must differ from it
    student = Student(actor_mlp(obs.shape[1], 5, (32, 32)), obs.mean(0), obs.var(0) + 0.1)
    out = export_student(student, tmp_path_factory.mktemp("student") / "stage_0", u.builder, u.mapping, 20.0, u.robot, {"method": "test"})
    env.close()
    return out


def test_actor_starts_as_the_student_with_its_normalisation(student_dir):
    from stable_baselines3 import TD3
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    assert student_hidden(student_dir) == [32, 32]
    venv = VecNormalize(DummyVecEnv([lambda: gym.make("Flipper-Flat-v0")]), norm_reward=False)
    model = TD3("MlpPolicy", venv, seed=0, device="cpu", policy_kwargs={"net_arch": [32, 32]})
    policy = load_policy(student_dir)
    initialise_from_policy(model, venv, student_dir)
    obs = venv.reset()
    for _ in range(5):
        raw = venv.get_original_obs()[0]
        action, _ = model.predict(obs, deterministic=True)
        np.testing.assert_allclose(action[0], policy(raw), atol=1e-5)  # what the exported student does
        obs, *_ = venv.step(action)
    np.testing.assert_array_equal(venv.obs_rms.mean, json.loads((student_dir / "policy.json").read_text())["observation_normalization"]["mean"])
    for a, b in zip(model.actor.parameters(), model.actor_target.parameters()):
        assert torch.equal(a, b)
    wrong = TD3("MlpPolicy", venv, seed=0, device="cpu", policy_kwargs={"net_arch": [16, 16]})
    with pytest.raises(ValueError, match=r"do not fit the actor's .*net_arch to \[32, 32\]\)"):
        initialise_from_policy(wrong, venv, student_dir)
    venv.close()


def test_a2c_policy_starts_as_the_student_with_its_normalisation(tmp_path, student_dir):
    from stable_baselines3 import A2C

    path = tmp_path / "a2c_ft.toml"
    path.write_text(TINY_A2C.replace('reward = "dense"', f'reward = "dense"\ninit_policy = "{student_dir}"\nactor_warmup_steps = 1000')
                    .replace("n_steps = 16", "n_steps = 16\nuse_sde = true").replace("[32, 32]", "[32, 32], log_std_init = -3.0"))
    train(TrainConfig.load(path), tmp_path / "run", seed=0, timesteps=64, progress_bar=False)
    model = A2C.load(str(tmp_path / "run" / "final_model.zip"), device="cpu")  # the critic learnt, the actor held: still the student
    import pickle

    with open(tmp_path / "run" / "final_vecnormalize.pkl", "rb") as fh:
        norm = pickle.load(fh)
    policy = load_policy(student_dir)
    env = gym.make("Flipper-Flat-v0")
    obs, _ = env.reset(seed=3)
    for _ in range(5):
        action, _ = model.predict(norm.normalize_obs(obs), deterministic=True)
        np.testing.assert_allclose(action, policy(obs), atol=1e-5)
        obs, *_ = env.step(action)
    env.close()
    mean = json.loads((student_dir / "policy.json").read_text())["observation_normalization"]["mean"]
    np.testing.assert_array_equal(norm.obs_rms.mean, mean)


def test_finetuning_holds_the_actor_until_the_warmup_then_trains_it(tmp_path, student_dir):
    from stable_baselines3 import TD3

    path = tmp_path / "finetune.toml"
    path.write_text(TINY.replace('reward = "dense"', f'reward = "dense"\ninit_policy = "{student_dir}"\nactor_warmup_steps = 250\ntip_rate_limit = 0.1')
                    .replace("checkpoint_every = 500", "checkpoint_every = 200"))
    cfg = TrainConfig.load(path)
    train(cfg, tmp_path / "moved", seed=0, timesteps=350, progress_bar=False)
    student = [torch.as_tensor(w) for w in _student_tensors(student_dir)]
    held = TD3.load(str(tmp_path / "moved" / "checkpoints" / "model_200_steps.zip"), device="cpu")
    moved = TD3.load(str(tmp_path / "moved" / "final_model.zip"), device="cpu")
    assert all(torch.equal(a, b) for a, b in zip(_actor_tensors(held), student))  # critic only, 100 gradient steps
    assert not all(torch.equal(a, b) for a, b in zip(_actor_tensors(moved), student))
    import pickle  # the run's own normalisation file (SB3 writes it with pickle)

    with open(tmp_path / "moved" / "final_vecnormalize.pkl", "rb") as fh:
        norm = pickle.load(fh)
    mean = json.loads((student_dir / "policy.json").read_text())["observation_normalization"]["mean"]
    np.testing.assert_array_equal(norm.obs_rms.mean, mean)  # fixed: never updated by training
    constraint = json.loads((tmp_path / "moved" / "constraint.json").read_text())
    assert constraint["limit"] == 0.1 and constraint["base_weight"] == -10.0


def _student_tensors(folder):
    from safetensors.numpy import load_file

    weights = load_file(str(folder / "policy.safetensors"))
    meta = json.loads((folder / "policy.json").read_text())
    return [weights[layer[k]] for layer in meta["network"] if layer["type"] == "linear" for k in ("weight", "bias")]


def _actor_tensors(model):
    return [t.detach() for m in model.actor.mu if isinstance(m, torch.nn.Linear) for t in (m.weight, m.bias)]


def test_finetuning_settings_are_checked(tmp_path, student_dir):
    with pytest.raises(ConfigError, match="anchor_alpha: is for algo 'td3'"):
        TrainConfig(algo="a2c", init_policy=str(student_dir), anchor_alpha=2.5).validate()
    with pytest.raises(ConfigError, match="use_sde: must be true for A2C from init_policy"):
        plain = tmp_path / "plain_a2c.toml"
        plain.write_text(TINY_A2C.replace('reward = "dense"', f'reward = "dense"\ninit_policy = "{student_dir}"'))
        train(TrainConfig.load(plain), tmp_path / "a2c_run", timesteps=10, progress_bar=False)
    with pytest.raises(ConfigError, match="init_policy: starts a policy that acts alone"):
        TrainConfig(algo="td3", init_policy=str(student_dir), residual_scale=0.4).validate()
    with pytest.raises(ConfigError, match="init_policy: must be the folder of an exported policy"):
        TrainConfig(algo="td3", init_policy=str(tmp_path / "nothing")).validate()
    lava = tmp_path / "lava.toml"
    lava.write_text(TINY + '[curriculum]\nterrains = ["step_up", "lava"]\n')
    with pytest.raises(ConfigError, match="curriculum.terrains: 'lava' is no terrain family"):
        TrainConfig.load(lava)
    with pytest.raises(ConfigError, match="net_arch: must be the init_policy's hidden layers"):
        wide = tmp_path / "wide.toml"
        wide.write_text(TINY.replace('reward = "dense"', f'reward = "dense"\ninit_policy = "{student_dir}"').replace("[32, 32]", "[64, 64]"))
        train(TrainConfig.load(wide), tmp_path / "run", timesteps=10, progress_bar=False)


class _Course(gym.Env):
    """Stands in for FlipperEnv: records the reset options and ends each episode as told."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,))
    action_space = gym.spaces.Box(-1.0, 1.0, (1,))

    def __init__(self) -> None:
        self.options: list[dict] = []
        self.outcome = "goal"

    def reset(self, *, seed=None, options=None):
        self.options.append(dict(options or {}))
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        info = {"goal_reached": self.outcome == "goal", "tipped": self.outcome == "tipped", "stuck": False}
        return np.zeros(1, dtype=np.float32), 0.0, True, False, info


def test_curriculum_raises_a_terrain_it_crosses_and_lowers_one_it_tips_on():
    inner = _Course()
    env = TerrainCurriculum(inner, CurriculumConfig(terrains=["step_up", "trench"], start=0.3, step=0.1, spread=0.2))
    env.reset(seed=4)
    for _ in range(40):
        terrain = inner.options[-1]["terrain"]
        inner.outcome = "goal" if terrain == "step_up" else "tipped"
        level = env.levels[terrain]
        assert level - 0.2 - 1e-9 <= inner.options[-1]["difficulty"] <= level + 1e-9
        _, _, _, _, info = env.step(np.zeros(1))
        assert info["curriculum_levels"] == env.levels
        env.reset()
    assert env.levels["step_up"] == pytest.approx(1.0) and env.levels["trench"] == 0.0
    assert {o["terrain"] for o in inner.options} == {"step_up", "trench"}
    env.reset(options={"terrain": "flat", "difficulty": 0.5})  # the caller's own options win
    assert inner.options[-1] == {"terrain": "flat", "difficulty": 0.5}


class _Envs:
    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def env_method(self, name, *args):
        self.calls.append((name, *args))


class _Logger:
    def record(self, *args) -> None:
        pass


def test_tip_over_multiplier_rises_above_the_limit_and_falls_back_to_zero():
    c = TipOverConstraint(limit=0.1, base_weight=-10.0, rate=20.0, window=10)
    envs = _Envs()
    c.num_timesteps = 0
    c.model = SimpleNamespace(logger=_Logger(), get_env=lambda: envs)  # what BaseCallback reads of the model

    def episodes(tipped: int, total: int) -> None:
        for k in range(total):
            c.locals = {"dones": [True], "infos": [{"tipped": k < tipped}]}
            c._on_step()

    episodes(5, 10)  # a rate of 0.5 against a limit of 0.1
    assert c.multiplier == pytest.approx(8.0) and envs.calls[-1] == ("set_weight", "tipped", pytest.approx(-18.0))
    episodes(0, 50)  # none: the multiplier falls by 2 per window, never below zero
    assert c.multiplier == 0.0 and envs.calls[-1] == ("set_weight", "tipped", -10.0)
    assert [round(h["tip_rate"], 2) for h in c.history] == [0.5] + [0.0] * 5 and c.history[4]["multiplier"] == 0.0


def test_anchor_pulls_the_actor_back_to_the_student(student_dir):
    """TD3+BC's term: the actor's gradient gains (mean |Q| / alpha) * 2 (pi - student) / numel."""
    from stable_baselines3 import TD3
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from flipperctl.policies.learning.finetune import add_policy_anchor, policy_network

    venv = VecNormalize(DummyVecEnv([lambda: gym.make("Flipper-Flat-v0")]), norm_reward=False)
    model = TD3("MlpPolicy", venv, seed=0, device="cpu", policy_kwargs={"net_arch": [32, 32]})
    obs = torch.randn(16, venv.observation_space.shape[0])
    model.actor(obs).sum().backward()  # without the anchor
    plain = [p.grad.clone() for p in model.actor.parameters()]
    model.actor.zero_grad()
    hook = add_policy_anchor(model, student_dir, alpha=2.5)
    model.actor(obs).sum().backward()
    anchored = [p.grad.clone() for p in model.actor.parameters()]
    hook.remove()
    # The extra gradient is that of the anchor's loss alone, computed directly.
    with torch.no_grad():
        scale = float(model.critic.q1_forward(obs, model.actor(obs)).abs().mean()) / 2.5
        target = policy_network(student_dir)(obs)
    model.actor.zero_grad()
    (scale * ((model.actor(obs) - target) ** 2).mean()).backward()
    direct = [p.grad.clone() for p in model.actor.parameters()]
    for p0, p1, d in zip(plain, anchored, direct):
        torch.testing.assert_close(p1 - p0, d, rtol=1e-3, atol=1e-5)  # (float32: a difference of two gradients)
    assert max(float(d.abs().max()) for d in direct) > 1e-4  # a real pull: the random actor is far from the student
    venv.close()


def test_recipe_makes_a_policy_from_nothing_with_its_learning_curve(tmp_path, capsys):
    """Imitation, fine-tuning, the held-out choice, the curve: a tiny recipe on flat ground."""
    from flipperctl.tools.cli import main

    config = tmp_path / "tiny.toml"
    config.write_text(TINY.replace('reward = "dense"', 'reward = "dense"\nactor_warmup_steps = 100\nanchor_alpha = 2.5').replace("eval_every = 1000", "eval_every = 150"))
    recipe = tmp_path / "tiny_recipe.toml"
    recipe.write_text(f'config = "{config}"\ntimesteps = 300\nworkers = 1\n[imitation]\nteacher = "baseline-belly-push"\nterrain = "flat"\n'
                      'episodes = 2\ndagger_iterations = 1\ndagger_episodes = 1\n[imitation.cloning]\nhidden = [32, 32]\nepochs = 2\n')
    out = tmp_path / "made"
    assert main(["train", "--recipe", str(recipe), "--out", str(out), "--seed", "1", "--no-progress"]) == 0
    record = json.loads((out / "recipe.json").read_text())
    assert record["seed"] == 1 and set(record["references"]) == {"baseline-belly-push", "expert"}
    phases = [p["phase"] for p in record["curve"]]
    assert phases == ["imitation", "imitation", "fine-tuning", "fine-tuning"]
    minutes = [p["minutes"] for p in record["curve"]]
    assert minutes == sorted(minutes) and minutes[0] > 0
    assert record["chosen_checkpoint"] in (150, 300)
    assert (out / "learning_curve.png").stat().st_size > 10_000
    load_policy(out / "policy")  # the export: safe format, this robot
    student = json.loads((out / "student" / "imitation.json").read_text())
    assert student["settings"]["first_seed"] == 201000 and student["settings"]["cloning"]["seed"] == 1
    with pytest.raises(SystemExit, match="--recipe states the training itself; drop --algo"):
        main(["train", "--recipe", str(recipe), "--algo", "td3", "--out", str(out)])
    with pytest.raises(SystemExit, match="drop --timesteps, --max-minutes"):
        main(["train", "--recipe", str(recipe), "--timesteps", "10", "--max-minutes", "0", "--out", str(out)])
    # The run is the measurement: `flipper bench recipes` collects it for BENCHMARKS.md.
    from flipperctl.integration.benchmark_report import render_recipes

    bench = tmp_path / "bench"
    assert main(["bench", "recipes", str(out), "--results", str(bench)]) == 0
    collected = json.loads((bench / "recipes.json").read_text())
    assert collected["results"]["runs"][0]["curve"] == record["curve"] and (bench / "recipe_curves.png").exists()
    row = [ln for ln in render_recipes(collected) if ln.startswith(f"| {recipe} | 1 |")]
    assert len(row) == 1 and f"| {record['chosen_checkpoint']} |" in row[0]
    assert main(["bench", "recipes", str(tmp_path), "--results", str(bench)]) == 2
    assert f"{tmp_path} is no recipe run" in capsys.readouterr().err

