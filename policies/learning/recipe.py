"""A recipe: one command that makes a policy from nothing (`flipper train --recipe NAME`).

Three phases, each a part of this package run with the recipe's settings:

1. **Imitation** (policies.learning.imitation): the privileged expert's demonstrations,
   behaviour cloning, DAgger rounds; the last stage is the student.
2. **Fine-tuning** (policies.learning.training with init_policy): TD3 or A2C from the
   student's weights, with the recipe's training config (its curriculum, anchor, tip-over
   constraint).
3. **Choice and export**: the checkpoint with the highest held-out success (ties: the
   later one, as docs/selection_rules.md fixes), exported to OUT/policy.

Every phase's students and checkpoints are measured on the training config's held-out
seeds, as are the expert and the rules the expert plans around, so OUT/learning_curve.png
shows held-out success against wall-clock time from the recipe's start (a student at the
time it was fitted, a checkpoint when its evaluation ended) with both as lines.
OUT/recipe.json records the command, the settings and every figure on it.

A recipe file (policies/recipes/NAME.toml) states the imitation settings and the training
config; ``seed`` moves the demonstrations' seeds and the networks' initialisation, so seeds
of a recipe are independent runs.
"""

from __future__ import annotations

import json
import shlex
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ...onboard.schema import Checked, ConfigError, extends_finder, load, named_file, setting
from .imitation import DAGGER_SEED_STRIDE, DEMO_SEED, ImitationSettings

RECIPE_DIR = Path(__file__).resolve().parent.parent / "recipes"
SEED_STRIDE = 1000  # recipe seed s records its demonstrations from DEMO_SEED + s * this
REFERENCES = ("baseline-belly-push", "expert")  # the lines on the learning curve


@dataclass
class Recipe(Checked):
    """A recipe file: the imitation settings, the training config that fine-tunes, and its length."""

    imitation: ImitationSettings = field(default_factory=ImitationSettings)
    config: str = "td3_finetune"  # a training config (policies/configs/NAME.toml or a path)
    timesteps: int = setting(60_000, low=1)
    workers: int = setting(2, low=1)  # processes for the expert's episodes and the held-out measurements

    def relations(self) -> None:
        from .training import TrainConfig

        if self.imitation.episodes > SEED_STRIDE or self.imitation.dagger_episodes > SEED_STRIDE:
            raise ConfigError("imitation.episodes", f"at most {SEED_STRIDE} per phase (the seeds of recipe seeds would overlap)")
        try:
            TrainConfig.load(self.config)
        except (OSError, ValueError) as exc:
            raise ConfigError("config", str(exc)) from None

    @classmethod
    def load(cls, name_or_path: str | Path) -> "Recipe":
        return load(cls, named_file(name_or_path, RECIPE_DIR, "recipe"), extends_finder(RECIPE_DIR, "recipe"))


def seeded(recipe: Recipe, seed: int) -> ImitationSettings:
    """The recipe's imitation settings for ``seed``: its own demonstration courses and initialisation."""
    s = recipe.imitation
    if seed < 0 or (seed + 1) * SEED_STRIDE > DAGGER_SEED_STRIDE:
        raise ValueError(f"recipe seed must be 0-{DAGGER_SEED_STRIDE // SEED_STRIDE - 1}, got {seed}")
    return replace(s, first_seed=DEMO_SEED + seed * SEED_STRIDE, workers=recipe.workers, cloning=replace(s.cloning, seed=seed))


def _held_out_chunk(args) -> list[dict]:
    import gymnasium as gym

    import flipperctl.sim  # noqa: F401  (registers the ids in a worker process)

    from .evaluation import resolve_policy, run_episode

    spec, env_id, env_kwargs, seeds = args
    env = gym.make(env_id, **env_kwargs)
    try:
        policy = resolve_policy(spec, env)
        return [run_episode(env, policy, s) for s in seeds]
    finally:
        env.close()


