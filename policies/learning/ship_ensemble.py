"""Ship an ensemble of exported policies into policies/shipped/NAME with what reproduces and
judges it (a script).

    python -m flipperctl.policies.learning.ship_ensemble --name td3_ensemble \\
        --member runs/td3_s1/export_100000_mirror@100000 --member runs/td3_s2/export_125000_mirror@125000 ...

A member is an exported policy folder and the checkpoint (training steps) it was exported at.
Writes policy.safetensors + policy.json (`flipper export --ensemble` of the members: their
networks' outputs are averaged, policies.runtime.exported), members/seedS_STEPS/training.json and
evaluations.json (each member's run: command, the full training config, which all members
share, seed, versions, machine; held-out evaluations during training), learning_curve.png (all members'
held-out curves, each exported checkpoint circled) and README.md with the commands that
reproduce it.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from .export import export_ensemble
from .plots import plot_learning_curves
from ..runtime.exported import SHIPPED_DIR, policy_path
from .shipping import baseline_on_held_out, suite_results


def parse_member(spec: str) -> tuple[Path, int]:
    """'FOLDER@STEPS' -> (folder, steps)."""
    folder, sep, steps = spec.rpartition("@")
    if not sep or not steps.isdigit():
        raise SystemExit(f"error: --member {spec!r}: expected FOLDER@STEPS (the exported policy and the checkpoint it was exported at)")
    return policy_path(folder), int(steps)


def member_record(folder: Path, steps: int) -> tuple[dict, list]:
    """A member's training record (from its export's metadata) and its held-out evaluations
    (evaluations.json beside the export, else in its training run's folder)."""
    meta = json.loads((folder / "policy.json").read_text())
    training = dict(meta.get("training") or {})
    if not training.get("command"):
        raise SystemExit(f"error: {folder}: its metadata has no training command, so it cannot be reproduced")
    for f in (folder / "evaluations.json", Path(str(training.get("run_dir", ""))) / "evaluations.json"):
        if f.is_file():
            evaluations = json.loads(f.read_text())
            break
    else:
        raise SystemExit(f"error: no evaluations.json beside {folder} or in its run folder {training.get('run_dir')}")
    training.update(shipped_checkpoint=steps, exported_from=str(folder), mirror_average=bool(meta.get("mirror_average")))
    return training, evaluations


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m flipperctl.policies.learning.ship_ensemble", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--name", required=True, help="folder name under policies/shipped/")
    ap.add_argument("--member", action="append", required=True, metavar="FOLDER@STEPS", help="an exported policy and the checkpoint it was exported at (repeat)")
    ap.add_argument("--evals", default=None, help="folder of evaluation results (NAME_SUITE.json) to ship with it")
    ap.add_argument("--eval-name", default=None, help="the ensemble's name in those results (default: --name)")
    ap.add_argument("--note", default=None, help="a paragraph for the card's Figures section: how the ensemble was chosen and what it reaches")
    args = ap.parse_args(argv)
    members = [parse_member(m) for m in args.member]
    out = SHIPPED_DIR / args.name
    if any(out.resolve() == folder.resolve() or out.resolve() in folder.resolve().parents for folder, _ in members):
        raise SystemExit(f"error: a member lives in {out}, which this writes; move it first")
    records = [member_record(folder, steps) for folder, steps in members]
    keys = [(t["seed"], t["shipped_checkpoint"]) for t, _ in records]
    if len(set(keys)) != len(keys):
        raise SystemExit(f"error: a member repeats (seed, checkpoint): {keys}")
    configs = {json.dumps(t.get("config"), sort_keys=True) for t, _ in records}
    if len(configs) != 1:
        raise SystemExit(f"error: the members were trained with different configs ({len(configs)} of them in their run.json); ship one config's seeds")
    export_ensemble([folder for folder, _ in members], out)
    baseline = next((t["baseline_held_out_success"] for t, _ in records if t.get("baseline_held_out_success") is not None), None)
    if baseline is None:
        baseline = baseline_on_held_out(records[0][0])
    for training, evaluations in records:
        d = out / "members" / f"seed{training['seed']}_{training['shipped_checkpoint']}"
        d.mkdir(parents=True, exist_ok=True)
        (d / "training.json").write_text(json.dumps(training, indent=1, default=str))
        (d / "evaluations.json").write_text(json.dumps(evaluations, indent=1))
    first = records[0][0]
    marks: dict[str, list[int]] = {}
    for t, _ in records:
        marks.setdefault(f"seed {t['seed']}", []).append(t["shipped_checkpoint"])
    plot_learning_curves({f"seed {t['seed']}": e for t, e in records}, out / "learning_curve.png", baseline_success=baseline, marks=marks,
                         title=f"{first['algo'].upper()} {first['env']} ({first['reward']}): the {len(records)} members, each exported checkpoint circled")
    evals = {}
    if args.evals:
        for suite, f in suite_results(Path(args.evals), args.eval_name or args.name).items():
            shutil.copy(f, out / f"eval_{suite}.json")
            evals[suite] = json.loads(f.read_text())["summary"]
    (out / "README.md").write_text(readme(args.name, [t for t, _ in records], baseline, evals, args.note))
    print(f"shipped an ensemble of {len(records)} as {out}")
    return 0


