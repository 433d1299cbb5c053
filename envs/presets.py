"""Corridor presets and the world layout around them.

A preset is a function ``(n, generator, device, **team) -> (centreline [B,K,2], widths [B,K],
after [B])`` registered in ``CORRIDORS``; ``after`` is the nominal distance from the exit to the
goal centre. :func:`layout` then sizes the world to the team (docs/definitions.md §2: larger
teams get a larger world) and places start and goal.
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

RANDOM_LEAD = 0.25  # straight lead-in and lead-out of a random corridor (m)


@dataclass
class RandomCorridorConfig:
    """The distribution of ``random`` corridors (docs/definitions.md §2, §8), drawn per sub-env
    at each reset.

    A corridor of length ``length`` runs along +y (straight lead-in and lead-out of
    ``RANDOM_LEAD``) with a centreline bent by two sine modes of amplitude up to ``bend`` times
    its length. Its free width is an "open" profile, linear between two control values drawn
    in ``open_width`` (the upper end raised to the team's nominal width + ``open_margin``, so
    that some corridors are wider than the formation), cut by ``narrow_parts`` narrow parts,
    each ``narrow_length`` long at a width drawn in ``narrow_width``. A part has abrupt ends
    (a step, one vertex spacing long) with probability ``step_fraction``, else linear ramps of
    ``ramp_length``. Parts may overlap (a longer narrow stretch). Where a bend is tight, the
    width is capped at 1.8 × the local radius of curvature, so that walls never fold.
    ``difficulty`` in [0, 1] moves every narrow part's width from the open width (0) to its
    drawn value (1): a curriculum knob. With ``open_curriculum`` it also lifts the open width
    below the team's nominal width + ``open_margin`` towards that width by ``1 − difficulty``,
    so that at difficulty 0 every team fits without squeezing (a line of 9 is 4.26 m wide, the
    open parts start at 1.2 m); at difficulty 1 both draw the same corridors.
    """

    length: tuple[float, float] = (2.5, 5.0)
    narrow_parts: tuple[int, int] = (1, 3)
    narrow_width: tuple[float, float] = (0.7, 1.3)
    narrow_length: tuple[float, float] = (0.3, 1.5)
    open_width: tuple[float, float] = (1.2, 2.6)
    open_margin: float = 0.3
    ramp_length: tuple[float, float] = (0.2, 1.0)
    step_fraction: float = 0.5
    bend: float = 0.11
    vertices: int = 25
    difficulty: float = 1.0
    open_curriculum: bool = False

    def __post_init__(self) -> None:
        for name in (
            "length",
            "narrow_parts",
            "narrow_width",
            "narrow_length",
            "open_width",
            "ramp_length",
        ):
            value = getattr(self, name)
            if not isinstance(value, list | tuple) or len(value) != 2:
                raise ValueError(f"{name} must be a [low, high] pair, got {value!r}")
            lo, hi = value
            if not (math.isfinite(lo) and math.isfinite(hi)) or not 0 < lo <= hi:
                raise ValueError(f"{name} must satisfy 0 < low <= high, got {list(value)}")
            setattr(self, name, (lo, hi))
        lo, hi = self.narrow_parts
        if int(lo) != lo or int(hi) != hi:
            raise ValueError(f"narrow_parts must be integers, got {list(self.narrow_parts)}")
        self.narrow_parts = (int(lo), int(hi))
        if self.narrow_width[1] > self.open_width[1]:
            raise ValueError(
                f"narrow_width {list(self.narrow_width)} reaches above open_width "
                f"{list(self.open_width)}: narrow parts must not be wider than the open corridor"
            )
        if self.length[0] <= 2 * RANDOM_LEAD + 0.5:
            raise ValueError(
                f"length must start above {2 * RANDOM_LEAD + 0.5} m, got {self.length}"
            )
        for name in ("step_fraction", "difficulty"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {value!r}")
        if not (math.isfinite(self.open_margin) and self.open_margin >= 0):
            raise ValueError(f"open_margin must be >= 0, got {self.open_margin!r}")
        if not (0 <= self.bend <= 0.2):
            raise ValueError(
                f"bend must be in [0, 0.2] (a fraction of the length), got {self.bend}"
            )
        if not isinstance(self.vertices, int) or self.vertices < 8:
            raise ValueError(f"vertices must be an integer >= 8, got {self.vertices!r}")
        if not isinstance(self.open_curriculum, bool):
            raise ValueError(f"open_curriculum must be true or false, got {self.open_curriculum!r}")


@dataclass
class TeamExtent:
    """How far the template reaches from its centroid: to the front, back and either side."""

    front: float
    back: float
    half_width: float

    @classmethod
    def of(cls, offsets: Tensor, radius: float) -> TeamExtent:
        """The extent of robots of ``radius`` at template ``offsets`` ``[n, 2]`` (m)."""
        return cls(
            front=float(offsets[:, 1].max()) + radius,
            back=float(-offsets[:, 1].min()) + radius,
            half_width=float(offsets[:, 0].abs().max()) + radius,
        )


def _expand(c: Tensor, w: Tensor, after: float, n: int, device) -> tuple[Tensor, Tensor, Tensor]:
    """One corridor's centreline ``[K, 2]``, widths ``[K]`` and goal distance, repeated for
    ``n`` sub-envs: ``([n, K, 2], [n, K], [n])``."""
    return (
        c.to(device).expand(n, -1, -1).clone(),
        w.to(device).expand(n, -1).clone(),
        torch.full((n,), after, device=device),
    )


def narrowing(n: int, generator: torch.Generator | None, device, formation: str | None = None, **_):
    """The authors' staircase (docs/definitions.md §2): the circle experiment's widths for
    ``circle``."""
    if formation == "circle":
        c, w = staircase(NARROWING_CIRCLE_BREAKS, NARROWING_CIRCLE_WIDTHS)
    else:
        c, w = staircase(NARROWING_BREAKS, NARROWING_WIDTHS)
    return _expand(c, w, REF_GOAL_Y - float(c[-1, 1]), n, device)


def bridge(n: int, generator: torch.Generator | None, device, formation: str | None = None, **_):
    """Open space, one long narrow straight section, open space (paper Fig. 1)."""
    c = torch.tensor([[0.0, -BRIDGE_LENGTH / 2], [0.0, BRIDGE_LENGTH / 2]])
    return _expand(c, torch.full((2,), BRIDGE_WIDTH), 1.0, n, device)


def curved(n: int, generator: torch.Generator | None, device, formation: str | None = None, **_):
    """An S-shaped centreline with two narrow parts (paper Fig. 6)."""
    c, w = s_curve(-2.0, 2.0, CURVED_BEND, CURVED_WIDTHS)
    return _expand(c, w, 1.0, n, device)


def random_corridor(
    n: int,
    generator: torch.Generator | None,
    device,
    formation: str | None = None,
    params: RandomCorridorConfig | None = None,
    team: TeamExtent | None = None,
):
    """``n`` corridors drawn from ``generator`` by the distribution ``params``
    (:class:`RandomCorridorConfig`), all vectorised. ``team`` raises the upper open width to
    the team's nominal width + ``params.open_margin``."""
    params = RandomCorridorConfig() if params is None else params

    def u(lo: float, hi: float, *shape: int) -> Tensor:
        return lo + (hi - lo) * torch.rand(*shape, generator=generator, device=device)

    K = params.vertices
    t = torch.linspace(0.0, 1.0, K - 2, device=device)
    length = u(*params.length, n, 1)
    span = length - 2 * RANDOM_LEAD
    bend_s = u(-params.bend, params.bend, n, 1) * length
    bend_c = u(-params.bend, params.bend, n, 1) * length
    s = torch.sin(math.pi * t)
    x = bend_s * torch.sin(2 * math.pi * t) * s + bend_c * s * s
    y = span * (t - 0.5)
    along = span * t  # arc length along the (mildly bent) centreline, approximately

    fit = None if team is None else 2 * team.half_width + params.open_margin
    open_hi = params.open_width[1] if fit is None else max(params.open_width[1], fit)
    open_ctrl = u(params.open_width[0], open_hi, n, 2)
    if params.open_curriculum and fit is not None:
        open_ctrl = open_ctrl + (1 - params.difficulty) * (fit - open_ctrl).clamp_min(0)
    width = open_ctrl[:, :1] + (open_ctrl[:, 1:] - open_ctrl[:, :1]) * t  # [n, K - 2]
    parts_hi = params.narrow_parts[1]
    count = torch.randint(
        params.narrow_parts[0], parts_hi + 1, (n, 1), generator=generator, device=device
    )
    active = torch.arange(parts_hi, device=device) < count  # [n, P]
    half = 0.5 * u(*params.narrow_length, n, parts_hi)
    centre = u(0.1, 0.9, n, parts_hi) * span
    narrow = u(*params.narrow_width, n, parts_hi)
    step = torch.rand(n, parts_hi, generator=generator, device=device) < params.step_fraction
    ramp = u(*params.ramp_length, n, parts_hi)
    # Each part: its width within |s - c| <= half, rising linearly to the open width over ramp
    # (at once, for a step).
    outside = ((along[:, None, :] - centre[..., None]).abs() - half[..., None]).clamp_min(0)
    rise = torch.where(
        step[..., None], (outside > 0).float(), (outside / ramp[..., None]).clamp(max=1.0)
    )  # [n, P, K - 2]
    target = width[:, None, :] + params.difficulty * (narrow[..., None] - width[:, None, :])
    part = target + rise * (width[:, None, :] - target)
    part = torch.where(active[..., None], part, width[:, None, :])
    w = torch.minimum(width, part.amin(1))

    ends = torch.zeros(n, 1, device=device)
    x = torch.cat([ends, x, ends], 1)
    y = torch.cat([-0.5 * length, y, 0.5 * length], 1)
    w = torch.cat([w[:, :1], w, w[:, -1:]], 1)
    centreline = torch.stack([x, y], -1)
    return centreline, _cap_to_curvature(centreline, w), torch.full((n,), 1.0, device=device)


