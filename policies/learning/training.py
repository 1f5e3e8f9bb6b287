"""Training with stable-baselines3 (A2C, TD3) on the simulator's environments.

Hyperparameters live in TOML files (policies/configs/): one base config per
algorithm (td3.toml, a2c.toml: the rl-baselines3-zoo pybullet settings) and,
for each shipped policy, a config that ``extends`` its base and states only
what it changes (TrainConfig).  A run directory
holds everything needed to continue or reproduce it:

    run.json              the exact command-line arguments, config and versions
    checkpoints/          model (+ replay buffer, + normalisation) every N steps
    tb/                   TensorBoard logs (losses, episode stats, reward terms, evaluations)
    evaluations.json      periodic evaluation on held-out seeds
    final_model.zip, final_vecnormalize.pkl
    learning_curve.png

``resume=True`` continues from the newest checkpoint of the run directory after
the process was killed.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import platform
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from ...onboard.schema import Checked, ConfigError, extends_finder, load, named_file, setting
from ..runtime.gates import GATES
from .curriculum import CurriculumConfig
from .rewards import PRESETS, RESIDUAL_TERMS, RewardConfig, RewardWrapper

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
ALGOS = ("a2c", "td3")
# Hyperparameters of ours beside the algorithm's own keyword arguments (train() turns them into SB3 objects).
EXTRA_HYPERPARAMS = {"td3": ("action_noise_sigma", "action_noise_correlation_steps"), "a2c": ()}
# SB3 arguments a config cannot set: train() passes them, or they take objects TOML cannot hold.
FIXED_ARGUMENTS = ("self", "policy", "env", "seed", "device", "verbose", "tensorboard_log", "_init_setup_model", "action_noise",
                   "replay_buffer_class", "replay_buffer_kwargs", "rollout_buffer_class", "rollout_buffer_kwargs")


@dataclass
class TrainConfig(Checked):
    """One training run's settings, read from a TOML file of policies/configs/ (or any path).

    A file states what it changes from another with ``extends = "NAME"`` (onboard.schema):
    its keys replace the parent's, tables (hyperparams, env_kwargs ...) merge key by key."""

    algo: str = setting(choices=ALGOS)
    env: str = "Flipper-Mixed-v0"
    reward: str = setting("dense", choices=PRESETS)
    # Weights that override the preset's (policies.learning.rewards.RewardConfig.weights).
    reward_weights: dict[str, float] = field(default_factory=dict)
    n_envs: int = setting(2, low=1)
    vec_env: str = setting("subproc", choices=("subproc", "dummy"))  # dummy: one process
    normalize_obs: bool = True
    # The algorithm's keyword arguments (SB3's A2C / TD3) and EXTRA_HYPERPARAMS.
    hyperparams: dict[str, Any] = field(default_factory=dict)
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    # Merged over env_kwargs for the training envs only (for example a harder
    # difficulty range): the held-out evaluation keeps env_kwargs, so checkpoints
    # are still picked on the distribution the policy is measured on.
    train_env_kwargs: dict[str, Any] = field(default_factory=dict)
    # Learn a correction of the baseline controller (policies.learning.residual); 0 learns from scratch.
    residual_scale: float = setting(0.0, low=0.0)
    # Where the baseline acts alone (policies.runtime.gates; e.g. "stairs_up"); None: the correction acts everywhere.
    residual_gate: str | None = setting(None, choices=(*GATES, None))
    # The baseline under a residual policy with its belly_push rule (policies.runtime.baseline); the export
    # records it, so the runtime builds the same baseline.
    baseline_belly_push: bool = False
    # Zero the policy's output layer at the start, so a residual policy begins as
    # exactly the baseline controller and exploration noise is the only deviation.
    zero_init_output: bool = False
    # Train only the critic for this many steps first (callbacks.ActorWarmupCallback): A2C, and
    # TD3 whose actor starts from init_policy.
    actor_warmup_steps: int = setting(0, low=0)
    # TD3 or A2C (with gSDE): start the actor from an exported policy (an imitation student,
    # policies.learning.finetune), keeping its observation normalisation; a path, or None for random weights.
    init_policy: str | None = None
    # TD3 with init_policy: keep the actor near the student's actions, TD3+BC's loss with this
    # alpha (finetune.add_policy_anchor; smaller holds it closer); None: no anchor.
    anchor_alpha: float | None = setting(None, above=0.0)
    # TD3: critics that also see the simulator's true state (policies.learning.asymmetric), the
    # actor the onboard observation alone.
    privileged_critic: bool = False
    # A terrain curriculum for the training envs (policies.learning.curriculum); no terrains: none.
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    # A tip-over rate per training episode to keep to, by a Lagrange multiplier on the reward's
    # tipped weight (callbacks.TipOverConstraint); None: the weight stays fixed.
    tip_rate_limit: float | None = setting(None, low=0.0, high=1.0)
    # TD3: weight of mean(u^2) added to the actor's loss, u its output before the tanh
    # (add_pre_tanh_penalty); 0 leaves SB3's loss as it is.
    pre_tanh_penalty: float = setting(0.0, low=0.0)
    # TD3: store every transition and its left-right mirror image (policies.mirror);
    # with hyperparams n_steps > 1, in SB3's n-step buffer (MirroredNStepReplayBuffer).
    mirror_augment: bool = False
    eval_every: int = setting(25_000, low=1)
    eval_episodes: int = setting(10, low=1)
    eval_seed: int = setting(10_000, low=0)  # held-out: training episodes are seeded from the run seed
    # Worker processes of each held-out evaluation (0: one per core). Training waits while it
    # runs, so its episodes may use every core; the records do not depend on the count.
    eval_workers: int = setting(0, low=0)
    checkpoint_every: int = setting(25_000, low=1)
    max_minutes: float | None = setting(None, low=0.0)  # wall-time limit; 0 or None: none

    @classmethod
    def load(cls, path: str | Path) -> "TrainConfig":
        """The config of a file, or of a name in policies/configs/ (``flipper train --config NAME``),
        with its ``extends`` chain resolved and every field checked; errors name the file."""
        return load(cls, config_path(path), extends_finder(CONFIG_DIR, "config file"))

    def to_dict(self) -> dict:
        """Plain data, as run.json and training.json record it."""
        return dataclasses.asdict(self)

    def relations(self) -> None:
        from ...sim.registration import all_ids

        if self.env not in all_ids():
            raise ConfigError("env", f"must be one of {', '.join(all_ids())}; got {self.env!r}")
        for name, algo, why in (("pre_tanh_penalty", "td3", "its actor ends in a tanh"), ("mirror_augment", "td3", "it fills a replay buffer"),
                                ("anchor_alpha", "td3", "its anchor acts on the deterministic actor's output"),
                                ("privileged_critic", "td3", "its critics are networks of their own")):
            if getattr(self, name) not in (None, False, 0.0) and self.algo != algo:
                raise ConfigError(name, f"is for algo {algo!r} ({why}); got algo {self.algo!r}")
        if self.init_policy:
            if self.zero_init_output:
                raise ConfigError("zero_init_output", "would zero the output layer of the init_policy's network; leave it false with init_policy")
            if self.residual_scale > 0:
                raise ConfigError("init_policy", f"starts a policy that acts alone; got residual_scale {self.residual_scale}")
            if not self.normalize_obs:
                raise ConfigError("init_policy", "needs normalize_obs = true (the policy's own normalisation is applied there)")
            if not Path(self.init_policy).is_dir():
                raise ConfigError("init_policy", f"must be the folder of an exported policy; {self.init_policy!r} is none")
        allowed = hyperparameter_names(self.algo)
        for key in self.hyperparams:
            if key not in allowed:
                raise ConfigError(f"hyperparams.{key}", f"is no {self.algo.upper()} hyperparameter; allowed: {', '.join(allowed)}")
        if self.algo == "td3" and not (isinstance(self.hyperparams.get("n_steps", 1), int) and self.hyperparams.get("n_steps", 1) >= 1):
            raise ConfigError("hyperparams.n_steps", f"(TD3's n-step returns) must be an integer >= 1; got {self.hyperparams['n_steps']!r}")
        if self.residual_gate is not None and self.residual_scale <= 0:
            raise ConfigError("residual_gate", f"{self.residual_gate!r} needs a residual policy (residual_scale > 0); got residual_scale {self.residual_scale}")
        try:
            self.curriculum.validate()
        except ConfigError as exc:
            raise exc.within("curriculum") from None
        if self.baseline_belly_push and self.residual_scale <= 0:
            raise ConfigError("baseline_belly_push", f"is for a residual policy (residual_scale > 0); got residual_scale {self.residual_scale}")
        try:
            weights = RewardConfig(preset=self.reward, weights=dict(self.reward_weights)).resolved()
        except ConfigError as exc:  # weights.TERM: the bad term and the allowed ones
            raise ConfigError("reward_" + exc.field, exc.message) from None
        residual_terms = sorted(set(weights) & set(RESIDUAL_TERMS))
        if residual_terms and self.residual_scale <= 0:
            raise ConfigError("reward_weights", f"terms {residual_terms} need a residual policy (residual_scale > 0); got residual_scale {self.residual_scale}")
        for name in ("env_kwargs", "train_env_kwargs"):
            try:
                check_env_kwargs(getattr(self, name))
            except ConfigError as exc:
                raise exc.within(name) from None


