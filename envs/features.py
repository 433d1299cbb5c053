"""Observation features: one registry entry per feature, its size and the function computing it.

A robot's observation is the concatenation of the features named in
:attr:`envs.scenario.ScenarioConfig.features` (a list, or a set of :data:`FEATURE_SETS`), in
that order. Each entry of :data:`FEATURE_REGISTRY` computes its feature for every robot of every
sub-env as a ``[size, n, B]`` block from the simulator's internal state (the component-first
layout of :mod:`envs.batched`: ``_p`` positions, ``_v`` velocities, ``_g`` goals ``[2, n, B]``,
``_wall_dist`` ``[n, B]``, ...). A new feature is one entry here.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from envs.batched import pair_sq_distances

if TYPE_CHECKING:
    from envs.scenario import CorridorFormationSim

__all__ = [
    "FEATURES",
    "FEATURE_REGISTRY",
    "FEATURE_SETS",
    "RAY_FEATURES",
    "Feature",
    "feature_size",
    "nearest_teammate_vector",
    "teammate_sectors",
]


@dataclass(frozen=True)
class Feature:
    """An observation feature.

    Attributes:
        size: entries per robot; ``None`` for ``n_rays`` entries (one per ray or sector).
        compute: ``compute(sim) -> [size, n, B]`` from a
            :class:`~envs.scenario.CorridorFormationSim`'s current state.
        description: what the entries are.
    """

    size: int | None
    compute: Callable[[CorridorFormationSim], Tensor]
    description: str


def nearest_teammate_vector(p: Tensor, self_pair: Tensor) -> Tensor:
    """``[2, n, B]`` from each robot at ``p`` ``[2, n, B]`` to its nearest teammate's centre
    (zero for a team of one); ``self_pair`` ``[n, n, B]`` as in
    :func:`envs.batched.self_pair_offset`."""
    if p.shape[1] == 1:
        return torch.zeros_like(p)
    nearest = (pair_sq_distances(p) + self_pair).argmin(dim=1)  # [n, B]
    return p.gather(1, nearest.expand(2, -1, -1)) - p


def teammate_sectors(p: Tensor, self_pair: Tensor, n_rays: int, ray_range: float) -> Tensor:
    """``[R, n, B]`` centre distance from each robot at ``p`` ``[2, n, B]`` to its nearest
    teammate in each of ``R = n_rays`` equal world-frame sectors.

    Sector ``r`` is centred on ray ``r`` (the first along +y, clockwise like the rays); a
    sector that holds no teammate nearer than ``ray_range`` reads ``ray_range``. Unlike rays,
    a sector sees every teammate in range, however small it looks from the robot.
    """
    R, cap = n_rays, ray_range
    rel = p.unsqueeze(1) - p.unsqueeze(2)  # [2, i, j, B]: p_j − p_i
    d = (rel[0] * rel[0] + rel[1] * rel[1]).sqrt_()
    # Bearing clockwise from +y (ray r at 2πr/R), shifted by half a sector so that
    # sector r is [2π(r − ½)/R, 2π(r + ½)/R).
    bearing = torch.atan2(rel[0], rel[1]).add_(math.pi / R).remainder_(2 * math.pi)
    sector = bearing.mul_(R / (2 * math.pi)).long().clamp_(max=R - 1)  # [i, j, B]
    d = d.add_(self_pair).clamp_(max=cap)  # a robot is no teammate of its own
    out = torch.full((R, *d.shape), cap, device=d.device)
    out.scatter_(0, sector.unsqueeze(0), d.unsqueeze(0))
    return out.amin(dim=2)


FEATURE_REGISTRY: dict[str, Feature] = {
    "position": Feature(2, lambda sim: sim._p, "world-frame position (m)"),
    "velocity": Feature(2, lambda sim: sim._v, "world-frame velocity (m/s)"),
    "goal": Feature(2, lambda sim: sim._g, "the robot's goal: its template slot at the goal"),
    "goal_relative": Feature(2, lambda sim: sim._g - sim._p, "from the robot to its goal"),
    "wall_distance": Feature(
        1, lambda sim: sim._wall_dist.unsqueeze(0), "centre distance to the nearest wall point"
    ),
    "wall_vector": Feature(2, lambda sim: sim._wall_vec, "to the nearest wall point"),
    "waypoint_direction": Feature(
        2, lambda sim: sim._to_target_unit(), "unit vector to the robot's target point"
    ),
    "slot_offset": Feature(2, lambda sim: sim._off, "the robot's template offset"),
    "teammate_vector": Feature(
        2,
        lambda sim: nearest_teammate_vector(sim._p, sim._self_pair),
        "to the nearest teammate's centre (zero for a team of one)",
    ),
    "in_corridor": Feature(
        1,
        lambda sim: sim._in_corridor().float().unsqueeze(0),
        "1 between the corridor's entry and exit waypoints, else 0",
    ),
    "blocked": Feature(
        2,
        lambda sim: torch.stack([sim._robot_hit, sim._wall_hit]).float(),
        "whether the last move was blocked by a teammate / by a wall (1 or 0)",
    ),
    "rays": Feature(
        None,
        lambda sim: sim._walls.ray_ranges(sim._p, sim.cfg.ray_range),
        "range to the nearest wall along n_rays world-frame rays, capped at ray_range",
    ),
    "teammate_sectors": Feature(
        None,
        lambda sim: teammate_sectors(sim._p, sim._self_pair, sim.cfg.n_rays, sim.cfg.ray_range),
        "distance to the nearest teammate per sector around the rays, capped at ray_range",
    ),
}

# name: size (None: n_rays), the registry's sizes.
FEATURES: dict[str, int | None] = {name: f.size for name, f in FEATURE_REGISTRY.items()}
# Features whose size is ScenarioConfig.n_rays.
RAY_FEATURES: tuple[str, ...] = tuple(name for name, size in FEATURES.items() if size is None)

FEATURE_SETS = {
    # The paper's s_i.
    "paper": ("position", "velocity", "goal", "wall_distance"),
    # Unchanged by translating the world: relative vectors instead of absolute positions.
    "invariant": (
        "goal_relative",
        "velocity",
        "wall_distance",
        "wall_vector",
        "waypoint_direction",
        "slot_offset",
    ),
}


def feature_size(name: str, n_rays: int) -> int:
    """The number of observation entries of feature ``name`` (see :data:`FEATURE_REGISTRY`)."""
    size = FEATURE_REGISTRY[name].size
    return n_rays if size is None else size
