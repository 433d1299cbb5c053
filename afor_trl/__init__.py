"""afor_trl: coordinated multi-robot navigation with formation adaptation (AFOR) on TorchRL."""

from __future__ import annotations

from typing import Any

from afor_trl.env import CorridorFormationEnv

__all__ = ["CorridorFormationEnv", "pettingzoo_env"]


def __getattr__(name: str) -> Any:
    # The PettingZoo adapter on first use: it imports PettingZoo and matplotlib (about 0.6 s),
    # which training, evaluation and the TorchRL env do not need.
    if name == "pettingzoo_env":
        from afor_trl.pettingzoo_env import pettingzoo_env

        globals()[name] = pettingzoo_env  # the function, not the submodule of the same name
        return pettingzoo_env
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