def config_path(name_or_path: str | Path) -> Path:
    """A config file: ``name_or_path`` itself, else policies/configs/NAME.toml."""
    return named_file(name_or_path, CONFIG_DIR, "config file")


@functools.cache
def hyperparameter_names(algo: str) -> tuple[str, ...]:
    """The hyperparams keys a config of ``algo`` may set: the SB3 class's keyword arguments and ours."""
    import inspect

    from stable_baselines3 import A2C, TD3

    params = inspect.signature({"a2c": A2C, "td3": TD3}[algo].__init__).parameters
    return tuple(p for p in params if p not in FIXED_ARGUMENTS) + EXTRA_HYPERPARAMS[algo]


def check_env_kwargs(kwargs: dict[str, Any]) -> None:
    """The keyword arguments of a simulator environment (sim.env.FlipperEnv), checked as the env checks them."""
    import inspect

    from ...sim.config import EnvConfig
    from ...sim.env import FlipperEnv

    allowed = [p for p in inspect.signature(FlipperEnv.__init__).parameters if p != "self"]
    for key in kwargs:
        if key not in allowed:
            raise ConfigError(key, f"unknown environment argument; allowed: {', '.join(allowed)}")
    over: dict[str, Any] = {}
    if kwargs.get("terrain") is not None:
        over["family"] = kwargs["terrain"]
    d = kwargs.get("difficulty")
    if d is not None:
        over["difficulty"] = [d, d] if isinstance(d, (int, float)) and not isinstance(d, bool) else d
    try:
        config = EnvConfig.from_dict(kwargs.get("config") or {})
    except ConfigError as exc:
        raise exc.within("config") from None
    try:
        EnvConfig.from_dict({"terrain": over}, base=config)
    except ConfigError as exc:
        exc.field = {"terrain.family": "terrain"}.get(exc.field, exc.field.replace("terrain.", "", 1))
        raise
    for key in ("blind", "randomize"):
        if kwargs.get(key) is not None and not isinstance(kwargs[key], bool):
            raise ConfigError(key, f"must be true or false, got {kwargs[key]!r}")


