"""Inference runtime: load an exported policy and compute actions.

Needs numpy and safetensors only: no stable-baselines3, no pybullet, no
pickle.  An exported policy is two files side by side:

- ``policy.safetensors``: the weights (a format that cannot carry code);
- ``policy.json``: the metadata: network layout, observation layout and
  normalisation statistics, action scaling, control rate, the robot
  description hash and the training config.  An ensemble lists several
  networks (``ensemble``, each with its layout, normalisation and training
  config) and acts on the mean of their outputs.

The loader refuses anything else (a stable-baselines3 zip, a pickle, a file
whose metadata does not match this robot or this observation layout) with a
clear error, without unpickling a byte of it.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ...onboard import ActionMapping, ActionSpec, HeightmapSpec, ObservationBuilder
from ...robot import DEFAULT_ROBOT, RobotDescription
from .interface import Policy

FORMAT = "flipperctl-policy"
FORMAT_VERSION = 1
WEIGHTS_NAME = "policy.safetensors"
META_NAME = "policy.json"
_ACTIVATIONS = {
    "relu": lambda x: np.maximum(x, 0.0),
    "tanh": np.tanh,
    "identity": lambda x: x,
}


# Policies shipped with the package (policies/shipped/NAME/), by the names the CLI accepts.
SHIPPED_DIR = Path(__file__).resolve().parent.parent / "shipped"
SHIPPED = {"shipped": "td3_mixed", "shipped-td3": "td3_mixed", "shipped-a2c": "a2c_mixed", "shipped-td3-ensemble": "td3_ensemble"}


def policy_path(spec: str | Path) -> Path:
    """A shipped policy's folder for its name, else ``spec`` as a path."""
    return SHIPPED_DIR / SHIPPED[spec] if spec in SHIPPED else Path(spec)


class PolicyLoadError(ValueError):
    """The file is not an exported policy this robot may run; the message says why."""


def _sniff(path: Path) -> str:
    """'safetensors', 'zip', 'pickle' or 'other', from the first bytes only."""
    with open(path, "rb") as f:
        head = f.read(8)
        if len(head) == 8:
            n = int.from_bytes(head, "little")
            if 2 <= n < 100_000_000:
                body = f.read(n)
                if len(body) == n and body[:1] == b"{":
                    try:
                        json.loads(body)
                        return "safetensors"
                    except ValueError:
                        pass
    if head[:2] == b"PK":
        return "zip"  # stable-baselines3 saves zips whose parts are pickles
    if head[:1] == b"\x80" or head[:1] in (b"(", b"c", b"}", b"]"):
        return "pickle"
    return "other"


def _resolve(path: str | Path) -> tuple[Path, Path]:
    p = Path(path)
    if p.is_dir():
        return p / WEIGHTS_NAME, p / META_NAME
    if p.suffix == ".safetensors":
        return p, p.with_suffix(".json")
    if p.suffix == ".json":
        return p.with_suffix(".safetensors"), p
    if p.exists():
        kind = _sniff(p)
        if kind in ("zip", "pickle"):
            raise PolicyLoadError(
                f"{p} is a {kind} file; refusing to load it (unpickling runs code). "
                "Export the trained model with `flipper export` and load the exported folder."
            )
    raise PolicyLoadError(f"{p}: expected an exported policy folder or a .safetensors/.json pair")


