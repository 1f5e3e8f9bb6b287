"""Export a trained stable-baselines3 model to the safe format of policies.runtime.

This is the one place that opens a stable-baselines3 zip (on the training
machine, from a run you made yourself); the robot only ever loads the export.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ...onboard import ActionMapping, ObservationBuilder
from ...robot import DEFAULT_ROBOT
from ..runtime.exported import META_NAME, WEIGHTS_NAME, metadata_template


def _mlp_layers(seq, prefix: str, tensors: dict) -> list[dict]:
    import torch.nn as nn

    layers = []
    for i, m in enumerate(seq):
        if isinstance(m, nn.Linear):
            w, b = f"{prefix}.{i}.weight", f"{prefix}.{i}.bias"
            tensors[w] = m.weight.detach().cpu().numpy().astype(np.float32)
            tensors[b] = m.bias.detach().cpu().numpy().astype(np.float32)
            layers.append({"type": "linear", "weight": w, "bias": b, "in": m.in_features, "out": m.out_features})
        elif isinstance(m, nn.ReLU):
            layers.append({"type": "relu"})
        elif isinstance(m, nn.Tanh):
            layers.append({"type": "tanh"})
        else:
            raise ValueError(f"cannot export layer {m!r}")
    return layers


def actor_network(model) -> tuple[list[dict], dict]:
    """The deterministic actor of a TD3 or A2C model as a layer list and tensors."""
    from stable_baselines3 import A2C, TD3

    tensors: dict[str, np.ndarray] = {}
    if isinstance(model, TD3):
        layers = _mlp_layers(model.policy.actor.mu, "actor", tensors)
    elif isinstance(model, A2C):
        pol = model.policy
        layers = _mlp_layers(pol.mlp_extractor.policy_net, "policy_net", tensors)
        layers += _mlp_layers([pol.action_net], "action_net", tensors)
        if getattr(pol, "squash_output", False):
            layers.append({"type": "tanh"})
    else:
        raise ValueError(f"cannot export a {type(model).__name__} model")
    return layers, tensors


def _write_export(out_dir: str | Path, tensors: dict[str, np.ndarray], meta: dict) -> Path:
    """The two files of an exported policy: the weights and the metadata."""
    from safetensors.numpy import save_file

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(out / WEIGHTS_NAME))
    (out / META_NAME).write_text(json.dumps(meta, indent=1))
    return out


def export_actor(network, out_dir: str | Path, builder: ObservationBuilder, mapping: ActionMapping, control_hz: float, robot,
                 algo: str, observation_normalization: dict | None, training: dict) -> Path:
    """Write a torch actor (Linear / ReLU / Tanh layers) trained outside stable-baselines3, such as
    an imitation student, as an exported policy: no residual, no gate."""
    tensors: dict[str, np.ndarray] = {}
    meta = metadata_template(builder, mapping.spec, control_hz, robot)
    meta["algo"] = algo
    meta["network"] = _mlp_layers(network, "actor", tensors)
    if observation_normalization is not None:
        meta["observation_normalization"] = observation_normalization
    meta["residual_scale"] = 0.0
    meta["training"] = training
    return _write_export(out_dir, tensors, meta)


def export_model(
    model_path: str | Path,
    out_dir: str | Path,
    vecnormalize_path: str | Path | None = None,
    run_json: str | Path | None = None,
    mirror_average: bool = False,
    residual_gate: str | None = None,
) -> Path:
    """Write ``policy.safetensors`` and ``policy.json`` into ``out_dir`` (``mirror_average``:
    the runtime averages the network with its mirror image, policies.runtime.exported; ``residual_gate``:
    a gate for a residual policy, policies.runtime.gates, else the run config's, if any)."""
    from stable_baselines3 import A2C, TD3

    model_path = Path(model_path)
    run = json.loads(Path(run_json).read_text()) if run_json and Path(run_json).exists() else {}
    algo = run.get("algo") or ("td3" if "td3" in model_path.name.lower() else None)
    cls = {"td3": TD3, "a2c": A2C}.get(algo)
    model = None
    for c in ([cls] if cls else [TD3, A2C]):
        try:
            model = c.load(str(model_path), device="cpu")
            break
        except Exception:  # wrong algorithm class for this zip
            continue
    if model is None:
        raise ValueError(f"could not load {model_path} as a TD3 or A2C model")
    from .asymmetric import onboard_size

    layers, tensors = actor_network(model)
    obs_size = onboard_size(model) or model.observation_space.shape[0]  # the actor's part of a privileged critic's observation
    blind = obs_size < 100
    from ...sim.config import EnvConfig

    cfg = EnvConfig()
    builder = ObservationBuilder(DEFAULT_ROBOT, None if blind else cfg.sensors.heightmap, 5)
    if builder.size != obs_size:
        raise ValueError(f"model observation size {obs_size} does not match this package's builder ({builder.size})")
    meta = metadata_template(builder, ActionMapping(DEFAULT_ROBOT).spec, cfg.physics.control_hz, DEFAULT_ROBOT)
    meta["algo"] = type(model).__name__.lower()
    meta["network"] = layers
    if vecnormalize_path:
        import pickle

        # Our own training run's VecNormalize (written by policies.learning.training on this machine).
        with open(vecnormalize_path, "rb") as f:
            vn = pickle.load(f)
        meta["observation_normalization"] = {
            "mean": vn.obs_rms.mean[:obs_size].astype(float).tolist(),
            "var": vn.obs_rms.var[:obs_size].astype(float).tolist(),
            "epsilon": float(vn.epsilon),
            "clip": float(vn.clip_obs),
        }
    meta["training"] = run
    meta["residual_scale"] = float(run.get("config", {}).get("residual_scale", 0.0) or 0.0)
    gate = residual_gate or run.get("config", {}).get("residual_gate")
    if gate:
        from ..runtime.gates import check_gate

        check_gate(gate)
        if meta["residual_scale"] <= 0:
            raise ValueError(f"residual gate {gate!r} for a policy that is not a residual (its run's residual_scale is 0)")
        meta["residual_gate"] = gate
    if run.get("config", {}).get("baseline_belly_push"):
        meta["baseline_belly_push"] = True  # the baseline it was trained over (policies.runtime.baseline)
    if mirror_average:
        meta["mirror_average"] = True
    return _write_export(out_dir, tensors, meta)


def export_mirror_averaged(policy_dir: str | Path, out_dir: str | Path) -> Path:
    """Copy an exported policy with mirror averaging switched on (policies.runtime.exported): the same
    weights, acting left-right symmetrically.  The source is validated by the loader first."""
    return _copy_with(policy_dir, out_dir, "mirror_average", True)


def export_gated(policy_dir: str | Path, out_dir: str | Path, gate: str) -> Path:
    """Copy an exported residual policy with a residual gate (policies.runtime.gates): the same weights,
    with the correction shut off where the gate says the baseline acts alone."""
    from ..runtime.gates import check_gate

    check_gate(gate)
    return _copy_with(policy_dir, out_dir, "residual_gate", gate)


def export_with_belly_push(policy_dir: str | Path, out_dir: str | Path) -> Path:
    """Copy an exported residual policy so that the baseline under it has its belly_push rule
    (policies.runtime.baseline): the same weights over a baseline that acts differently where the
    terrain reaches the belly.  A policy trained over the plain baseline is a new candidate
    with it, to be measured as one.  A plain (non-residual) policy is refused by the loader's
    check of the copy, as a gate on one is."""
    return _copy_with(policy_dir, out_dir, "baseline_belly_push", True)


def _copy_with(policy_dir: str | Path, out_dir: str | Path, key: str, value) -> Path:
    """Copy an exported policy with one metadata setting added (``KEY_of`` names the source).
    The source and the copy are validated by the loader; a setting already there is refused."""
    import shutil

    from ..runtime.exported import _resolve, load_policy

    load_policy(policy_dir)
    wpath, mpath = _resolve(policy_dir)
    meta = json.loads(mpath.read_text())
    if meta.get(key):
        raise ValueError(f"{mpath} has {key} {meta[key]!r} already")
    meta[key] = value
    meta[f"{key}_of"] = str(policy_dir)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(wpath, out / WEIGHTS_NAME)
    (out / META_NAME).write_text(json.dumps(meta, indent=1))
    try:
        load_policy(out)
    except Exception:
        shutil.rmtree(out)
        raise
    return out


# Metadata that belongs to one network; an ensemble keeps it per member.
_MEMBER_KEYS = ("network", "observation_normalization", "mirror_average", "mirror_average_of", "training")
# Metadata the members must share: what the network reads, what it drives, how it is applied.
_SHARED_KEYS = ("format", "format_version", "robot_name", "robot_description_hash", "algo", "control_hz", "observation", "action", "residual_scale", "residual_gate", "baseline_belly_push")


def export_ensemble(policy_dirs: list[str | Path], out_dir: str | Path) -> Path:
    """Write one exported policy whose network output is the mean of the given exported
    policies' outputs (each as exported, mirror-averaged or not; policies.runtime.exported).  The members
    are validated by the loader and must agree on observation, action, control rate, robot and
    residual scale; their weights are copied, so the ensemble stands on its own."""
    from safetensors.numpy import load_file

    from ..runtime.exported import _resolve, load_policy

    if len(policy_dirs) < 2:
        raise ValueError("an ensemble needs at least two exported policies")
    tensors: dict[str, np.ndarray] = {}
    members, first = [], None
    for i, src in enumerate(policy_dirs):
        meta = load_policy(src).meta
        wpath, _ = _resolve(src)
        if "ensemble" in meta:
            raise ValueError(f"{src} is an ensemble already; list its members instead")
        if first is None:
            first = meta
        for key in _SHARED_KEYS:
            if meta.get(key) != first.get(key):
                raise ValueError(f"{src} differs from {policy_dirs[0]} in {key!r}; the members of an ensemble must agree on it")
        weights = load_file(str(wpath))
        prefix = f"member{i}."
        network = []
        for layer in meta["network"]:
            layer = dict(layer)
            for key in ("weight", "bias"):
                if key in layer:
                    tensors[prefix + layer[key]] = weights[layer[key]]
                    layer[key] = prefix + layer[key]
            network.append(layer)
        member = {k: meta[k] for k in _MEMBER_KEYS if k in meta}
        member.update(network=network, source=str(src))
        members.append(member)
    meta = {k: v for k, v in first.items() if k not in _MEMBER_KEYS}
    meta["ensemble"] = members
    return _write_export(out_dir, tensors, meta)