def _schedule(value: Any) -> Any:
    """'lin_0.001' -> a linear schedule from 0.001 to 0 (the zoo's notation)."""
    if isinstance(value, str) and value.startswith("lin_"):
        start = float(value[4:])
        return lambda progress_remaining: progress_remaining * start
    return value


def make_env_fn(env_id: str, seed: int, rank: int, reward: RewardConfig, env_kwargs: dict, monitor_dir: str | None = None, residual_scale: float = 0.0, residual_gate: str | None = None,
                belly_push: bool = False, curriculum: CurriculumConfig | None = None, privileged_critic: bool = False):
    """A picklable factory for one training environment."""

    def _init() -> gym.Env:
        import flipperctl.sim  # noqa: F401  (registers the ids in the worker process)
        from stable_baselines3.common.monitor import Monitor

        env = gym.make(env_id, **env_kwargs)
        if curriculum is not None and curriculum.terrains:
            from .curriculum import TerrainCurriculum

            env = TerrainCurriculum(env, curriculum)
        if residual_scale > 0:
            from .residual import ResidualActionWrapper

            env = ResidualActionWrapper(env, residual_scale, residual_gate, belly_push)
        env = RewardWrapper(env, reward)
        if privileged_critic:
            from .asymmetric import PrivilegedObservation

            env = PrivilegedObservation(env)
        env = Monitor(env, filename=None if monitor_dir is None else os.path.join(monitor_dir, str(rank)), info_keywords=("is_success",))
        env.reset(seed=seed + rank)
        env.action_space.seed(seed + rank)
        return env

    return _init


