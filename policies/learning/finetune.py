"""Fine-tuning from an imitation student: the TD3 actor starts as the student, and learns on.

A student (policies/learning/imitation.py) already drives most courses; reinforcement
learning from scratch spends most of its budget finding what the student knows.  So the
actor takes the student's weights, and the observation normalisation stays the student's
(training's running statistics would shift the inputs the weights were fitted to).  The
critic starts random, so the actor is held still while the critic learns the student's
values (TrainConfig.actor_warmup_steps); otherwise its first gradients are noise and undo
the imitation within a few thousand steps.

Two more pieces serve the fine-tuning: a terrain curriculum (curriculum.TerrainCurriculum)
that raises each terrain's difficulty as the policy crosses it, and a tip-over constraint
(callbacks.TipOverConstraint) that prices a tip-over by a Lagrange multiplier instead of a
fixed weight.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..runtime.exported import META_NAME, WEIGHTS_NAME, load_policy


def student_hidden(policy_dir: str | Path) -> list[int]:
    """The hidden layer widths of an exported MLP policy (what the TD3 actor must be built with)."""
    meta = json.loads((Path(policy_dir) / META_NAME).read_text())
    linear = [layer for layer in meta["network"] if layer["type"] == "linear"]
    return [layer["out"] for layer in linear[:-1]]


def initialise_from_policy(model, vec_normalize, policy_dir: str | Path) -> dict:
    """Copy an exported policy's network into a TD3 model's actor (and its target) or an A2C
    model's policy network and action layer (built with ReLU and a tanh-squashed output, i.e.
    gSDE), and fix the training normalisation to the policy's own.  Refuses a policy that is
    not a plain network of the actor's shape (a residual, a gate, an ensemble, mirror
    averaging) or lacks normalisation.  Returns the policy's metadata."""
    import torch
    from safetensors.numpy import load_file

    folder = Path(policy_dir)
    load_policy(folder)  # the package's checks: format, robot, observation layout
    meta = json.loads((folder / META_NAME).read_text())
    for key in ("residual_scale", "mirror_average", "residual_gate", "ensemble"):
        if meta.get(key):
            raise ValueError(f"{folder}: a policy with {key} = {meta[key]!r} cannot start a fine-tuning; it must be one plain network")
    norm = meta.get("observation_normalization")
    if not norm:
        raise ValueError(f"{folder}: the policy has no observation normalisation to train with")
    if vec_normalize is None:
        raise ValueError("fine-tuning from a policy needs normalize_obs = true (the policy's normalisation is applied there)")
    weights = load_file(str(folder / WEIGHTS_NAME))
    layers = [layer for layer in meta["network"] if layer["type"] == "linear"]
    if hasattr(model, "actor"):  # TD3
        targets = [m for m in model.actor.mu if isinstance(m, torch.nn.Linear)]
    else:  # A2C
        pol = model.policy
        hidden = [m for m in pol.mlp_extractor.policy_net if not isinstance(m, torch.nn.Linear)]
        if not pol.squash_output or not all(isinstance(m, torch.nn.ReLU) for m in hidden):
            raise ValueError(f"{folder}: the A2C policy must have ReLU layers and a squashed output (gSDE) to start as the policy's network")
        targets = [m for m in pol.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)] + [pol.action_net]
    shapes = [(m.out_features, m.in_features) for m in targets]
    wanted = [tuple(weights[layer["weight"]].shape) for layer in layers]
    if shapes != wanted:
        raise ValueError(f"{folder}: network layers {wanted} do not fit the actor's {shapes} (set policy_kwargs.net_arch to {student_hidden(folder)})")
    with torch.no_grad():
        for m, layer in zip(targets, layers):
            m.weight.copy_(torch.as_tensor(weights[layer["weight"]]))
            m.bias.copy_(torch.as_tensor(weights[layer["bias"]]))
    if hasattr(model, "actor_target"):
        model.actor_target.load_state_dict(model.actor.state_dict())
    rms = vec_normalize.obs_rms
    # A privileged critic's observation goes on past the student's: those values come scaled
    # to order one (sim.privileged) and pass through as they are.
    extra = int(np.size(rms.mean)) - len(norm["mean"])
    if extra < 0:
        raise ValueError(f"{folder}: the policy's normalisation has {len(norm['mean'])} values, the training observation {np.size(rms.mean)}")
    rms.mean = np.concatenate([np.asarray(norm["mean"], dtype=np.float64), np.zeros(extra)])
    rms.var = np.concatenate([np.asarray(norm["var"], dtype=np.float64), np.ones(extra)])
    vec_normalize.epsilon = float(norm["epsilon"])
    vec_normalize.clip_obs = float(norm["clip"])
    vec_normalize.training = False  # the statistics stay the student's
    return meta


def policy_network(policy_dir: str | Path):
    """An exported MLP policy as a torch network (frozen), taking normalised observations."""
    import torch
    from safetensors.numpy import load_file

    from .imitation import actor_mlp

    folder = Path(policy_dir)
    meta = json.loads((folder / META_NAME).read_text())
    weights = load_file(str(folder / WEIGHTS_NAME))
    linear = [layer for layer in meta["network"] if layer["type"] == "linear"]
    net = actor_mlp(linear[0]["in"], linear[-1]["out"], tuple(student_hidden(folder)))
    with torch.no_grad():
        for m, layer in zip([m for m in net if isinstance(m, torch.nn.Linear)], linear):
            m.weight.copy_(torch.as_tensor(weights[layer["weight"]]))
            m.bias.copy_(torch.as_tensor(weights[layer["bias"]]))
    return net.requires_grad_(False).eval()


def add_policy_anchor(model, policy_dir: str | Path, alpha: float):
    """TD3+BC's actor loss (Fujimoto and Gu, 2021) with the student as the behaviour to stay near:
    -Q(s, pi(s)) + (mean |Q| / alpha) * mean((pi(s) - student(s))^2).  A smaller ``alpha`` holds
    the actor closer to the student; TD3+BC's default is 2.5.

    SB3's ``TD3.train`` builds the actor loss inline, so this adds the second term's gradient
    with a hook on the actor's output (as training.add_pre_tanh_penalty does); only the actor
    loss runs the actor with gradients on.  Logs train/anchor_mse.  Returns the hook's handle."""
    import torch

    anchor = policy_network(policy_dir)
    onboard = anchor[0].in_features  # the student sees the onboard part of a privileged critic's observation
    critic = model.critic

    def on_forward(module, inputs, output) -> None:
        if not (torch.is_grad_enabled() and output.requires_grad):
            return
        obs = inputs[0]
        with torch.no_grad():
            gap = output.detach() - anchor(obs[..., :onboard])
            q_scale = critic.q1_forward(obs, output.detach()).abs().mean()
        pull = (2.0 * float(q_scale) / alpha / output.numel()) * gap
        output.register_hook(lambda grad: grad + pull)
        logger = getattr(model, "_logger", None)  # set by learn(); absent on a bare model
        if logger is not None:
            logger.record_mean("train/anchor_mse", float(gap.pow(2).mean()))

    return model.actor.register_forward_hook(on_forward)
