"""stable-baselines3 callbacks: checkpoints with normalisation and replay buffer,
evaluation on held-out seeds, reward-term logging, a wall-clock limit and the step it stopped at."""

from __future__ import annotations

import contextlib
import json
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextvars import ContextVar
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback

from .evaluation import run_episode


class VecCheckpointCallback(BaseCallback):
    """Saves model_{N}_steps.zip, vecnormalize_{N}_steps.pkl and (TD3) replay_buffer_{N}_steps.pkl."""

    def __init__(self, every: int, folder: Path, save_replay_buffer: bool = False) -> None:
        super().__init__()
        self.every = every
        self.folder = Path(folder)
        self.save_replay_buffer = save_replay_buffer
        self._next = None

    def _on_training_start(self) -> None:
        self._next = (self.num_timesteps // self.every + 1) * self.every

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            n = self.num_timesteps
            # Write the side files first: a checkpoint counts once its model zip exists.
            vn = self.model.get_vec_normalize_env()
            if vn is not None:
                vn.save(str(self.folder / f"vecnormalize_{n}_steps.pkl"))
            if self.save_replay_buffer and hasattr(self.model, "replay_buffer"):
                self.model.save_replay_buffer(str(self.folder / f"replay_buffer_{n}_steps.pkl"))
            tmp = self.folder / f"model_{n}_steps.tmp.zip"
            self.model.save(str(tmp))
            tmp.rename(self.folder / f"model_{n}_steps.zip")
            for old in self.folder.glob("replay_buffer_*_steps.pkl"):
                if old.name != f"replay_buffer_{n}_steps.pkl":
                    old.unlink()  # replay buffers are large: keep only the newest
            self._next += self.every
        return True


# Who hears each held-out evaluation of a run started inside evaluation_listener() (a tuning trial
# reports it to Optuna's pruner); the listener returning False stops the run at that evaluation.
_evaluation_listener: ContextVar[Callable[[dict], bool] | None] = ContextVar("evaluation_listener", default=None)


@contextlib.contextmanager
def evaluation_listener(listener: Callable[[dict], bool]) -> Iterator[None]:
    """Training runs started inside hand each held-out evaluation record to ``listener``; False stops the run there."""
    token = _evaluation_listener.set(listener)
    try:
        yield
    finally:
        _evaluation_listener.reset(token)


class HeldOutEvalCallback(BaseCallback):
    """Every ``every`` steps: ``episodes`` deterministic episodes on seeds
    ``seed .. seed + episodes - 1`` (never used in training); logs success rate.
    Each record goes to the evaluation_listener() active when the callback is made."""

    def __init__(self, env_id: str, env_kwargs: dict, every: int, episodes: int, seed: int, path: Path, residual_scale: float = 0.0, residual_gate: str | None = None,
                 belly_push: bool = False, workers: int = 1) -> None:
        super().__init__()
        self.workers = workers  # > 1: the episodes run in that many worker processes (held_out.EvalWorkers)
        self._pool = None
        self.belly_push = belly_push
        self.residual_scale = residual_scale
        self.residual_gate = residual_gate
        self.env_id = env_id
        self.env_kwargs = env_kwargs
        self.every = every
        self.episodes = episodes
        self.seed = seed
        self.path = Path(path)
        self.records: list[dict] = json.loads(self.path.read_text()) if self.path.exists() else []
        self._env = None
        self._next = None
        self.listener = _evaluation_listener.get()

    def _on_training_start(self) -> None:
        import flipperctl.sim  # noqa: F401

        self._env = gym.make(self.env_id, **self.env_kwargs)
        self._next = (self.num_timesteps // self.every + 1) * self.every
        if self.workers > 1:
            from .held_out import EvalWorkers

            self._pool = EvalWorkers(self.env_id, self.env_kwargs, self.workers, self.residual_scale, self.residual_gate, self.belly_push)

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self._next += self.every
            rec = self.evaluate()
            if self.listener is not None and self.listener(rec) is False:
                return False  # SB3 ends learn() cleanly: the run saves its model and closes its envs
        return True

    def evaluate(self) -> dict:
        from .held_out import held_out_policy

        t0 = time.time()
        seeds = [self.seed + i for i in range(self.episodes)]
        vec_normalize = self.model.get_vec_normalize_env()
        if self._pool is not None:
            eps = self._pool.episodes(self.model, vec_normalize, seeds)
        else:
            act = held_out_policy(self.model, vec_normalize, self._env, self.residual_scale, self.residual_gate, self.belly_push)
            eps = [run_episode(self._env, act, s) for s in seeds]
        rec = {
            "timesteps": int(self.num_timesteps),
            "success_rate": float(np.mean([e["success"] for e in eps])),
            "mean_progress": float(np.mean([e["progress_fraction"] for e in eps])),
            "mean_return": float(np.mean([e["return"] for e in eps])),
            "tip_overs": int(sum(e["tipped"] for e in eps)),
            "wall_time": time.time(),
            "eval_seconds": round(time.time() - t0, 1),
        }
        self.records.append(rec)
        self.path.write_text(json.dumps(self.records, indent=1))
        for k in ("success_rate", "mean_progress", "mean_return", "tip_overs"):
            self.logger.record(f"eval/{k}", rec[k])
        return rec

    def _on_training_end(self) -> None:
        if not self.records or self.records[-1]["timesteps"] < self.num_timesteps:
            rec = self.evaluate()
            if self.listener is not None:
                self.listener(rec)
        if self._env is not None:
            self._env.close()
        if self._pool is not None:
            self._pool.close()


class RewardTermLogger(BaseCallback):
    """Logs the mean of every reward term per episode (info["reward_terms"]), and the terrain
    curriculum's levels where there is one."""

    def __init__(self) -> None:
        super().__init__()
        self._sums: list[dict] = []

    def _on_step(self) -> bool:
        infos = self.locals.get("infos", [])
        dones = self.locals.get("dones", np.zeros(len(infos)))
        if not self._sums:
            self._sums = [defaultdict(float) for _ in infos]
        for i, info in enumerate(infos):
            for k, v in info.get("reward_terms", {}).items():
                self._sums[i][k] += v
            if dones[i]:
                for k, v in self._sums[i].items():
                    self.logger.record_mean(f"reward_terms/{k}", v)
                self._sums[i] = defaultdict(float)
                for k, v in info.get("curriculum_levels", {}).items():  # curriculum.TerrainCurriculum
                    self.logger.record_mean(f"curriculum/{k}", v)
        return True


class TimeLimitCallback(BaseCallback):
    """Stops training after ``seconds`` of wall time (the 1-hour budget)."""

    def __init__(self, seconds: float) -> None:
        super().__init__()
        self.seconds = seconds
        self._t0 = 0.0

    def _on_training_start(self) -> None:
        self._t0 = time.time()

    def _on_step(self) -> bool:
        return time.time() - self._t0 < self.seconds


class StepLimitCallback(BaseCallback):
    """Stops training at environment step ``steps``, where TimeLimitCallback stopped a run.

    A run that ends on its wall-time limit stops inside a rollout: an on-policy run's
    last update is the last full rollout's, its observation statistics include the
    partial one. ``--timesteps`` cannot reproduce that (SB3 finishes the rollout it is
    in), so a seeded run stopped here, at the same step and in the same place in the
    step, ends with the same weights and statistics as the run stopped by the clock.
    """

    def __init__(self, steps: int) -> None:
        super().__init__()
        if steps < 1:
            raise ValueError(f"stop_at_step must be >= 1; got {steps}")
        self.steps = steps

    def _on_step(self) -> bool:
        return self.num_timesteps < self.steps


class ActorWarmupCallback(BaseCallback):
    """Trains only the critic for the first ``steps`` environment steps (A2C, and TD3 started
    from a student: policies.learning.finetune).

    A residual policy starts as the baseline controller, but its critic starts
    random: the first advantages are noise, and RMSprop turns even a small noisy
    gradient into a full-size step, so the actor drifts away from the baseline
    before the critic can tell it anything (without a warm-up, a residual A2C
    falls from the baseline's held-out success of about 67% to under 40% within
    75k steps). Residual policy
    learning burns the critic in first (Silver et al., 2018); here the actor's
    parameters take no gradient until ``steps``.
    """

    def __init__(self, steps: int) -> None:
        super().__init__()
        self.steps = steps
        self.frozen = False

    def _actor_parameters(self) -> list:
        if hasattr(self.model, "actor"):  # TD3 (its target actor follows by Polyak averaging)
            return list(self.model.actor.parameters())
        policy = self.model.policy
        params = list(policy.action_net.parameters()) + list(policy.mlp_extractor.policy_net.parameters())
        if isinstance(getattr(policy, "log_std", None), torch.nn.Parameter):
            params.append(policy.log_std)
        return params

    def _set_frozen(self, frozen: bool) -> None:
        for param in self._actor_parameters():
            param.requires_grad_(not frozen)
        self.frozen = frozen

    def _on_training_start(self) -> None:
        if self.model.num_timesteps < self.steps:  # a resumed run past the warm-up trains both
            self._set_frozen(True)

    def _on_step(self) -> bool:
        if self.frozen and self.num_timesteps >= self.steps:
            self._set_frozen(False)
        return True


class TipOverConstraint(BaseCallback):
    """A tip-over priced by a Lagrange multiplier: the constraint is a tip-over rate per episode
    of at most ``limit``.  After each ``window`` finished episodes the multiplier moves by
    ``rate`` x (measured rate - limit), never below zero, and the reward's ``tipped`` weight
    becomes ``base - multiplier`` in every training env (RewardWrapper.set_weight): gradient
    ascent on the dual of the constrained problem, as in Lagrangian safe RL (Ray, Achiam and
    Amodei, 2019).  Logs constraint/tip_rate and constraint/multiplier.  A resumed run starts
    the multiplier from zero again."""

    def __init__(self, limit: float, base_weight: float, path: Path | None = None, rate: float = 20.0, window: int = 20) -> None:
        super().__init__()
        self.limit, self.base_weight, self.rate, self.window = limit, base_weight, rate, window
        self.path = None if path is None else Path(path)  # the history, as JSON, at the end of training
        self.multiplier = 0.0
        self._ends: list[bool] = []
        self.history: list[dict] = []

    def _on_step(self) -> bool:
        for done, info in zip(self.locals["dones"], self.locals["infos"]):
            if done:
                self._ends.append(bool(info.get("tipped", False)))
        if len(self._ends) >= self.window:
            tip_rate = float(np.mean(self._ends))
            self._ends.clear()
            self.multiplier = max(0.0, self.multiplier + self.rate * (tip_rate - self.limit))
            self.training_env.env_method("set_weight", "tipped", self.base_weight - self.multiplier)
            self.logger.record("constraint/tip_rate", tip_rate)
            self.logger.record("constraint/multiplier", self.multiplier)
            self.history.append({"timesteps": int(self.num_timesteps), "tip_rate": tip_rate, "multiplier": self.multiplier})
        return True

    def _on_training_end(self) -> None:
        if self.path is not None:
            self.path.write_text(json.dumps({"limit": self.limit, "base_weight": self.base_weight, "history": self.history}, indent=1))
