"""Imitation: a student that sees only the onboard observation learns a teacher's actions.

Behaviour cloning fits the actor network to the teacher's actions on the teacher's own
states; DAgger (Ross, Gordon and Bagnell, 2011) then lets the student drive, has the
teacher label the states the student reaches, and fits again on everything gathered,
so the student learns to recover from its own mistakes.  The teacher is usually the
privileged expert (policies.learning.expert), which plans with the simulator; the
student is the deployable actor: an MLP from the observation to the five action values
(tanh output, the shape of a TD3 actor), exported to the safe format of
policies.runtime with its observation normalisation.

The robot is left-right symmetric, so every sample is also learned mirrored
(ObservationBuilder.mirror, ActionMapping.mirror).

Written on torch here: the `imitation` package pins stable-baselines3 2.2 and gymnasium 0.29.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ...onboard.schema import Checked, setting
from ...sim.config import TERRAIN_FAMILIES

DEMO_SEED = 200000  # demonstrations: seeds of their own, shared with no suite (suites use 10000-70000)
DAGGER_SEED_STRIDE = 10000  # DAgger iteration k draws its courses from ImitationSettings.first_seed + k * this
NORM_CLIP = 10.0  # normalised observations are clipped to +- this, as VecNormalize does
NORM_EPSILON = 1e-8
RECORD_CHUNK = 5  # episodes a worker records with one env (an env costs about a second to build)


@dataclass
class Demonstrations:
    """Observations the student will see and the teacher's action at each (float32), with the
    seed of the episode each came from."""

    obs: np.ndarray
    actions: np.ndarray
    seeds: np.ndarray

    def __post_init__(self) -> None:
        self.obs = np.asarray(self.obs, dtype=np.float32)
        self.actions = np.asarray(self.actions, dtype=np.float32)
        self.seeds = np.asarray(self.seeds, dtype=np.int64)
        if not (len(self.obs) == len(self.actions) == len(self.seeds)):
            raise ValueError(f"demonstrations: {len(self.obs)} observations, {len(self.actions)} actions, {len(self.seeds)} seeds")

    def __len__(self) -> int:
        return len(self.obs)

    def __add__(self, other: Demonstrations) -> Demonstrations:
        return _concat([self, other])

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, obs=self.obs, actions=self.actions, seeds=self.seeds)
        return path

    @classmethod
    def load(cls, path: str | Path) -> Demonstrations:
        with np.load(Path(path), allow_pickle=False) as f:
            missing = [k for k in ("obs", "actions", "seeds") if k not in f]
            if missing:
                raise ValueError(f"{path}: not a demonstrations file (no {', '.join(missing)})")
            return cls(f["obs"], f["actions"], f["seeds"])


# -- recording ------------------------------------------------------------------
def record_episode(env, teacher: Callable, seed: int, driver: Callable | None = None) -> tuple[Demonstrations, dict]:
    """One episode on ``env`` (a TimeLimit-wrapped FlipperEnv) driven by ``driver`` (the teacher
    when None), every state labelled with the teacher's action; the samples and the episode's record.

    The teacher is asked at every step, also where the driver acts, so that a planning teacher plans
    from the states the driver reaches."""
    from .evaluation import run_episode

    obs_rows: list[np.ndarray] = []
    labels: list[np.ndarray] = []

    def act(obs: np.ndarray) -> np.ndarray:
        label = np.asarray(teacher(obs), dtype=np.float32)
        obs_rows.append(np.array(obs, dtype=np.float32, copy=True))
        labels.append(label)
        return label if driver is None else driver(obs)

    rec = run_episode(env, act, seed)
    return Demonstrations(np.array(obs_rows), np.array(labels), np.full(len(labels), seed)), rec


def _record_chunk(args) -> tuple[Demonstrations, list[dict]]:
    teacher_spec, driver_spec, seeds, env_config = args
    import flipperctl.sim  # noqa: F401

    from .evaluation import make_eval_env, resolve_policy

    env = make_eval_env(env_config.get("terrain", "mixed"), env_config.get("difficulty", (0.0, 1.0)), env_config.get("config"))
    try:
        teacher = resolve_policy(teacher_spec, env)
        driver = resolve_policy(driver_spec, env) if driver_spec else None
        parts, recs = [], []
        for seed in seeds:
            d, rec = record_episode(env, teacher, seed, driver)
            parts.append(d)
            recs.append(rec)
        return _concat(parts), recs
    finally:
        env.close()


class _InProcess:
    """ProcessPoolExecutor's map in this process (one worker)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        return None

    def map(self, fn, jobs):
        return map(fn, jobs)


def _concat(parts: list[Demonstrations]) -> Demonstrations:
    return Demonstrations(np.concatenate([d.obs for d in parts]), np.concatenate([d.actions for d in parts]),
                          np.concatenate([d.seeds for d in parts]))


