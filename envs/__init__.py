"""Pure-torch batched simulator of holonomic robot teams crossing corridors in formation.

No RL framework is imported here: drive it from TorchRL (``afor_trl.CorridorFormationEnv``),
PettingZoo (``afor_trl.pettingzoo_env``) or a plain loop.
"""

from envs.corridor import Corridor, segment_distance
from envs.formations import FORMATIONS, formation_offsets
from envs.presets import CORRIDORS, RandomCorridorConfig
from envs.scenario import FEATURE_SETS, FEATURES, REWARD_TERMS, CorridorFormationSim, RewardConfig

__all__ = [
    "CORRIDORS",
    "FEATURES",
    "FEATURE_SETS",
    "FORMATIONS",
    "REWARD_TERMS",
    "Corridor",
    "RandomCorridorConfig",
    "CorridorFormationSim",
    "RewardConfig",
    "formation_offsets",
    "segment_distance",
]
