"""Ablations (issue 3, section 6), a script: same budget per run, 3 seeds each.

1. reward: sparse vs dense vs shaped (domain randomisation on), evaluated on `nominal_mixed`;
2. randomisation: on vs off (dense reward), evaluated on `shifted`.

The dense + randomisation-on runs serve both ablations.  Runs go two at a time
(one core each).  Results: runs/ablations/CONFIG/results.json, a markdown table and two
plots (written where --report points).

    python -m flipperctl.tools.ablations --timesteps 20000 --episodes 20
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

REWARDS = ("sparse", "dense", "shaped")


def _train(name: str, reward: str, seed: int, randomize: bool, timesteps: int, root: Path, algo: str, config: str) -> Path:
    out = root / name
    if (out / "final_model.zip").exists():
        return out
    cmd = [sys.executable, "-m", "flipperctl.tools.cli", "train", "--algo", algo, "--config", config, "--reward", reward, "--seed", str(seed),
           "--timesteps", str(timesteps), "--out", str(out), "--n-envs", "1", "--no-progress", "--resume", "--max-minutes", "600"]
    if not randomize:
        cmd.append("--no-randomization")
    with open(root / f"{name}.log", "a") as log:
        subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, check=True)
    return out


def _evaluate(run: Path, suite: str, episodes: int, policy: str | None = None) -> dict:
    """Export ``run`` and evaluate it on ``suite``; with ``policy`` (e.g. 'baseline'), that
    policy instead, its results kept in ``run``."""
    if policy is None:
        policy = str(run / "export")
        subprocess.run([sys.executable, "-m", "flipperctl.tools.cli", "export", "--run", str(run), "--out", policy], check=True, capture_output=True)
    out = run / f"eval_{suite}.json"
    if not out.exists():
        run.mkdir(parents=True, exist_ok=True)
        subprocess.run([sys.executable, "-m", "flipperctl.tools.cli", "eval", "--policy", policy, "--suite", suite,
                        "--episodes", str(episodes), "--json", str(out)], check=True, capture_output=True)
    return json.loads(out.read_text())["summary"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--algo", default="td3", choices=["td3", "a2c"])
    ap.add_argument("--config", default="td3_residual_zero_climb", help="training config (default: td3_residual_zero_climb, the config of the TD3 shipped until 2026-12-16, with which the ablations in BENCHMARKS.md ran)")
    ap.add_argument("--timesteps", type=int, default=60_000, help="budget per run (default: 60000)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--episodes", type=int, default=20, help="evaluation episodes per run (default: 20)")
    ap.add_argument("--root", default=None, help="folder of the runs (default: runs/ablations/CONFIG); finished runs there are reused")
    ap.add_argument("--report", default="docs/ablations", help="folder for the table and plots")
    ap.add_argument("--markdown", default="BENCHMARKS.md", help="file whose ablation section is rewritten (default: BENCHMARKS.md)")
    ap.add_argument("--notes", default=None, help="a markdown file appended to the section (a reading of the results)")
    args = ap.parse_args(argv)
    from .benchmarks_md import arguments, machine_line, update_section

    machine = machine_line()
    # Finished runs are reused by name, so each config keeps its own folder.
    root = Path(args.root or f"runs/ablations/{args.config}")
    root.mkdir(parents=True, exist_ok=True)
    jobs = []
    for seed in args.seeds:
        for reward in REWARDS:
            jobs.append((f"{args.algo}_{reward}_dr_s{seed}", reward, seed, True))
        jobs.append((f"{args.algo}_dense_nodr_s{seed}", "dense", seed, False))
    t0 = time.time()
    with ThreadPoolExecutor(max_workers=2) as pool:
        runs = dict(zip([j[0] for j in jobs], pool.map(lambda j: _train(*j, args.timesteps, root, args.algo, args.config), jobs)))
    print(f"trained {len(runs)} runs in {time.time() - t0:.0f} s")
    results = {"algo": args.algo, "config": args.config, "timesteps": args.timesteps, "seeds": args.seeds, "episodes": args.episodes, "reward": {}, "randomization": {}}
    with ThreadPoolExecutor(max_workers=2) as pool:
        nominal = dict(zip(runs, pool.map(lambda n: _evaluate(runs[n], "nominal_mixed", args.episodes) if "_dr_" in n else None, runs)))
        shifted = dict(zip(runs, pool.map(lambda n: _evaluate(runs[n], "shifted", args.episodes) if "dense" in n else None, runs)))
        # The hand-made controller on the same suites and seeds: the reference both tables need.
        reference = dict(zip(("nominal_mixed", "shifted"), pool.map(lambda suite: _evaluate(root / "baseline", suite, args.episodes, "baseline"), ("nominal_mixed", "shifted"))))
    results["baseline"] = {suite: r["success_rate"] for suite, r in reference.items()}
    for reward in REWARDS:
        results["reward"][reward] = [nominal[f"{args.algo}_{reward}_dr_s{s}"]["success_rate"] for s in args.seeds]
    for label, tag in (("on", "dr"), ("off", "nodr")):
        results["randomization"][label] = [shifted[f"{args.algo}_dense_{tag}_s{s}"]["success_rate"] for s in args.seeds]
    (root / "results.json").write_text(json.dumps(results, indent=1))
    report = Path(args.report)
    report.mkdir(parents=True, exist_ok=True)
    (report / "ablations.md").write_text(table(results))
    plot(results, report)
    print(table(results))
    text = "\n".join([SECTION, "", f"Command: `python -m flipperctl.tools.ablations {arguments(argv)}`", "",
                      f"Machine: {machine}; {(time.time() - t0) / 60:.0f} min, two runs at a time (one core each).", "",
                      table(results), f"Plots: {report / 'ablation_reward.png'}, {report / 'ablation_randomization.png'}.", ""])
    if args.notes and Path(args.notes).exists():
        text += "\n" + Path(args.notes).read_text()
    update_section(Path(args.markdown), SECTION, text)
    return 0


SECTION = "## Ablations (issue 3)"


def table(results: dict) -> str:
    lines = [f"{results['algo'].upper()} (config `{results.get('config')}`), {results['timesteps']} steps per run, seeds {results['seeds']}, "
             f"{results['episodes']} evaluation episodes per run (`--episodes` per suite entry).", ""]
    lines += ["| reward (randomisation on), `nominal_mixed` | success per seed | mean |", "|---|---|---|"]
    for k, v in results["reward"].items():
        lines.append(f"| {k} | {', '.join(f'{100 * x:.0f}%' for x in v)} | {100 * np.mean(v):.0f}% |")
    if "baseline" in results:
        lines.append(f"| (baseline controller, same episodes) | | {100 * results['baseline']['nominal_mixed']:.0f}% |")
    lines += ["", "| randomisation (dense reward), `shifted` | success per seed | mean |", "|---|---|---|"]
    for k, v in results["randomization"].items():
        lines.append(f"| {k} | {', '.join(f'{100 * x:.0f}%' for x in v)} | {100 * np.mean(v):.0f}% |")
    if "baseline" in results:
        lines.append(f"| (baseline controller, same episodes) | | {100 * results['baseline']['shifted']:.0f}% |")
    return "\n".join(lines) + "\n"


def plot(results: dict, folder: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for key, title, fname in (("reward", "reward preset, evaluated on nominal_mixed", "ablation_reward.png"), ("randomization", "domain randomisation, evaluated on shifted", "ablation_randomization.png")):
        data = results[key]
        fig, ax = plt.subplots(figsize=(5, 3.5))
        names = list(data)
        ax.bar(names, [100 * np.mean(data[n]) for n in names], color="C0", alpha=0.6)
        for i, n in enumerate(names):
            ax.plot([i] * len(data[n]), [100 * v for v in data[n]], "ko")
        if "baseline" in results:
            suite = "nominal_mixed" if key == "reward" else "shifted"
            ax.axhline(100 * results["baseline"][suite], color="C3", ls="--", label="baseline controller")
            ax.legend(loc="lower right", fontsize=8)
        ax.set_ylabel("success (%)")
        ax.set_ylim(0, 105)
        ax.set_title(f"{results['algo'].upper()}: {title}", fontsize=10)
        fig.tight_layout()
        fig.savefig(folder / fname, dpi=110)
        plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
