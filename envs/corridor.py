"""Corridors: a centreline with a free-width profile, walls as line segments.

A :class:`Corridor` is a *batch* of corridors that share a vertex count ``K``: a centreline
polyline ``[B, K, 2]`` and the free width at each vertex ``[B, K]``, linear between vertices.
Two consecutive vertices at the same point with different widths make a step (the authors'
staircase). The walls are the two offset polylines (mitred at bends), flanges from the
corridor mouths out to the world boundary (no way around the corridor), and the world box.
Every query is vectorised over corridors, robots and segments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

_EPS = 1e-9


@dataclass
class Corridor:
    """A batch of ``B`` corridors in a rectangular world.

    Attributes:
        centreline: ``[B, K, 2]`` vertices, entry first, exit last.
        widths: ``[B, K]`` free width (wall to wall) at each vertex.
        world: ``[B, 4]`` world box ``(x_min, x_max, y_min, y_max)``.
        walls: ``[B, S, 2, 2]`` wall segments ``(start, end)``, ``S = 2K + 6``.
    """

    centreline: Tensor
    widths: Tensor
    world: Tensor
    walls: Tensor

    @classmethod
    def from_centreline(
        cls,
        centreline: Tensor,
        widths: Tensor | float,
        world: tuple[float, float, float, float] | Tensor,
    ) -> Corridor:
        """Builds corridors from centrelines ``[K, 2]`` or ``[B, K, 2]`` and widths.

        ``widths`` is a scalar, ``[K]`` or ``[B, K]``. Repeat a vertex with a new width for a step.
        """
        c = torch.as_tensor(centreline, dtype=torch.float32)
        if c.dim() == 2:
            c = c.unsqueeze(0)
        if c.dim() != 3 or c.shape[-1] != 2 or c.shape[1] < 2:
            raise ValueError(
                f"centreline must be [K, 2] or [B, K, 2] with K >= 2, got {tuple(c.shape)}"
            )
        w = torch.as_tensor(widths, dtype=torch.float32, device=c.device)
        if w.dim() < 2 and w.numel() in (1, c.shape[1]):
            w = w.expand(c.shape[:2]).clone()
        if w.shape != c.shape[:2]:
            raise ValueError(
                f"widths must be a scalar, [K] or [B, K] matching centreline {tuple(c.shape[:2])}, "
                f"got {tuple(w.shape)}"
            )
        if not torch.isfinite(c).all() or not torch.isfinite(w).all():
            raise ValueError("centreline and widths must be finite")
        if (w <= 0).any():
            raise ValueError(f"corridor widths must be positive, got min {w.min().item():.3f}")
        seg = (c[:, 1:] - c[:, :-1]).norm(dim=-1)
        if (seg.sum(-1) <= _EPS).any():
            raise ValueError("centreline has zero length")
        box = torch.as_tensor(world, dtype=torch.float32, device=c.device)
        if box.shape not in ((4,), (c.shape[0], 4)):
            raise ValueError(
                f"world box must be (x_min, x_max, y_min, y_max) or [B, 4], got {tuple(box.shape)}"
            )
        box = box.expand(c.shape[0], 4).clone()
        if not torch.isfinite(box).all():
            raise ValueError(f"world box must be finite, got {box[0].tolist()}")
        if ((box[:, 1] <= box[:, 0]) | (box[:, 3] <= box[:, 2])).any():
            raise ValueError(
                f"world box must be (x_min, x_max, y_min, y_max), got {box[0].tolist()}"
            )
        return cls(c, w, box, _build_walls(c, w, box))

    # ----------------------------------------------------------------------------------------
    @property
    def batch_size(self) -> int:
        """``B``, the number of corridors."""
        return self.centreline.shape[0]

    @property
    def device(self) -> torch.device:
        """The device of every tensor."""
        return self.centreline.device

    def to(self, device: torch.device | str) -> Corridor:
        """The same corridors on ``device``."""
        return Corridor(
            *(t.to(device) for t in (self.centreline, self.widths, self.world, self.walls))
        )

    def index(self, idx: Tensor | slice | int) -> Corridor:
        """The corridors at ``idx`` (keeps the batch dimension)."""
        if isinstance(idx, int):
            idx = slice(idx, idx + 1)
        return Corridor(self.centreline[idx], self.widths[idx], self.world[idx], self.walls[idx])

    def min_width(self) -> Tensor:
        """``[B]`` narrowest free width."""
        return self.widths.min(dim=-1).values

    def segment_tangents(self) -> Tensor:
        """``[B, K-1, 2]`` unit direction of each centreline segment (steps take a neighbour's)."""
        return _segment_dirs(self.centreline)

    def waypoints(self) -> tuple[Tensor, Tensor]:
        """Waypoints along the centreline and the travel direction at each.

        Returns ``(points [B, K, 2], tangents [B, K, 2])``: every centreline vertex (a step's
        repeated vertex is harmless: it is passed at the same time), entry first, exit last.
        """
        d = _segment_dirs(self.centreline)
        tang = torch.cat([d[:, :1], 0.5 * (d[:, :-1] + d[:, 1:]), d[:, -1:]], dim=1)
        return self.centreline, tang / tang.norm(dim=-1, keepdim=True).clamp_min(_EPS)

    def project(self, points: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Projects points ``[B, M, 2]`` onto the centreline.

        Returns ``(arc_length [B, M], width [B, M], lateral_axis [B, M, 2], inside [B, M])``:
        the arc length of the nearest centreline point (0 at the entry), the free width there
        (the world width outside the corridor), the unit lateral axis (left normal of the
        centreline) and whether the point lies between entry and exit.
        """
        c = self.centreline
        a, b = c[:, None, :-1], c[:, None, 1:]  # [B, 1, K-1, 2]
        e = b - a
        # x and y apart, [B, M, K-1] each, four buffers reused in place: contiguous passes
        # instead of sums over pairs (the same arithmetic, op for op).
        ex, ey = e[..., 0], e[..., 1]
        ee = (ex * ex + ey * ey).clamp_min(_EPS)
        gap_x = points[:, :, None, 0] - a[..., 0]  # [B, M, K-1]: point − a, then − t·e
        gap_y = points[:, :, None, 1] - a[..., 1]
        t = gap_x * ex
        tmp = gap_y * ey
        t.add_(tmp).div_(ee).clamp_(0.0, 1.0)
        gap_x.sub_(torch.mul(t, ex, out=tmp))
        gap_y.sub_(torch.mul(t, ey, out=tmp))
        d2 = gap_x.mul_(gap_x).add_(gap_y.mul_(gap_y))
        seg_len = e.norm(dim=-1)  # [B, 1, K-1]
        d2.masked_fill_((seg_len > _EPS).logical_not_(), float("inf"))
        k = d2.argmin(dim=-1)  # [B, M]
        tk = t.gather(-1, k[..., None]).squeeze(-1)
        cum = torch.cat([seg_len.new_zeros(c.shape[0], 1, 1), seg_len.cumsum(-1)], -1)
        s = cum.squeeze(1).gather(-1, k) + tk * seg_len.squeeze(1).gather(-1, k)
        w0, w1 = self.widths.gather(-1, k), self.widths.gather(-1, k + 1)
        width = w0 + tk * (w1 - w0)
        dirs = _segment_dirs(c)  # [B, K-1, 2]
        dk = dirs.gather(1, k[..., None].expand(*k.shape, 2))
        lateral = torch.stack([-dk[..., 1], dk[..., 0]], dim=-1)
        # Inside the corridor: between the entry and exit mouths along the travel direction.
        entry_dir, exit_dir = dirs[:, :1], dirs[:, -1:]
        after_entry = ((points - c[:, :1]) * entry_dir).sum(-1) >= 0
        before_exit = ((points - c[:, -1:]) * exit_dir).sum(-1) <= 0
        inside = after_entry & before_exit
        world_w = (self.world[:, 1] - self.world[:, 0])[:, None].expand_as(width)
        width = torch.where(inside, width, world_w)
        return s, width, lateral, inside

    def wall_distance(self, points: Tensor) -> tuple[Tensor, Tensor]:
        """Distance from points ``[B, M, 2]`` to the nearest wall, and the vector to it.

        Returns ``(distance [B, M], to_nearest [B, M, 2])`` with ``to_nearest`` the vector
        from the point to its nearest wall point.
        """
        return segment_distance(points, self.walls)


def segment_distance(points: Tensor, segments: Tensor) -> tuple[Tensor, Tensor]:
    """Nearest point-to-segment distance, batched.

    Args:
        points: ``[B, M, 2]``.
        segments: ``[B, S, 2, 2]`` as ``(start, end)``; a zero-length segment is a point.

    Returns:
        ``(distance [B, M], to_nearest [B, M, 2])``.
    """
    a = segments[:, None, :, 0]  # [B, 1, S, 2]
    e = segments[:, None, :, 1] - a
    inv_ee = 1.0 / (e * e).sum(-1).clamp_min(_EPS)
    rel = points[:, :, None] - a  # [B, M, S, 2]
    t = ((rel * e).sum(-1) * inv_ee).clamp_(0.0, 1.0)
    diff = torch.addcmul(-rel, t.unsqueeze(-1), e)  # nearest - point
    d2 = (diff * diff).sum(-1)
    d2min, k = d2.min(dim=-1)
    vec = diff.gather(2, k[..., None, None].expand(*k.shape, 1, 2)).squeeze(2)
    return d2min.sqrt(), vec


def _segment_dirs(c: Tensor) -> Tensor:
    """``[B, K-1, 2]`` unit segment directions; a zero-length segment (a step) takes the
    direction of the segment before it, or after it at the start."""
    d = c[:, 1:] - c[:, :-1]
    n = d.norm(dim=-1, keepdim=True)
    unit = d / n.clamp_min(_EPS)
    deg = n.squeeze(-1) <= _EPS
    if deg.any():
        k = torch.arange(d.shape[1], device=c.device).expand(d.shape[0], -1)
        valid = torch.where(deg, torch.full_like(k, -1), k)
        prev = valid.cummax(dim=1).values  # last non-degenerate index at or before k
        nxt = torch.where(deg, torch.full_like(k, d.shape[1]), k).flip(1).cummin(1).values.flip(1)
        src = torch.where(prev >= 0, prev, nxt).clamp(0, d.shape[1] - 1)
        unit = unit.gather(1, src[..., None].expand_as(unit))
    return unit


def _build_walls(c: Tensor, w: Tensor, box: Tensor) -> Tensor:
    """Walls ``[B, 2K + 6, 2, 2]``: left and right offset polylines, four flanges, world box."""
    d = _segment_dirs(c)  # [B, K-1, 2]
    # Vertex directions: mean of the adjacent segments; the miter scale keeps the offset
    # lines at half-width from each segment at a bend.
    vd = torch.cat([d[:, :1], d[:, :-1] + d[:, 1:], d[:, -1:]], dim=1)
    vd = vd / vd.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    normal = torch.stack([-vd[..., 1], vd[..., 0]], dim=-1)  # left normal
    seg_normal = torch.stack([-d[..., 1], d[..., 0]], dim=-1)
    cos_half = torch.cat(
        [
            torch.ones_like(w[:, :1]),
            (normal[:, 1:-1] * seg_normal[:, 1:]).sum(-1),
            torch.ones_like(w[:, :1]),
        ],
        dim=1,
    ).clamp_min(0.25)
    off = normal * (0.5 * w / cos_half).unsqueeze(-1)
    left, right = c + off, c - off
    segs = [
        torch.stack([left[:, :-1], left[:, 1:]], dim=2),
        torch.stack([right[:, :-1], right[:, 1:]], dim=2),
    ]
    # Flanges: from each mouth corner outwards (along the wall normal) to the world box.
    for pts, sign in ((left, 1.0), (right, -1.0)):
        for idx in (0, -1):
            start = pts[:, idx]
            direction = sign * normal[:, idx]
            segs.append(torch.stack([start, _ray_to_box(start, direction, box)], dim=1)[:, None])
    x0, x1, y0, y1 = box.unbind(-1)
    corners = torch.stack(
        [
            torch.stack([x0, y0], -1),
            torch.stack([x1, y0], -1),
            torch.stack([x1, y1], -1),
            torch.stack([x0, y1], -1),
        ],
        dim=1,
    )
    segs.append(torch.stack([corners, corners.roll(-1, dims=1)], dim=2))
    return torch.cat(segs, dim=1)


def _ray_to_box(start: Tensor, direction: Tensor, box: Tensor) -> Tensor:
    """Where the ray ``start + t·direction`` (t >= 0) leaves the box; ``[B, 2]``."""
    lo, hi = box[:, [0, 2]], box[:, [1, 3]]
    safe = torch.where(direction.abs() > _EPS, direction, torch.full_like(direction, _EPS))
    t = torch.where(safe > 0, (hi - start) / safe, (lo - start) / safe)
    t = torch.where(direction.abs() > _EPS, t, torch.full_like(t, float("inf")))
    return start + direction * t.min(dim=-1, keepdim=True).values.clamp_min(0.0)


# ---------------------------------------------------------------------------------------------
# Presets. Each returns (centreline [K, 2], widths [K], world (x_min, x_max, y_min, y_max)) for a
# team needing `margin` metres of open space before and after the corridor (the formation depth).

NARROWING_WIDTHS = (2.4, 2.0, 1.6, 1.2, 1.1)  # [ref] wedge and line, over y in [-1.5, 0.7]
NARROWING_BREAKS = (-1.5, -1.0, -0.5, 0.0, 0.5, 0.7)
NARROWING_CIRCLE_WIDTHS = (2.4, 2.2, 2.0, 1.8, 1.6)  # [ref] circle, over y in [-1.5, 1.0]
NARROWING_CIRCLE_BREAKS = (-1.5, -1.0, -0.5, 0.0, 0.5, 1.0)


def staircase(breaks: tuple[float, ...], widths: tuple[float, ...]) -> tuple[Tensor, Tensor]:
    """A straight corridor along +y whose width is constant between ``breaks``.

    ``widths[k]`` holds over ``[breaks[k], breaks[k+1]]``. Returns ``(centreline, widths)``.
    """
    if len(breaks) != len(widths) + 1:
        raise ValueError(f"need len(breaks) == len(widths) + 1, got {len(breaks)}, {len(widths)}")
    ys, ws = [], []
    for k, width in enumerate(widths):
        ys += [breaks[k], breaks[k + 1]]
        ws += [width, width]
    pts = torch.tensor([[0.0, y] for y in ys])
    return pts, torch.tensor(ws)


def s_curve(
    y0: float,
    y1: float,
    amplitude: float,
    widths: tuple[float, ...],
    n_points: int = 25,
    lead: float = 0.25,
) -> tuple[Tensor, Tensor]:
    """A centreline from ``y0`` to ``y1`` bending right then left, with straight lead-ins of
    ``lead`` metres so that it enters and leaves exactly along +y. ``widths`` are control values
    spread evenly along the curved part, interpolated linearly (the lead-ins keep the end ones).

    Keep half the width below the radius of curvature (about ``(y1 - y0)² / (22·amplitude)``),
    else the inner wall folds over itself.
    """
    t = torch.linspace(0.0, 1.0, n_points)
    x = amplitude * torch.sin(2 * math.pi * t) * torch.sin(math.pi * t)
    y = y0 + lead + (y1 - y0 - 2 * lead) * t
    w = _interpolate_controls(torch.tensor(widths, dtype=torch.float32), t)
    pts = torch.cat([torch.tensor([[0.0, y0]]), torch.stack([x, y], -1), torch.tensor([[0.0, y1]])])
    return pts, torch.cat([w[:1], w, w[-1:]])


def _interpolate_controls(ctrl: Tensor, t: Tensor) -> Tensor:
    """Values of control points ``ctrl [..., C]`` spread evenly over ``t in [0, 1]``, linear
    in between; returns ``[..., len(t)]``."""
    pos = t * (ctrl.shape[-1] - 1)
    lo = pos.floor().long().clamp(max=ctrl.shape[-1] - 2)
    frac = pos - lo
    return ctrl[..., lo] + frac * (ctrl[..., lo + 1] - ctrl[..., lo])
