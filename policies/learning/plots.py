"""Plots a person would rather look at: learning curves, success by terrain, episode traces."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def plot_learning_curve(evaluations: Path | list, out: Path, title: str = "", baseline_success: float | None = None) -> Path:
    """Held-out success and return over training; ``baseline_success`` (0-1), the
    baseline controller's on the same held-out seeds, is drawn as a reference line."""
    recs = json.loads(Path(evaluations).read_text()) if not isinstance(evaluations, list) else evaluations
    t = [r["timesteps"] for r in recs]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    ax[0].plot(t, [100 * r["success_rate"] for r in recs], "o-", label="policy")
    if baseline_success is not None:
        ax[0].axhline(100 * baseline_success, color="0.4", ls="--", label=f"baseline controller ({100 * baseline_success:.0f}%)")
        ax[0].legend(loc="lower right", fontsize=8)
    ax[1].plot(t, [r["mean_return"] for r in recs], "o-", color="C1")
    return _save_learning_axes(fig, ax, title, out)


def _save_learning_axes(fig, ax, title: str, out: Path) -> Path:
    """Labels, grid and title of a learning-curve figure (success, return), saved to ``out``."""
    ax[0].set_xlabel("timesteps")
    ax[0].set_ylabel("success on held-out seeds (%)")
    ax[0].set_ylim(-2, 102)
    ax[0].grid(alpha=0.3)
    ax[1].set_xlabel("timesteps")
    ax[1].set_ylabel("mean episode return")
    ax[1].grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_learning_curves(curves: dict[str, list], out: Path, title: str = "", baseline_success: float | None = None,
                         marks: dict[str, list[int]] | None = None) -> Path:
    """Several runs' held-out success and return over training on one figure (an ensemble's
    members); ``marks`` (label -> timesteps) circles the checkpoints each run contributes."""
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    for i, (label, recs) in enumerate(curves.items()):
        t = [r["timesteps"] for r in recs]
        ax[0].plot(t, [100 * r["success_rate"] for r in recs], "o-", color=f"C{i}", ms=3, label=label)
        ax[1].plot(t, [r["mean_return"] for r in recs], "o-", color=f"C{i}", ms=3)
        picked = [r for r in recs if r["timesteps"] in (marks or {}).get(label, [])]
        ax[0].plot([r["timesteps"] for r in picked], [100 * r["success_rate"] for r in picked], "o", ms=10, mfc="none", color=f"C{i}")
    if baseline_success is not None:
        ax[0].axhline(100 * baseline_success, color="0.4", ls="--", label=f"baseline controller ({100 * baseline_success:.0f}%)")
    ax[0].legend(loc="lower right", fontsize=7)
    return _save_learning_axes(fig, ax, title, out)


def plot_success(result: dict, out: Path) -> Path:
    """Success by terrain family (bars) and by terrain x difficulty (heat map)."""
    s = result["summary"]
    fams = list(s["by_family"])
    fig, ax = plt.subplots(1, 2, figsize=(12, 4), gridspec_kw={"width_ratios": [1.2, 1]})
    ax[0].bar(fams, [100 * s["by_family"][f]["success_rate"] for f in fams], color="C0")
    ax[0].set_ylabel("success (%)")
    ax[0].set_ylim(0, 105)
    ax[0].tick_params(axis="x", rotation=40)
    ax[0].set_title(f"{result['policy']} on {result['suite']}: success by terrain")
    bins = [0.0, 0.2, 0.4, 0.6, 0.8]
    counts = np.zeros((len(fams), len(bins)))
    wins = np.zeros_like(counts)
    for r in result["episodes"]:
        b = min(int(r["difficulty"] * 5), 4)
        for fam in r["terrain"].split("+"):
            i = fams.index(fam)
            counts[i, b] += 1
            wins[i, b] += r["success"]
    with np.errstate(invalid="ignore"):
        grid = np.where(counts > 0, 100 * wins / np.maximum(counts, 1), np.nan)
    im = ax[1].imshow(grid, vmin=0, vmax=100, cmap="RdYlGn", aspect="auto")
    ax[1].set_yticks(range(len(fams)), fams)
    ax[1].set_xticks(range(len(bins)), [f"{b:.1f}-{b + 0.2:.1f}" for b in bins])
    ax[1].set_xlabel("difficulty")
    for i in range(len(fams)):
        for j in range(len(bins)):
            if counts[i, j] > 0:
                ax[1].text(j, i, f"{grid[i, j]:.0f}", ha="center", va="center", fontsize=8)
    fig.colorbar(im, ax=ax[1], label="success (%)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return Path(out)


def plot_episode_trace(record: dict, out: Path, title: str | None = None) -> Path:
    """Pitch, roll and the four flipper angles over one episode."""
    tr = record["trace"]
    t = [r["t"] for r in tr]
    fig, ax = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    ax[0].plot(t, np.degrees([r["pitch"] for r in tr]), label="pitch")
    ax[0].plot(t, np.degrees([r["roll"] for r in tr]), label="roll")
    ax[0].set_ylabel("deg")
    ax[0].legend()
    ax[0].grid(alpha=0.3)
    fl = np.degrees(np.array([r["flippers"] for r in tr]))
    for k, name in enumerate(("front left", "front right", "rear left", "rear right")):
        ax[1].plot(t, fl[:, k], label=name)
    ax[1].set_ylabel("flipper angle (deg)")
    ax[1].set_xlabel("time (s)")
    ax[1].legend(ncol=4, fontsize=8)
    ax[1].grid(alpha=0.3)
    ok = "reached the goal" if record["success"] else ("tipped over" if record["tipped"] else "did not reach the goal")
    fig.suptitle(title or f"{record['terrain']} (difficulty {record['difficulty']:.2f}, seed {record['seed']}): {ok}")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return Path(out)
