"""afor_trl: coordinated multi-robot navigation with formation adaptation (AFOR) on TorchRL."""

from afor_trl.env import CorridorFormationEnv

__all__ = ["CorridorFormationEnv"]