def checkpoint_steps(run_dir: Path) -> list[int]:
    """The step counts of the run's checkpoints (checkpoints/model_N_steps.zip), ascending."""
    found = (re.match(r"model_(\d+)_steps\.zip", f.name) for f in (Path(run_dir) / "checkpoints").glob("model_*_steps.zip"))
    return sorted(int(m.group(1)) for m in found if m)


def checkpoint_files(run_dir: Path, step: int) -> tuple[Path, Path]:
    """The model and VecNormalize files of the run's checkpoint at ``step``."""
    folder = Path(run_dir) / "checkpoints"
    return folder / f"model_{step}_steps.zip", folder / f"vecnormalize_{step}_steps.pkl"


def _latest_checkpoint(run_dir: Path) -> tuple[Path, int] | None:
    steps = checkpoint_steps(run_dir)
    return (checkpoint_files(run_dir, steps[-1])[0], steps[-1]) if steps else None


def training_envs(config: TrainConfig, env_id: str, seed: int, reward_cfg: RewardConfig):
    """The run's vectorised training envs (before observation normalisation): ``n_envs`` of
    ``env_id`` with the training reward, in worker processes or in this one."""
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    train_kwargs = {**config.env_kwargs, **config.train_env_kwargs}
    fns = [make_env_fn(env_id, seed * 1000, i, reward_cfg, train_kwargs, residual_scale=config.residual_scale, residual_gate=config.residual_gate,
                       belly_push=config.baseline_belly_push, curriculum=config.curriculum, privileged_critic=config.privileged_critic)
           for i in range(config.n_envs)]
    return SubprocVecEnv(fns, start_method="spawn") if config.vec_env == "subproc" and config.n_envs > 1 else DummyVecEnv(fns)


