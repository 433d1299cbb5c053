"""Formation templates: offsets ``[n, 2]`` in the team frame (travel direction +y), centred on
their centroid (docs/definitions.md §3). A new formation is one function registered in
``FORMATIONS``."""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor

WEDGE_SPACING = 0.32  # [ref] row m of the wedge sits at (±m·a, −m·a)
LINE_SPACING = 0.5  # [ref]
CIRCLE_RADIUS_5 = 0.6  # [ref] radius for five robots
CIRCLE_MIN_NEIGHBOUR_GAP = 0.7  # larger teams grow the circle to keep neighbours this far apart


def wedge(n: int) -> Tensor:
    """Apex in front; robots alternate right/left arms going back."""
    rows = torch.arange(1, n).add(1).div(2, rounding_mode="floor").float()
    side = torch.tensor([1.0 if k % 2 == 0 else -1.0 for k in range(n - 1)])
    pts = torch.cat([torch.zeros(1, 2), torch.stack([side * rows, -rows], -1)]) * WEDGE_SPACING
    return pts - pts.mean(0)


def line(n: int) -> Tensor:
    """Side by side across the direction of travel, left to right."""
    x = (torch.arange(n, dtype=torch.float32) - (n - 1) / 2) * LINE_SPACING
    return torch.stack([x, torch.zeros(n)], -1)


def circle(n: int) -> Tensor:
    """Evenly on a circle, robot 0 in front."""
    chord = 2 * math.sin(math.pi / n)
    radius = max(CIRCLE_RADIUS_5, CIRCLE_MIN_NEIGHBOUR_GAP / chord) if n > 5 else CIRCLE_RADIUS_5
    ang = math.pi / 2 - 2 * math.pi * torch.arange(n, dtype=torch.float32) / n
    return radius * torch.stack([ang.cos(), ang.sin()], -1)


FORMATIONS: dict[str, Callable[[int], Tensor]] = {"circle": circle, "wedge": wedge, "line": line}

# Which slot leads the team (wedge apex, line centre, circle front), for leader-follower.
LEADER_SLOT: dict[str, Callable[[int], int]] = {
    "circle": lambda n: 0,
    "wedge": lambda n: 0,
    "line": lambda n: n // 2,
}


def formation_offsets(formation: str | Tensor, n_robots: int) -> Tensor:
    """The template ``[n, 2]`` for a named formation or explicit offsets, centred."""
    if not isinstance(n_robots, int) or n_robots < 2:
        raise ValueError(f"n_robots must be an integer >= 2, got {n_robots!r}")
    if isinstance(formation, str):
        if formation not in FORMATIONS:
            raise ValueError(
                f"unknown formation {formation!r}; choose one of {sorted(FORMATIONS)} "
                "or pass explicit offsets of shape [n_robots, 2]"
            )
        return FORMATIONS[formation](n_robots)
    off = torch.as_tensor(formation, dtype=torch.float32)
    if off.shape != (n_robots, 2):
        raise ValueError(
            f"explicit formation offsets must have shape [{n_robots}, 2], got {tuple(off.shape)}"
        )
    if not torch.isfinite(off).all():
        raise ValueError("formation offsets must be finite")
    return off - off.mean(0)


def leader_slot(formation: str | Tensor, offsets: Tensor) -> int:
    """The leading slot: the named rule, else the front-most slot (largest y, then centre)."""
    if isinstance(formation, str):
        return LEADER_SLOT[formation](offsets.shape[0])
    score = offsets[:, 1] - 1e-3 * offsets[:, 0].abs()
    return int(score.argmax())


def template_edges(offsets: Tensor, factor: float = 1.5) -> Tensor:
    """``[n, n]`` bool neighbour pairs of a template: j is a neighbour of i when their distance is
    at most ``factor`` times the nearest-neighbour distance of i or of j (symmetric, no self)."""
    d = torch.cdist(offsets, offsets)
    eye = torch.eye(len(offsets), dtype=torch.bool)
    nearest = d.masked_fill(eye, float("inf")).min(dim=1).values
    limit = factor * torch.maximum(nearest[:, None], nearest[None, :])
    return (d <= limit + 1e-6) & ~eye


def slots_at(offsets: Tensor, heading: Tensor) -> Tensor:
    """Template ``offsets`` ``[n, 2]`` in the world frame ``[B, n, 2]``, the team's +y turned to
    ``heading`` ``[B, 2]`` (unit vectors)."""
    ox, oy = offsets[:, 0], offsets[:, 1]
    hx, hy = heading[:, :1], heading[:, 1:]
    return torch.stack([ox * hy + oy * hx, -ox * hx + oy * hy], -1)


def check_slots_apart(offsets: Tensor, radius: float) -> None:
    """Raises ``ValueError`` where two slots of ``offsets`` ``[n, 2]`` are closer than
    ``2·radius``: robots of that radius would overlap in the formation."""
    pair = torch.cdist(offsets, offsets) + 1e9 * torch.eye(len(offsets), device=offsets.device)
    if float(pair.min()) < 2 * radius:
        raise ValueError(
            f"formation slots overlap: nearest pair {float(pair.min()):.3f} m < 2·radius"
        )
