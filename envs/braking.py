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

import torch
from torch import Tensor

from envs.batched import dot
from envs.walls import WallTable

__all__ = ["BrakingLayer"]

# Rounds of removing the most exceeded cap, one constraint per robot each; a command still
# past a cap after them is stopped by the blocked-move dynamics (envs.dynamics). Four or
# eight rounds left robots of crowded teams past a teammate's cap, and they collided
# (docs/design_notes.md); rounds stop as soon as no cap is exceeded. After the first
# FULL_ROUNDS they run over the robots the last round moved only (few by then).
BRAKING_ROUNDS = 32
FULL_ROUNDS = 4
# The low half of a constraint's rank key (BrakingLayer._rounds): 2³² − 1 less its place.
_LOW = 0xFFFFFFFF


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
        self._order: Tensor | None = None  # _low's table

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
        robot, column = walls.near_pairs(position, self.reach(speed))
        # Row by row: a 1-D index_select is several times cheaper than one across rows.
        px, py = (x.index_select(0, robot) for x in position.reshape(2, N))
        params = [x.index_select(0, column) for x in walls.params]
        wx, wy = walls.vectors_to(params, px, py)  # [P] each
        wall_d = (wx * wx).add_(wy * wy).sqrt_().clamp_(min=1e-9)
        wall_gap = (wall_d - (r + self.margin)).clamp_(min=0)
        wall_cap = torch.minimum(wall_gap.mul(2 * a).sqrt_(), wall_gap / dt)
        pairs = (robot, wx.div_(wall_d), wy.div_(wall_d), wall_cap)

        return self._rounds(command.reshape(2, N), team_ux, team_uy, team_cap, pairs).view(2, n, B)

    def _rounds(
        self,
        c: Tensor,
        team_ux: Tensor,
        team_uy: Tensor,
        team_cap: Tensor,
        pairs: tuple[Tensor, Tensor, Tensor, Tensor],
    ) -> Tensor:
        """The rounds of :meth:`dense` for commands ``c`` ``[2, N]`` (robot ``i·B + b``) against
        their teammates (directions and caps ``[n, N]``) and the (segment, robot) ``pairs``
        ``(robot, u_x, u_y, cap)``; ``c`` itself where nothing binds.

        Every constraint has a place in one order: teammate ``j`` of robot ``i`` at ``j·N + i``,
        then the pairs, so that a robot's constraints come in :meth:`dense`'s order (teammates,
        then segments by index). A robot's worst constraint is its largest int64 key: the excess's
        bits (order-preserving for floats >= 0) above, ``2³² − 1`` less the place below, so that
        of equal excesses the first constraint wins. Its teammates' worst is a max over ``[n,
        N]`` (the first of equal maxima), keyed; the pairs' keys are then reduced into it."""
        n, N = team_cap.shape
        robot, wall_ux, wall_uy, wall_cap = pairs
        dirs_x = torch.cat([team_ux.reshape(-1), wall_ux])  # by place
        dirs_y = torch.cat([team_uy.reshape(-1), wall_uy])
        low = self._low(n * N + robot.numel(), c.device)  # 2³² − 1 − place
        team = (team_ux, team_uy, team_cap, low[:N])
        walls = (robot, wall_ux, wall_uy, wall_cap, low[n * N :])
        cx, cy = c.unbind(0)
        moved = False
        for _ in range(FULL_ROUNDS):
            best = _worst_keys(cx, cy, N, team, walls)
            worst = best.bitwise_right_shift(32).int().view(torch.float32)
            if not bool(worst.gt(0).any()):
                return torch.stack([cx, cy]) if moved else c
            first = best.bitwise_and_(_LOW).bitwise_xor_(_LOW)  # the winner's place
            cx = cx - dirs_x.index_select(0, first) * worst
            cy = cy - dirs_y.index_select(0, first) * worst
            moved = True
        # The later rounds over the robots the last round moved only, few by then, each with
        # its constraints in one dense table in the definition's order.
        rows = worst.gt(0).nonzero().squeeze(1)
        ux, uy, cap = _table(rows, N, team, walls)
        sx, sy = cx.index_select(0, rows), cy.index_select(0, rows)
        for _ in range(BRAKING_ROUNDS - FULL_ROUNDS):
            excess = (ux * sx).add_(uy * sy).sub_(cap).clamp_(min=0)  # [K, M]
            worst, k = excess.max(dim=0)  # the first of equal maxima
            if not bool(worst.gt(0).any()):
                break
            k = k.unsqueeze(0)
            sx = sx - ux.gather(0, k).squeeze(0) * worst
            sy = sy - uy.gather(0, k).squeeze(0) * worst
        return torch.stack([cx.index_copy(0, rows, sx), cy.index_copy(0, rows, sy)])

    def _low(self, count: int, device: torch.device) -> Tensor:
        """``[count]`` int64: ``2³² − 1 − k`` for place ``k`` (kept, grown as needed)."""
        if self._order is None or self._order.numel() < count or self._order.device != device:
            size = max(count, 2 * (0 if self._order is None else self._order.numel()))
            self._order = torch.arange(size, device=device).neg_().add_(_LOW)
        return self._order[:count]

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


