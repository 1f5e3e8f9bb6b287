"""Benchmark results as committed JSON, and BENCHMARKS.md rendered from them.

Every benchmark writes one file under ``benchmarks/`` (``benchmarks/AREA.json``): the
command that measured it, the machine, the date, the load average at the start and the
end (timing figures are only as good as a quiet machine), and the figures themselves.
``flipper bench report`` renders BENCHMARKS.md from those files and from what ships with
the policies (policies/shipped/*/training.json and eval_SUITE.json), so the figures in
the file cannot drift from the data: ``flipper bench report --check`` fails where they
differ, and a test runs it.
"""

from __future__ import annotations

import json
import os
import platform
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable



def checkout_root() -> Path:
    """The checkout this package runs from: the folder holding BENCHMARKS.md beside the layer
    folders (integration/ among them). Outside a checkout (an installed package), the
    current directory."""
    for folder in Path(__file__).resolve().parents:
        if (folder / "BENCHMARKS.md").is_file() and (folder / "integration").is_dir():
            return folder
    return Path.cwd()


CHECKOUT = checkout_root()
ROOT = CHECKOUT / "benchmarks"
BENCHMARKS_MD = CHECKOUT / "BENCHMARKS.md"
SUITES = ("nominal_mixed_200", "hard_mixed_200")  # the suites the shipped policies are compared on


class MissingResult(FileNotFoundError):
    """A result file the report needs is not there; the message names it and the command that writes it."""


# --- recording -----------------------------------------------------------------------------

def machine() -> dict[str, Any]:
    """The machine a figure was measured on."""
    return {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform(),
            "processor": platform.processor() or platform.machine()}


def load_average() -> float | None:
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return None


def envelope(area: str, command: str, results: Any, load_start: float | None, wall_seconds: float) -> dict[str, Any]:
    return {"area": area, "command": command, "date": _utc_minute(),
            "machine": machine(), "load_average": {"start": load_start, "end": load_average()},
            "wall_seconds": round(wall_seconds, 1), "results": results}


def measure(area: str, command: str, fn: Callable[[], Any], out: str | Path | None = None) -> Any:
    """Run ``fn`` (the benchmark), write its results with their envelope to ``out``
    (default benchmarks/AREA.json) and return the results."""
    load, t0 = load_average(), time.time()
    results = fn()
    write(Path(out) if out is not None else ROOT / f"{area}.json", envelope(area, command, results, load, time.time() - t0))
    return results


def write(path: Path, data: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1, default=str) + "\n")
    print(f"wrote {path}")
    return path


def read(path: Path, command: str) -> dict:
    if not path.exists():
        raise MissingResult(f"{path} is missing; `{command}` writes it")
    return json.loads(path.read_text())


# --- the policies area: evaluations of the baselines the shipped policies are compared with ---

def shipped_policies(shipped_dir: Path) -> dict[str, Path]:
    """Each shipped policy's name (as `flipper eval --policy` takes it) and folder."""
    from ..policies.runtime.exported import SHIPPED

    names = {}
    for name, folder in SHIPPED.items():
        if name != "shipped" and (shipped_dir / folder).is_dir():
            names[name] = shipped_dir / folder
    return names


def baseline_under(policy_json: dict) -> str:
    """The baseline a shipped policy is compared with: the one its residual stands on."""
    return "baseline-belly-push" if policy_json.get("baseline_belly_push") else "baseline"


def eval_command(policy: str, suite: str, path: Path) -> str:
    """The command that writes ``path``; a path inside the checkout is named from its root."""
    try:
        path = Path(path).resolve().relative_to(CHECKOUT)
    except ValueError:
        pass
    return f"flipper eval --policy {policy} --suite {suite} --workers 1 --json {path.as_posix()}"


def _utc_minute() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")


def evaluate_baselines(suites: tuple[str, ...] = SUITES, workers: int = 1, root: Path = ROOT, shipped_dir: Path | None = None,
                       force: bool = False, command: str = "flipper bench policies") -> dict:
    """Evaluate the plain baseline and every baseline a shipped policy stands on, on ``suites``
    (the output of `flipper eval --json`, one file each under ROOT/eval, with the date it was
    written in its field ``written``), and record them in ROOT/policies.json. Evaluation is
    deterministic by seed, so a file already there is kept unless ``force``: rerunning it gives
    the same episodes."""
    from ..policies.runtime.exported import SHIPPED_DIR

    shipped_dir = shipped_dir or SHIPPED_DIR
    baselines = ["baseline"] + sorted({baseline_under(json.loads((d / "policy.json").read_text())) for d in shipped_policies(shipped_dir).values()} - {"baseline"})
    load, t0 = load_average(), time.time()
    runs = [_evaluated(policy, policy, suite, root, workers, force) for policy in baselines for suite in suites]
    write(root / "policies.json", envelope("policies", command, {"suites": list(suites), "baselines": runs}, load, time.time() - t0))
    return {"baselines": runs}


