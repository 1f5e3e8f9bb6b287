"""sim/: the simulated world (pybullet), exposed as Gymnasium environments.

Importing this package registers the environment ids (see sim.registration).
"""

from .config import ConfigError, EnvConfig
from .registration import BLIND_IDS, FAMILY_IDS, all_ids, register_envs

register_envs()

__all__ = ["BLIND_IDS", "FAMILY_IDS", "ConfigError", "EnvConfig", "all_ids", "register_envs"]
