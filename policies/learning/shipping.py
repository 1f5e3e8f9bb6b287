"""Ship a trained policy: export it into policies/shipped/NAME with everything that
reproduces and judges it (a script).

    python -m flipperctl.policies.learning.shipping --run runs/td3res_mixed_s0 --name td3_mixed [--checkpoint best|final|STEPS]

Writes policy.safetensors + policy.json (the export), training.json (run.json:
command, the full training config as resolved from policies/configs/, seed,
versions, machine, wall time),
evaluations.json and learning_curve.png (held-out evaluations during training),
and README.md.  `--checkpoint best` picks the checkpoint with the highest
held-out success during training (ties: the later one); those held-out seeds
(10000+) are never used by the evaluation suites (20000+).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from .evaluation import SUITE_DIR
from .export import export_model
from .plots import plot_learning_curve
from ..runtime.exported import SHIPPED_DIR
from .training import checkpoint_files, checkpoint_steps


def choose(run: Path, which: str) -> tuple[Path, Path | None, int | None]:
    if which == "final":
        return run / "final_model.zip", run / "final_vecnormalize.pkl", None
    if which == "best":
        evals = json.loads((run / "evaluations.json").read_text())
        steps = set(checkpoint_steps(run))
        # The final model competes too: the last evaluation is of it when the run ended there.
        final = json.loads((run / "run.json").read_text()).get("timesteps") if (run / "final_model.zip").exists() else None
        scored = [(e["success_rate"], e["mean_progress"], e["timesteps"]) for e in evals if e["timesteps"] in steps or e["timesteps"] == final]
        if not scored:
            raise SystemExit(f"no checkpoint of {run} has an evaluation")
        step = max(scored)[2]
        if step == final and step not in steps:
            return run / "final_model.zip", run / "final_vecnormalize.pkl", step
    else:
        step = int(which)
    return (*checkpoint_files(run, step), step)


def baseline_spec(meta: dict) -> str:
    """The baseline the run trained over, as resolve_policy names it."""
    return "baseline-belly-push" if (meta.get("config") or {}).get("baseline_belly_push") else "baseline"


def baseline_on_held_out(meta: dict) -> float:
    """The success, on the run's held-out evaluation seeds, of the baseline controller the run
    trained over (with its belly-push rule where the config turned it on)."""
    import gymnasium as gym
    import numpy as np

    import flipperctl.sim  # noqa: F401  (registers the ids)

    from .evaluation import resolve_policy, run_episode

    cfg = meta["config"]
    env = gym.make(meta["env"], **(cfg.get("env_kwargs") or {}))
    try:
        policy = resolve_policy(baseline_spec(meta), env)
        return float(np.mean([run_episode(env, policy, cfg["eval_seed"] + i)["success"] for i in range(cfg["eval_episodes"])]))
    finally:
        env.close()


def suite_results(folder: Path, name: str) -> dict[str, Path]:
    """policies.learning.report's result files for policy ``name`` in ``folder``, by suite:
    NAME_SUITE.json for each shipped suite (so td3_4envs_hard.json is not td3's)."""
    found = {}
    for f in sorted(folder.glob(f"{name}_*.json")):
        suite = f.stem[len(name) + 1 :]
        if (SUITE_DIR / f"{suite}.toml").exists():
            found[suite] = f
    return found


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m flipperctl.policies.learning.shipping", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", required=True)
    ap.add_argument("--name", required=True, help="folder name under policies/shipped/")
    ap.add_argument("--checkpoint", default="best", help="best, final, or a step count (default: best)")
    ap.add_argument("--evals", default=None, help="folder of policies.learning.report results (NAME_SUITE.json) to ship with it")
    ap.add_argument("--eval-name", default=None, help="the policy's name in those results (default: --name)")
    ap.add_argument("--mirror-average", action="store_true", help="export it mirror-averaged (left-right symmetric; policies.runtime.exported)")
    ap.add_argument("--residual-gate", default=None, metavar="GATE", help="export a residual policy with this gate (policies.runtime.gates; stairs_up: the baseline alone on a flight of stairs up)")
    ap.add_argument("--note", default=None, help="a paragraph for the card's Figures section: how the policy was chosen and what it reaches")
    args = ap.parse_args(argv)
    run = Path(args.run)
    model, vn, step = choose(run, args.checkpoint)
    out = SHIPPED_DIR / args.name
    out.mkdir(parents=True, exist_ok=True)
    meta = json.loads((run / "run.json").read_text())
    meta["shipped_checkpoint"] = step if step is not None else "final"
    meta["baseline_held_out_success"] = baseline_on_held_out(meta)
    (out / "training.json").write_text(json.dumps(meta, indent=1, default=str))
    export_model(model, out, vn if vn and vn.exists() else None, out / "training.json", args.mirror_average, args.residual_gate)
    shutil.copy(run / "evaluations.json", out / "evaluations.json")
    plot_learning_curve(run / "evaluations.json", out / "learning_curve.png", baseline_success=meta["baseline_held_out_success"],
                        title=f"{meta['algo'].upper()} {meta['env']} ({meta['reward']}, seed {meta['seed']}), shipped at {meta['shipped_checkpoint']}")
    evals = {}
    if args.evals:
        for suite, f in suite_results(Path(args.evals), args.eval_name or args.name).items():
            data = json.loads(f.read_text())
            shutil.copy(f, out / f"eval_{suite}.json")
            evals[suite] = data["summary"]
    (out / "README.md").write_text(readme(args.name, meta, step, evals, args.note, args.checkpoint, args.mirror_average, args.residual_gate,
                                          final_model=model.name == "final_model.zip"))
    print(f"shipped {model} as {out}")
    return 0