def record(teacher_spec: str, seeds: list[int], driver_spec: str | None = None, workers: int = 1,
           env: dict | None = None, progress: Callable[[int], None] | None = None) -> tuple[Demonstrations, list[dict]]:
    """Demonstrations of ``teacher_spec`` (a policy name, evaluation.resolve_policy) on the given seeds,
    driven by ``driver_spec`` (the teacher itself when None), in ``workers`` processes; the samples in
    seed order and the episodes' records.  ``env``: terrain, difficulty range and EnvConfig overrides
    (default: the mixed course over the whole training range)."""
    if not seeds:
        raise ValueError("record: no seeds")
    env = env or {}
    jobs = [(teacher_spec, driver_spec, seeds[i : i + RECORD_CHUNK], env) for i in range(0, len(seeds), RECORD_CHUNK)]
    results: list[tuple[Demonstrations, list[dict]]] = []
    done = 0
    with ProcessPoolExecutor(max_workers=workers) if workers > 1 else _InProcess() as pool:
        for res in pool.map(_record_chunk, jobs):  # (in seed order)
            results.append(res)
            done += len(res[1])
            if progress:
                progress(done)
    demos = _concat([r[0] for r in results])
    recs = [rec for r in results for rec in r[1]]
    return demos, recs


# -- the student network ---------------------------------------------------------
@dataclass(frozen=True)
class CloningSettings(Checked):
    hidden: tuple[int, ...] = setting((256, 256), low=1, min_length=1)  # the shape of the TD3 actors this package trains
    epochs: int = setting(30, low=1)
    batch_size: int = setting(256, low=1)
    learning_rate: float = setting(1e-3, above=0.0)
    weight_decay: float = setting(1e-5, low=0.0)
    mirror: bool = True  # learn every sample mirrored as well (the robot is left-right symmetric)
    validation_share: float = setting(0.1, low=0.0, high=0.5)  # episodes held out of the fit, to report the loss on states it did not see
    seed: int = 0


@dataclass
class Student:
    """The fitted actor and the observation statistics it normalises with."""

    network: object  # torch.nn.Sequential: Linear, ReLU, ..., Linear, Tanh
    obs_mean: np.ndarray
    obs_var: np.ndarray
    history: list[dict] = field(default_factory=list)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        import torch

        x = normalise(np.asarray(obs, dtype=np.float64), self.obs_mean, self.obs_var)
        with torch.no_grad():
            return self.network(torch.as_tensor(x, dtype=torch.float32)).numpy()


def normalise(obs: np.ndarray, mean: np.ndarray, var: np.ndarray) -> np.ndarray:
    """Observations as the student sees them (and as the exported policy's runtime normalises them)."""
    return np.clip((obs - mean) / np.sqrt(var + NORM_EPSILON), -NORM_CLIP, NORM_CLIP)


def actor_mlp(obs_size: int, action_size: int, hidden: tuple[int, ...]):
    """The student's network: ReLU hidden layers and a tanh output, as stable-baselines3's TD3 actor."""
    import torch.nn as nn

    layers: list[nn.Module] = []
    size = obs_size
    for h in hidden:
        layers += [nn.Linear(size, h), nn.ReLU()]
        size = h
    layers += [nn.Linear(size, action_size), nn.Tanh()]
    return nn.Sequential(*layers)


