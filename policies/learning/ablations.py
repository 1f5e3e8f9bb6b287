"""Ablations, a script: same budget per run, 3 seeds each.

1. reward: sparse vs dense vs shaped (domain randomisation on), evaluated on `nominal_mixed`;
2. randomisation: on vs off (dense reward), evaluated on `shifted`.

The dense + randomisation-on runs serve both ablations.  Runs go two at a time
(one core each).  Results: results.json, a markdown table and plots, written where
--report points (docs/ablations, the documented experiment); the runs stay in
runs/ablations/CONFIG.  Each arm is reported per seed and pooled over
its seeds (Wilson interval, won / lost against the baseline controller on the same
episodes), and each pair of arms episode by episode: 3 seeds x 40 episodes can rank
arms that differ by more than the seed spread, not those within it.

    python -m flipperctl.policies.learning.ablations --timesteps 60000 --episodes 40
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
    policy instead, its results kept in ``run``. Returns the eval JSON (records and summary)."""
    if policy is None:
        policy = str(run / "export")
        subprocess.run([sys.executable, "-m", "flipperctl.tools.cli", "export", "--run", str(run), "--out", policy], check=True, capture_output=True)
    out = run / f"eval_{suite}.json"
    if not out.exists():
        run.mkdir(parents=True, exist_ok=True)
        subprocess.run([sys.executable, "-m", "flipperctl.tools.cli", "eval", "--policy", policy, "--suite", suite,
                        "--episodes", str(episodes), "--json", str(out)], check=True, capture_output=True)
    return json.loads(out.read_text())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m flipperctl.policies.learning.ablations", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--algo", default="td3", choices=["td3", "a2c"])
    ap.add_argument("--config", default="td3_ensemble", help="training config (default: td3_ensemble, the td3_ensemble members' config)")
    ap.add_argument("--timesteps", type=int, default=60_000, help="budget per run (default: 60000)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--episodes", type=int, default=40, help="evaluation episodes per run (default: 40)")
    ap.add_argument("--root", default=None, help="folder of the runs (default: runs/ablations/CONFIG); finished runs there are reused")
    ap.add_argument("--report", default="docs/ablations", help="folder for results.json, the table and the plots (default: docs/ablations)")
    args = ap.parse_args(argv)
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
    results = {"algo": args.algo, "config": args.config, "timesteps": args.timesteps, "seeds": args.seeds, "episodes": args.episodes, "reward": {}, "randomization": {}, "pooled": {}}
    with ThreadPoolExecutor(max_workers=2) as pool:
        nominal = dict(zip(runs, pool.map(lambda n: _evaluate(runs[n], "nominal_mixed", args.episodes) if "_dr_" in n else None, runs)))
        shifted = dict(zip(runs, pool.map(lambda n: _evaluate(runs[n], "shifted", args.episodes) if "dense" in n else None, runs)))
        # The hand-made controller on the same suites and seeds: the reference both tables need.
        reference = dict(zip(("nominal_mixed", "shifted"), pool.map(lambda suite: _evaluate(root / "baseline", suite, args.episodes, "baseline"), ("nominal_mixed", "shifted"))))
    results["baseline"] = {suite: r["summary"]["success_rate"] for suite, r in reference.items()}
    arms = {"reward": {reward: [nominal[f"{args.algo}_{reward}_dr_s{s}"] for s in args.seeds] for reward in REWARDS},
            "randomization": {label: [shifted[f"{args.algo}_dense_{tag}_s{s}"] for s in args.seeds] for label, tag in (("on", "dr"), ("off", "nodr"))}}
    for key, suite in (("reward", "nominal_mixed"), ("randomization", "shifted")):
        results[key] = {arm: [r["summary"]["success_rate"] for r in runs_of_arm] for arm, runs_of_arm in arms[key].items()}
        results["pooled"][key] = pooled(arms[key], reference[suite]["episodes"])
    results["train_minutes"] = {name: _train_minutes(run) for name, run in runs.items()}
    (root / "results.json").write_text(json.dumps(results, indent=1))
    report = Path(args.report)
    report.mkdir(parents=True, exist_ok=True)
    (report / "results.json").write_text(json.dumps(results, indent=1))
    (report / "ablations.md").write_text(table(results))
    plot(results, report)
    # The training runs' own held-out evaluations, and the baseline's on the same seeds.
    from .shipping import baseline_on_held_out

    curves = {reward: [json.loads((runs[f"{args.algo}_{reward}_dr_s{s}"] / "evaluations.json").read_text()) for s in args.seeds] for reward in REWARDS}
    meta = json.loads((runs[f"{args.algo}_dense_dr_s{args.seeds[0]}"] / "run.json").read_text())
    plot_curves(curves, report / "ablation_reward_curves.png", baseline_on_held_out(meta), f"{args.algo.upper()} `{args.config}`: reward presets")
    print(table(results))
    print(f"{(time.time() - t0) / 60:.0f} min; results, table and plots in {report}")
    return 0


def _train_minutes(run: Path) -> float | None:
    """Wall time of a finished training run, its held-out evaluations included (run.json;
    for a resumed run, the last part only)."""
    seconds = json.loads((run / "run.json").read_text()).get("wall_seconds")
    return None if seconds is None else seconds / 60


