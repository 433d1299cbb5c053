"""Blocked-move dynamics: a move that would bring a robot into a wall or a teammate is not made.

Each step a robot proposes ``p + v·dt``. The move is blocked (the robot stays and its velocity
becomes zero) where the proposed centre is within ``radius`` of a wall, or within ``2·radius``
of a teammate after the other moves (docs/definitions.md §1). A blocked move is a collision:
the flags feed the collision reward terms and the ``blocked`` feature.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from envs.batched import dot, pair_sq_distances
from envs.walls import WallTable

__all__ = ["BlockedMoveDynamics", "Move"]


class Move(NamedTuple):
    """The outcome of one step of :class:`BlockedMoveDynamics`."""

    position: Tensor  # [2, n, B]
    velocity: Tensor  # [2, n, B], zero where the move was blocked
    wall_dist: Tensor  # [n, B] to the nearest wall point
    wall_vec: Tensor  # [2, n, B] to the nearest wall point
    wall_hit: Tensor  # [n, B] bool: the move was blocked by a wall
    robot_hit: Tensor  # [n, B] bool: the move was blocked by a teammate
    pair_d2: Tensor  # [n, n, B] squared distances between the robots after the step


class BlockedMoveDynamics:
    """Moves robots of radius ``radius`` for ``dt``, blocking overlapping moves.

    Args:
        n: robots per team.
        radius: robot radius (m).
        dt: step length (s).
        self_pair: ``[n, n, B]`` offset on the diagonal of pairwise squared distances
            (:func:`envs.batched.self_pair_offset`).
    """

    def __init__(self, n: int, radius: float, dt: float, self_pair: Tensor) -> None:
        self.n, self.radius, self.dt = n, radius, dt
        self.self_pair = self_pair
        self.clash2 = (2 * radius) ** 2

    def __call__(
        self,
        position: Tensor,
        velocity: Tensor,
        wall_dist: Tensor,
        wall_vec: Tensor,
        walls: WallTable,
    ) -> Move:
        """One step from ``position`` at ``velocity`` (``[2, n, B]``; ``velocity`` is zeroed in
        place where blocked). ``wall_dist`` ``[n, B]`` and ``wall_vec`` ``[2, n, B]`` are the
        current positions' nearest-wall distance and vector, kept for blocked robots."""
        proposed = torch.add(position, velocity, alpha=self.dt)
        dist, vec = walls.distance(proposed)
        wall_hit = dist < self.radius
        # A robot at rest makes no move: it can be run into, but is not blocked or flagged.
        moving = dot(velocity, velocity).gt(0).logical_and_(~wall_hit)
        moved, robot_hit, pair_d2 = self.resolve_robot_collisions(position, proposed, moving)
        return Move(
            position=torch.where(moved, proposed, position),
            velocity=velocity.mul_(moved),
            wall_dist=torch.where(moved, dist, wall_dist),
            wall_vec=torch.where(moved, vec, wall_vec),
            wall_hit=wall_hit,
            robot_hit=robot_hit,
            pair_d2=pair_d2,
        )

    def resolve_robot_collisions(
        self, position: Tensor, proposed: Tensor, moving: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Blocks moves that overlap a teammate until no pair overlaps.

        A pair closer than ``2·radius`` after the moves blocks whichever of the two moved (both
        if both did); since the old positions ``position`` ``[2, n, B]`` were overlap-free, each
        round blocks at least one robot, so at most ``n`` rounds end with no overlap.

        Returns:
            ``(moved [n, B], blocked by a robot [n, B], squared pair distances of the final
            positions [n, n, B])``.
        """
        moved, blocked = moving, torch.zeros_like(moving)
        for _ in range(self.n):
            d2 = pair_sq_distances(torch.where(moved, proposed, position))
            hit = (d2 + self.self_pair).amin(dim=1).lt(self.clash2).logical_and_(moved)
            if not bool(hit.any()):
                break
            moved = moved & ~hit
            blocked = blocked | hit
        return moved, blocked, d2