def _evaluated(label: str, policy: str, suite: str, root: Path, workers: int, force: bool) -> dict:
    """``policy`` on ``suite`` in ROOT/eval/LABEL_SUITE.json (evaluated unless the file is there
    and not ``force``), and the row that records it: label, policy, suite, file, command, date."""
    from ..policies.learning.evaluation import evaluate, load_suite

    path = root / "eval" / f"{label}_{suite}.json"
    if force or not path.exists():
        res = evaluate(policy, load_suite(suite), workers=workers)
        write(path, dict(res, episodes=[{k: v for k, v in r.items() if k != "trace"} for r in res["episodes"]], written=_utc_minute()))
    # The date travels inside the file: a file's mtime is the time it was checked out.
    written = json.loads(path.read_text()).get("written", "date not recorded")
    return {"label": label, "policy": policy, "suite": suite, "file": path.relative_to(root).as_posix(),
            "command": eval_command(policy, suite, path), "written": written}


CEILING_REFERENCE = "baseline-belly-push"  # the rules the expert plans around


def evaluate_ceiling(policies: dict[str, str], suites: tuple[str, ...] = SUITES, workers: int = 1, root: Path = ROOT,
                     force: bool = False, command: str = "flipper bench ceiling") -> dict:
    """The privileged expert (label ``expert``) and the given learned policies (label -> spec, as
    `flipper eval --policy` takes it) on ``suites``, into ROOT/eval/LABEL_SUITE.json, recorded in
    ROOT/ceiling.json beside the rules the expert plans around (evaluated as the baselines are)."""
    load, t0 = load_average(), time.time()
    labels = {CEILING_REFERENCE: CEILING_REFERENCE, "expert": "expert", **policies}
    runs = [_evaluated(label, spec, suite, root, workers, force and label != CEILING_REFERENCE) for label, spec in labels.items() for suite in suites]
    write(root / "ceiling.json", envelope("ceiling", command, {"suites": list(suites), "reference": CEILING_REFERENCE, "runs": runs},
                                          load, time.time() - t0))
    return {"runs": runs}


def collect_recipes(runs: list[Path], root: Path = ROOT, command: str = "flipper bench recipes") -> dict:
    """Finished recipe runs (the OUT folders of `flipper train --recipe`) into ROOT/recipes.json,
    and their learning curves into one figure, ROOT/recipe_curves.png."""
    from ..policies.learning.recipe import plot_recipe_curve

    records = []
    for run in runs:
        path = Path(run) / "recipe.json"
        if not path.exists():
            raise MissingResult(f"{path} is missing: {run} is no recipe run (flipper train --recipe NAME --out {run})")
        rec = json.loads(path.read_text())
        if "policy" not in rec:
            raise ValueError(f"{run}: the recipe run has not finished (its recipe.json names no policy)")
        records.append({k: rec[k] for k in ("recipe", "seed", "command", "references", "curve", "chosen_checkpoint", "imitation_minutes", "wall_minutes")}
                       | {"run": str(run)})
    root.mkdir(parents=True, exist_ok=True)
    plot = plot_recipe_curve(records, root / "recipe_curves.png")
    write(root / "recipes.json", envelope("recipes", command, {"runs": records, "plot": f"{root.name}/{plot.name}"}, load_average(), 0.0))
    return {"runs": records}


# --- rendering -------------------------------------------------------------------------------

def _machine_line(rec: dict) -> str:
    m, la = rec["machine"], rec.get("load_average", {})
    load = " / ".join("n/a" if la.get(k) is None else f"{la[k]:.2f}" for k in ("start", "end"))
    return f"Machine: {m['cpus']} cores, {m['processor']}, Python {m['python']} ({m['platform']}); {rec['date']}; load average {load} at start / end."


def _head(title: str, rec: dict, what: str) -> list[str]:
    return [f"## {title}", "", what, "", f"Command: `{rec['command']}`", "", _machine_line(rec), ""]


def render_sim(rec: dict) -> list[str]:
    r = rec["results"]
    lines = _head("Simulator throughput", rec, "FlipperEnv.step with everything (belt traction, sensors, filters, heightmap, observation) "
                  "against pybullet's stepSimulation alone from the states the env visits, one process.")
    lines += ["| figure | value |", "|---|---|",
              f"| env steps/s ({r['control_hz']:.0f} Hz control) | {r['env_steps_per_s']:.0f} |",
              f"| raw pybullet physics steps/s | {r['raw_physics_steps_per_s']:.0f} |",
              f"| ratio (env steps/s x {r['physics_steps_per_env_step']} physics steps per env step / raw) | {r['ratio']:.2f} |",
              f"| real-time factor | {r['real_time_factor']:.1f} |",
              *([f"| env steps/s summed over {r['workers']} processes stepping at the same time | {r['env_steps_per_s_workers']:.0f} "
                 f"({', '.join(f'{x:.0f}' for x in r['env_steps_per_s_per_worker'])}) |"] if r.get("workers") else []), "",
              "Share of an env step: " + ", ".join(f"{k} {100 * v:.0f}%" for k, v in r["time_shares"].items()) + ".", ""]
    return lines


