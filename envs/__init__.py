"""Pure-torch batched simulator of robot teams crossing corridors in formation.

No RL framework is imported here: drive it from TorchRL (``afor_trl.CorridorFormationEnv``),
PettingZoo (``afor_trl.pettingzoo_env``) or a plain loop.

The task, :class:`~envs.scenario.CorridorFormationSim` (``scenario.py``, its options in
``options.py``), composes the engine:

- geometry: ``corridor.py`` (corridors, walls, projections), ``walls.py`` (nearest-wall
  distances and rays on the hot path), ``presets.py`` (corridor presets and world layout),
  ``formations.py`` (templates);
- action layers: ``braking.py`` (the braking layer), ``drive.py`` (holonomic and
  differential drive);
- ``dynamics.py`` (blocked moves), ``waypoints.py``, ``rewards.py`` (reward terms and
  weights), ``features.py`` (the observation-feature registry);
- ``batched.py``: the internal ``[2, n, B]`` layout's small ops;
- ``heuristics.py`` (scripted controllers), ``render.py`` (matplotlib drawing).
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
