"""Gymnasium ids: one per terrain family, a mixed course, and blind variants.

Time limits come from registration (the Gymnasium habit): 60 s at 20 Hz.
"""

from __future__ import annotations

import gymnasium as gym

from .config import TaskConfig

ENTRY_POINT = "flipperctl.sim.env:FlipperEnv"
MAX_EPISODE_STEPS = int(TaskConfig().episode_seconds * 20)

FAMILY_IDS: dict[str, str] = {
    "flat": "Flipper-Flat-v0",
    "step_up": "Flipper-StepUp-v0",
    "step_down": "Flipper-StepDown-v0",
    "stairs_up": "Flipper-StairsUp-v0",
    "stairs_down": "Flipper-StairsDown-v0",
    "pallet": "Flipper-Pallet-v0",
    "ramp": "Flipper-Ramp-v0",
    "trench": "Flipper-Trench-v0",
    "rough": "Flipper-Rough-v0",
    "mixed": "Flipper-Mixed-v0",
}
BLIND_IDS: dict[str, str] = {"mixed": "Flipper-MixedBlind-v0"}


def all_ids() -> list[str]:
    return list(FAMILY_IDS.values()) + list(BLIND_IDS.values())


def register_envs() -> None:
    for family, env_id in FAMILY_IDS.items():
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=ENTRY_POINT, max_episode_steps=MAX_EPISODE_STEPS, kwargs={"terrain": family})
    for family, env_id in BLIND_IDS.items():
        if env_id not in gym.registry:
            gym.register(
                env_id, entry_point=ENTRY_POINT, max_episode_steps=MAX_EPISODE_STEPS, kwargs={"terrain": family, "blind": True}
            )
