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
MAX_TURNS = 8  # the most turns and rooms a random corridor may have
MAX_ROOMS = 3
MAX_TURN_ANGLE = 120.0  # degrees: legs within 60 degrees of +y, so corridors run along +y
# A corner's radius is at least the widest width near it over this: 10 % inside the cap of
# _cap_to_curvature (1.8 × the radius), so that an arc keeps the width as drawn.
CORNER_RATIO = 1.8 * 0.9

# zigzag: four legs (m, along each) heading alternately off +y (degrees); the free width
# (m) at leg coordinates (m), linear in between, a repeated point a step.
ZIGZAG_LEGS = (0.35, 0.75, 1.3, 0.3)
ZIGZAG_HEADINGS = (30.0, -33.0, 34.0, -31.0)  # corners of 63, 67 and 65 degrees
ZIGZAG_WIDTHS = (
    (0.0, 1.1),
    (0.37, 1.1),
    (0.37, 0.95),  # right after the first corner (0.35)
    (0.8, 0.95),
    (0.95, 1.1),
    (1.2, 1.1),
    (1.2, 0.9),  # a door,
    (1.45, 0.9),
    (1.45, 2.2),  # a room,
    (2.05, 2.2),
    (2.05, 1.0),  # a door
    (2.25, 1.0),
    (2.25, 1.1),
    (2.7, 1.1),
)
ZIGZAG_VERTICES = 81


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

    Three further shapes are off by default (``turns`` and ``rooms`` of ``[0, 0]``: the draws
    above, bit for bit; their own random numbers are drawn after those, only when on):

    - ``turns``: a winding corridor. A corridor drawn with ``m >= 1`` turns (``m`` uniform in
      ``turns``) replaces the sine bend by ``m + 1`` straight legs that head alternately to
      either side of +y, each by half an angle drawn in ``turn_angle`` (degrees), so that
      each of the ``m`` turns between two legs turns by an angle in ``turn_angle`` and the
      direction of the turns alternates (left, right, left...); the first and last leg bend
      back onto the lead-in and lead-out, by half such an angle. The legs' lengths are the
      corridor's ``length`` split at random (each at least a third of the longest); every turn
      is a circular arc, inserted between two legs (the arcs lengthen the corridor; the
      narrow parts and rooms are placed along the legs, and an arc keeps the width of its
      corner). Its radius is drawn in ``turn_radius`` (m), and is never below the widest free
      width within two vertex spacings of the corner / 1.62 (10 % inside the cap above, so
      that the width is kept as drawn: the cap never bites at a turn) nor below one vertex
      spacing (no vertex turns by more than a radian).
    - ``sharp_fraction``: the share of the turns that are sharp corners: the arc of the
      smallest such radius, whatever ``turn_radius`` says (the inner wall nearly a point).
    - ``rooms``: wide parts between narrow parts. Each of ``rooms`` (uniform count) rooms is
      ``room_length`` long (m) at a width drawn in ``room_width`` (never below the open width
      around it), with a narrow part on either side (a door: drawn like a narrow part,
      ``narrow_length`` long at a ``narrow_width``, step or ramps): narrow, wide room,
      narrow, placed at random where the three fit inside the corridor (centred where they do
      not). Doors follow ``difficulty``; rooms do not. Other narrow parts may cut a room.
      ``room_width`` must start above the top of ``narrow_width``.
    - ``goal_room``: how far the world reaches past the goal line (m), drawn per corridor (at
      least the team's depth + 0.1 m): the reference layout's wall 0.5 m behind the goals by
      default. A wider draw leaves open floor behind them, so that a policy stops at its goal
      rather than at the wall (where the braking layer in training stops it).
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
    turns: tuple[int, int] = (0, 0)
    turn_angle: tuple[float, float] = (20.0, 50.0)
    turn_radius: tuple[float, float] = (0.8, 1.5)
    sharp_fraction: float = 0.0
    rooms: tuple[int, int] = (0, 0)
    room_width: tuple[float, float] = (2.0, 3.0)
    room_length: tuple[float, float] = (0.8, 1.5)
    goal_room: tuple[float, float] = (REF_GAP, REF_GAP)

    def __post_init__(self) -> None:
        for name in (
            "length",
            "narrow_parts",
            "narrow_width",
            "narrow_length",
            "open_width",
            "ramp_length",
            "turn_angle",
            "turn_radius",
            "room_width",
            "room_length",
            "goal_room",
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
        for name, top in (("turns", MAX_TURNS), ("rooms", MAX_ROOMS)):
            value = getattr(self, name)
            if not isinstance(value, list | tuple) or len(value) != 2:
                raise ValueError(f"{name} must be a [low, high] pair, got {value!r}")
            lo, hi = value
            if not all(isinstance(v, int | float) and float(v).is_integer() for v in value) or not (
                0 <= lo <= hi <= top
            ):
                raise ValueError(
                    f"{name} must be integers with 0 <= low <= high <= {top}, got {list(value)}"
                )
            setattr(self, name, (int(lo), int(hi)))
        if self.narrow_width[1] > self.open_width[1]:
            raise ValueError(
                f"narrow_width {list(self.narrow_width)} reaches above open_width "
                f"{list(self.open_width)}: narrow parts must not be wider than the open corridor"
            )
        if self.length[0] <= 2 * RANDOM_LEAD + 0.5:
            raise ValueError(
                f"length must start above {2 * RANDOM_LEAD + 0.5} m, got {self.length}"
            )
        for name in ("step_fraction", "difficulty", "sharp_fraction"):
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
        if self.turn_angle[1] > MAX_TURN_ANGLE:
            raise ValueError(
                f"turn_angle must stay at or below {MAX_TURN_ANGLE} degrees (legs within "
                f"{MAX_TURN_ANGLE / 2:g} degrees of +y), got {list(self.turn_angle)}"
            )
        # Every leg's heading enters the sum of the turns twice: (m + 1) × the top angle.
        total_turn = (self.turns[1] + 1) * math.radians(self.turn_angle[1])
        if self.turns[1] > 0 and self.vertices - 3 < 2 * total_turn:
            raise ValueError(
                f"vertices={self.vertices} is too few for turns up to {self.turns[1]} of up to "
                f"{self.turn_angle[1]} degrees: need at least {math.ceil(3 + 2 * total_turn)}"
            )
        if self.rooms[1] > 0 and self.room_width[0] <= self.narrow_width[1]:
            raise ValueError(
                f"room_width {list(self.room_width)} must start above narrow_width "
                f"{list(self.narrow_width)}: a room is wider than the narrow parts beside it"
            )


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
    parts_hi = params.narrow_parts[1]
    count = torch.randint(
        params.narrow_parts[0], parts_hi + 1, (n, 1), generator=generator, device=device
    )
    profile = _Profile(
        span=span,
        open_ctrl=open_ctrl,
        active=torch.arange(parts_hi, device=device) < count,  # [n, P]
        half=0.5 * u(*params.narrow_length, n, parts_hi),
        centre=u(0.1, 0.9, n, parts_hi) * span,
        narrow=u(*params.narrow_width, n, parts_hi),
        step=torch.rand(n, parts_hi, generator=generator, device=device) < params.step_fraction,
        ramp=u(*params.ramp_length, n, parts_hi),
        difficulty=params.difficulty,
    )
    # The new shapes' draws, after every draw above and only when on (the defaults draw the
    # same corridors as before they existed).
    legs = _draw_legs(params, n, u, generator, device) if params.turns[1] > 0 else None
    if params.rooms[1] > 0:
        profile.add_rooms(params, n, u, generator, device)
    w = profile(t, along)

    ends = torch.zeros(n, 1, device=device)
    x = torch.cat([ends, x, ends], 1)
    y = torch.cat([-0.5 * length, y, 0.5 * length], 1)
    w = torch.cat([w[:, :1], w, w[:, -1:]], 1)
    centreline = torch.stack([x, y], -1)
    if legs is not None:
        turns, heading, weight, sharp, wanted = legs
        turned, w_turned = _legs_corridor(span, turns, heading, weight, sharp, wanted, K, profile)
        has = (turns > 0)[..., None]  # [n, 1, 1]: corridors drawn with turns
        centreline = torch.where(has, turned, centreline)
        w = torch.where(has[..., 0], w_turned, w)
    return centreline, _cap_to_curvature(centreline, w), torch.full((n,), 1.0, device=device)


def _draw_legs(params: RandomCorridorConfig, n: int, u, generator, device):
    """The draws of ``params.turns``: ``(count [n, 1], heading [n, T + 1] (rad), weight
    [n, T + 1], sharp [n, T], wanted radius [n, T + 2])`` for ``T = turns[1]``; ``heading`` is
    each leg's signed heading off +y (alternating sides), ``weight`` its share of the length
    (zero beyond the corridor's ``count + 1`` legs)."""
    T = params.turns[1]
    count = torch.randint(params.turns[0], T + 1, (n, 1), generator=generator, device=device)
    lo, hi = (math.radians(a) / 2 for a in params.turn_angle)
    off = u(lo, hi, n, T + 1)
    side = torch.where(torch.rand(n, 1, generator=generator, device=device) < 0.5, 1.0, -1.0)
    alternate = torch.tensor([(-1.0) ** k for k in range(T + 1)], device=device)
    leg = torch.arange(T + 1, device=device) <= count  # [n, T + 1]
    heading = torch.where(leg, side * alternate * off, torch.zeros_like(off))
    weight = torch.where(leg, u(0.5, 1.5, n, T + 1), torch.zeros_like(off))
    sharp = torch.rand(n, T, generator=generator, device=device) < params.sharp_fraction
    wanted = u(*params.turn_radius, n, T + 2)
    return count, heading, weight, sharp, wanted


def _legs_corridor(
    span: Tensor,
    count: Tensor,
    heading: Tensor,
    weight: Tensor,
    sharp: Tensor,
    wanted: Tensor,
    vertices: int,
    profile: _Profile,
) -> tuple[Tensor, Tensor]:
    """Centrelines ``[n, K, 2]`` and widths ``[n, K]`` of corridors of straight legs along the
    leg coordinate ``[0, span]`` (``span`` ``[n, 1]``), leg ``l`` heading ``heading[:, l]``
    off +y over a share ``weight[:, l]`` of the span, joined by arcs (:func:`_arc_path`): a
    corner of slot ``k`` of ``T + 2`` (the entry bend, ``T`` turns, the exit bend, inactive
    beyond ``count``) turns from the leg before to the leg after; it is sharp (the smallest
    radius, :func:`_corner_radii`) where ``sharp[:, k - 1]``, else at least ``wanted``. The
    free width along the legs is ``profile``'s."""
    T = sharp.shape[1]
    zero = torch.zeros_like(span)
    turn = torch.diff(torch.cat([zero, heading, zero], 1), dim=1)  # [n, T + 2]
    share = (weight.cumsum(1) / weight.sum(1, keepdim=True)).clamp(max=1.0)
    corner = torch.cat([zero, share[:, :T] * span, span], 1)  # [n, T + 2]
    slot = torch.arange(T + 2, device=span.device)
    is_turn = (slot >= 1) & (slot <= count)
    sharp = torch.cat([torch.zeros_like(sharp[:, :1]), sharp, torch.zeros_like(sharp[:, :1])], 1)
    wanted = torch.where(is_turn & sharp, torch.zeros_like(wanted), wanted)
    radius = _corner_radii(span, corner, turn, wanted, profile.widest, profile.peak(), vertices)
    xy, sigma = _arc_path(span, corner, turn, radius, vertices)
    widths = profile(sigma / span, sigma)
    return _with_leads(xy, widths)


def _corner_radii(
    span: Tensor,
    corner: Tensor,
    turn: Tensor,
    wanted: Tensor,
    widest: Callable[[Tensor, Tensor], Tensor],
    peak: Tensor,
    vertices: int,
) -> Tensor:
    """Radii ``[n, C]`` of the arcs of :func:`_arc_path` at leg coordinates ``corner``
    ``[n, C]`` turning by ``turn`` (rad): ``wanted`` (0 for a sharp corner) but at least the
    widest free width within two vertex spacings of the corner (``widest(lo, hi)``, ``[n, C]``)
    over :data:`CORNER_RATIO`, so that :func:`_cap_to_curvature` keeps every width there, and
    at least one vertex spacing (no vertex turns by more than a radian). ``peak`` ``[n, 1]`` is
    the widest width anywhere, which bounds every radius and so the vertex spacing."""
    gaps = vertices - 3  # the spacing of the K - 2 inner vertices is the length / gaps
    total_turn = turn.abs().sum(1, keepdim=True)
    # Radii up to `top` make corridors of at most span + top · total_turn, i.e. vertex spacings
    # of at most `spacing`; `top` is at least that spacing, so the floor below keeps within it.
    top = torch.maximum(
        torch.maximum(wanted.amax(1, keepdim=True), peak / CORNER_RATIO),
        span / (gaps - total_turn),
    )
    spacing = (span + top * total_turn) / gaps
    reach = 2.5 * spacing  # vertices whose cap an arc's vertices touch: within 2 spacings
    local = widest((corner - reach).clamp_min(0.0), torch.minimum(corner + reach, span))
    return torch.maximum(torch.maximum(wanted, local / CORNER_RATIO), spacing)


def _arc_path(
    span: Tensor, corner: Tensor, turn: Tensor, radius: Tensor, vertices: int
) -> tuple[Tensor, Tensor]:
    """A centreline of straight legs along a leg coordinate ``[0, span]`` (``span``
    ``[n, 1]``), starting along +y at the origin, with an arc of ``radius`` turning by
    ``turn`` (rad, positive towards +x) inserted at each leg coordinate ``corner`` ``[n, C]``
    (non-decreasing; a zero turn inserts nothing). Returns its ``vertices - 2`` points,
    uniform in arc length, ``[n, K - 2, 2]``, and their leg coordinates ``[n, K - 2]`` (held
    along an arc)."""
    arc = radius * turn.abs()  # [n, C]
    start = corner + arc.cumsum(1) - arc  # arc length where each arc starts
    total = span + arc.sum(1, keepdim=True)
    s = total * torch.linspace(0.0, 1.0, vertices - 2, device=span.device)  # [n, M]

    def at(q: Tensor) -> tuple[Tensor, Tensor]:
        """Heading and leg coordinate at arc lengths ``q`` ``[n, Q]``."""
        ahead = q[:, None, :] - start[..., None]  # [n, C, Q]
        done = (ahead / arc[..., None].clamp_min(1e-9)).clamp(0.0, 1.0)
        done = torch.where(arc[..., None] > 0, done, (ahead >= 0).to(q.dtype))
        return (turn[..., None] * done).sum(1), q - (arc[..., None] * done).sum(1)

    # Pieces between consecutive breaks (leg, arc, leg, ...): the heading is linear on each.
    breaks = torch.cat(
        [torch.zeros_like(span), torch.stack([start, start + arc], -1).flatten(1), total], 1
    )
    psi_b, _ = at(breaks)
    chord = _chord(breaks[:, 1:] - breaks[:, :-1], psi_b[:, :-1], psi_b[:, 1:])
    base = torch.cat([torch.zeros_like(chord[:, :1]), chord.cumsum(1)], 1)  # [n, 2C + 2, 2]
    piece = (torch.searchsorted(breaks.contiguous(), s.contiguous(), right=True) - 1).clamp(
        0, breaks.shape[1] - 2
    )
    psi, sigma = at(s)
    b = breaks.gather(1, piece)
    tail = _chord(s - b, psi_b.gather(1, piece), psi)
    xy = base.gather(1, piece[..., None].expand(-1, -1, 2)) + tail
    return xy, sigma


def _chord(length: Tensor, psi0: Tensor, psi1: Tensor) -> Tensor:
    """The displacement ``[..., 2]`` along a path of ``length`` whose heading (off +y,
    positive towards +x) runs linearly from ``psi0`` to ``psi1``: exact for arcs and legs."""
    mean = 0.5 * (psi0 + psi1)
    scale = length * torch.sinc((psi1 - psi0) / (2 * math.pi))  # sin(h) / h, h = half the turn
    return torch.stack([scale * torch.sin(mean), scale * torch.cos(mean)], -1)


def _with_leads(xy: Tensor, widths: Tensor) -> tuple[Tensor, Tensor]:
    """A centreline ``[n, K, 2]`` and widths ``[n, K]`` from points ``xy`` ``[n, K - 2, 2]``
    that start and end along +y: straight lead-in and lead-out of ``RANDOM_LEAD`` added, the
    whole centred on the origin in x (its lateral extent) and y (entry to exit)."""
    lead = torch.tensor([0.0, RANDOM_LEAD], device=xy.device)
    c = torch.cat([xy[:, :1] - lead, xy, xy[:, -1:] + lead], 1)
    x, y = c[..., 0], c[..., 1]
    middle = torch.stack([0.5 * (x.amax(1) + x.amin(1)), 0.5 * (y[:, 0] + y[:, -1])], -1)
    return c - middle[:, None], torch.cat([widths[:, :1], widths, widths[:, -1:]], 1)


@dataclass
class _Profile:
    """The free width along a random corridor's leg coordinate ``[0, span]``: the open
    profile (linear between ``open_ctrl`` ``[n, 2]``), raised to each room's width over the
    room, cut by the narrow parts ``[n, P]`` (``active``, ``half`` length, ``centre``, width
    ``narrow``, ``step`` or ``ramp``), doors included, deepened by ``difficulty``."""

    span: Tensor
    open_ctrl: Tensor
    active: Tensor
    half: Tensor
    centre: Tensor
    narrow: Tensor
    step: Tensor
    ramp: Tensor
    difficulty: float
    room_active: Tensor | None = None  # [n, R]
    room_centre: Tensor | None = None
    room_half: Tensor | None = None
    room_width: Tensor | None = None

    def add_rooms(self, params: RandomCorridorConfig, n: int, u, generator, device) -> None:
        """Draws ``params.rooms``: rooms and a door on either side of each (two narrow parts
        appended to the parts)."""
        R = params.rooms[1]
        count = torch.randint(params.rooms[0], R + 1, (n, 1), generator=generator, device=device)
        self.room_active = torch.arange(R, device=device) < count
        place = torch.rand(n, R, generator=generator, device=device)
        self.room_half = 0.5 * u(*params.room_length, n, R)
        self.room_width = u(*params.room_width, n, R)
        half = 0.5 * u(*params.narrow_length, n, R, 2)
        # Room and doors inside the corridor where they fit (centred where they do not).
        before = self.room_half + 2 * half[..., 0]
        after = self.room_half + 2 * half[..., 1]
        free = self.span - before - after
        self.room_centre = before + torch.where(free > 0, place * free, 0.5 * free)
        side = torch.tensor([-1.0, 1.0], device=device)
        centre = self.room_centre[..., None] + side * (self.room_half[..., None] + half)
        narrow = u(*params.narrow_width, n, R, 2)
        step = torch.rand(n, R, 2, generator=generator, device=device) < params.step_fraction
        ramp = u(*params.ramp_length, n, R, 2)
        active = self.room_active[..., None].expand(n, R, 2)
        for name, door in (
            ("active", active),
            ("half", half),
            ("centre", centre),
            ("narrow", narrow),
            ("step", step),
            ("ramp", ramp),
        ):
            setattr(self, name, torch.cat([getattr(self, name), door.flatten(1)], 1))

    def layers(self, t: Tensor, along: Tensor) -> tuple[Tensor, Tensor]:
        """At leg coordinates ``along`` ``[n, M]`` (``t = along / span``, or ``[M]``): the open
        width with the rooms ``[n, M]`` and each narrow part's width ``[n, P, M]`` (the open
        width where it does not reach); the free width is the least of them."""
        width = self.open_ctrl[:, :1] + (self.open_ctrl[:, 1:] - self.open_ctrl[:, :1]) * t
        if self.room_active is not None:
            inside = (along[:, None, :] - self.room_centre[..., None]).abs() <= self.room_half[
                ..., None
            ]
            inside &= self.room_active[..., None]
            level = torch.where(inside, self.room_width[..., None], -math.inf).amax(1)
            width = torch.maximum(width, level)
        # Each part: its width within |s - c| <= half, rising linearly to the open width over
        # ramp (at once, for a step).
        outside = (
            (along[:, None, :] - self.centre[..., None]).abs() - self.half[..., None]
        ).clamp_min(0)
        rise = torch.where(
            self.step[..., None],
            (outside > 0).float(),
            (outside / self.ramp[..., None]).clamp(max=1.0),
        )  # [n, P, M]
        target = width[:, None, :] + self.difficulty * (self.narrow[..., None] - width[:, None, :])
        part = target + rise * (width[:, None, :] - target)
        part = torch.where(self.active[..., None], part, width[:, None, :])
        return width, part

    def __call__(self, t: Tensor, along: Tensor) -> Tensor:
        """The free width ``[n, M]`` at leg coordinates ``along`` ``[n, M]``."""
        width, part = self.layers(t, along)
        return torch.minimum(width, part.amin(1))

    def peak(self) -> Tensor:
        """``[n, 1]``: no free width anywhere exceeds it."""
        top = self.open_ctrl.amax(1, keepdim=True)
        if self.room_active is not None:
            top = torch.maximum(top, self.room_width.amax(1, keepdim=True))
        return top

    def widest(self, lo: Tensor, hi: Tensor) -> Tensor:
        """``[n, C]``: at least the free width anywhere in ``[lo, hi]`` (``[n, C]`` each): the
        least over the layers of each layer's maximum there, exact for one layer (each layer
        is linear between the breaks, tried with their neighbours on both sides)."""
        # Steps and room walls: either side of the jump. A ramp's layer is the open width
        # times a linear term, so quadratic: its quarters and its end too.
        jumps = [self.centre - self.half, self.centre + self.half]
        if self.room_active is not None:
            jumps += [self.room_centre - self.room_half, self.room_centre + self.room_half]
        jumps = torch.cat(jumps, 1)
        ramps = [
            self.centre + side * (self.half + k / 4 * self.ramp)
            for side in (-1.0, 1.0)
            for k in range(1, 5)
        ]
        b = torch.cat([jumps - 1e-4, jumps + 1e-4, *ramps], 1)[:, None, :]  # [n, 1, B]
        q = torch.cat(
            [
                lo[..., None],
                hi[..., None],
                torch.maximum(torch.minimum(b, hi[..., None]), lo[..., None]),
            ],
            -1,
        )
        n, C, Q = q.shape
        flat = q.reshape(n, C * Q)
        width, part = self.layers(flat / self.span, flat)
        layers = torch.cat([width[:, None], part], 1).reshape(n, -1, C, Q)
        return layers.amax(-1).amin(1)


def zigzag(n: int, generator: torch.Generator | None, device, formation: str | None = None, **_):
    """A winding corridor held out of training (docs/definitions.md §2): four straight legs
    heading alternately 30-34° to either side of +y, so three sharp corners of 63-67° (arcs of
    the smallest radius that keeps the width) between the entry and exit bends, a narrow part
    of 0.95 m right after the first corner and a room of 2.2 m between narrow parts of 0.9 and
    1.0 m on the third leg; 1.1 m wide elsewhere. No corridor of ``conf/corridor/varied.yaml``
    has three heading swings of 60° or more: its turns turn by 50° at most, and a sine bend
    swings twice at most. Fixed: ``generator`` is not used."""
    span = torch.tensor([[sum(ZIGZAG_LEGS)]])
    heading = torch.tensor([[math.radians(a) for a in ZIGZAG_HEADINGS]])
    zero = torch.zeros(1, 1)
    turn = torch.diff(torch.cat([zero, heading, zero], 1), dim=1)
    legs = torch.tensor([ZIGZAG_LEGS]).cumsum(1)
    corner = torch.cat([zero, legs[:, :-1], span], 1)
    at = torch.tensor([p for p, _ in ZIGZAG_WIDTHS])
    width = torch.tensor([w for _, w in ZIGZAG_WIDTHS])

    def widest(lo: Tensor, hi: Tensor) -> Tensor:
        q = torch.cat([at - 1e-4, at, at + 1e-4]).expand(*lo.shape, -1)
        q = torch.cat([lo[..., None], hi[..., None], q.clamp(lo[..., None], hi[..., None])], -1)
        return _interpolate(q, at, width).amax(-1)

    radius = _corner_radii(
        span, corner, turn, torch.zeros_like(turn), widest, width.max().view(1, 1), ZIGZAG_VERTICES
    )
    xy, sigma = _arc_path(span, corner, turn, radius, ZIGZAG_VERTICES)
    c, w = _with_leads(xy, _interpolate(sigma, at, width))
    return _expand(c[0], w[0], 1.0, n, device)


def _interpolate(q: Tensor, at: Tensor, values: Tensor) -> Tensor:
    """``values`` ``[J]`` at non-decreasing ``at`` ``[J]`` (a repeated point: a step),
    linear in between and held beyond the ends, at ``q`` (any shape)."""
    k = torch.searchsorted(at, q.contiguous(), right=True).clamp(1, at.numel() - 1)
    x0, x1 = at[k - 1], at[k]
    frac = ((q - x0) / (x1 - x0).clamp_min(1e-9)).clamp(0.0, 1.0)
    return values[k - 1] + frac * (values[k] - values[k - 1])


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
    "zigzag": zigzag,
}
REDRAWN_AT_RESET = {"random"}


def layout(
    centreline: Tensor,
    widths: Tensor,
    after: Tensor,
    team: TeamExtent,
    room: Tensor | None = None,
) -> tuple[Tensor, Tensor, Tensor]:
    """World box, start and goal centres for corridors entering and leaving along +y.

    Returns ``(world [B, 4], start [B, 2], goal [B, 2])``. The reference layout (4 m wide,
    start 0.5 m before the entry, goal at y = 2, the world's edge 0.5 m behind it) holds for
    teams up to the reference size; larger teams push the start back, the goal forward and the
    side walls out. ``room`` ``[B]``: the world's reach past the goal line instead of 0.5 m.
    """
    entry, exit_ = centreline[:, 0], centreline[:, -1]
    start_y = entry[:, 1] - max(REF_GAP, team.front)
    goal_y = exit_[:, 1] + torch.clamp(after, min=team.back + 0.3)
    y_min = start_y - max(REF_GAP, team.back + 0.1)
    behind = max(REF_GAP, team.front + 0.1)
    y_max = goal_y + (behind if room is None else room.clamp(min=team.front + 0.1))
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
    room = None
    if name == "random" and params is not None and params.goal_room != (REF_GAP, REF_GAP):
        lo, hi = params.goal_room  # drawn after the corridor's draws: the defaults draw none
        room = lo + (hi - lo) * torch.rand(n, generator=generator, device=device)
    world, start, goal = layout(c, w, after, team, room)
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
