"""Plots a person would rather look at: learning curves, success by terrain, episode traces."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def plot_learning_curve(evaluations: Path | list, out: Path, title: str = "") -> Path:
    recs = json.loads(Path(evaluations).read_text()) if not isinstance(evaluations, list) else evaluations
    t = [r["timesteps"] for r in recs]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    ax[0].plot(t, [100 * r["success_rate"] for r in recs], "o-")
    ax[0].set_xlabel("timesteps")
    ax[0].set_ylabel("success on held-out seeds (%)")
    ax[0].set_ylim(-2, 102)
    ax[0].grid(alpha=0.3)
    ax[1].plot(t, [r["mean_return"] for r in recs], "o-", color="C1")
    ax[1].set_xlabel("timesteps")
    ax[1].set_ylabel("mean episode return")
    ax[1].grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
