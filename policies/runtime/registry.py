"""One registry from a policy's name or path to the policy object.

Every consumer (``flipper eval``, ``flipper deploy``, the demo, the over-CAN runs
and the tests) resolves a policy here, so one name means one policy everywhere:

- ``baseline``, ``baseline-belly-push``: the hand-made rules (policies.runtime.baseline),
  without and with the belly-push rule;
- ``hold``, ``sweep``: the policies without a network (policies.runtime.simple), for
  bring-up and benchmarks;
- ``shipped``, ``shipped-td3``, ... (``exported.SHIPPED``): the policies shipped in
  policies/shipped/;
- anything else is the path of an exported policy (a folder, or a .safetensors/.json pair).

numpy and safetensors only: the deploy path imports this module.
"""

from __future__ import annotations

from pathlib import Path

from ...onboard.action import ActionMapping
from ...onboard.config import CONTROL_HZ
from ...onboard.observation import HeightmapSpec, ObservationBuilder
from ...robot import DEFAULT_ROBOT, RobotDescription
from .exported import SHIPPED, PolicyLoadError, load_policy, policy_path
from .interface import Policy

BASELINES = ("baseline", "baseline-belly-push")
SIMPLE = ("hold", "sweep")


class UnknownPolicyError(PolicyLoadError):
    """A policy name that is neither a known name nor the path of an exported policy."""


class ObservationSizeError(PolicyLoadError):
    """An exported policy expects another observation size than the environment gives."""


def names() -> list[str]:
    """Every policy name the registry knows (a path is accepted besides these)."""
    return [*BASELINES, *SIMPLE, *SHIPPED]


def resolve(
    spec: str | Path,
    *,
    builder: ObservationBuilder | None = None,
    mapping: ActionMapping | None = None,
    control_hz: float | None = None,
    robot: RobotDescription = DEFAULT_ROBOT,
) -> Policy:
    """The policy named ``spec`` (see the module docstring) for ``robot``.

    ``builder``, ``mapping`` and ``control_hz`` are those of the environment the
    policy will run in (the simulator's, in evaluation).  ``mapping`` applies only to
    the baselines, and ``control_hz`` only to the baselines and the simple policies
    (``hold``, ``sweep``): an exported policy brings its own mapping and rate, and both
    are ignored for it.  ``builder``: the baselines are built on it; an exported policy
    is only checked against it, refused (:class:`ObservationSizeError`) if its
    observation size differs.  Left out: the standard layout with a heightmap, the
    standard action mapping, each policy's own rate.
    """
    name = str(spec)
    if name in BASELINES:
        from .baseline import BaselineController

        mapping = mapping or ActionMapping(robot)
        builder = builder or ObservationBuilder(robot, HeightmapSpec(), mapping.size)
        extra = {} if control_hz is None else {"control_hz": control_hz}
        return BaselineController(builder, mapping, belly_push=name == "baseline-belly-push", **extra)
    if name in SIMPLE:
        from .simple import HoldPolicy, SweepPolicy

        hz = CONTROL_HZ if control_hz is None else control_hz
        return HoldPolicy(hz) if name == "hold" else SweepPolicy(control_hz=hz)
    path = policy_path(name)
    if name not in SHIPPED and not path.exists():
        raise UnknownPolicyError(f"unknown policy {name!r}: give one of {', '.join(names())} or the path of an exported policy folder")
    policy = load_policy(path, robot)
    if builder is not None and policy.obs_size != builder.size:
        raise ObservationSizeError(f"policy {name} expects {policy.obs_size} observations, the environment gives {builder.size} (blind mismatch?)")
    return policy
