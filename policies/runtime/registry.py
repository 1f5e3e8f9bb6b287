"""Policy names for the deploy path: 'baseline', the shipped policies, or an exported folder.

Kept apart from tools/e2e.py so that `flipper deploy --policy PATH` imports
the inference runtime only (no simulator).
"""

from __future__ import annotations

from ...onboard import ActionMapping, HeightmapSpec, ObservationBuilder
from ...robot import DEFAULT_ROBOT


def controller_policy(spec: str):
    """'baseline', 'shipped-td3' / 'shipped-a2c' / 'shipped-td3-ensemble' / 'shipped', or an exported policy folder."""
    if spec == "baseline":
        from .baseline import BaselineController

        return BaselineController(ObservationBuilder(DEFAULT_ROBOT, HeightmapSpec(), 5), ActionMapping(DEFAULT_ROBOT))
    from .exported import load_policy, policy_path

    return load_policy(policy_path(spec))