def train(
    config: TrainConfig,
    out_dir: str | Path,
    seed: int = 0,
    timesteps: int = 100_000,
    resume: bool = False,
    reward: str | None = None,
    env_id: str | None = None,
    progress_bar: bool = True,
    command: list[str] | None = None,
    stop_at_step: int | None = None,
) -> dict:
    """Train (or continue) one run; returns a summary dict.

    ``stop_at_step`` stops the run at that environment step, as its wall-time limit stopped an
    earlier run there (callbacks.StepLimitCallback): the exact reproduction of a capped run."""
    import torch
    from stable_baselines3 import A2C, TD3
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecNormalize

    from .exploration import make_action_noise
    from .callbacks import ActorWarmupCallback, HeldOutEvalCallback, RewardTermLogger, StepLimitCallback, TimeLimitCallback, TipOverConstraint, VecCheckpointCallback
    from .held_out import eval_worker_count

    torch.set_num_threads(1)  # two cores: env workers and the learner share them
    config.validate()
    if config.anchor_alpha is not None and not config.init_policy:  # (a config may leave the policy to the command line)
        raise ConfigError("anchor_alpha", "keeps the actor near init_policy, and there is none (flipper train --init-policy POLICY)")
    env_id = env_id or config.env
    reward_name = reward or config.reward
    out = Path(out_dir)
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    algo_cls = {"a2c": A2C, "td3": TD3}[config.algo]
    hp = {k: _schedule(v) for k, v in config.hyperparams.items()}
    gamma = float(hp.get("gamma", 0.99))
    reward_cfg = RewardConfig(preset=reward_name, weights=dict(config.reward_weights), gamma=gamma)
    reward_cfg.resolved()  # validate early

    set_random_seed(seed)
    venv = training_envs(config, env_id, seed, reward_cfg)
    latest = _latest_checkpoint(out) if resume else None
    if resume and latest is None:
        print(f"no checkpoint in {out / 'checkpoints'}: starting a new run")
    if config.normalize_obs:
        saved_stats = checkpoint_files(out, latest[1])[1] if latest is not None else None
        if saved_stats is not None and saved_stats.exists():
            venv = VecNormalize.load(str(saved_stats), venv)
            venv.training = not config.init_policy  # a student's statistics stay fixed
        else:
            venv = VecNormalize(venv, norm_obs=True, norm_reward=False, clip_obs=10.0, gamma=gamma)

    correlation_steps = int(hp.pop("action_noise_correlation_steps", 1))
    if "action_noise_sigma" in hp:
        sigma = float(hp.pop("action_noise_sigma"))
        hp["action_noise"] = make_action_noise(sigma, correlation_steps, size=venv.action_space.shape[0])
    elif correlation_steps != 1:
        raise ValueError("action_noise_correlation_steps needs action_noise_sigma")
    policy_kwargs = hp.pop("policy_kwargs", {})
    if config.init_policy:
        from .finetune import student_hidden

        hidden = student_hidden(config.init_policy)
        arch = policy_kwargs.setdefault("net_arch", hidden)
        if (arch.get("pi") if isinstance(arch, dict) else arch) != hidden:
            raise ConfigError("hyperparams.policy_kwargs.net_arch", f"must be the init_policy's hidden layers {hidden}; got {policy_kwargs['net_arch']}")
        if config.algo == "a2c":  # the policy network in the student's shape: ReLU layers, a tanh at the end
            if not hp.get("use_sde"):
                raise ConfigError("hyperparams.use_sde", "must be true for A2C from init_policy: SB3 squashes A2C's actions by a tanh, as the student's, only with gSDE")
            if policy_kwargs.setdefault("squash_output", True) is not True:
                raise ConfigError("hyperparams.policy_kwargs.squash_output", "must be true for A2C from init_policy (the student's actions end in a tanh)")
            policy_kwargs["activation_fn"] = torch.nn.ReLU
    builder = venv.get_attr("builder", indices=[0])[0] if config.privileged_critic or config.mirror_augment else None
    policy_class = "MlpPolicy"
    if config.privileged_critic:
        from .asymmetric import AsymmetricTD3Policy

        policy_class = AsymmetricTD3Policy
        policy_kwargs["onboard_size"] = builder.size
    if config.mirror_augment:
        from .mirror import MirroredNStepReplayBuffer, MirroredReplayBuffer

        n_steps = int(hp.pop("n_steps", 1))  # SB3 ignores its own n_steps beside a custom buffer class
        if n_steps > 1:
            hp["replay_buffer_class"] = MirroredNStepReplayBuffer
            hp["replay_buffer_kwargs"] = {"builder": builder, "n_steps": n_steps, "gamma": gamma, "privileged": config.privileged_critic}
        else:
            hp["replay_buffer_class"] = MirroredReplayBuffer
            hp["replay_buffer_kwargs"] = {"builder": builder, "privileged": config.privileged_critic}
    if latest is not None:
        model = algo_cls.load(str(latest[0]), env=venv, device="cpu", tensorboard_log=str(out / "tb"))
        rb = out / "checkpoints" / f"replay_buffer_{latest[1]}_steps.pkl"
        if config.algo == "td3" and rb.exists():
            model.load_replay_buffer(str(rb))
        done = model.num_timesteps
        print(f"resuming from {latest[0].name} at {done} steps")
    else:
        model = algo_cls(
            policy_class, venv, seed=seed, device="cpu", verbose=0, tensorboard_log=str(out / "tb"), policy_kwargs=policy_kwargs, **hp
        )
        done = 0
        if config.zero_init_output:
            zero_output_layer(model)
        if config.init_policy:
            from .finetune import initialise_from_policy

            initialise_from_policy(model, venv if isinstance(venv, VecNormalize) else None, config.init_policy)
    if config.pre_tanh_penalty:  # a hook is not saved with the model: add it to a resumed one too
        add_pre_tanh_penalty(model, config.pre_tanh_penalty)
    if config.anchor_alpha is not None:  # (likewise)
        from .finetune import add_policy_anchor

        add_policy_anchor(model, config.init_policy, config.anchor_alpha)
    meta = {
        "command": command,
        "algo": config.algo,
        "env": env_id,
        "reward": reward_name,
        "reward_weights": reward_cfg.resolved(),
        "gamma": gamma,
        "seed": seed,
        "timesteps": timesteps,
        "stop_at_step": stop_at_step,
        "config": config.to_dict(),
        "versions": _versions(),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}",
        "started_unix": round(time.time(), 1),  # the evaluations' wall_time counts from here (learning curves against wall-clock time)
    }
    (out / "run.json").write_text(json.dumps(meta, indent=2, default=str))

    callbacks = [
        VecCheckpointCallback(config.checkpoint_every, out / "checkpoints", save_replay_buffer=config.algo == "td3"),
        HeldOutEvalCallback(env_id, config.env_kwargs, config.eval_every, config.eval_episodes, config.eval_seed, out / "evaluations.json", config.residual_scale, config.residual_gate,
                            config.baseline_belly_push, eval_worker_count(config.eval_workers, config.eval_episodes)),
        RewardTermLogger(),
    ]
    if config.actor_warmup_steps:
        callbacks.append(ActorWarmupCallback(config.actor_warmup_steps))
    if config.tip_rate_limit is not None:
        callbacks.append(TipOverConstraint(config.tip_rate_limit, reward_cfg.resolved().get("tipped", 0.0), out / "constraint.json"))
    if config.max_minutes:
        callbacks.append(TimeLimitCallback(config.max_minutes * 60.0))
    if stop_at_step is not None:
        callbacks.append(StepLimitCallback(stop_at_step))
    t0 = time.time()
    remaining = max(0, timesteps - done)
    model.learn(remaining, callback=callbacks, reset_num_timesteps=latest is None, progress_bar=progress_bar, tb_log_name=config.algo)
    wall = time.time() - t0
    model.save(str(out / "final_model.zip"))
    if isinstance(venv, VecNormalize):
        venv.save(str(out / "final_vecnormalize.pkl"))
    venv.close()
    summary = {"timesteps": int(model.num_timesteps), "wall_seconds": round(wall, 1), "run_dir": str(out)}
    meta.update(summary)
    (out / "run.json").write_text(json.dumps(meta, indent=2, default=str))
    from .plots import plot_learning_curve

    if (out / "evaluations.json").exists():
        plot_learning_curve(out / "evaluations.json", out / "learning_curve.png", title=f"{config.algo.upper()} {env_id} ({reward_name}, seed {seed})")
    return summary