def fit(demos: Demonstrations, builder, mapping, settings: CloningSettings | None = None,
        progress: Callable[[int, dict], None] | None = None) -> Student:
    """Behaviour cloning: mean squared error between the network's and the teacher's actions."""
    import torch

    s = settings or CloningSettings()
    if len(demos) == 0:
        raise ValueError("fit: no demonstrations")
    torch.manual_seed(s.seed)
    rng = np.random.default_rng(s.seed)
    obs, act, seeds = demos.obs.astype(np.float64), demos.actions.astype(np.float64), demos.seeds
    episodes = np.unique(seeds)
    n_held = max(1, int(round(s.validation_share * len(episodes)))) if len(episodes) > 1 and s.validation_share > 0 else 0
    held = set(rng.choice(episodes, size=n_held, replace=False).tolist())
    val = np.isin(seeds, list(held))
    train_obs, train_act = obs[~val], act[~val]
    if s.mirror:
        train_obs = np.concatenate([train_obs, builder.mirror(train_obs)])
        train_act = np.concatenate([train_act, mapping.mirror(train_act)])
    mean = train_obs.mean(axis=0)
    var = train_obs.var(axis=0)

    def norm(o: np.ndarray):
        return torch.as_tensor(normalise(o, mean, var), dtype=torch.float32)

    x, y = norm(train_obs), torch.as_tensor(train_act, dtype=torch.float32)
    xv, yv = norm(obs[val]), torch.as_tensor(act[val], dtype=torch.float32)
    net = actor_mlp(obs.shape[1], act.shape[1], s.hidden)
    opt = torch.optim.AdamW(net.parameters(), lr=s.learning_rate, weight_decay=s.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=s.epochs)
    gen = torch.Generator().manual_seed(s.seed)
    history = []
    for epoch in range(s.epochs):
        net.train()
        perm = torch.randperm(len(x), generator=gen)
        total = 0.0
        for i in range(0, len(x), s.batch_size):
            idx = perm[i : i + s.batch_size]
            loss = torch.nn.functional.mse_loss(net(x[idx]), y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        sched.step()
        net.eval()
        with torch.no_grad():
            val_loss = float(torch.nn.functional.mse_loss(net(xv), yv)) if len(xv) else None
        row = {"epoch": epoch + 1, "train_mse": total / len(x), "validation_mse": val_loss}
        history.append(row)
        if progress:
            progress(epoch + 1, row)
    return Student(net, mean, var, history)


def export_student(student: Student, out_dir: str | Path, builder, mapping, control_hz: float, robot, training: dict) -> Path:
    """Write the student as an exported policy (policies.runtime: safetensors + JSON, no pickle)."""
    from .export import export_actor

    normalization = {"mean": student.obs_mean.tolist(), "var": student.obs_var.tolist(), "epsilon": NORM_EPSILON, "clip": NORM_CLIP}
    return export_actor(student.network, out_dir, builder, mapping, control_hz, robot, "imitation", normalization, training)


# -- behaviour cloning, then DAgger ----------------------------------------------
@dataclass(frozen=True)
class ImitationSettings(Checked):
    teacher: str = "expert"
    terrain: str = setting("mixed", choices=TERRAIN_FAMILIES)
    difficulty: tuple[float, float] = setting((0.0, 1.0), low=0.0, high=1.0, ordered=True)
    episodes: int = setting(60, low=1)  # demonstrations by the teacher driving
    dagger_iterations: int = setting(2, low=0)
    dagger_episodes: int = setting(30, low=1)  # per iteration, the student driving and the teacher labelling
    workers: int = setting(1, low=1)
    # The demonstrations' first seed; DAgger iteration k draws from first_seed + k * DAGGER_SEED_STRIDE.
    first_seed: int = setting(DEMO_SEED, low=DEMO_SEED)
    cloning: CloningSettings = field(default_factory=CloningSettings)


def imitate(out_dir: str | Path, settings: ImitationSettings | None = None, log: Callable[[str], None] = print,
            command: str | None = None) -> Path:
    """Behaviour cloning on the teacher's demonstrations, then DAgger iterations; every stage's student
    is exported to OUT/stage_K (the last is OUT/policy.*), its demonstrations and a log to OUT.
    Returns the folder of the final student."""
    from ...sim.env import FlipperEnv

    s = settings or ImitationSettings()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    probe = FlipperEnv()
    builder, mapping, hz, robot = probe.builder, probe.mapping, probe.config.physics.control_hz, probe.robot
    probe.close()
    started = time.time()
    stages: list[dict] = []
    students: list[dict] = []  # when each stage's student was exported

    course = {"terrain": s.terrain, "difficulty": tuple(s.difficulty)}

    def bar(label: str, total: int):
        t0 = time.time()

        def show(k: int) -> None:
            left = (time.time() - t0) / k * (total - k)
            log(f"{label}: {k}/{total} episodes, {time.time() - t0:.0f} s, about {left:.0f} s left")

        return show

    s.validate()
    seeds = list(range(s.first_seed, s.first_seed + s.episodes))
    demos, recs = record(s.teacher, seeds, workers=s.workers, env=course, progress=bar(f"demonstrations by {s.teacher}", len(seeds)))
    stages.append(_stage_row(0, "teacher", recs, len(demos), started))
    driver_dir = None
    for k in range(s.dagger_iterations + 1):
        student = fit(demos, builder, mapping, s.cloning)
        stage_dir = out / f"stage_{k}"
        training = {"method": "behaviour cloning" if k == 0 else f"DAgger iteration {k}", "command": command, "settings": asdict(s),
                    "samples": len(demos), "wall_seconds": time.time() - started, "fit": student.history[-1]}
        export_student(student, stage_dir, builder, mapping, hz, robot, training)
        students.append({"stage": k, "folder": str(stage_dir), "wall_seconds": time.time() - started})
        log(f"stage {k}: {len(demos)} samples, validation mse {student.history[-1]['validation_mse']}")
        driver_dir = stage_dir
        if k == s.dagger_iterations:
            break
        first = s.first_seed + (k + 1) * DAGGER_SEED_STRIDE
        seeds = list(range(first, first + s.dagger_episodes))
        more, recs = record(s.teacher, seeds, driver_spec=str(stage_dir), workers=s.workers, env=course,
                            progress=bar(f"DAgger {k + 1}: student driving", len(seeds)))
        stages.append(_stage_row(k + 1, f"stage_{k}", recs, len(more), started))
        demos = demos + more
    demos.save(out / "demonstrations.npz")
    final = export_student(student, out, builder, mapping, hz, robot, dict(training, stages=stages))
    (out / "imitation.json").write_text(json.dumps({"command": command, "settings": asdict(s), "stages": stages, "students": students,
                                                         "final": str(driver_dir)}, indent=1))
    return final


def _stage_row(k: int, driver: str, recs: list[dict], samples: int, started: float) -> dict:
    return {"stage": k, "driver": driver, "episodes": len(recs), "success_rate": float(np.mean([r["success"] for r in recs])),
            "tip_overs": int(sum(r["tipped"] for r in recs)), "samples": samples, "wall_seconds": time.time() - started}