def readme(name: str, members: list[dict], baseline: float, evals: dict, note: str | None = None) -> str:
    from .shipping import eval_table

    m0 = members[0]
    lines = [
        f"# `{name}`",
        "",
        f"An ensemble of {len(members)} {m0['algo'].upper()} policies on `{m0['env']}`, reward `{m0['reward']}`, one config, "
        f"seeds {', '.join(str(m['seed']) for m in members)}. The runtime averages the members' networks (each as exported"
        + (", mirror-averaged" if all(m["mirror_average"] for m in members) else "")
        + ") and, for a residual policy, adds the baseline controller: action = baseline + scale * mean of the members' "
        "outputs (policies/runtime/exported.py).",
        "",
        "| seed | trained (steps, wall time) | exported checkpoint | machine |",
        "|---|---|---|---|",
        *[f"| {m['seed']} | {m.get('timesteps')}, {m.get('wall_seconds', 0) / 60:.0f} min | {m['shipped_checkpoint']} | {m.get('machine')} |" for m in members],
        "",
        f"The baseline controller reaches {100 * baseline:.0f}% on the members' held-out seeds (the dashed line in learning_curve.png).",
        "",
        "## Reproduce",
        "",
        "Same machine and versions (each member's members/seedS_STEPS/training.json has them). Each run stops at the "
        "config's wall-time limit (max_minutes), so how far it gets depends on the machine's load; the exported checkpoints "
        "are at fixed step counts, which a seeded run reaches with the same weights:",
        "",
        "```bash",
    ]
    trained, exports = set(), []
    for m in members:
        run = m.get("run_dir")
        if m["seed"] not in trained:  # a run that gives several checkpoints is trained once
            trained.add(m["seed"])
            lines.append(" ".join(m["command"]))
        export = f"{run}/export_{m['shipped_checkpoint']}" + ("_mirror" if m["mirror_average"] else "")
        lines.append(f"flipper export --run {run} --checkpoint {m['shipped_checkpoint']}" + (" --mirror-average" if m["mirror_average"] else "") + f" --out {export}")
        exports.append(f"{export}@{m['shipped_checkpoint']}")
    lines += [
        f"python -m flipperctl.policies.learning.ship_ensemble --name {name} " + " ".join(f"--member {s}" for s in exports),
        "```",
        "",
        "## Figures",
        "",
        *([note, ""] if note else []),
        "Files: policy.safetensors + policy.json (the export the robot loads: all members' weights), "
        "members/seedS_STEPS/ (each member's training.json, with the full training config, and evaluations.json), learning_curve.png "
        "(held-out evaluations during training), eval_SUITE.json (the ensemble's per-episode records and summary).",
        "",
    ]
    return "\n".join(lines + eval_table(evals))


if __name__ == "__main__":
    sys.exit(main())