class _Network:
    """One exported MLP with its observation normalisation: ``forward`` is the raw output,
    ``output`` the clipped one, mirror-averaged if its metadata says so."""

    def __init__(self, weights: dict[str, np.ndarray], meta: dict, obs_size: int, action_low: np.ndarray, action_high: np.ndarray) -> None:
        if not isinstance(meta.get("network"), list):
            raise PolicyLoadError("the metadata has no 'network' layer list")
        self.layers = []
        for layer in meta["network"]:
            if layer["type"] == "linear":
                missing = [k for k in (layer["weight"], layer["bias"]) if k not in weights]
                if missing:
                    raise PolicyLoadError(f"the weights file has no tensor {missing[0]!r}, which the metadata names")
                w = weights[layer["weight"]].astype(np.float64)
                b = weights[layer["bias"]].astype(np.float64)
                self.layers.append(("linear", w, b))
            elif layer["type"] in _ACTIVATIONS:
                self.layers.append((layer["type"], None, None))
            else:
                raise PolicyLoadError(f"unknown layer type {layer['type']!r} in the metadata")
        norm = meta.get("observation_normalization")
        if norm:
            self.obs_mean = np.asarray(norm["mean"], dtype=np.float64)
            self.obs_std = np.sqrt(np.asarray(norm["var"], dtype=np.float64) + norm["epsilon"])
            self.obs_clip = float(norm["clip"])
        else:
            self.obs_mean = self.obs_std = None
            self.obs_clip = np.inf
        self.obs_size, self.action_low, self.action_high = obs_size, action_low, action_high
        # Mirror averaging: the output is averaged with the mirrored output on the mirrored
        # observation, so the network acts left-right symmetrically, as the robot is built.
        self.mirror_average = bool(meta.get("mirror_average", False))

    def output(self, obs: np.ndarray, builder: ObservationBuilder, mapping: ActionMapping) -> np.ndarray:
        """(f(o) + mirror(f(mirror(o)))) / 2 if mirror-averaged, else f(o); clipped to the action bounds."""
        out = np.clip(self.forward(obs, self.layers), self.action_low, self.action_high)  # (refuses a wrong size)
        if self.mirror_average:
            mirrored_obs = builder.mirror(np.asarray(obs, dtype=np.float64).reshape(-1))
            mirrored = np.clip(self.forward(mirrored_obs, self.layers), self.action_low, self.action_high)
            out = 0.5 * (out + mapping.mirror(mirrored))
        return out

    def forward(self, obs: np.ndarray, layers: list) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float64).reshape(-1)
        if x.shape[0] != self.obs_size:
            raise ValueError(f"observation has {x.shape[0]} values, this policy expects {self.obs_size}")
        if self.obs_mean is not None:
            x = np.clip((x - self.obs_mean) / self.obs_std, -self.obs_clip, self.obs_clip)
        for kind, w, b in layers:
            x = x @ w.T + b if kind == "linear" else _ACTIVATIONS[kind](x)
        return x


class ExportedPolicy(Policy):
    """An MLP policy from exported weights, or an ensemble of them (metadata ``ensemble``: the
    members' outputs are averaged); call it with an observation vector.  Its metadata gives
    the observation layout and the action scaling it was trained with."""

    def __init__(self, weights: dict[str, np.ndarray], meta: dict) -> None:
        self.meta = meta
        self.action_low = np.asarray(meta["action"]["low"], dtype=np.float64)
        self.action_high = np.asarray(meta["action"]["high"], dtype=np.float64)
        self.blind = bool(meta["observation"]["blind"])
        self.control_hz = float(meta["control_hz"])
        self.obs_size = int(meta["observation"]["size"])
        members = meta.get("ensemble")
        if members is not None and (not isinstance(members, list) or not members):
            raise PolicyLoadError("the metadata's 'ensemble' must be a non-empty list of networks")
        self.networks = [_Network(weights, m, self.obs_size, self.action_low, self.action_high) for m in (members or [meta])]
        # A residual policy corrects the baseline controller (policies.learning.residual).
        self.residual_scale = float(meta.get("residual_scale", 0.0))
        self._builder, self._mapping = self.observation_builder(), self.action_mapping()
        self._baseline = None
        self.residual_gate = meta.get("residual_gate")
        belly_push = meta.get("baseline_belly_push", False)  # absent: the plain rules
        if not isinstance(belly_push, bool):
            raise PolicyLoadError(f"the metadata's baseline_belly_push must be true or false, got {belly_push!r}")
        if belly_push and self.residual_scale <= 0:
            raise PolicyLoadError("the metadata names baseline_belly_push for a policy that is not a residual (residual_scale 0)")
        if self.residual_scale > 0:
            from .baseline import BaselineController
            from .gates import check_gate

            try:
                check_gate(self.residual_gate)
            except ValueError as e:
                raise PolicyLoadError(f"the metadata's residual_gate: {e}") from None
            self._baseline = BaselineController(self._builder, self._mapping, self.control_hz, belly_push=belly_push)
        elif self.residual_gate is not None:
            raise PolicyLoadError("the metadata names a residual_gate for a policy that is not a residual (residual_scale 0)")

    @property
    def mirror_average(self) -> bool:
        """Every network is mirror-averaged, so the policy is left-right symmetric."""
        return all(n.mirror_average for n in self.networks)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        if self._baseline is None:
            return self.network(obs)
        base = self._baseline(np.asarray(obs, dtype=np.float32).reshape(-1))
        return np.clip(base + self.residual_scale * self.correction(obs), self.action_low, self.action_high).astype(np.float32)

    def correction(self, obs: np.ndarray) -> np.ndarray:
        """A residual policy's correction as applied: the network's output where its gate is
        open (everywhere without a gate), zeros where it is shut (policies.runtime.gates)."""
        from .gates import gate_open

        if self._baseline is None:
            raise ValueError("correction() is for a residual policy (residual_scale > 0)")
        if not gate_open(self.residual_gate, self._baseline, np.asarray(obs, dtype=np.float32).reshape(-1)):
            return np.zeros(len(self.action_low), dtype=np.float32)  # shut: the network need not run
        return self.network(obs)

    def network(self, obs: np.ndarray) -> np.ndarray:
        """The exported network alone (for a residual policy: the correction), mirror-averaged
        if the metadata says so; for an ensemble, the mean of its members' outputs."""
        outs = [n.output(obs, self._builder, self._mapping) for n in self.networks]
        return (outs[0] if len(outs) == 1 else np.mean(outs, axis=0)).astype(np.float32)

    def pre_squash(self, obs: np.ndarray) -> np.ndarray | None:
        """The network's output before its final tanh, or None if it ends otherwise or is an
        ensemble. Where |x| is large the output sits in tanh's flat tails, where the actor's
        gradient hardly moves it."""
        if len(self.networks) != 1:
            return None
        net = self.networks[0]
        if not net.layers or net.layers[-1][0] != "tanh":
            return None
        return net.forward(obs, net.layers[:-1])

    @property
    def heightmap_spec(self) -> HeightmapSpec | None:
        """The heightmap this policy reads (None for a blind policy)."""
        hm = self.meta["observation"]["heightmap"]
        return None if hm is None else HeightmapSpec(**hm)

    def observation_builder(self, robot: RobotDescription = DEFAULT_ROBOT) -> ObservationBuilder:
        """The builder that makes the observations this policy was trained on."""
        return ObservationBuilder(robot, self.heightmap_spec, len(self.action_low))

    def action_mapping(self, robot: RobotDescription = DEFAULT_ROBOT) -> ActionMapping:
        """The action scaling this policy was trained with."""
        return ActionMapping(robot, ActionSpec(**self.meta["action"]["spec"]))