def held_out(spec: str, config, workers: int = 1) -> dict:
    """``spec`` (as `flipper eval --policy` takes it) on a training config's held-out seeds,
    as its evaluations during training run them: success rate and tip-overs."""
    seeds = [config.eval_seed + i for i in range(config.eval_episodes)]
    chunk = -(-len(seeds) // max(1, workers))
    jobs = [(spec, config.env, config.env_kwargs, seeds[i : i + chunk]) for i in range(0, len(seeds), chunk)]
    if workers > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            recs = [r for part in pool.map(_held_out_chunk, jobs) for r in part]
    else:
        recs = [r for job in jobs for r in _held_out_chunk(job)]
    return {"episodes": len(recs), "success_rate": float(np.mean([r["success"] for r in recs])), "tip_overs": int(sum(r["tipped"] for r in recs))}


def run_recipe(name: str, out_dir: str | Path, seed: int = 0, log: Callable[[str], None] = print, command: str | None = None,
               progress_bar: bool = False) -> dict:
    """Make a policy by recipe ``name`` into ``out_dir``; returns the recipe record (OUT/recipe.json)."""
    from .export import export_model
    from .imitation import imitate
    from .shipping import choose
    from .training import TrainConfig, train

    recipe = Recipe.load(name)
    settings = seeded(recipe, seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    record: dict = {"recipe": name, "command": command, "seed": seed, "settings": asdict(recipe), "started_unix": round(t0, 1), "curve": []}
    config = TrainConfig.load(recipe.config)

    def save() -> None:
        (out / "recipe.json").write_text(json.dumps(record, indent=1, default=str))

    def point(phase: str, label: str, spec: str, minutes: float) -> None:
        m = held_out(spec, config, recipe.workers)
        record["curve"].append({"phase": phase, "label": label, "minutes": round(minutes, 2), **m})
        log(f"{label}: held-out success {100 * m['success_rate']:.0f}% ({m['tip_overs']} tip-overs), at {minutes:.0f} min")
        save()

    log(f"recipe {name}, seed {seed}: references on {config.eval_episodes} held-out courses")
    record["references"] = {ref: held_out(ref, config, recipe.workers) for ref in REFERENCES}
    save()

    log("imitation")
    imitation_started = time.time()
    imitate(out / "student", settings, log=log, command=command)
    imitation = json.loads((out / "student" / "imitation.json").read_text())
    record["imitation_minutes"] = round((time.time() - imitation_started) / 60.0, 2)
    for row in imitation["students"]:  # each at the time it was fitted
        point("imitation", f"student stage_{row['stage']}", row["folder"], (imitation_started - t0 + row["wall_seconds"]) / 60.0)
    student = Path(imitation["final"])
    record["student"] = str(student)

    log(f"fine-tuning from {student.name}: {recipe.timesteps} steps of {recipe.config}")
    config.init_policy = str(student)
    train(config, out / "finetune", seed=seed, timesteps=recipe.timesteps, progress_bar=progress_bar, command=shlex.split(command) if command else None)
    for e in json.loads((out / "finetune" / "evaluations.json").read_text()):
        minutes = (e["wall_time"] - t0) / 60.0  # wall-clock, the evaluations' own time included
        record["curve"].append({"phase": "fine-tuning", "label": f"{config.algo.upper()} {e['timesteps']} steps", "minutes": round(minutes, 2), "episodes": config.eval_episodes,
                                "success_rate": e["success_rate"], "tip_overs": e["tip_overs"], "timesteps": e["timesteps"]})
    model, vecnorm, step = choose(out / "finetune", "best")
    export_model(model, out / "policy", vecnorm if vecnorm and vecnorm.exists() else None, out / "finetune" / "run.json")
    record.update(chosen_checkpoint=step, policy=str(out / "policy"), wall_minutes=round((time.time() - t0) / 60.0, 1))
    save()
    plot_recipe_curve([record], out / "learning_curve.png")
    log(f"policy: {out / 'policy'} (checkpoint {step}); {record['wall_minutes']:.0f} min in all")
    return record


def plot_recipe_curve(records: list[dict], out: Path) -> Path:
    """Held-out success against wall-clock minutes from each recipe run's start (one colour per
    seed: circles for the students, a line for the fine-tuning), the first run's references as lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.8))
    for i, record in enumerate(records):
        for phase, style in (("imitation", "o--"), ("fine-tuning", "o-")):
            pts = [p for p in record["curve"] if p["phase"] == phase]
            if pts:
                ax.plot([p["minutes"] for p in pts], [100 * p["success_rate"] for p in pts], style, color=f"C{i}", ms=4,
                        label=f"seed {record['seed']}: {phase}")
    for ref, style in zip(REFERENCES, ("--", ":")):
        r = records[0].get("references", {}).get(ref) if records else None
        if r:
            ax.axhline(100 * r["success_rate"], color="0.35", ls=style, label=f"{ref} ({100 * r['success_rate']:.0f}%)")
    n = records[0]["curve"][0]["episodes"] if records and records[0]["curve"] else 0
    ax.set_xlabel("wall-clock minutes from the recipe's start")
    ax.set_ylabel(f"held-out success, % ({n} courses)")
    ax.set_title(f"recipe {records[0]['recipe']}" if records else "recipe")
    ax.legend(loc="lower right", fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
