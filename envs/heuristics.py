"""Scripted controllers, batched over sub-envs: ``policy(sim) -> action [B, n, 2]``.

``LeaderFollower`` is the L&F baseline of docs/definitions.md §5 (Reily et al., RSS 2020): the
leader follows the corridor waypoints and slows down while followers lag; followers hold rigid
template offsets from the leader, with short-range repulsion from walls and teammates. It keeps
the nominal formation, so it solves wide corridors and is expected to jam where the corridor is
narrower than the formation (the paper's L&F: SR 60–80 %).

``Greedy`` is no baseline of the paper but a reference for the braking layer
(``safety="brake"``): every robot heads for its own waypoint at full speed, with no formation
and no regard for its teammates, so what it scores is what the layer alone does.

``Reference`` is the ceiling learned formation policies are measured against: it knows the
corridor. A virtual centroid runs along the centreline, and each robot holds its template slot
scaled to the usable width CFI targets (docs/definitions.md §6), uniformly down to the spacing
the robots need, then across only, with rows turned into echelons where robots would come too
close. It is meant to be executed with the braking layer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from envs.rewards import wall_margin
from envs.scenario import CorridorFormationSim


def _unit(v: Tensor) -> Tensor:
    """``v`` ``[..., 2]`` scaled to unit length (zero stays near zero)."""
    return v / v.norm(dim=-1, keepdim=True).clamp_min(1e-6)


def _clip(v: Tensor, limit: float) -> Tensor:
    """``v`` ``[..., 2]`` clipped to norm ``limit``."""
    return v * (limit / v.norm(dim=-1, keepdim=True).clamp_min(limit))


def repulsion(sim: CorridorFormationSim, reach: float, gain: float) -> Tensor:
    """``[B, n, 2]`` push away from walls and teammates closer than ``reach`` (surface gap),
    growing linearly to ``gain`` at contact."""
    r = sim.cfg.radius
    wall_gap = sim.wall_dist - r
    push = -_unit(sim.wall_vec) * (gain * (1 - wall_gap / reach).clamp_min(0)).unsqueeze(-1)
    diff = sim.pos.unsqueeze(2) - sim.pos.unsqueeze(1)  # [B, n, n, 2], i minus j
    gap = diff.norm(dim=-1) - 2 * r
    weight = (gain * (1 - gap / reach).clamp_min(0)).masked_fill(
        torch.eye(sim.n, dtype=torch.bool, device=sim.device), 0.0
    )
    return push + (weight.unsqueeze(-1) * _unit(diff)).sum(dim=2)


@dataclass
class LeaderFollower:
    """Leader-follower with rigid offsets (docs/definitions.md §5, L&F).

    Args:
        gain: follower position gain (1/s) towards its slot.
        lag_tolerance: follower distance to its slot (m) before the leader slows down.
        lag_range: extra lag (m) over which the leader slows to ``min_speed``.
        min_speed: the leader's slowest fraction of ``v_max``.
        comm_radius: the leader waits for followers farther than this from it (m).
        arrive_gain: speed (1/s) per metre of distance to the final goal.
        repulsion_reach: surface gap (m) below which walls and teammates push.
        repulsion_gain: push speed at contact (m/s).
    """

    gain: float = 2.0
    lag_tolerance: float = 0.1
    lag_range: float = 0.4
    min_speed: float = 0.15
    comm_radius: float = 2.0
    arrive_gain: float = 1.5
    repulsion_reach: float = 0.12
    repulsion_gain: float = 0.6

    def __call__(self, sim: CorridorFormationSim) -> Tensor:
        v_max, L = sim.cfg.v_max, sim.leader
        pos = sim.pos
        to_target = sim.target()[:, L] - pos[:, L]
        dist = to_target.norm(dim=-1, keepdim=True)
        speed = torch.full_like(dist, v_max)
        at_last_leg = (sim.waypoint[:, L] >= sim.corridor.centreline.shape[1]).unsqueeze(-1)
        speed = torch.where(at_last_leg, (self.arrive_gain * dist).clamp(max=v_max), speed)
        slots = pos[:, L : L + 1] + (sim.offsets - sim.offsets[L])  # rigid, world frame
        lag = (slots - pos).norm(dim=-1).amax(dim=-1, keepdim=True)
        spread = (pos - pos[:, L : L + 1]).norm(dim=-1).amax(dim=-1, keepdim=True)
        slow = (1 - (lag - self.lag_tolerance) / self.lag_range).clamp(self.min_speed, 1.0)
        slow = torch.where(spread > self.comm_radius, torch.full_like(slow, self.min_speed), slow)
        v_leader = _unit(to_target) * speed * slow
        action = _clip(self.gain * (slots - pos) + v_leader.unsqueeze(1), v_max)
        action[:, L] = v_leader
        action = action + repulsion(sim, self.repulsion_reach, self.repulsion_gain)
        return _clip(action, v_max)


@dataclass
class Greedy:
    """Each robot straight to its current waypoint (gate) at ``v_max``, slowing as it nears
    its goal: no formation, no teammates, no walls.

    Args:
        arrive_gain: speed (1/s) per metre of distance to the robot's goal, below ``v_max``.
    """

    arrive_gain: float = 1.5

    def __call__(self, sim: CorridorFormationSim) -> Tensor:
        speed = (self.arrive_gain * (sim.goal - sim.pos).norm(dim=-1, keepdim=True)).clamp(
            max=sim.cfg.v_max
        )
        return _unit(sim.target() - sim.pos) * speed


FOLDS = ("auto", "echelon", "chevron")  # how Reference folds a row that no longer fits across
_PROBE = 0.05  # m of the centroid's travel over which Reference measures how fast slots move


def _spacing_step(across: Tensor, spacing: float, onset: float = 0.8) -> Tensor:
    """The along-travel distance that keeps two robots ``across`` apart across travel at least
    ``spacing`` apart: ``√(spacing² − across²)`` where ``across <= onset·spacing``, continued
    beyond by its tangent to zero (at ``spacing / onset``), so that it sets in smoothly (its
    slope is bounded) and never falls short."""
    exact = (spacing**2 - across.clamp(max=onset * spacing) ** 2).sqrt()
    tangent = (spacing**2 - onset * spacing * across) / (spacing * math.sqrt(1 - onset**2))
    return torch.where(across <= onset * spacing, exact, tangent.clamp_min(0))


@dataclass
class Reference:
    """The scripted ceiling of formation keeping (docs/definitions.md §6): the team's centroid
    follows the corridor's centreline and each robot holds its template slot scaled to the
    usable width, to be executed with the braking layer (``safety="brake"``).

    A virtual centroid moves by arc length ``σ`` along the path start centre → centreline →
    goal centre, at ``cruise · v_max``, accelerating and braking at ``accel``, slower while a
    robot lags its slot, and stops at the goal centre. Its slots (:meth:`team_slots`) target
    CFI's width ``T = min(W*, w − 2·wall_margin(r))``, ``w`` the usable width
    (:meth:`usable_width`): the narrowest free width over the team's extent along the
    corridor, where a width ahead of the team counts ``narrow_slope`` metres wider per metre
    it lies ahead and one behind ``widen_slope`` per metre behind, so that the team narrows
    before it enters a narrow part and widens gradually after it. Near the goal each target
    blends into the robot's own goal. Each slot keeps within the usable width where it is
    (the front of an echelon may run ahead of the extent the team's width was planned on),
    and the team's back never lies behind the room the world leaves behind the start. A
    robot's command is its target's velocity plus ``gain`` times its distance to the target,
    clipped to ``v_max``.

    It keeps the state of the virtual centroid between calls, reset in every sub-env whose
    step counter is 0 (a fresh episode); with a new sim it starts over. A second call within
    one step of a sub-env (its step counter unchanged) returns that step's command again and
    leaves the centroid where it is, so that a caller may ask twice (a teacher labelling both
    an env's step and the partial reset after it).

    Args:
        cruise: the centroid's cruise speed, a fraction of ``v_max`` in (0, 1].
        slot_speed: the fastest a target may move (a fraction of ``v_max`` in (0, 1]): the
            centroid slows where the slots change fast (the team narrows, a row turns).
        accel: the centroid's acceleration and braking (m/s²).
        gain: position gain (1/s) towards the target.
        clearance: centre spacing (m) the robots keep beyond ``2·radius``.
        narrow_slope: metres of width per metre ahead of the team by which a narrower part
            counts less (the narrowing's rate of the team width per metre of travel).
        widen_slope: the same behind the team (the widening's rate after a narrow part).
        lag_tolerance: a robot's distance to its target (m) before the centroid slows down.
        lag_range: extra lag (m) over which the centroid slows to ``min_speed``.
        min_speed: the centroid's slowest fraction of its speed while robots lag.
        blend: distance (m) before the goal centre over which the targets blend into the goals.
        passes: rounds of (team extent → usable width → slots), each on the last's extent.
        fold: how a row that no longer fits across folds (:data:`FOLDS`): ``echelon`` (each
            robot, left to right, ahead of its left neighbour: a line turns into a slanted
            line, which keeps CFI's shape term ε, up to rotation), ``chevron`` (the row's
            middle robot leads, the others follow outwards on both sides: half the echelon's
            length along the corridor where the team is squeezed to half its width, the same
            length, a single file, at zero width), ``auto`` (chevrons where a row holds three
            robots or more, i.e. the line; echelons for the rows of two of the wedge and the
            circle).
    """

    cruise: float = 0.5
    slot_speed: float = 0.7
    accel: float = 0.5
    gain: float = 2.0
    clearance: float = 0.05
    narrow_slope: float = 1.0
    widen_slope: float = 1.0
    lag_tolerance: float = 0.1
    lag_range: float = 0.3
    min_speed: float = 0.1
    blend: float = 0.3
    passes: int = 2
    fold: str = "echelon"

    def __post_init__(self) -> None:
        if self.fold not in FOLDS:
            raise ValueError(f"fold must be one of {FOLDS}, got {self.fold!r}")
        for name in ("cruise", "slot_speed", "min_speed"):
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(f"{name} must be in (0, 1], got {getattr(self, name)!r}")
        for name in ("accel", "gain", "narrow_slope", "widen_slope", "lag_range", "blend"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("clearance", "lag_tolerance"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if not (isinstance(self.passes, int) and self.passes >= 1):
            raise ValueError(f"passes must be an integer >= 1, got {self.passes!r}")
        self._sim: CorridorFormationSim | None = None
        self._sigma = self._speed = self._target = self._action = torch.zeros(0)
        self._steps = torch.zeros(0, dtype=torch.long)

    # ---------------------------------------------------------------------------------------
    # the path and its widths

    @staticmethod
    def path(sim: CorridorFormationSim) -> tuple[Tensor, Tensor, Tensor]:
        """The centroid's path: ``(vertices [B, K+2, 2], arc_length [B, K+2], tangents
        [B, K+2, 2])``: the start centre, the centreline's vertices, the goal centre, each
        with its arc length from the start and its travel direction (the corridor's at its
        ends: the start and goal centres lie on the entry's and exit's axes)."""
        points, tangents = sim.corridor.waypoints()
        vertices = torch.cat([sim.start_centre[:, None], points, sim.goal_centre[:, None]], 1)
        tangents = torch.cat([tangents[:, :1], tangents, tangents[:, -1:]], 1)
        seg = (vertices[:, 1:] - vertices[:, :-1]).norm(dim=-1)
        arc = torch.cat([seg.new_zeros(seg.shape[0], 1), seg.cumsum(-1)], -1)
        return vertices, arc, tangents

    @staticmethod
    def _locate(arc: Tensor, sigma: Tensor) -> tuple[Tensor, Tensor]:
        """``(segment [B, M], fraction [B, M])`` of arc lengths ``sigma`` ``[B, M]`` on the
        path's segments; before the start and past the goal the fraction runs beyond [0, 1]
        on the first and last segment (both straight, of positive length)."""
        k = torch.searchsorted(arc[:, 1:-1].contiguous(), sigma.contiguous(), right=True)
        lo, hi = arc.gather(1, k), arc.gather(1, k + 1)
        return k, (sigma - lo) / (hi - lo).clamp_min(1e-9)

    def point_at(self, path: tuple[Tensor, Tensor, Tensor], sigma: Tensor) -> tuple[Tensor, Tensor]:
        """The path's point ``[B, M, 2]`` and unit travel direction ``[B, M, 2]`` at arc
        lengths ``sigma`` ``[B, M]`` (straight on beyond both ends; the direction linear
        between the vertices' directions, so that it turns smoothly at bends)."""
        vertices, arc, tangents = path
        k, frac = self._locate(arc, sigma)
        idx = torch.stack([k, k + 1], -1).flatten(1)[..., None].expand(-1, -1, 2)
        v0, v1 = vertices.gather(1, idx).unflatten(1, (-1, 2)).unbind(2)
        t0, t1 = tangents.gather(1, idx).unflatten(1, (-1, 2)).unbind(2)
        point = v0 + frac[..., None] * (v1 - v0)
        return point, _unit(t0 + frac.clamp(0, 1)[..., None] * (t1 - t0))

    def room_behind(self, sim: CorridorFormationSim, path: tuple[Tensor, Tensor, Tensor]) -> Tensor:
        """``[B]`` how far (m) behind the start centre a robot's centre may lie: to the world
        box along the entry's axis, less a radius and ``clearance``."""
        start, back = path[0][:, 0], -path[2][:, 0]
        lo, hi = sim.corridor.world[:, [0, 2]], sim.corridor.world[:, [1, 3]]
        safe = torch.where(back.abs() > 1e-9, back, torch.full_like(back, 1e-9))
        reach = torch.where(safe > 0, (hi - start) / safe, (lo - start) / safe)
        reach = torch.where(back.abs() > 1e-9, reach, torch.full_like(reach, torch.inf))
        return (reach.amin(-1) - sim.cfg.radius - self.clearance).clamp_min(0)

    def usable_width(
        self, sim: CorridorFormationSim, arc: Tensor, rear: Tensor, front: Tensor
    ) -> Tensor:
        """``[B, M]`` the free width planned with over path arc lengths ``[rear, front]``
        (``[B, M]`` each, path arc lengths of :meth:`path`): the narrowest width over the span
        (the world's width outside the corridor), each corridor vertex ahead of it counting
        ``narrow_slope`` per metre wider, each behind it ``widen_slope`` per metre."""
        widths, K = sim.corridor.widths, sim.corridor.widths.shape[1]
        vertex = arc[:, 1 : K + 1]  # [B, K] the corridor's vertices
        ahead = (vertex[:, None] - front[..., None]).clamp_min(0) * self.narrow_slope
        behind = (rear[..., None] - vertex[:, None]).clamp_min(0) * self.widen_slope
        w = (widths[:, None] + ahead + behind).amin(-1)  # [B, M]
        ends = torch.cat([rear, front], -1)  # the span's ends, between vertices: [B, 2M]
        k, frac = self._locate(arc, ends)
        inside = (ends >= vertex[:, :1]) & (ends <= vertex[:, -1:])
        c = (k - 1).clamp(0, K - 2)  # the corridor segment of path segment k
        w0, w1 = widths.gather(1, c), widths.gather(1, c + 1)
        at_ends = w0 + frac.clamp(0, 1) * (w1 - w0)
        world = (sim.corridor.world[:, 1] - sim.corridor.world[:, 0])[:, None]
        at_ends = torch.where(inside, at_ends, world).unflatten(1, (2, -1)).amin(1)
        return torch.minimum(w, at_ends)

    # ---------------------------------------------------------------------------------------
    # the slots

    def team_slots(
        self,
        sim: CorridorFormationSim,
        width: Tensor,
        usable: Tensor,
        room: Tensor | None = None,
    ) -> Tensor:
        """The slots ``[B, n, 2]`` in the team frame (x across travel, to the right; y along)
        of a team ``width`` ``[B]`` wide (centre to centre) in a usable width ``usable`` ``[B]``
        (``w − 2·wall_margin``, at least ``width``).

        ``s = clamp(width/W*, s_min, 1)`` scales the template uniformly, ``s_min`` the scale
        at which its closest pair is ``d = 2·radius + clearance`` apart (at most its own
        spacing); below ``s_min`` only the across axis shrinks further, to ``width/W*``. Where
        robots of one row (equal template y) would then come closer than ``d``, the row folds
        (``fold``): into an echelon (each robot, left to right, ahead of its left neighbour by
        what restores ``d``) or a chevron (:meth:`_chevron_steps`), and the along axis
        stretches until every pair of different rows is ``d`` apart too. Centred on the
        centroid, shifted across only where the team's extent would leave ``usable``, and
        forward only where its back would lie more than ``room`` ``[B]`` (m) behind the
        centroid."""
        off = sim.offsets
        x, y = off[:, 0], off[:, 1]
        w_star = float(x.max() - x.min())
        pair = torch.cdist(off, off)
        eye = torch.eye(sim.n, dtype=torch.bool, device=off.device)
        d0 = float(pair.masked_fill(eye, float("inf")).min())
        d = min(2 * sim.cfg.radius + self.clearance, d0)
        ratio = (width / w_star).clamp(0, 1) if w_star > 1e-9 else torch.ones_like(width)
        sx, s = ratio, ratio.clamp(min=d / d0)  # [B]
        dx = (x[:, None] - x[None, :]).abs()  # [n, n]
        dy = y[:, None] - y[None, :]  # i ahead of j where > 0
        row = dy.abs() < 1e-3  # same row (self included)
        if self._chevron(row):
            h = self._chevron_steps(sx, x, dx, row, d)
        else:
            # In-row echelon: each robot's left neighbour in its row, and the along step it needs.
            left_gap = torch.where(row & (x[None, :] < x[:, None]), dx, torch.inf).amin(1)  # [n]
            has_left = torch.isfinite(left_gap)
            step = _spacing_step(sx[:, None] * left_gap.where(has_left, 0), d) * has_left  # [B, n]
            upto = (row & (x[None, :] <= x[:, None])).float()  # [i, j]: j at or left of i
            h = step @ upto.t()
        h = h - h @ (row.float() / row.float().sum(1, keepdim=True)).t()  # centred per row
        # Along stretch: pairs of different rows (i ahead of j) at least d apart.
        need = _spacing_step(sx[:, None, None] * dx, d)  # [B, n, n]
        ahead = dy > 1e-3
        lift = (need - (h[:, :, None] - h[:, None, :])) / dy.where(ahead, 1.0)
        sy = torch.maximum(s, lift.masked_fill(~ahead, 0.0).flatten(1).amax(-1))
        across = sx[:, None] * x
        lo, hi = across.amin(-1), across.amax(-1)
        shift = torch.zeros_like(lo).clamp(min=-0.5 * usable - lo, max=0.5 * usable - hi)
        along = sy[:, None] * y + h
        if room is not None:  # the team's back within the world behind the start
            along = along + (-room[:, None] - along.amin(-1, keepdim=True)).clamp_min(0)
        return torch.stack([across + shift[:, None], along], -1)

    def _chevron(self, row: Tensor) -> bool:
        """Whether rows fold into chevrons (``fold``; ``auto``: where a row holds 3 or more)."""
        if self.fold == "auto":
            return bool(row.sum(1).max() >= 3)
        return self.fold == "chevron"

    @staticmethod
    def _chevron_steps(sx: Tensor, x: Tensor, dx: Tensor, row: Tensor, d: float) -> Tensor:
        """``[B, n]`` the along offsets of rows folded into chevrons: in each row the robot
        nearest its row's middle leads, and the others follow from the middle outwards, the
        right one of each pair first, each placed as far forward as keeps it, across ``sx·x``,
        :func:`_spacing_step` behind every robot of its row already placed. Where the mirrored
        robots of a pair are too close across, the left one falls further back (a staggered
        chevron; at zero width a single file)."""
        n = x.shape[0]
        centre = (row.float() @ x) / row.float().sum(1)  # each robot's row middle
        rank, xs, same = (x - centre).abs().tolist(), x.tolist(), row.tolist()  # no syncs below
        order = sorted(range(n), key=lambda i: (round(rank[i], 6), -xs[i]))
        h = sx.new_zeros(sx.shape[0], n)
        placed: list[int] = []
        for i in order:
            mates = [j for j in placed if same[i][j]]
            if mates:
                need = _spacing_step(sx[:, None] * dx[i, mates], d)  # [B, m]
                h[:, i] = (h[:, mates] - need).amin(-1)
            placed.append(i)
        return h

    def slots(
        self, sim: CorridorFormationSim, sigma: Tensor, path: tuple[Tensor, Tensor, Tensor]
    ) -> tuple[Tensor, Tensor]:
        """``(slots [B, n, 2], width [B])``: the world slots of a centroid at path arc length
        ``sigma`` ``[B]`` and the team width they target, ``T = min(W*, w − 2·wall_margin(r))``
        for the usable width ``w`` over the team's extent (:meth:`usable_width`): the
        template's in the first of ``passes``, the last pass's slots' after it. Each slot then
        keeps within its own usable width (a robot ahead of the team's extent, e.g. the front
        of an echelon, within the width where it is)."""
        margin = 2 * wall_margin(sim.cfg.radius)
        w_star = float(sim.offsets[:, 0].max() - sim.offsets[:, 0].min())
        along = sim.offsets[:, 1].expand(sim.num_envs, -1)
        arc = path[1]
        room = self.room_behind(sim, path) + sigma
        for _ in range(self.passes):
            rear = sigma[:, None] + along.amin(-1, keepdim=True)
            front = sigma[:, None] + along.amax(-1, keepdim=True)
            usable = (self.usable_width(sim, arc, rear, front)[:, 0] - margin).clamp_min(0)
            width = usable.clamp(max=w_star)
            local = self.team_slots(sim, width, usable, room)
            along = local[..., 1]
        own = sigma[:, None] + along
        half = 0.5 * (self.usable_width(sim, arc, own, own) - margin).clamp_min(0)  # [B, n]
        across = torch.maximum(torch.minimum(local[..., 0], half), -half)
        point, tangent = self.point_at(path, own)
        right = torch.stack([tangent[..., 1], -tangent[..., 0]], -1)
        return point + across[..., None] * right, width

    def targets(
        self, sim: CorridorFormationSim, sigma: Tensor, path: tuple[Tensor, Tensor, Tensor]
    ) -> Tensor:
        """``[B, n, 2]`` each robot's target for a centroid at ``sigma`` ``[B]``: its slot,
        blended linearly into its goal over the last ``blend`` metres of the path."""
        slot, _ = self.slots(sim, sigma, path)
        beta = (1 - (path[1][:, -1] - sigma) / self.blend).clamp(0, 1)[:, None, None]
        return slot + beta * (sim.goal - slot)

    def pace(
        self,
        sim: CorridorFormationSim,
        sigma: Tensor,
        now: Tensor,
        path: tuple[Tensor, Tensor, Tensor],
        speed: Tensor,
    ) -> Tensor:
        """``[B]`` the centroid's speed for this step, from ``speed`` ``[B]`` at arc length
        ``sigma`` with the robots' targets ``now``: the cruise speed (lower while a robot lags
        its target), the pace at which the fastest slot moves no faster than ``slot_speed``,
        ``speed`` plus one step of ``accel``, and the speed that still stops at the goal."""
        cfg = sim.cfg
        end = path[1][:, -1]
        lag = (now - sim.pos).norm(dim=-1).amax(-1)
        slow = (1 - (lag - self.lag_tolerance) / self.lag_range).clamp(self.min_speed, 1.0)
        # How fast the fastest target moves per metre of the centroid's travel.
        rate = (self.targets(sim, sigma + _PROBE, path) - now).norm(dim=-1).amax(-1) / _PROBE
        return torch.stack(
            [
                self.cruise * cfg.v_max * slow,
                self.slot_speed * cfg.v_max / rate.clamp_min(1e-6),
                speed + self.accel * cfg.dt,
                (2 * self.accel * (end - sigma).clamp_min(0)).sqrt(),
            ]
        ).amin(0)

    # ---------------------------------------------------------------------------------------

    def __call__(self, sim: CorridorFormationSim) -> Tensor:
        cfg = sim.cfg
        if self._sim is not sim or self._sigma.shape != (sim.num_envs,):
            self._sim = sim
            self._sigma = torch.zeros(sim.num_envs, device=sim.device)
            self._speed = torch.zeros_like(self._sigma)
            self._target = torch.zeros_like(sim.pos)
            self._action = torch.zeros_like(sim.pos)
            self._steps = torch.full_like(sim.steps, -1)
        fresh = sim.steps == 0
        # Sub-envs already commanded at this step keep that command and their centroid.
        again = (sim.steps == self._steps) & ~fresh
        sigma0, speed0, target0, action0 = self._sigma, self._speed, self._target, self._action
        sigma = self._sigma.masked_fill(fresh, 0.0)
        speed = self._speed.masked_fill(fresh, 0.0)
        path = self.path(sim)
        end = path[1][:, -1]
        now = self._target  # the last call's targets, where the episode goes on
        if bool(fresh.any()):
            now = torch.where(fresh[:, None, None], self.targets(sim, sigma, path), now)
        speed = self.pace(sim, sigma, now, path, speed)
        sigma = torch.minimum(sigma + speed * cfg.dt, end)
        nxt = self.targets(sim, sigma, path)
        action = _clip((nxt - now) / cfg.dt + self.gain * (nxt - sim.pos), cfg.v_max)
        if bool(again.any()):
            keep = again[:, None, None]
            sigma, speed = sigma.where(~again, sigma0), speed.where(~again, speed0)
            nxt, action = nxt.where(~keep, target0), action.where(~keep, action0)
        self._sigma, self._speed, self._target, self._action = sigma, speed, nxt, action
        self._steps = sim.steps.clone()
        return action


@dataclass
class FeedbackReference(Reference):
    """The reference as a feedback law of the current state: no state of its own, so that its
    command in any state, one a learner visits included, is a function of that state (a
    teacher for ``train.teacher``).

    Where :class:`Reference` runs a virtual centroid along the centreline, this one takes the
    team's own centroid, projected on the same path (the start centre, the centreline, the
    goal centre), as the arc length ``σ`` of its slots, and the team's mean speed along the
    path as the speed it builds on: ``σ`` advances per step by ``min(cruise · v_max · slow,
    slot_speed · v_max / rate, max(v, min_speed · cruise · v_max) + accel · dt,
    √(2 · accel · (end − σ))) · dt``, ``v`` that speed (a stopped team is still led on),
    ``slow`` and ``rate`` as :class:`Reference` has them (the largest distance of a robot
    to its slot, the slots' pace per metre). A robot's command is the step's change of its
    target per ``dt`` plus ``gain`` times its distance to the new target, clipped to ``v_max``.
    ``min_speed`` defaults to half the cruise speed: with the braking layer holding a team
    back, a lower floor leaves it standing (wedge of 9 on random corridors: SR 62 % at 0.1,
    96 % at 0.5). ``fold`` defaults to ``auto``: a squeezed line folds into a chevron, since
    the echelon's front pair runs into each other where the corridor narrows (line of 5 on
    held-out random corridors with the layer, 50 episodes: SR 100 % as a chevron, 76 % as an
    echelon; line of 9: 92.4 % and 2 %); the wedge and the circle are unchanged.
    """

    min_speed: float = 0.5
    fold: str = "auto"

    def __call__(self, sim: CorridorFormationSim) -> Tensor:
        cfg = sim.cfg
        path = self.path(sim)
        end = path[1][:, -1]
        sigma = self.project(path, sim.pos.mean(1)).clamp(min=0.0).minimum(end)
        now = self.targets(sim, sigma, path)
        _, tangent = self.point_at(path, sigma[:, None])
        along = (sim.vel.mean(1) * tangent[:, 0]).sum(-1)
        floor = self.min_speed * self.cruise * cfg.v_max  # a stopped team is led on
        speed = self.pace(sim, sigma, now, path, along.clamp_min(floor))
        nxt = self.targets(sim, torch.minimum(sigma + speed * cfg.dt, end), path)
        return _clip((nxt - now) / cfg.dt + self.gain * (nxt - sim.pos), cfg.v_max)

    @staticmethod
    def project(path: tuple[Tensor, Tensor, Tensor], point: Tensor) -> Tensor:
        """``[B]`` the arc length of the path point nearest to ``point`` ``[B, 2]`` (on the
        first and last segments, before the start or past the goal too)."""
        vertices, arc, _ = path
        a, b = vertices[:, :-1], vertices[:, 1:]  # [B, K+1, 2] segments
        ab = b - a
        length2 = (ab * ab).sum(-1).clamp_min(1e-12)
        t = ((point[:, None] - a) * ab).sum(-1) / length2  # [B, K+1]
        last = t.shape[1] - 1
        lo = torch.zeros_like(t)
        lo[:, 0] = -torch.inf  # before the start, on the first segment's line
        hi = torch.ones_like(t)
        hi[:, last] = torch.inf  # past the goal, on the last segment's
        t = torch.maximum(torch.minimum(t, hi), lo)
        nearest = a + t[..., None] * ab
        k = (nearest - point[:, None]).norm(dim=-1).argmin(-1, keepdim=True)  # [B, 1]
        seg = length2.sqrt()
        return (arc.gather(1, k) + t.gather(1, k) * seg.gather(1, k)).squeeze(1)


# The scripted controllers by name (algo=<name> in evaluation, train.teacher in training): L&F,
# the paper's baseline; greedy, a reference for the braking layer (every robot straight to its
# waypoint, no formation); and reference, the ceiling of formation keeping (the centreline and
# the template scaled to the usable width).
SCRIPTED = {
    "lf": LeaderFollower,
    "greedy": Greedy,
    "reference": Reference,
    "feedback": FeedbackReference,
}
