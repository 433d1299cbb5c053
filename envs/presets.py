"""Corridor presets and the world layout around them.

A preset is a function ``(n, generator, device, **team) -> (centreline [B,K,2], widths [B,K],
after [B])`` registered in ``CORRIDORS``; ``after`` is the nominal distance from the exit to the
goal centre. :func:`layout` then sizes the world to the team (SPEC §2: larger teams get a larger
world) and places start and goal.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from envs.corridor import (
    NARROWING_BREAKS,
    NARROWING_CIRCLE_BREAKS,
    NARROWING_CIRCLE_WIDTHS,
    NARROWING_WIDTHS,
    Corridor,
    _interpolate_controls,
    s_curve,
    staircase,
)

REF_HALF_WIDTH = 2.0  # [ref] the world is 4 m wide
REF_GAP = 0.5  # [ref] start centre 0.5 m before the entry, world edge 0.5 m behind it
REF_GOAL_Y = 2.0  # [ref] goals centred near (0, +2)

BRIDGE_WIDTH = 0.8
BRIDGE_LENGTH = 2.5
CURVED_WIDTHS = (1.8, 1.0, 1.6, 0.9, 1.4)
CURVED_BEND = 0.45

RANDOM_VERTICES = 17
RANDOM_LENGTH = (2.5, 4.5)
RANDOM_WIDTH = (0.8, 2.0)
RANDOM_BEND = 0.05  # bend amplitudes as a fraction of the length: radius of curvature >= 1.2 m
RANDOM_LEAD = 0.25


@dataclass
class TeamExtent:
    """How far the template reaches from its centroid: to the front, back and either side."""

    front: float
    back: float
    half_width: float

    @classmethod
    def of(cls, offsets: Tensor, radius: float) -> TeamExtent:
        return cls(
            front=float(offsets[:, 1].max()) + radius,
            back=float(-offsets[:, 1].min()) + radius,
            half_width=float(offsets[:, 0].abs().max()) + radius,
        )


def _expand(c: Tensor, w: Tensor, after: float, n: int, device) -> tuple[Tensor, Tensor, Tensor]:
    return (
        c.to(device).expand(n, -1, -1).clone(),
        w.to(device).expand(n, -1).clone(),
        torch.full((n,), after, device=device),
    )


def narrowing(n: int, generator: torch.Generator | None, device, formation: str | None = None):
    """The authors' staircase (SPEC §2): the circle experiment's widths for ``circle``."""
    if formation == "circle":
        c, w = staircase(NARROWING_CIRCLE_BREAKS, NARROWING_CIRCLE_WIDTHS)
    else:
        c, w = staircase(NARROWING_BREAKS, NARROWING_WIDTHS)
    return _expand(c, w, REF_GOAL_Y - float(c[-1, 1]), n, device)


def bridge(n: int, generator: torch.Generator | None, device, formation: str | None = None):
    """Open space, one long narrow straight section, open space (paper Fig. 1)."""
    c = torch.tensor([[0.0, -BRIDGE_LENGTH / 2], [0.0, BRIDGE_LENGTH / 2]])
    return _expand(c, torch.full((2,), BRIDGE_WIDTH), 1.0, n, device)


def curved(n: int, generator: torch.Generator | None, device, formation: str | None = None):
    """An S-shaped centreline with two narrow parts (paper Fig. 6)."""
    c, w = s_curve(-2.0, 2.0, CURVED_BEND, CURVED_WIDTHS)
    return _expand(c, w, 1.0, n, device)


def random_corridor(
    n: int, generator: torch.Generator | None, device, formation: str | None = None
):
    """``n`` corridors drawn from ``generator``: length, two bend amplitudes and four width
    control points (one of them narrow), all vectorised."""

    def u(lo: float, hi: float, *shape: int) -> Tensor:
        return lo + (hi - lo) * torch.rand(*shape, generator=generator, device=device)

    t = torch.linspace(0.0, 1.0, RANDOM_VERTICES - 2, device=device)
    length = u(*RANDOM_LENGTH, n, 1)
    bend_s = u(-RANDOM_BEND, RANDOM_BEND, n, 1) * length
    bend_c = u(-RANDOM_BEND, RANDOM_BEND, n, 1) * length
    s = torch.sin(math.pi * t)
    x = bend_s * torch.sin(2 * math.pi * t) * s + bend_c * s * s
    y = (length - 2 * RANDOM_LEAD) * (t - 0.5)
    ctrl = u(*RANDOM_WIDTH, n, 4)
    narrow = torch.randint(1, 3, (n, 1), generator=generator, device=device)
    ctrl.scatter_(1, narrow, u(RANDOM_WIDTH[0], RANDOM_WIDTH[0] + 0.3, n, 1))
    w = _interpolate_controls(ctrl, t)
    ends = torch.zeros(n, 1, device=device)
    x = torch.cat([ends, x, ends], 1)
    y = torch.cat([-0.5 * length, y, 0.5 * length], 1)
    w = torch.cat([w[:, :1], w, w[:, -1:]], 1)
    return torch.stack([x, y], -1), w, torch.full((n,), 1.0, device=device)


CORRIDORS: dict[str, Callable[..., tuple[Tensor, Tensor, Tensor]]] = {
    "narrowing": narrowing,
    "bridge": bridge,
    "curved": curved,
    "random": random_corridor,
}
REDRAWN_AT_RESET = {"random"}


def layout(
    centreline: Tensor, widths: Tensor, after: Tensor, team: TeamExtent
) -> tuple[Tensor, Tensor, Tensor]:
    """World box, start and goal centres for corridors entering and leaving along +y.

    Returns ``(world [B, 4], start [B, 2], goal [B, 2])``. The reference layout (4 m wide,
    start 0.5 m before the entry, goal at y = 2) holds for teams up to the reference size;
    larger teams push the start back, the goal forward and the side walls out.
    """
    entry, exit_ = centreline[:, 0], centreline[:, -1]
    start_y = entry[:, 1] - max(REF_GAP, team.front)
    goal_y = exit_[:, 1] + torch.clamp(after, min=team.back + 0.3)
    y_min = start_y - max(REF_GAP, team.back + 0.1)
    y_max = goal_y + max(REF_GAP, team.front + 0.1)
    reach = (centreline[..., 0].abs() + 0.5 * widths).max(dim=-1).values + 0.3
    half = torch.clamp(reach, min=max(REF_HALF_WIDTH, team.half_width + 0.5))
    world = torch.stack([-half, half, y_min, y_max], -1)
    start = torch.stack([entry[:, 0], start_y], -1)
    goal = torch.stack([exit_[:, 0], goal_y], -1)
    return world, start, goal


def build(
    name: str,
    n: int,
    team: TeamExtent,
    generator: torch.Generator | None,
    device,
    formation: str | None = None,
) -> tuple[Corridor, Tensor, Tensor]:
    """``n`` corridors of preset ``name`` with their start and goal centres ``[n, 2]``."""
    if name not in CORRIDORS:
        raise ValueError(
            f"unknown corridor {name!r}; choose one of {sorted(CORRIDORS)} or pass a Corridor"
        )
    c, w, after = CORRIDORS[name](n, generator, device, formation=formation)
    world, start, goal = layout(c, w, after, team)
    return Corridor.from_centreline(c, w, world), start, goal
