"""The braking layer (``safety="brake"``): a low-level controller between the command and the drive.

Each robot's command keeps its speed towards every teammate and every wall segment within what
still lets it stop short of them, the rest of the command unchanged, so that robots slide along
each other and along walls instead of pressing on (README: "The braking layer").

Cost. The definition (:meth:`BrakingLayer.dense`) checks every robot against every teammate
and every wall segment each round, ``[2, n + S, n, B]``; random corridors have 56 segments,
most of them far away. A segment caps a command only when its cap is below the command's
speed, and commands never speed up through the rounds, so only the segments within
:meth:`BrakingLayer.reach` can bind (1.18 m at 1 m/s). The layer finds them from the
distances the dynamics took in the last step (:meth:`envs.walls.WallTable.near`) and runs the
rounds over that list of (segment, robot) pairs, with the definition's arithmetic: the same
bits (``tests/test_braking.py``). ``python benchmarks/env_throughput.py --layer-cost`` reports
what it costs beside the step (``results/env_throughput.md``).

Differential drive. A unicycle moves along its heading only, so the sideways part of a capped
command is lost and what it does take may still run it into a teammate or a wall (held-out
random corridors, the default circle of 5, seed 0: SR 83 %, 81 of its 85 failed robots in 100
episodes ran into a teammate; 99.6 % with the speed cap). :meth:`BrakingLayer.limit_speed`
caps its forward speed along the step's heading by the same caps, keeping the direction: the
drive (:meth:`envs.drive.DifferentialDrive.step`) applies it after the command's layer, before
its acceleration limit.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from envs.batched import dot
from envs.walls import WallTable

__all__ = ["BrakingLayer"]

# Rounds of removing the most exceeded cap, one constraint per robot each; a command still
# past a cap after them is stopped by the blocked-move dynamics (envs.dynamics).
BRAKING_ROUNDS = 4
# Between rounds the layer drops the (segment, robot) pairs that can no longer bind only from
# a longer list than this: below it the dozen tensor ops of the drop cost more than they save.
_PRUNE_ABOVE = 2048


def _at_least_one(pairs: tuple[Tensor, ...]) -> tuple[Tensor, ...]:
    """``(robot, u_x, u_y, cap)`` of the (segment, robot) pairs, or, with none, one pair that
    never binds (robot 0, an infinite cap)."""
    if pairs[0].numel():
        return pairs
    robot, ux, uy, cap = pairs
    return robot.new_zeros(1), ux.new_zeros(1), uy.new_zeros(1), cap.new_full((1,), math.inf)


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
        self._pairs: tuple | None = None  # _pair_tables' tables, for one [S, n, B] shape

    def __call__(
        self, command: Tensor, position: Tensor, velocity: Tensor, walls: WallTable
    ) -> Tensor:
        """``command`` ``[2, n, B]`` of robots at ``position`` moving at ``velocity`` (both
        ``[2, n, B]``), capped; a fresh tensor where a cap binds.

        Every teammate is checked, and of the wall segments those near enough to cap the
        command (:meth:`WallTable.near`): commands never speed up through the rounds, and a
        segment's cap is at least ``|command|`` beyond the reach of :meth:`reach`, so the
        segments left out would never be the most exceeded. The rest is the arithmetic of
        :meth:`dense` on the same numbers, ties going to the first constraint in its order
        (teammates, then segments by index), so the two agree bit for bit
        (``tests/test_braking.py``). Commands that require grad take :meth:`dense`."""
        if torch.is_grad_enabled() and any(t.requires_grad for t in (command, position, velocity)):
            return self.dense(command, position, velocity, walls)
        n, B = position.shape[1:]
        N = n * B
        a, dt, r = self.decel, self.dt, self.radius
        team_u, team_cap = self._team(position, velocity)  # [2, j, i, B], [j, i, B]
        team_ux, team_uy = team_u.reshape(2, n, N).unbind(0)
        team_cap = team_cap.reshape(n, N)
        # The segments near each robot, as a list of (segment, robot) pairs in the dense
        # layout's order (by segment, then robot): robot i·B + b, column s·B + b of the walls.
        speed = dot(command, command).sqrt_()
        near = walls.near(position, self.reach(speed))
        pair = near.view(-1).nonzero().squeeze(1)
        robot_of, column_of = self._pair_tables(near.shape, near.device)
        robot, column = robot_of.index_select(0, pair), column_of.index_select(0, pair)
        # Row by row: a 1-D index_select is several times cheaper than one across rows.
        px, py = (x.index_select(0, robot) for x in position.reshape(2, N))
        params = [x.index_select(0, column) for x in walls.params]
        wx, wy = walls.vectors_to(params, px, py)  # [P] each
        wall_d = (wx * wx).add_(wy * wy).sqrt_().clamp_(min=1e-9)
        wall_gap = (wall_d - (r + self.margin)).clamp_(min=0)
        wall_cap = torch.minimum(wall_gap.mul(2 * a).sqrt_(), wall_gap / dt)
        pairs = (robot, wx.div_(wall_d), wy.div_(wall_d), wall_cap)

        c = command.reshape(2, N)
        for rnd in range(BRAKING_ROUNDS):
            robot, wall_ux, wall_uy, wall_cap = pairs = _at_least_one(pairs)
            cx, cy = c.unbind(0)
            team = (team_ux * cx).add_(team_uy * cy).sub_(team_cap).clamp_(min=0)  # [n, N]
            team_worst, j = team.max(dim=0)  # the first of equal maxima
            wall = (wall_ux * cx.index_select(0, robot)).add_(wall_uy * cy.index_select(0, robot))
            wall.sub_(wall_cap).clamp_(min=0)
            # Each pair's excess is ranked by one int64 key: the excess's bits (order-preserving
            # for floats >= 0) above, the pair's place from the end below, so that a robot's
            # largest key holds its largest excess and, of equal ones, the first pair's place.
            count = robot.numel()
            key = wall.view(torch.int32).long().bitwise_left_shift_(32)
            key.add_(torch.arange(count, 0, -1, device=key.device))
            best = torch.zeros_like(j).scatter_reduce_(0, robot, key, "amax")  # [N]
            wall_worst = best.bitwise_right_shift(32).int().view(torch.float32)
            worst = torch.maximum(team_worst, wall_worst)
            active = worst.gt(0)
            if not bool(active.any()):
                break
            # A segment wins only above every teammate (these come first in the order).
            first = best.bitwise_and_(0xFFFFFFFF).neg_().add_(count).clamp_(0, count - 1)
            by_wall = wall_worst > team_worst
            along_x = torch.where(
                by_wall, wall_ux.index_select(0, first), team_ux.gather(0, j[None])[0]
            )
            along_y = torch.where(
                by_wall, wall_uy.index_select(0, first), team_uy.gather(0, j[None])[0]
            )
            c = torch.stack([cx - along_x * worst, cy - along_y * worst])
            if rnd + 1 < BRAKING_ROUNDS and count > _PRUNE_ABOVE:
                # A robot with nothing exceeded is done (its command stays); of the others,
                # a segment whose cap is above the command's new speed cannot bind again.
                # (Kept, such pairs' excess clamps to 0 and changes nothing: a short list
                # is cheaper stepped through whole.)
                speed = dot(c, c).sqrt_().mul_(1 + 1e-4).add_(1e-6)
                live = wall_cap.lt(speed.masked_fill_(~active, -1.0).index_select(0, robot))
                kept = live.nonzero().squeeze(1)
                pairs = tuple(x.index_select(0, kept) for x in pairs)
        return c.view(2, n, B)

    def limit_speed(
        self,
        speed: Tensor,
        heading: Tensor,
        position: Tensor,
        velocity: Tensor,
        walls: WallTable,
    ) -> Tensor:
        """The layer for robots that move along their heading (differential drive): the signed
        forward speed ``speed`` ``[n, B]`` along unit headings ``heading`` ``[2, n, B]`` (backwards
        where negative) scaled down, where needed, so that its component towards every teammate
        and every wall segment keeps within that constraint's cap (the caps of :meth:`dense`).
        A unicycle cannot take the sideways part of a capped command, so here the move's
        direction is kept and only its speed shrinks: one exact pass, no rounds."""
        dirs, caps = self._constraints(position, velocity, walls)  # [2, n + S, n, B], [n + S, n, B]
        sign = torch.where(speed < 0, -1.0, 1.0)
        toward = dot((heading * sign).unsqueeze(1), dirs)  # [n + S, n, B]: cos to each constraint
        allowed = torch.where(toward > 1e-6, caps / toward.clamp_min(1e-6), torch.inf).amin(0)
        return sign * torch.minimum(speed.abs(), allowed)

    def _pair_tables(self, shape: torch.Size, device: torch.device) -> tuple[Tensor, Tensor]:
        """For each place ``s·n·B + i·B + b`` of an ``[S, n, B]`` table: its robot ``i·B + b``
        and its column ``s·B + b`` of :attr:`WallTable.params` (kept per shape)."""
        if self._pairs is None or self._pairs[0] != (shape, device):
            S, n, B = shape
            s, i, b = torch.meshgrid(
                *(torch.arange(k, device=device) for k in shape), indexing="ij"
            )
            self._pairs = ((shape, device), (i * B + b).flatten(), (s * B + b).flatten())
        return self._pairs[1], self._pairs[2]

    def reach(self, speed: Tensor) -> Tensor:
        """``[n, B]`` the centre distance (m) beyond which no wall segment caps a command of
        norm ``speed`` ``[n, B]``: where the cap ``min(√(2·a·s), s/dt)`` of the gap ``s``
        exceeds it, with room above float rounding."""
        v = speed.mul(1 + 1e-3).add_(1e-6)
        stop = torch.maximum(v * v / (2 * self.decel), v * self.dt).mul_(1 + 1e-3)
        return stop.add_(self.radius + self.margin)

    def dense(
        self, command: Tensor, position: Tensor, velocity: Tensor, walls: WallTable
    ) -> Tensor:
        """The layer over every teammate and every wall segment, ``[2, n + S, n, B]`` each
        round: the definition, which :meth:`__call__` computes over the segments that can
        bind."""
        dirs, caps = self._constraints(position, velocity, walls)
        for _ in range(BRAKING_ROUNDS):
            excess = (dot(command.unsqueeze(1), dirs) - caps).clamp_(min=0)  # [n + S, n, B]
            worst, k = excess.max(dim=0)
            if not bool(worst.gt(0).any()):
                break
            along = dirs.gather(1, k[None, None].expand(2, 1, -1, -1)).squeeze(1)
            command = command - along * worst
        return command

    def _team(self, position: Tensor, velocity: Tensor) -> tuple[Tensor, Tensor]:
        """Unit directions ``[2, n, n, B]`` from each robot towards each teammate, and the
        speed cap along each ``[n, n, B]``."""
        a, dt, r = self.decel, self.dt, self.radius
        # Constraints first, robots second: [.., j, i, B] is teammate j of robot i.
        rel = position.unsqueeze(2) - position.unsqueeze(1)  # [2, j, i, B]: p_j − p_i
        d = dot(rel, rel).add_(self.self_pair).sqrt_()  # [j, i, B]
        gap = (d - (2 * r + self.margin)).clamp_(min=0)
        u = rel.div_(d)  # from i towards j
        away = dot(velocity.unsqueeze(2), u).sub_(self.max_dv).clamp_(min=0)  # j's, along u
        return u, torch.minimum(gap.mul(0.5 * a).sqrt_(), gap / (2 * dt)).add_(away)

    def _constraints(
        self, position: Tensor, velocity: Tensor, walls: WallTable
    ) -> tuple[Tensor, Tensor]:
        """Unit directions ``[2, n + S, n, B]`` from each robot towards each teammate and each
        wall segment's nearest point, and the speed cap along each ``[n + S, n, B]``."""
        a, dt, r = self.decel, self.dt, self.radius
        u, cap = self._team(position, velocity)
        wall = walls.vectors(position)  # [2, S, n, B]: i to each segment's nearest point
        wall_d = dot(wall, wall).sqrt_().clamp_(min=1e-9)
        wall_gap = (wall_d - (r + self.margin)).clamp_(min=0)
        wall_cap = torch.minimum(wall_gap.mul(2 * a).sqrt_(), wall_gap / dt)
        dirs = torch.cat([u, wall.div_(wall_d)], dim=1)  # [2, n + S, n, B]
        return dirs, torch.cat([cap, wall_cap])