def _worst_keys(
    cx: Tensor,
    cy: Tensor,
    N: int,
    team: tuple[Tensor, Tensor, Tensor, Tensor],
    walls: tuple[Tensor, Tensor, Tensor, Tensor, Tensor],
) -> Tensor:
    """Each robot's worst constraint for the commands ``(cx, cy)`` ``[M]`` of
    :meth:`BrakingLayer._rounds`: its largest rank key, from its teammates ``(u_x, u_y, cap,
    low)`` (``[n, M]`` and the robots' ``low`` ``[M]``) and its wall ``pairs (robot, u_x, u_y,
    cap, low)`` (``robot`` indexing ``cx``); ``N`` is the stride of teammates' places."""
    team_ux, team_uy, team_cap, team_low = team
    robot, wall_ux, wall_uy, wall_cap, wall_low = walls
    excess = (team_ux * cx).add_(team_uy * cy).sub_(team_cap).clamp_(min=0)  # [n, M]
    team_worst, j = excess.max(dim=0)  # the first of equal maxima
    best = team_worst.view(torch.int32).long().bitwise_left_shift_(32)
    best.add_(j.mul_(-N).add_(team_low))
    if robot.numel():
        wall = (wall_ux * cx.index_select(0, robot)).add_(wall_uy * cy.index_select(0, robot))
        wall = wall.sub_(wall_cap).clamp_(min=0)
        key = wall.view(torch.int32).long().bitwise_left_shift_(32).add_(wall_low)
        best.scatter_reduce_(0, robot, key, "amax")
    return best


def _table(
    rows: Tensor,
    N: int,
    team: tuple[Tensor, Tensor, Tensor, Tensor],
    walls: tuple[Tensor, Tensor, Tensor, Tensor, Tensor],
) -> tuple[Tensor, Tensor, Tensor]:
    """The constraints of the robots ``rows`` ``[M]`` (of ``N``) as dense ``[n + W, M]``
    directions and caps: the teammates, then each robot's wall pairs by segment (the pairs'
    order), padded with constraints that never bind (direction 0, cap 0)."""
    team_ux, team_uy, team_cap, _ = team
    robot, wall_ux, wall_uy, wall_cap, _ = walls
    M = rows.numel()
    slot = torch.full((N,), -1, dtype=torch.long, device=rows.device)
    slot.index_copy_(0, rows, torch.arange(M, device=rows.device))
    at = slot.index_select(0, robot)
    keep = at.ge(0).nonzero().squeeze(1)
    at, order = at.index_select(0, keep).sort(stable=True)  # by robot, then segment
    keep = keep.index_select(0, order)
    count = torch.bincount(at, minlength=M)
    start = count.cumsum(0).sub_(count)
    place = torch.arange(at.numel(), device=rows.device).sub_(start.index_select(0, at))
    W = int(count.max()) if at.numel() else 0
    tables = []
    for t, w in ((team_ux, wall_ux), (team_uy, wall_uy), (team_cap, wall_cap)):
        pad = t.new_zeros(W, M)
        pad.index_put_((place, at), w.index_select(0, keep))
        tables.append(torch.cat([t.index_select(1, rows), pad]))
    return tables[0], tables[1], tables[2]
