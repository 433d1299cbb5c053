"""The braking layer (``safety="brake"``): a low-level controller between the command and the drive.

Each robot's command keeps its speed towards every teammate and every wall segment within what
still lets it stop short of them, the rest of the command unchanged, so that robots slide along
each other and along walls instead of pressing on (README: "The braking layer").
"""

from __future__ import annotations

import torch
from torch import Tensor

from envs.batched import dot
from envs.walls import WallTable

__all__ = ["BrakingLayer"]

# Rounds of removing the most exceeded cap, one constraint per robot each; a command still
# past a cap after them is stopped by the blocked-move dynamics (envs.dynamics).
BRAKING_ROUNDS = 4


class BrakingLayer:
    """Caps each robot's command speed towards each teammate and each wall segment.

    Towards a wall segment at gap ``s`` (centre distance less radius and margin) the cap is
    ``min(√(2·a·s), s / dt)`` with ``a = a_max / 2``: a robot within it can still stop before
    the wall. Towards a teammate the two share the gap: each gets ``min(√(a·s / 2), s / (2·dt))``,
    plus the teammate's speed away from it less what that can drop in a step. A few rounds each
    remove the most exceeded cap's excess along its direction, so what the command does across
    the constraints stays.

    Args:
        radius: robot radius (m).
        margin: the gap (m) the braking curve keeps to teammates and walls.
        a_max: the robots' acceleration limit (m/s²).
        dt: step length (s).
        self_pair: ``[n, n, B]`` offset on the diagonal of pairwise squared distances
            (:func:`envs.batched.self_pair_offset`).
    """

    def __init__(
        self, radius: float, margin: float, a_max: float, dt: float, self_pair: Tensor
    ) -> None:
        self.radius, self.margin, self.dt = radius, margin, dt
        self.decel = 0.5 * a_max  # the braking curve's deceleration a
        self.max_dv = a_max * dt
        self.self_pair = self_pair

    def __call__(
        self, command: Tensor, position: Tensor, velocity: Tensor, walls: WallTable
    ) -> Tensor:
        """``command`` ``[2, n, B]`` of robots at ``position`` moving at ``velocity`` (both
        ``[2, n, B]``), capped; a fresh tensor where a cap binds."""
        dirs, caps = self._constraints(position, velocity, walls)
        for _ in range(BRAKING_ROUNDS):
            excess = (dot(command.unsqueeze(1), dirs) - caps).clamp_(min=0)  # [n + S, n, B]
            worst, k = excess.max(dim=0)
            if not bool(worst.gt(0).any()):
                break
            along = dirs.gather(1, k[None, None].expand(2, 1, -1, -1)).squeeze(1)
            command = command - along * worst
        return command

    def _constraints(
        self, position: Tensor, velocity: Tensor, walls: WallTable
    ) -> tuple[Tensor, Tensor]:
        """Unit directions ``[2, n + S, n, B]`` from each robot towards each teammate and each
        wall segment's nearest point, and the speed cap along each ``[n + S, n, B]``."""
        a, dt, r = self.decel, self.dt, self.radius
        # Constraints first, robots second: [.., j, i, B] is teammate j of robot i.
        rel = position.unsqueeze(2) - position.unsqueeze(1)  # [2, j, i, B]: p_j − p_i
        d = dot(rel, rel).add_(self.self_pair).sqrt_()  # [j, i, B]
        gap = (d - (2 * r + self.margin)).clamp_(min=0)
        u = rel.div_(d)  # from i towards j
        away = dot(velocity.unsqueeze(2), u).sub_(self.max_dv).clamp_(min=0)  # j's, along u
        cap = torch.minimum(gap.mul(0.5 * a).sqrt_(), gap / (2 * dt)).add_(away)
        wall = walls.vectors(position)  # [2, S, n, B]: i to each segment's nearest point
        wall_d = dot(wall, wall).sqrt_().clamp_(min=1e-9)
        wall_gap = (wall_d - (r + self.margin)).clamp_(min=0)
        wall_cap = torch.minimum(wall_gap.mul(2 * a).sqrt_(), wall_gap / dt)
        dirs = torch.cat([u, wall.div_(wall_d)], dim=1)  # [2, n + S, n, B]
        return dirs, torch.cat([cap, wall_cap])