def render_training(shipped: dict[str, Path], learner: dict) -> list[str]:
    lines = ["## Training throughput", "",
             "From each shipped policy's training.json (wall time includes the held-out evaluations during training; "
             "the ensemble's members are five such runs). policies/shipped/NAME/README.md has the command that reproduces each.", "",
             "| policy | run | algo | envs | steps | wall time | steps/s | machine |", "|---|---|---|---|---|---|---|---|"]
    for name, folder in shipped.items():
        files = [folder / "training.json"] if (folder / "training.json").exists() else sorted(folder.glob("members/*/training.json"))
        for f in files:
            t = json.loads(f.read_text())
            label = f.parent.name if f.parent != folder else folder.name
            envs = t.get("config", {}).get("n_envs", "-")
            lines.append(f"| {name} | {label} | {t['algo']} | {envs} | {t['timesteps']} | {t['wall_seconds'] / 60:.0f} min | "
                         f"{t['timesteps'] / t['wall_seconds']:.0f} | {t['machine']} |")
    r = learner["results"]
    lines += ["", f"One TD3 gradient step (`TD3.train` alone on random transitions, observation {r['obs_dim']}, action {r['act_dim']}, "
              f"batch {r['batch']}), milliseconds, median of {r['repeats']}:", "",
              f"Command: `{learner['command']}`", "", _machine_line(learner), "",
              "| networks | torch threads | ms per gradient step |", "|---|---|---|"]
    lines += [f"| {row['width']}x{row['width']} | {row['threads']} | {row['ms_median']:.1f} |" for row in r["rows"]]
    return lines + [""]


def render_reset_memory(rec: dict) -> list[str]:
    r = rec["results"]
    lines = _head("Memory over episode resets", rec, f"Resident memory of one process over {r['resets']} resets of a {r['terrain']} env "
                  f"after {r['warmup_resets']} warm-up resets (target: growth below 5 MB).")
    lines += ["| resets after the warm-up | " + " | ".join(str(k) for k, _ in r["rss_mb_by_reset"]) + " |",
              "|---|" + "---|" * len(r["rss_mb_by_reset"]),
              "| RSS (MB) | " + " | ".join(f"{v:.1f}" for _, v in r["rss_mb_by_reset"]) + " |", "",
              f"Growth: {r['growth_mb']:+.2f} MB.", ""]
    return lines


def render_train(rec: dict) -> list[str]:
    from ..policies.learning.train_benchmark import markdown

    lines = _head("Training rate against env capacity", rec,
                  "Per config: its vectorised training envs stepped alone with random actions (env capacity), and a training run of "
                  "the config over whole evaluation intervals, its held-out evaluations included (training). Targets: A2C's training "
                  "rate at least 0.80 of its env capacity; TD3's time per env step at most 2x that of its envs alone.")
    return lines + [markdown(rec["results"]), ""]


def render_train_curves(rec: dict) -> list[str]:
    curves = rec["results"]["curves"]
    lines = _head("Learning curves against wall-clock time", rec,
                  "Held-out evaluations of training runs against their learning time (wall-clock time since the run started, "
                  "its own evaluations' time excluded); the runs trained at the same time on the same machine.")
    lines += [f"![learning curves]({rec['results']['plot']})", "",
              "| run | envs | networks | seed | env steps | held-out mean progress at learning time (min) |", "|---|---|---|---|---|---|"]
    for label, c in curves.items():
        pts = c["points"]
        curve = ", ".join(f"{p['mean_progress']:.2f} at {p['learning_seconds'] / 60:.0f}" for p in pts)
        lines.append(f"| {label} | {c['n_envs']} | {'x'.join(map(str, c['net_arch'] or []))} | {c['seed']} | {pts[-1]['timesteps']} | {curve} |")
    return lines + [""]


def render_recipes(rec: dict) -> list[str]:
    from ..policies.learning.recipe import REFERENCES

    runs = rec["results"]["runs"]
    lines = _head("A policy from nothing: recipes", rec,
                  "Each run of `flipper train --recipe NAME --seed S` (policies/learning/recipe.py): the expert's demonstrations, the "
                  "student (behaviour cloning, DAgger), TD3 fine-tuning of its last stage, the checkpoint with the best held-out success. "
                  "Held-out success (the training config's held-out courses) against wall-clock minutes from the run's start; the rules "
                  "the expert plans around and the expert on the same courses as lines.")
    lines += [f"![recipe learning curves]({rec['results']['plot']})", "",
              "| recipe | seed | wall time | imitation | students (held-out) | fine-tuning (held-out, by 1000 steps) | chosen | rules / expert |",
              "|---|---|---|---|---|---|---|---|"]
    for r in runs:
        students = ", ".join(f"{100 * p['success_rate']:.0f}%" for p in r["curve"] if p["phase"] == "imitation")
        tuned = ", ".join(f"{100 * p['success_rate']:.0f}% at {p['timesteps'] // 1000}" for p in r["curve"] if p["phase"] == "fine-tuning")
        refs = " / ".join(f"{100 * r['references'][k]['success_rate']:.0f}%" for k in REFERENCES)
        lines.append(f"| {r['recipe']} | {r['seed']} | {r['wall_minutes']:.0f} min | {r['imitation_minutes']:.0f} min | {students} | {tuned} | "
                     f"{r['chosen_checkpoint']} | {refs} |")
    return lines + [""]


