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
        units: of the entries (``"-"``: none), as a deployment reads them.
        frame: ``world``, ``team`` (the formation template's) or ``"-"``.
        description: what the entries are (the exported policy's ``policy.json`` says it).
        lanewise: computed with operations whose result for a sub-env does not depend on where
            it lies in the batch (IEEE arithmetic, ``sqrt``, comparisons, minima); ``False``
            for one that uses ``atan2``, whose vectorised and scalar lanes may round an ulp
            apart (:attr:`~envs.scenario.CorridorFormationSim.batch_exact`).
    """

    size: int | None
    compute: Callable[[CorridorFormationSim], Tensor]
    units: str
    frame: str
    description: str
    lanewise: bool = True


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
    "position": Feature(2, lambda sim: sim._p, "m", "world", "the robot's position p_i"),
    "velocity": Feature(2, lambda sim: sim._v, "m/s", "world", "the robot's current velocity q_i"),
    "goal": Feature(
        2, lambda sim: sim._g, "m", "world", "the robot's goal g_i (its template slot at the goal)"
    ),
    "goal_relative": Feature(2, lambda sim: sim._g - sim._p, "m", "world", "g_i − p_i"),
    "wall_distance": Feature(
        1,
        lambda sim: sim._wall_dist.unsqueeze(0),
        "m",
        "-",
        "distance from the robot's centre to the nearest wall point",
    ),
    "wall_vector": Feature(
        2,
        lambda sim: sim._wall_vec,
        "m",
        "world",
        "vector from the robot's centre to the nearest wall point",
    ),
    "waypoint_direction": Feature(
        2,
        lambda sim: sim._to_target_unit(),
        "-",
        "world",
        "unit vector to the robot's current waypoint: the nearest point of the next "
        "centreline vertex's cross-section kept radius + gate_margin inside the walls "
        "(waypoints=gate), or the vertex itself (waypoints=point); after the exit, its goal",
    ),
    "slot_offset": Feature(
        2, lambda sim: sim._off, "m", "team", "the robot's offset in the formation template"
    ),
    "teammate_vector": Feature(
        2,
        lambda sim: nearest_teammate_vector(sim._p, sim._self_pair),
        "m",
        "world",
        "vector to the nearest teammate's centre",
    ),
    "in_corridor": Feature(
        1,
        lambda sim: sim._in_corridor().float().unsqueeze(0),
        "-",
        "-",
        "1 between the corridor's entry and exit, else 0",
    ),
    "blocked": Feature(
        2,
        lambda sim: torch.stack([sim._robot_hit, sim._wall_hit]).float(),
        "-",
        "-",
        "two flags, 1 where the robot's last move was blocked by a teammate / by a wall "
        "(a bump sensor's reading), 0 otherwise and after a reset",
    ),
    "rays": Feature(
        None,
        lambda sim: sim._walls.ray_ranges(sim._p, sim.cfg.ray_range),
        "m",
        "world",
        "range to the nearest wall along n_rays directions at angles 2πk/n_rays from +y "
        "towards +x (k = 0 points along +y), capped at ray_range",
    ),
    "teammate_sectors": Feature(
        None,
        lambda sim: teammate_sectors(sim._p, sim._self_pair, sim.cfg.n_rays, sim.cfg.ray_range),
        "m",
        "world",
        "centre distance to the nearest teammate in each of n_rays equal sectors, sector k "
        "centred on ray k (angles 2πk/n_rays from +y towards +x), capped at ray_range",
        lanewise=False,  # atan2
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