def _cap_to_curvature(centreline: Tensor, widths: Tensor, factor: float = 1.8) -> Tensor:
    """``widths`` capped at ``factor`` × the local radius of curvature of ``centreline``
    (turning angle over the mean length of the two segments at each vertex), at each vertex
    and its neighbours, so that the inner wall of a bend never folds over itself."""
    d = centreline[:, 1:] - centreline[:, :-1]
    seg = d.norm(dim=-1).clamp_min(1e-9)
    heading = torch.atan2(d[..., 0], d[..., 1])
    turn = (heading[:, 1:] - heading[:, :-1]).abs()
    radius = 0.5 * (seg[:, 1:] + seg[:, :-1]) / turn.clamp_min(1e-9)  # [B, K - 2]
    cap = torch.full_like(widths, math.inf)
    cap[:, 1:-1] = radius * factor
    cap = torch.minimum(cap, torch.minimum(cap.roll(1, 1), cap.roll(-1, 1)))
    return torch.minimum(widths, cap)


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
    params: RandomCorridorConfig | None = None,
) -> tuple[Corridor, Tensor, Tensor]:
    """``n`` corridors of preset ``name`` with their start and goal centres ``[n, 2]``;
    ``params`` is the distribution of ``random`` (ignored by the fixed presets)."""
    if name not in CORRIDORS:
        raise ValueError(
            f"unknown corridor {name!r}; choose one of {sorted(CORRIDORS)} or pass a Corridor"
        )
    c, w, after = CORRIDORS[name](
        n, generator, device, formation=formation, params=params, team=team
    )
    world, start, goal = layout(c, w, after, team)
    return Corridor.from_centreline(c, w, world), start, goal