def load_policy(path: str | Path, robot: RobotDescription = DEFAULT_ROBOT) -> ExportedPolicy:
    """Load an exported policy, refusing anything unsafe or mismatched."""
    from safetensors.numpy import load_file

    wpath, mpath = _resolve(path)
    for f in (wpath, mpath):
        if not f.exists():
            raise PolicyLoadError(f"missing {f}; an exported policy is {WEIGHTS_NAME} + {META_NAME}")
    kind = _sniff(wpath)
    if kind != "safetensors":
        raise PolicyLoadError(f"{wpath} is not a safetensors file (it looks like: {kind}); refusing to load it")
    try:
        meta = json.loads(mpath.read_text())
    except json.JSONDecodeError as exc:
        raise PolicyLoadError(f"{mpath} is not valid JSON: {exc}") from None
    if meta.get("format") != FORMAT or meta.get("format_version") != FORMAT_VERSION:
        raise PolicyLoadError(f"{mpath}: not a {FORMAT} v{FORMAT_VERSION} metadata file")
    want = robot.description_hash()
    if meta.get("robot_description_hash") != want:
        raise PolicyLoadError(
            f"{mpath}: trained for robot description {meta.get('robot_description_hash')!r} "
            f"({meta.get('robot_name')}), this robot is {want!r}; refusing to run it"
        )
    try:
        weights = load_file(str(wpath))
    except Exception as exc:  # safetensors raises its own error types
        raise PolicyLoadError(f"{wpath}: not a valid safetensors file ({exc})") from None
    policy = ExportedPolicy(weights, meta)
    expected = policy.observation_builder(robot).describe()
    if expected != meta["observation"]["layout"]:
        raise PolicyLoadError(f"{mpath}: observation layout differs from this package's observation builder")
    return policy


def metadata_template(builder: ObservationBuilder, spec: ActionSpec, control_hz: float, robot: RobotDescription) -> dict:
    """The metadata fields that describe the observation, action and robot."""
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "robot_name": robot.name,
        "robot_description_hash": robot.description_hash(),
        "control_hz": control_hz,
        "observation": {
            "size": builder.size,
            "blind": builder.blind,
            "layout": builder.describe(),
            "heightmap": None if builder.heightmap is None else asdict(builder.heightmap),
        },
        "action": {"low": [-1.0] * 5, "high": [1.0] * 5, "spec": asdict(spec)},
    }