def pooled(arms: dict[str, list[dict]], reference: list[dict]) -> dict:
    """Each arm's episodes pooled over its seeds: successes, a Wilson interval, and won / lost
    against the baseline controller on the same episodes (summed over the seeds: the
    baseline episode is the same for each). Then each pair of arms, episode by episode
    with the same training seed (run i of one arm against run i of the other)."""
    from flipperctl.policies.learning.evaluation import paired_outcomes, sign_test, success_interval

    def summed(comparisons: list[dict]) -> dict:
        won, lost = sum(c["won"] for c in comparisons), sum(c["lost"] for c in comparisons)
        return {"won": won, "lost": lost, "p_value": sign_test(won, lost)}

    out: dict = {"arms": {}, "pairs": {}}
    for arm, runs in arms.items():
        records = [e for r in runs for e in r["episodes"]]
        wins = sum(bool(e["success"]) for e in records)
        out["arms"][arm] = {"successes": wins, "episodes": len(records), "interval": success_interval(wins, len(records)),
                            "vs_baseline": summed([paired_outcomes(r["episodes"], reference) for r in runs])}
    names = list(arms)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            out["pairs"][f"{a} vs {b}"] = summed([paired_outcomes(ra["episodes"], rb["episodes"]) for ra, rb in zip(arms[a], arms[b])])
    return out


def table(results: dict) -> str:
    lines = [f"{results['algo'].upper()} (config `{results.get('config')}`), {results['timesteps']} steps per run, seeds {results['seeds']}, "
             f"{results['episodes']} evaluation episodes per run (`--episodes` per suite entry).", ""]
    for key, head, suite in (("reward", "reward (randomisation on), `nominal_mixed`", "nominal_mixed"), ("randomization", "randomisation (dense reward), `shifted`", "shifted")):
        pooled_arms = results.get("pooled", {}).get(key)
        extra = " | pooled (95% interval) | vs baseline, won / lost (p) |" if pooled_arms else " |"
        lines += [f"| {head} | success per seed | mean{extra}", "|---|---|---|" + ("---|---|" if pooled_arms else "")]
        for arm, v in results[key].items():
            row = f"| {arm} | {', '.join(f'{100 * x:.0f}%' for x in v)} | {100 * np.mean(v):.0f}% |"
            if pooled_arms:
                a = pooled_arms["arms"][arm]
                lo, hi = a["interval"]
                b = a["vs_baseline"]
                row += f" {a['successes']} / {a['episodes']} ({100 * lo:.0f}-{100 * hi:.0f}%) | {b['won']} / {b['lost']} ({b['p_value']:.2g}) |"
            lines.append(row)
        if "baseline" in results:
            lines.append(f"| (baseline controller, same episodes) | | {100 * results['baseline'][suite]:.0f}% |" + (" | |" if pooled_arms else ""))
        if pooled_arms:
            pairs = ", ".join(f"{name} {p['won']} / {p['lost']} (p {p['p_value']:.2g})" for name, p in results["pooled"][key]["pairs"].items())
            lines += ["", f"Arms paired episode by episode, run by run (the same training seed), won / lost: {pairs}."]
        lines.append("")
    minutes = [m for m in results.get("train_minutes", {}).values() if m is not None]
    if minutes:
        lines.append(f"Training wall time per run (one core each, held-out evaluations included): median {np.median(minutes):.0f} min, {min(minutes):.0f}-{max(minutes):.0f} min.")
        lines.append("")
    return "\n".join(lines)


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
            ax.plot([i] * len(data[n]), [100 * v for v in data[n]], "ko", label="one seed" if i == 0 else None)
        pooled_arms = results.get("pooled", {}).get(key)
        if pooled_arms:  # the pooled rate's 95% interval, beside the seeds
            for i, n in enumerate(names):
                a = pooled_arms["arms"][n]
                rate, (lo, hi) = a["successes"] / a["episodes"], a["interval"]
                ax.errorbar(i + 0.15, 100 * rate, yerr=[[100 * (rate - lo)], [100 * (hi - rate)]], fmt="s", color="C1", ms=4, capsize=3,
                            label="pooled, 95% interval" if i == 0 else None)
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


def plot_curves(curves: dict[str, list[list[dict]]], out: Path, baseline: float | None, title: str) -> Path:
    """Held-out success during training of each arm: a thin line per seed, the arm's mean thick."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.8))
    for i, (arm, runs) in enumerate(curves.items()):
        for recs in runs:
            ax.plot([r["timesteps"] for r in recs], [100 * r["success_rate"] for r in recs], "-", color=f"C{i}", lw=0.8, alpha=0.5)
        steps = sorted(set.intersection(*[{r["timesteps"] for r in recs} for recs in runs]))
        mean = [100 * np.mean([next(r["success_rate"] for r in recs if r["timesteps"] == t) for recs in runs]) for t in steps]
        ax.plot(steps, mean, "o-", color=f"C{i}", lw=2, label=f"{arm} (mean of {len(runs)})")
    if baseline is not None:
        ax.axhline(100 * baseline, color="0.4", ls="--", label=f"baseline controller ({100 * baseline:.0f}%)")
    ax.set_xlabel("timesteps")
    ax.set_ylabel("success on held-out seeds (%)")
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


if __name__ == "__main__":
    sys.exit(main())
