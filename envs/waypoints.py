"""Waypoints along a corridor's centreline, and the point each robot heads for.

A corridor's waypoints (docs/definitions.md §4) are its entry, each bend of its centreline and
its exit, with the travel direction there. A robot moves on to its next waypoint once it has
crossed the current one's lateral line (the normal of the travel direction through it); past
the exit it heads for its own goal (waypoint index ``K``). With gates, a robot heads for the
nearest point of its waypoint's cross-section kept inside the free width, so that a team can
cross side by side.

Tables are in the simulator's layout (:mod:`envs.batched`): points and directions
``[2, K, B]``, indices and half-spans ``[K, B]``, per-robot tensors ``[2, n, B]`` / ``[n, B]``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from envs.batched import dot

__all__ = ["advance", "gate_half_spans", "next_waypoints", "targets"]


def next_waypoints(points: Tensor, tangents: Tensor) -> Tensor:
    """``[m, K]`` the index of the waypoint after each centreline vertex, skipping collinear
    or repeated vertices (``K``, the goal, after the exit).

    Args:
        points: centreline vertices ``[m, K, 2]`` (:meth:`envs.corridor.Corridor.waypoints`).
        tangents: travel directions at the vertices ``[m, K, 2]``.
    """
    K = points.shape[1]
    turn = (tangents[:, 1:] - tangents[:, :-1]).norm(dim=-1) > 1e-4
    keep = torch.ones(points.shape[:2], dtype=torch.bool, device=points.device)
    keep[:, 1:-1] = turn[:, :-1] | turn[:, 1:]
    keep[:, 1:-1] &= (points[:, 1:-1] - points[:, :-2]).norm(dim=-1) > 1e-6
    # The first kept index after k: a reversed running minimum of the kept indices.
    k = torch.arange(K, device=points.device).expand_as(keep)
    marked = torch.where(keep, k, torch.full_like(k, K))
    after = torch.cat([marked[:, 1:], torch.full_like(marked[:, :1], K)], 1)
    return after.flip(1).cummin(1).values.flip(1)


def gate_half_spans(widths: Tensor, radius: float, margin: float) -> Tensor:
    """``[m, K]`` half-spans of the waypoint gates: half the free width at each waypoint (the
    narrower side of a step) less ``radius`` and ``margin``, at least zero.

    Args:
        widths: free widths at the centreline vertices ``[m, K]``.
    """
    w = torch.minimum(widths, torch.cat([widths[:, 1:], widths[:, -1:]], 1))
    return (0.5 * w - radius - margin).clamp_min(0.0)


def advance(
    position: Tensor, waypoint: Tensor, points: Tensor, tangents: Tensor, next_index: Tensor
) -> tuple[Tensor, Tensor]:
    """Moves robots that have crossed their waypoint's lateral line on to the next one.

    Args:
        position: ``[2, n, B]``.
        waypoint: each robot's current waypoint index ``[n, B]`` (``K``: its goal).
        points: waypoints ``[2, K, B]``.
        tangents: travel directions at the waypoints ``[2, K, B]``.
        next_index: :func:`next_waypoints` ``[K, B]``.

    Returns:
        ``(waypoint [n, B], the travel direction at each robot's previous waypoint
        [2, n, B])``.
    """
    K = points.shape[1]
    k = waypoint.clamp(max=K - 1)
    kk = k.expand(2, -1, -1)
    wp, wd = points.gather(1, kk), tangents.gather(1, kk)
    crossed = dot(position - wp, wd) >= 0
    nxt = next_index.gather(0, k)
    return torch.where(crossed & (waypoint < K), nxt, waypoint), wd


def targets(
    position: Tensor,
    waypoint: Tensor,
    points: Tensor,
    tangents: Tensor,
    goal: Tensor,
    half_spans: Tensor | None = None,
) -> Tensor:
    """``[2, n, B]`` the point each robot heads for: its current waypoint, or with
    ``half_spans`` ``[K, B]`` (:func:`gate_half_spans`) the nearest point of that waypoint's
    gate; its ``goal`` ``[2, n, B]`` past the exit. Other arguments as in :func:`advance`."""
    K = points.shape[1]
    k = waypoint.clamp(max=K - 1)
    kk = k.expand(2, -1, -1)
    target = points.gather(1, kk)
    if half_spans is not None:
        tangent = tangents.gather(1, kk)
        normal = torch.stack([tangent[1], tangent[0].neg()])  # to the right of travel
        half = half_spans.gather(0, k)
        lateral = dot(position - target, normal)
        lateral = torch.maximum(torch.minimum(lateral, half), half.neg())
        target = target + lateral * normal
    return torch.where(waypoint >= K, goal, target)