def layout_along(corridor: Corridor, team: TeamExtent) -> tuple[Tensor, Tensor]:
    """Start and goal centres ``[B, 2]`` for corridors of any direction (a user's
    :class:`~envs.corridor.Corridor`): the start before the entry and the goal after the exit,
    along the corridor's own axis, as far as :func:`layout` puts them for the presets."""
    d = corridor.segment_tangents()
    entry, exit_ = corridor.centreline[:, 0], corridor.centreline[:, -1]
    start = entry - d[:, 0] * max(REF_GAP, team.front)
    goal = exit_ + d[:, -1] * max(1.0, team.back + 0.3)
    return start, goal


def check_fits(corridor: Corridor, points: Tensor, radius: float, what: str) -> None:
    """Raises ``ValueError`` unless robots of ``radius`` at ``points`` ``[B, n, 2]`` (the
    ``what`` formation, for the message) lie inside the world box, clear of every wall."""
    world = corridor.world[:, None]
    outside = (points[..., 0] - radius < world[..., 0]) | (points[..., 0] + radius > world[..., 1])
    outside |= (points[..., 1] - radius < world[..., 2]) | (points[..., 1] + radius > world[..., 3])
    if outside.any():
        raise ValueError(
            f"the {what} formation does not fit inside the world box "
            f"{corridor.world[0].tolist()}: enlarge the world or shorten the corridor"
        )
    dist, _ = corridor.wall_distance(points)
    if (dist < radius).any():
        raise ValueError(
            f"the {what} formation touches a wall (clearance {float(dist.min()):.3f} m "
            f"< radius {radius} m): enlarge the world box or move the corridor"
        )