def zero_output_layer(model) -> None:
    """Zero the weights and bias of the layer that produces the action (the actor's
    last Linear for TD3, with its target copy; the action net for A2C)."""
    import torch

    if hasattr(model, "actor"):  # TD3
        layers = [m for m in model.actor.mu if isinstance(m, torch.nn.Linear)]
        targets = [model.actor, model.actor_target]
    else:  # A2C
        layers = [model.policy.action_net]
        targets = []
    with torch.no_grad():
        layers[-1].weight.zero_()
        layers[-1].bias.zero_()
    if targets:
        targets[1].load_state_dict(targets[0].state_dict())


def actor_pre_tanh(model, obs):
    """A TD3 model's actor output before its final tanh, for a batch of (normalised) observations."""
    return model.actor.mu[:-1](model.actor.extract_features(obs, model.actor.features_extractor))


def add_pre_tanh_penalty(model, weight: float) -> None:
    """Add ``weight * mean(u**2)`` to a TD3 model's actor loss, u the actor's output before its tanh.

    Why before the tanh: a TD3 actor driven by a critic that is steeper in one direction
    pushes u far into tanh's flat tails (median |u| 22 for the shipped TD3, 16 for a seed
    of its config with a price on tanh(u); BENCHMARKS.md), where a price on the action itself,
    tanh(u), has no gradient left to pull it back. A price on u keeps its pull there.
    SB3's ``TD3.train`` builds the actor loss inline, so this adds the term's gradient,
    2 * weight * u / u.numel(), with a hook on u instead of copying that method. Only the
    actor loss back-propagates through the actor with gradients on (target actions and
    rollouts run under no_grad), so nothing else sees the term. The hook also logs mean |u|
    as train/pre_tanh_abs; SB3's train/actor_loss stays -Q alone.
    """
    import torch

    squash = model.actor.mu[-1]
    if not isinstance(squash, torch.nn.Tanh):
        raise TypeError(f"expected the TD3 actor to end in a Tanh, got {type(squash).__name__}")

    def on_forward(module, inputs, output) -> None:
        u = inputs[0]
        if not (torch.is_grad_enabled() and u.requires_grad):
            return
        pull = (2.0 * weight / u.numel()) * u.detach()
        u.register_hook(lambda grad: grad + pull)
        logger = getattr(model, "_logger", None)  # set by learn(); absent on a bare model
        if logger is not None:
            logger.record_mean("train/pre_tanh_abs", float(u.detach().abs().mean()))

    squash.register_forward_hook(on_forward)


def _versions() -> dict:
    import importlib.metadata as md

    out = {}
    for pkg in ("stable-baselines3", "torch", "gymnasium", "pybullet", "numpy"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = None
    out["flipperctl_commit"] = _git_commit()
    return out


def _git_commit() -> str | None:
    """The source checkout's commit (with '+changes' when the tree is dirty), else None."""
    import subprocess

    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+changes" if dirty else "")
