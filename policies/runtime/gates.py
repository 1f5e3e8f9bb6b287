"""Residual gates: where a residual policy's correction acts and where the baseline acts alone.

action = clip(baseline(obs) + scale * network(obs), -1, 1) where the gate is open,
clip(baseline(obs), -1, 1) where it is shut (policies.learning.residual; the runtime computes the same).

``stairs_up`` shuts on a flight of stairs up (BaselineController.stairs_up_ahead): the hand-made
rules climb flights of stairs up more often than the learned corrections do.  numpy only, like
the runtime.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .baseline import BaselineController

# Gate name -> whether the correction acts, given the baseline controller and the observation.
GATES: dict[str, Callable[[BaselineController, np.ndarray], bool]] = {
    "stairs_up": lambda baseline, obs: not baseline.stairs_up_ahead(obs),
}


def check_gate(name: str | None) -> None:
    if name is not None and name not in GATES:
        raise ValueError(f"residual gate must be one of {', '.join(GATES)} or none; got {name!r}")


def gate_open(name: str | None, baseline: BaselineController, obs: np.ndarray) -> bool:
    """Whether the network's correction acts on this observation (always, without a gate)."""
    return name is None or GATES[name](baseline, obs)


def gated_correction(name: str | None, baseline: BaselineController, obs: np.ndarray, correction: np.ndarray) -> np.ndarray:
    """The network's correction where the gate is open, zeros where it is shut."""
    return np.asarray(correction) if gate_open(name, baseline, obs) else np.zeros_like(np.asarray(correction))