def reproduce_command(meta: dict, final_model: bool) -> str:
    """The run's command; for a run's final model, stopped at the step where its wall-time
    limit stopped it (--stop-at-step), with no limit of its own to stop it sooner."""
    cmd = " ".join(meta.get("command") or [])
    if final_model and "--stop-at-step" not in cmd:
        cmd += f" --stop-at-step {meta['timesteps']} --max-minutes 0"
    return cmd


def readme(name: str, meta: dict, step: int | None, evals: dict, note: str | None = None, which: str = "best", mirror_average: bool = False,
           residual_gate: str | None = None, final_model: bool = False) -> str:
    cmd = reproduce_command(meta, final_model)
    where = ("the shipped model is the run's final model, at the step where the limit stopped it; the run below "
             "stops at that step (--stop-at-step) and so ends with the same weights and observation statistics:"
             if final_model else
             "the shipped checkpoint is at a fixed step count, which a seeded run reaches with the same weights:")
    how = {"best": "the one with the highest held-out success during training, seeds 10000+; the evaluation suites use 20000+",
           "final": "the run's final model"}.get(which, "the step count given with --checkpoint; the held-out seeds are 10000+, the evaluation suites 20000+")
    lines = [
        f"# `{name}`",
        "",
        f"{meta['algo'].upper()} on `{meta['env']}`, reward `{meta['reward']}`, seed {meta['seed']}, "
        f"trained for {meta.get('timesteps')} steps in {meta.get('wall_seconds', 0) / 60:.0f} min of wall time "
        f"on {meta.get('machine')}.",
        "",
        f"Shipped checkpoint: {step if step is not None else 'the final model'} ({how})."
        + (f" The baseline controller{' with its belly-push rule' if baseline_spec(meta) == 'baseline-belly-push' else ''} reaches "
           f"{100 * meta['baseline_held_out_success']:.0f}% on the same held-out seeds "
           "(the dashed line in learning_curve.png)." if meta.get("baseline_held_out_success") is not None else ""),
        "",
        "## Reproduce",
        "",
        "Same machine and versions (training.json). The run stops at the config's wall-time "
        f"limit (max_minutes), so how far it gets depends on the machine's load; {where}",
        "",
        "```bash",
        cmd,
        f"python -m flipperctl.policies.learning.shipping --run {meta.get('run_dir')} --name {name}" + ("" if which == "best" else f" --checkpoint {which}")
        + (" --mirror-average" if mirror_average else "") + (f" --residual-gate {residual_gate}" if residual_gate else ""),
        "```",
        "",
        "## Figures",
        "",
        *(["Exported mirror-averaged: the runtime averages the network's output with its mirrored output on the "
           "mirrored observation, so the policy acts left-right symmetrically (policies/runtime/exported.py).", ""] if mirror_average else []),
        *([f"Exported with the residual gate `{residual_gate}`: where it is shut the baseline controller acts alone, whatever "
           "the network asks (policies/runtime/gates.py).", ""] if residual_gate else []),
        *([note, ""] if note else []),
        "Files: policy.safetensors + policy.json (the export the robot loads), "
        "training.json (command, the full training config, versions, machine), evaluations.json and learning_curve.png (held-out "
        "evaluations during training), eval_SUITE.json (per-episode records and summary).",
        "",
    ]
    return "\n".join(lines + eval_table(evals))


def eval_table(evals: dict) -> list[str]:
    """README lines: one row per evaluation suite's summary (none without results)."""
    if not evals:
        return []
    lines = ["| suite | episodes | success | mixed-course success | tip-overs |", "|---|---|---|---|---|"]
    for suite, s in evals.items():
        m = s["by_entry"].get("mixed", s)
        lines.append(f"| {suite} | {s['episodes']} | {100 * s['success_rate']:.0f}% | {100 * m['success_rate']:.0f}% | {s['tip_overs']} |")
    return lines + [""]


if __name__ == "__main__":
    sys.exit(main())