def render_policies(rec: dict, shipped: dict[str, Path], root: Path = ROOT) -> list[str]:
    from ..policies.learning.evaluation import paired_outcomes

    res = rec["results"]
    base = {(b["policy"], b["suite"]): b for b in res["baselines"]}
    suites = res["suites"]

    def loaded(b: dict) -> dict:
        return read(root / b["file"], b["command"])

    cell = _success_cell
    lines = ["## Shipped policies against the baseline", "",
             "Success on each suite's mixed courses (200 seeds each), with the 95% Wilson interval, and paired by seed with the "
             "baseline the policy's residual stands on (the same course and randomisation): episodes won / lost against it "
             "and the exact McNemar p-value. Evaluation is deterministic by seed: machine and load do not change these figures.", "",
             "| policy | baseline beside it | " + " | ".join(f"{s}: policy | baseline | won / lost (p)" for s in suites) + " |",
             "|---|---|" + "---|---|---|" * len(suites)]
    for name, folder in shipped.items():
        under = baseline_under(json.loads((folder / "policy.json").read_text()))
        cells = []
        for s in suites:
            mine = read(folder / f"eval_{s}.json", eval_command(name, s, folder / f"eval_{s}.json"))
            ref = loaded(base[(under, s)])
            po = paired_outcomes(mine["episodes"], ref["episodes"])
            cells += [cell(mine["summary"]), cell(ref["summary"]), f"{po['won']} / {po['lost']} ({po['p_value']:.2g})"]
        lines.append(f"| {name} | {under} | " + " | ".join(cells) + " |")
    plain = {s: loaded(base[("baseline", s)])["summary"] for s in suites}
    lines += ["| baseline | - | " + " | ".join(f"{cell(plain[s])} | - | -" for s in suites) + " |", "",
              "Shipped policies: policies/shipped/NAME/eval_SUITE.json (`flipper eval --policy NAME --suite SUITE --json ...`). "
              f"Baselines: `{rec['command']}` writes benchmarks/eval/POLICY_SUITE.json, the output of:", ""]
    lines += [f"- `{b['command']}` ({b['written']})" for b in res["baselines"]]
    return lines + ["", _machine_line(rec), ""]


def _success_cell(summary: dict) -> str:
    from ..policies.learning.evaluation import success_interval

    n, rate = summary["episodes"], summary["success_rate"]
    lo, hi = success_interval(round(rate * n), n)
    return f"{100 * rate:.1f}% ({100 * lo:.0f}-{100 * hi:.0f})"


def render_ceiling(rec: dict, root: Path = ROOT) -> list[str]:
    from ..policies.learning.evaluation import paired_outcomes

    res = rec["results"]
    ref = res["reference"]
    loaded = {(r["label"], r["suite"]): read(root / r["file"], r["command"]) for r in res["runs"]}
    labels = list(dict.fromkeys(r["label"] for r in res["runs"]))
    specs = ", ".join(f"`{label}` = `{spec}`" for label, spec in dict.fromkeys((r["label"], r["policy"]) for r in res["runs"]))
    dates = sorted(r["written"] for r in res["runs"])
    lines = _head("The expert's ceiling", rec,
                  "The privileged expert (`flipper eval --policy expert`, policies/learning/expert.py) plans with the simulator itself: "
                  f"every 0.5 s it copies the episode into a twin env, rolls `{ref}` and that plus nine flipper and compliance offsets "
                  "1.5 s ahead there, and drives with the best where it also beats the rules over 3 s. It sees the true state and is not deployable; what it crosses is what a "
                  "flipper controller on this robot can cross (a lower bound: docs/expert_imitation.md says where it falls short), the "
                  "reference for every learned policy. The other rows are learned "
                  "policies beside it (a student taught by imitation, a policy fine-tuned from one: docs/expert_imitation.md, "
                  "docs/finetuning.md). Success on each suite "
                  f"with the 95% Wilson interval, and episodes won / lost by seed against `{ref}` (exact McNemar p). "
                  "Files: benchmarks/eval/LABEL_SUITE.json, each the output of `flipper eval --policy SPEC --suite SUITE --workers 1 "
                  f"--json FILE` ({specs}), written {dates[0]} to {dates[-1]}.")
    lines += ["| policy | " + " | ".join(f"{s}: success | tip-overs | stuck | won / lost (p)" for s in res["suites"]) + " |",
              "|---|" + "---|---|---|---|" * len(res["suites"])]
    for label in labels:
        cells = []
        for s in res["suites"]:
            mine = loaded[(label, s)]
            sm = mine["summary"]
            if label == ref:
                vs = "-"
            else:
                po = paired_outcomes(mine["episodes"], loaded[(ref, s)]["episodes"])
                vs = f"{po['won']} / {po['lost']} ({po['p_value']:.2g})"
            cells += [_success_cell(sm), str(sm["tip_overs"]), str(sm["stuck"]), vs]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    suites = res["suites"]
    families = sorted({f for r in res["runs"] for f in loaded[(r["label"], r["suite"])]["summary"].get("by_family", {})})
    lines += ["", "| terrain: success of the courses with it, " + " / ".join(labels) + " | " + " | ".join(f"{s} (episodes)" for s in suites) + " |",
              "|---|" + "---|" * len(suites)]
    for f in families:
        cells = []
        for s in suites:
            fam = [loaded[(label, s)]["summary"].get("by_family", {}).get(f) for label in labels]
            n = next((x["episodes"] for x in fam if x), 0)
            cells.append(" / ".join(f"{100 * x['success_rate']:.0f}%" if x else "-" for x in fam) + f" ({n})")
        lines.append(f"| {f} | " + " | ".join(cells) + " |")
    return lines + [""]