def random_params(
    corridor_name: str | None, params: RandomCorridorConfig | dict | None
) -> RandomCorridorConfig | None:
    """The distribution of ``corridor="random"``: ``params`` (a dict of its fields or a
    :class:`RandomCorridorConfig`), its defaults when ``None``; ``None`` for any other
    corridor, which takes no ``params``."""
    if isinstance(params, dict):
        params = RandomCorridorConfig(**params)
    if params is not None and corridor_name != "random":
        raise ValueError(
            f"corridor_params is the distribution of corridor='random'; got corridor "
            f"{corridor_name or 'a Corridor'!r}"
        )
    if params is None and corridor_name == "random":
        params = RandomCorridorConfig()
    return params


def corridors_for(
    corridor: str | Corridor,
    num_envs: int,
    team: TeamExtent,
    generator: torch.Generator | None,
    device: torch.device,
    formation: str | None,
    params: RandomCorridorConfig | None,
    radius: float,
) -> tuple[Corridor, Tensor, Tensor]:
    """A simulator's ``num_envs`` corridors with their start and goal centres ``[B, 2]``.

    ``corridor`` is a preset name (:func:`build`) or a user's :class:`Corridor` of batch 1
    (shared by every sub-env) or ``num_envs``, whose start and goal are laid out along its own
    axis (:func:`layout_along`). Raises ``ValueError`` where a corridor is narrower than a robot
    of ``radius``.
    """
    if isinstance(corridor, str):
        built, start, goal = build(corridor, num_envs, team, generator, device, formation, params)
    elif isinstance(corridor, Corridor):
        if corridor.batch_size not in (1, num_envs):
            raise ValueError(
                f"a Corridor passed to the sim needs batch size 1 or num_envs={num_envs}, "
                f"got {corridor.batch_size}"
            )
        c = corridor.to(device)
        idx = torch.zeros(num_envs, dtype=torch.long, device=device)
        built = c.index(idx) if c.batch_size == 1 else c
        start, goal = layout_along(built, team)
    else:
        raise ValueError(
            f"corridor must be a preset name from {sorted(CORRIDORS)} or a Corridor, "
            f"got {type(corridor).__name__}"
        )
    narrowest = float(built.min_width().min())
    if narrowest < 2 * radius:
        raise ValueError(
            f"corridor narrower than one robot: free width {narrowest:.3f} m < robot "
            f"diameter {2 * radius:.3f} m"
        )
    return built, start, goal
