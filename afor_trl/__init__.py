"""afor_trl: coordinated multi-robot navigation with formation adaptation (AFOR) on TorchRL."""

from afor_trl.env import CorridorFormationEnv
from afor_trl.pettingzoo_env import pettingzoo_env

__all__ = ["CorridorFormationEnv", "pettingzoo_env"]