def render_agreement(rec: dict) -> list[str]:
    from ..policies.runtime.exported import SHIPPED
    from .agreement import paired_gap

    res = rec["results"]
    lines = _head("Simulator only against over CAN", rec,
                  "Each seed driven twice: by the evaluation's episode runner in the simulator, and through the hardware layer over "
                  "the virtual CAN bus on the simulator-backed robot (lockstep), with its own sensor-noise stream. As a control, "
                  "the simulator drives each seed again with another noise stream: the seeds that flip on noise alone. "
                  "`shifted`, `heavy_slippery` and `light_weak_slow` are plants outside the training ranges in different directions "
                  "(sim/plants): stand-ins for real robots that differ from the model.")
    lines += ["| plant | policy | seeds | simulator only | over CAN | difference | seeds that disagree | simulator, other noise | flip on noise alone | safety stops over CAN |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for r in res:
        stops = sum(bool(e["can_safety_stopped"]) for e in r["episodes"])
        lines.append(f"| {r['suite']} | {r['policy']} | {r['seeds']} | {100 * r['sim_success_rate']:.0f}% | {100 * r['can_success_rate']:.0f}% | "
                     f"{r['difference_points']:+.0f} points | {len(r['disagreements'])} | {100 * r['sim_resampled_success_rate']:.0f}% | "
                     f"{r['noise_flips']} | {stops} |")
    lines.append("")
    for name in dict.fromkeys(r["policy"] for r in res):
        if name in SHIPPED:
            lines.append(f"Policy `{name}`: policies/shipped/{SHIPPED[name]}.")
    nominal = next((r for r in res if r["suite"].startswith("nominal")), None)
    for other in (r for r in res if nominal is not None and r is not nominal):
        gap = paired_gap(nominal, other)
        if gap:
            lines.append(f"`{other['suite']}` against `{nominal['suite']}`, paired by seed (a seed draws the same course on both plants): over CAN "
                         f"{gap['can_lost']} seeds reach the goal on the nominal plant and fail on this one, {gap['can_gained']} the reverse; "
                         f"in the simulator alone {gap['sim_lost']} and {gap['sim_gained']} (of {gap['seeds']}).")
    disagree = [f"{r['suite']} {d['seed']} ({'simulator' if d['sim_success'] else 'over CAN'} only)" for r in res for d in r["disagreements"]]
    if disagree:
        lines.append("Seeds that disagree: " + ", ".join(disagree) + ".")
    return lines + [""]


def render_identification(rec: dict) -> list[str]:
    out = rec["results"]
    res, tolerance = out["plants"], out["tolerance"]
    lines = _head("Identification on the virtual robot", rec,
                  "The identification routine (82 s) on the virtual robot over the virtual CAN bus, each plant file of sim/plants "
                  "behind its drives; `flipper identify` fits the log. Each cell: fitted value (its standard deviation), true value; "
                  "a cross where the fit misses by more than the tolerance ("
                  + ", ".join(f"{k} {v[1]:g}{' m' if k.startswith('com') else ' s' if k == 'latency' else ''}{'' if v[0] == 'absolute' else ' relative'}"
                             for k, v in tolerance.items()) + ").")
    names = list(res[0]["parameters"])
    lines += ["| plant | " + " | ".join(names) + " | fit time | replays |", "|---|" + "---|" * (len(names) + 2)]
    for r in res:
        cells = [f"{v['value']:.3f} ({v['std']:.3f}), {v['truth']:.3f}{'' if v['within'] else ' ✗'}" for v in (r["parameters"][n] for n in names)]
        lines.append(f"| {r['plant']} | " + " | ".join(cells) + f" | {r['identify_s']:.0f} s | {r['replays']} |")
    channels = list(res[0]["residual_fitted"])
    lines += ["", "Residual, RMS of replay minus log, nominal model -> fitted model (noise level): " + "; ".join(
        f"{c}: " + ", ".join(f"{r['plant']} {r['residual_nominal'][c]:.3f} -> {r['residual_fitted'][c]:.3f} ({r['noise_floor'][c]:.3f})" for r in res)
        for c in channels) + "."]
    lines += ["", f"{out['within']} of {out['parameters']} fitted values within tolerance. IMU biases: largest error {max(r['gyro_bias_error'] for r in res):.4f} rad/s (gyro), "
              f"{max(r['accel_bias_error'] for r in res):.3f} m/s^2 (accelerometer). Method and limits: docs/identification.md.", ""]
    return lines


def render_hal(rec: dict) -> list[str]:
    runs = rec["results"]
    lines = _head("Hardware loop timing", rec,
                  "The deploy loop at 100 Hz against the virtual robot in real time (python-can `virtual` bus, the drives in the same "
                  "process), SweepPolicy, tracks at 0.25 m/s. Jitter is |period - 10 ms|; latency runs from the last TPDO received to "
                  "the last RPDO sent; bus load is that of a 1 Mbit/s bus (worst case: maximal bit stuffing). "
                  "Targets: p99 jitter <= 0.5 ms, p99 latency <= 2 ms, worst-case load <= 25%.")
    lines += ["| scheduling | cycles | jitter p50 / p99 / max (ms) | TPDO->RPDO p50 / p99 / max (ms) | overruns | bus load nominal / worst case | meets targets |",
              "|---|---|---|---|---|---|---|"]
    for r in runs:
        lines.append(f"| {r['scheduling']} | {r['cycles']} | {r['jitter_p50_ms']:.3f} / {r['jitter_p99_ms']:.3f} / {r['jitter_max_ms']:.2f} | "
                     f"{r['latency_p50_ms']:.3f} / {r['latency_p99_ms']:.3f} / {r['latency_max_ms']:.2f} | {r['overruns']} | "
                     f"{100 * r['load_nominal']:.1f}% / {100 * r['load_worst_case']:.1f}% | {'yes' if r['meets_targets'] else 'no'} |")
    return lines + [""]


def render_faults(rec: dict) -> list[str]:
    res = rec["results"]
    lines = _head("Fault matrix", rec,
                  f"Policy `{res['policy']}` on a flat course through the hardware layer, robot and controller in real time "
                  f"({res['scheduling']}); each fault starts {res['onset_s']:.0f} s after the drives are enabled. Every scenario also checks "
                  "that no flipper left its soft limits and that the CAN log holds every frame seen on the controller's channel.")
    passed = sum(r["passed"] for r in res["scenarios"])
    lines += [f"{passed} of {len(res['scenarios'])} scenarios behaved as expected.", "",
              "| fault | expected reaction | observed | reaction time | as expected |", "|---|---|---|---|---|"]
    expect = {"stop": "safe stop", "drive": "drives to the goal", "safe": "counted; drives on or stops safely",
              "recover": "safe stop, re-arm, goal"}
    for r in res["scenarios"]:
        obs = f"stop: {r['message']}" if r["message"] else ("reached the goal" if r["success"] else "did not reach the goal")
        extra = _fault_counters(r)
        if extra:
            obs += f" ({'; '.join(extra)})"
        rt = f"{1000 * r['reaction_s']:.0f} ms" if r["reaction_s"] is not None else "-"
        failed = [k for k, v in r["checks"].items() if not v]
        lines.append(f"| {r['scenario']} | {expect[r['expect']]} | {obs.replace('|', '/')} | {rt} | {'yes' if not failed else 'no: ' + ', '.join(failed)} |")
    return lines + [""]


def _fault_counters(r: dict) -> list[str]:
    """What the controller counted in a scenario: the evidence that it saw the fault."""
    fr, out = r.get("frames", {}), []
    if fr.get("malformed") or fr.get("unknown_id"):
        out.append(f"{fr['malformed'] + fr['unknown_id']} malformed frames dropped")
    if r.get("implausible_tpdos"):
        out.append(f"{sum(r['implausible_tpdos'].values())} implausible TPDOs dropped")
    if fr.get("error_frames"):
        out.append(f"{fr['error_frames']} error frames counted")
    if r.get("invalid_actions"):
        out.append(f"{r['invalid_actions']} invalid actions held")
    if r.get("policy_overruns"):
        out.append(f"{r['policy_overruns']} policy steps skipped")
    if r.get("faults_applied", {}).get("heartbeats_dropped_in_a_row", 0) >= 2:
        out.append(f"{r['faults_applied']['heartbeats_dropped_in_a_row']} heartbeats of one node lost in a row")
    return out


def render_fuzz(rec: dict) -> list[str]:
    res = rec["results"]
    exp, got = res["expected"], res["counted"]
    lines = _head("Frame fuzzing", rec,
                  f"{res['frames']} random and mutated frames (hypothesis, seed {res['seed']}) in {res['bursts']} bursts, injected from a third "
                  "bus into the armed controller against the virtual robot (lockstep). Each frame's reaction comes from the protocol table; "
                  "after every burst the counters must have moved by exactly what its frames call for, with no listener or receive error, "
                  "and the supervisor armed, or stopped as the frames call for (then faults reset and re-armed).")
    lines += ["| frames that call for | frames | observed |", "|---|---|---|"]
    what = {"error_frames": "counting as error frames", "remote_frames": "counting as remote frames", "unknown_id": "counting as unknown ids",
            "malformed": "counting as malformed (wrong length, impossible NMT state)", "implausible": "counting as implausible TPDOs"}
    for k, text in what.items():
        lines.append(f"| {text} | {exp[k]} | {got[k]} counted |")
    lines.append(f"| being accepted and ignored (SDO answers nobody asked for, OPERATIONAL heartbeats, error-reset EMCYs) | {exp['ignored']} | "
                 "no stop |")
    lines.append(f"| a safe stop, FAULT, naming the node (EMCY of an error) | {exp['emcy_stop']} | {res['stops']['emcy']} bursts stopped |")
    lines.append(f"| a safe stop, QUICK_STOP, naming the node's NMT state (heartbeat not OPERATIONAL) | {exp['nmt_stop']} | "
                 f"{res['stops']['nmt']} bursts stopped |")
    lines += ["", f"Listener errors: {res['listener_errors']}; receive errors: {res['receive_errors']}; {res['seconds']:.0f} s. "
              "Frames by kind: " + ", ".join(f"{k} {v}" for k, v in res["frames_by_kind"].items()) + "."]
    return lines + [""]


def render_gc(rec: dict) -> list[str]:
    res = rec["results"]
    lines = _head("Garbage-collection pause in the drive loop", rec,
                  f"A full collection forced after the 10th cycle of a 100-cycle run over CAN (lockstep), with {res['ballast']} objects "
                  f"kept alive beside the controller ({res['heap_objects']} tracked at the start), with the heap frozen at configure "
                  "(`timing.freeze_gc`) and without.")
    lines += ["| timing.freeze_gc | pause: median | max | runs without a stop |", "|---|---|---|---|"]
    for r in res["rows"]:
        lines.append(f"| {'on (default)' if r['freeze_gc'] else 'off'} | {r['pause_ms_median']:.0f} ms | {r['pause_ms_max']:.0f} ms | {r['survived']} of {r['runs']} |")
    return lines + [""]


def render_ray(rec: dict) -> list[str]:
    res = rec["results"]
    n, w = res["rows"][0]["episodes"], res["workers"]
    lines = _head("Evaluation on Ray", rec,
                  f"{n} episodes of `{res['policy']}` on `{res['suite']}`, run in one process, in {w} local worker processes "
                  f"(`flipper eval --workers {w}`) and as Ray tasks on a local Ray instance of {w} CPUs (`flipper eval --ray local`), "
                  f"twice: the first run pays for its workers' first imports. Ray's start, {res['ray_start_seconds']:.1f} s, is not counted. "
                  + _ray_sockets(res["ray_sockets"]))
    lines += ["| how | workers | seconds | episodes/s | records as in one process |", "|---|---|---|---|---|"]
    lines += [f"| {r['how']} | {r['workers']} | {r['seconds']:.1f} | {r['episodes_per_s']:.2f} | {'yes' if r['same_records'] else 'no'} |" for r in res["rows"]]
    return lines + [""]


def _ray_sockets(socks: list[dict]) -> str:
    off = [s for s in socks if not s["loopback"]]
    where = "all on loopback." if not off else f"{len(off)} NOT on loopback: " + ", ".join(f"{s['process']} {s['address']}" for s in off) + "."
    return f"The Ray instance listened on {len(socks)} sockets ({', '.join(sorted({s['process'] for s in socks}))}), {where}"


def render_split(rec: dict) -> list[str]:
    res = rec["results"]
    tgt = res["target"]
    lines = _head("Split deploy: the virtual robot in its own process", rec,
                  "The deploy loop at 100 Hz (SweepPolicy, tracks at 0.25 m/s) with the virtual robot in the controller's process "
                  "(python-can `virtual` bus) and in a process of its own (`flipper virtual-robot`, python-can-remote's websocket "
                  "bridge on 127.0.0.1, interface `remote`), quiet and beside one busy process (`python -c \"while True: pass\"`); "
                  "SCHED_FIFO applies to the controller and, split, to the robot process. The load average is the machine's, shared "
                  f"with other work, around each row. Target: split with one busy process, p99 jitter <= {tgt['jitter_p99_ms']:g} ms "
                  "and no overrun.")
    lines += ["| robot | competing load | scheduling | cycles | jitter p99 (ms) | TPDO->RPDO p50 / p99 (ms) | overruns | safety stop | load average | meets target |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for r in res["rows"]:
        la = r["load_average"]
        lines.append(f"| {r['mode']} | {r['load']} | {r['scheduling']} | {r['cycles']} | {r['jitter_p99_ms']:.3f} | "
                     f"{r['latency_p50_ms']:.3f} / {r['latency_p99_ms']:.3f} | {r['overruns']} | {'no' if r['safety_ok'] else 'yes'} | "
                     f"{la['start']:.1f} -> {la['end']:.1f} | "
                     f"{'yes' if r['meets_target'] else 'no'} |")
    return lines + [""]



def render_soak(rec: dict) -> list[str]:
    r = rec["results"]
    g, f = r["rss_growth_mb"], r["frames"]
    ok = lambda key: "yes" if r["checks"][key] else "no"  # noqa: E731
    stops = "; ".join(f"at {e['t_s']:.0f} s: {e['reason']}" for e in r["safety_stops"]) or "none"
    lines = _head("Soak of the split deploy", rec,
                  f"{r['minutes']:g} minutes of the split deploy (as above: SweepPolicy, {r['scheduling']}) in one-minute runs back to back "
                  "(a run keeps 8 bytes per cycle and timing series for its percentiles); memory growth from the end of the "
                  f"{r['warmup_minutes']:g}-minute warm-up; frames counted by both ends of the bridge. Median minute: jitter p99 "
                  f"{r['jitter_p99_ms']:.3f} ms, TPDO->RPDO p99 {r['latency_p99_ms']:.2f} ms; worst minute {r['jitter_p99_worst_ms']:.2f} / "
                  f"{r['latency_p99_worst_ms']:.2f} ms; max {r['jitter_max_ms']:.0f} / {r['latency_max_ms']:.0f} ms. Safety stops (re-armed): {stops}.")
    lines += ["| target | measured | met |", "|---|---|---|",
              f"| overruns < 0.1% | {r['overruns']} of {r['cycles']} cycles ({100 * r['overrun_fraction']:.3f}%) | {ok('overruns')} |",
              f"| memory growth < 5 MB | controller {g['controller_rss']:.2f} MB, robot {g['robot_rss']:.2f} MB | {ok('rss_growth')} |",
              f"| no frame lost | to the robot {f['controller_sent']} sent / {f['robot_received']} received; back {f['robot_sent']} / "
              f"{f['controller_received']} | {ok('no_frame_lost')} |"]
    return lines + [""]


COMMANDS = {
    "sim_throughput": "flipper bench sim", "learner": "flipper bench learner", "policies": "flipper bench policies",
    "agreement": "flipper bench agreement", "identification": "flipper bench identify", "hal_timing": "flipper bench hardware", "fault_matrix": "flipper bench faults",
    "gc_pause": "flipper bench gc", "fuzz": "flipper bench fuzz",
    "train": "flipper bench train", "train_curves": "flipper bench curves", "reset_memory": "flipper bench resets",
    "ray": "flipper bench ray", "ceiling": "flipper bench ceiling", "recipes": "flipper bench recipes RUN...",
    "split": "flipper bench split",
    "soak": "flipper bench soak --minutes 60",
}
OPTIONAL = ("ray", "fuzz", "train", "train_curves", "reset_memory", "split", "soak", "recipes")  # rendered where the result file is there: `flipper bench ray` needs the [scale] extra (Ray), `flipper bench fuzz` the dev extra (hypothesis)
AREAS = tuple(COMMANDS)  # the result files the report reads, in the order it shows them


def render(root: Path = ROOT, shipped_dir: Path | None = None) -> str:
    """BENCHMARKS.md from the result files under ``root`` and the shipped policies' files."""
    from ..policies.runtime.exported import SHIPPED_DIR

    shipped = shipped_policies(shipped_dir or SHIPPED_DIR)
    rec = {area: read(root / f"{area}.json", COMMANDS[area]) for area in AREAS if area not in OPTIONAL or (root / f"{area}.json").exists()}
    lines = ["# Benchmarks", "",
             "Today's figures, rendered by `flipper bench report` from the results in benchmarks/ and the shipped policies' files; "
             "`flipper bench report --check` fails where this file and the results differ. Each table names the command that "
             "measures it. The reward and randomisation ablations are a documented "
             "experiment of their own: docs/ablations/ablations.md.", ""]
    sections = [("sim_throughput", render_sim), ("learner", lambda r: render_training(shipped, r)), ("reset_memory", render_reset_memory),
                ("train", render_train), ("train_curves", render_train_curves), ("policies", lambda r: render_policies(r, shipped, root)),
                ("ceiling", lambda r: render_ceiling(r, root)), ("recipes", render_recipes),
                ("agreement", render_agreement), ("identification", render_identification), ("hal_timing", render_hal), ("fault_matrix", render_faults), ("fuzz", render_fuzz),
                ("gc_pause", render_gc), ("ray", render_ray), ("split", render_split), ("soak", render_soak)]
    for area, render_area in sections:
        if area in rec:  # an OPTIONAL area without its result file is left out
            lines += render_area(rec[area])
    return "\n".join(lines).rstrip("\n") + "\n"


def report(out: Path = BENCHMARKS_MD, root: Path = ROOT, check: bool = False, shipped_dir: Path | None = None) -> int:
    """Write ``out`` from the results; with ``check``, only compare (1 where they differ)."""
    text = render(root, shipped_dir)
    if check:
        if out.exists() and out.read_text() == text:
            print(f"{out} matches the results in {root}")
            return 0
        print(f"{out} differs from what the results in {root} render; run `flipper bench report`")
        return 1
    out.write_text(text)
    print(f"wrote {out} ({text.count(chr(10))} lines)")
    return 0
