"""Reward terms of the corridor-formation task (docs/definitions.md §4) and their weights.

Every term is computed per robot with its natural sign (penalties negative) in the simulator's
layout (:mod:`envs.batched`, ``[n, B]``), and the reward is the sum of the terms weighted by
:class:`RewardConfig`. The task's reward hook
(``CorridorFormationSim._compute_rewards`` in :mod:`envs.scenario`) assembles them in
:data:`REWARD_TERMS` order:

- ``progress``: speed towards the robot's current target point (its waypoint or gate);
- ``goal``: 1 on the step a robot first comes within ``goal_radius`` of its goal;
- ``robot_collision`` / ``wall_collision``: −1 for a move blocked by a teammate / a wall;
- ``gap``: ``−|d_i − wall_margin(r)|`` for the two outermost robots in the corridor,
  ``d_i`` the wall distance (:func:`gap`), so that the reward's optimum team width is CFI's
  target ``w − 4r`` (:data:`WALL_MARGIN_RADII`);
- ``spring``: minus the mean deviation of the robot's pair distances from the template's
  (:func:`spring`);
- ``damper``: minus the mean relative speed of the robot's pairs (:func:`damper`);
- ``smooth``: minus the robot's change of velocity over the step, as a fraction of the most
  its drive allows (:func:`smooth`; weight 0 in the paper's reward).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from envs.batched import dot, pair_sq_distances
from envs.corridor import Corridor

__all__ = [
    "REWARD_TERMS",
    "RewardConfig",
    "GAP_MODES",
    "REST_CLEARANCE",
    "REST_LENGTHS",
    "WALL_MARGIN_RADII",
    "damper",
    "free_width",
    "gap",
    "pair_weights",
    "team_width_gap",
    "template_width",
    "progress",
    "rest_lengths",
    "smooth",
    "spring",
    "weighted_sum",
    "wall_margin",
    "within_goal",
]

REST_LENGTHS = ("template", "width")
GAP_MODES = ("outermost", "team_width")
REST_CLEARANCE = 0.05  # m between two robots' surfaces at the closest rest length ("width")
WALL_MARGIN_RADII = 2.0
"""Where a team uses the free width: the outermost robots' centres ``WALL_MARGIN_RADII · r``
from each wall (``2r``, one robot radius of clearance from the wall's surface). It is both the
gap-use reward's target (:func:`gap`) and the margin of CFI's usable width
``τ = w − 2·wall_margin(r) = w − 4r`` (docs/definitions.md §4, §6): the paper sets τ to the
corridor width less "twice the robot's width"."""


def wall_margin(radius: float) -> float:
    """The centre distance from a wall at which the outermost robots use the free width
    (:data:`WALL_MARGIN_RADII` robot radii)."""
    return WALL_MARGIN_RADII * radius


REWARD_TERMS = (
    "progress",
    "goal",
    "robot_collision",
    "wall_collision",
    "gap",
    "spring",
    "damper",
    "smooth",
)


@dataclass
class RewardConfig:
    """Weights of the reward terms (docs/definitions.md §4). Terms are computed with their
    natural sign (penalties negative) and multiplied by these non-negative weights.

    ``spring`` and ``damper`` weigh ``adapt_weight·alpha`` and ``adapt_weight·(1 − alpha)``:
    the default (3, 2/3) is the authors' spring 2, damper 1. ``alpha = 1`` is BL (spring only),
    ``adapt_weight = 0`` drops R_adapt (DGNN's classic rewards, with ``gap = 0``).
    """

    progress: float = 4.0
    goal: float = 10.0
    robot_collision: float = 1.5
    wall_collision: float = 0.5
    gap: float = 2.0
    adapt_weight: float = 3.0
    alpha: float = 2.0 / 3.0
    # Weight of the smoothness term (an acceleration penalty, not in the paper's eq. 2).
    smooth: float = 0.0
    pairs: str = "all"  # "all" robot pairs (paper) or template neighbour "edges" (authors' code)
    # The spring's rest lengths d_ij: the template's ("template", the paper's eq. 2), or the
    # template scaled to the usable width where the team is ("width", :func:`rest_lengths`).
    rest_lengths: str = "template"
    # What gap use scores: the two outermost robots' wall distances ("outermost", the authors'
    # code), or the team's width against CFI's target min(W*, w − 4r), for every robot and
    # step ("team_width", :func:`team_width_gap`).
    gap_mode: str = "outermost"
    # The clearance (m) from the wall's surface the outermost robots aim for; None: CFI's,
    # ``wall_margin(r) − r`` (one radius, their centres 2r from the wall). Policies trained
    # before the two agreed stored 0.1.
    gap_target: float | None = None
    goal_radius: float = 0.2

    def __post_init__(self) -> None:
        for f in (
            "progress",
            "goal",
            "robot_collision",
            "wall_collision",
            "gap",
            "adapt_weight",
            "smooth",
        ):
            v = getattr(self, f)
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"reward weight {f} must be finite and >= 0, got {v!r}")
        if not 0.0 <= self.alpha <= 1.0:
            raise ValueError(f"alpha must be in [0, 1], got {self.alpha!r}")
        if self.pairs not in ("all", "edges"):
            raise ValueError(f"pairs must be 'all' or 'edges', got {self.pairs!r}")
        if self.gap_target is not None and not (
            math.isfinite(self.gap_target) and self.gap_target >= 0
        ):
            raise ValueError(f"gap_target must be >= 0 or null, got {self.gap_target!r}")
        if self.rest_lengths not in REST_LENGTHS:
            raise ValueError(
                f"rest_lengths must be one of {list(REST_LENGTHS)}, got {self.rest_lengths!r}"
            )
        if self.gap_mode not in GAP_MODES:
            raise ValueError(f"gap_mode must be one of {list(GAP_MODES)}, got {self.gap_mode!r}")
        if self.goal_radius <= 0:
            raise ValueError(f"goal_radius must be > 0, got {self.goal_radius!r}")

    def gap_centre(self, radius: float) -> float:
        """The centre distance from the wall the gap-use term aims the outermost robots at:
        :func:`wall_margin` unless ``gap_target`` sets the clearance."""
        return wall_margin(radius) if self.gap_target is None else radius + self.gap_target

    def weights(self) -> dict[str, float]:
        """The weight of each term of :data:`REWARD_TERMS`."""
        return {
            "progress": self.progress,
            "goal": self.goal,
            "robot_collision": self.robot_collision,
            "wall_collision": self.wall_collision,
            "gap": self.gap,
            "spring": self.adapt_weight * self.alpha,
            "damper": self.adapt_weight * (1.0 - self.alpha),
            "smooth": self.smooth,
        }


def free_width(
    corridor: Corridor, position: Tensor, projected: tuple[Tensor, ...] | None = None
) -> tuple[Tensor, Tensor]:
    """The corridor's free width where the team is and its lateral axis at the team centroid.

    Args:
        corridor: ``E`` corridors, one per episode.
        position: ``[E, T, n, 2]``.
        projected: ``corridor.project`` of the positions (``[E, T·n]`` each), if already
            taken.

    Returns:
        ``(w [E, T], lateral [E, T, 2])``: ``w`` the narrowest free width over the team's
        extent along the corridor (the robots inside it, and every width vertex between the
        rearmost and the foremost of them); the world width while no robot is inside.
    """
    E, T, n, _ = position.shape
    if projected is None:
        projected = corridor.project(position.reshape(E, T * n, 2))
    s, width, _, inside = projected
    s, width, inside = (v.reshape(E, T, n) for v in (s, width, inside))
    big = torch.finfo(s.dtype).max
    w = torch.where(inside, width, torch.full_like(width, big)).amin(-1)  # [E, T]
    lo = torch.where(inside, s, torch.full_like(s, big)).amin(-1)
    hi = torch.where(inside, s, torch.full_like(s, -big)).amax(-1)
    seg = (corridor.centreline[:, 1:] - corridor.centreline[:, :-1]).norm(dim=-1)
    vertex_s = torch.cat([seg.new_zeros(E, 1), seg.cumsum(-1)], -1)  # [E, K]
    between = (vertex_s[:, None] >= lo[..., None]) & (vertex_s[:, None] <= hi[..., None])
    widths = corridor.widths[:, None].expand(E, T, -1)
    w = torch.minimum(w, torch.where(between, widths, torch.full_like(widths, big)).amin(-1))
    world = (corridor.world[:, 1] - corridor.world[:, 0])[:, None].expand(E, T)
    w = torch.where(inside.any(-1), w, world)
    _, _, lateral, _ = corridor.project(position.mean(-2))  # [E, T, 2]
    return w, lateral


def team_width_gap(position: Tensor, lateral: Tensor, usable: Tensor, width: float) -> Tensor:
    """``−|W − T|`` ``[n, B]`` (the same for every robot of a team) for positions ``[2, n, B]``:
    ``W`` the team's extent along its ``lateral`` axis ``[2, B]``, ``T = min(width, usable)``
    the target CFI scores (``width`` the template's ``W*``, ``usable`` ``[B]`` the free width
    less the wall margins)."""
    lat = dot(position, lateral.unsqueeze(1))  # [n, B]
    team = lat.amax(0) - lat.amin(0)
    miss = (team - usable.clamp(max=width)).abs_().neg_()
    return miss.expand(position.shape[1], -1).clone()


def template_width(template: Tensor) -> float:
    """``W*``: the template's extent (centre to centre) across the direction of travel (the
    team frame's x axis, docs/definitions.md §3)."""
    return float(template[:, 0].max() - template[:, 0].min())


def rest_lengths(offsets: Tensor, usable: Tensor, spacing: float) -> Tensor:
    """``[n, n, B]`` the spring's rest lengths for a team whose usable width is ``usable``
    ``[B]`` (``rest_lengths="width"``): the template ``offsets`` ``[n, 2]`` (team frame, x
    across the direction of travel) scaled so that its width ``W*`` is
    ``T = min(W*, usable)``, the team width CFI asks for.

    The scale is uniform (the shape is kept) down to ``s_min``, at which the template's
    closest pair is ``spacing`` apart; below it only the across axis narrows further (to
    ``T/W*``, the along axis stays at ``s_min``); no pair's rest length is below ``spacing``.
    """
    dx = offsets[:, None, 0] - offsets[None, :, 0]  # [n, n]
    dy = offsets[:, None, 1] - offsets[None, :, 1]
    d = torch.hypot(dx, dy)
    off_diag = ~torch.eye(offsets.shape[0], dtype=torch.bool, device=offsets.device)
    width = template_width(offsets)
    s_min = min(1.0, spacing / float(d[off_diag].min()))
    across = (usable / max(width, 1e-9)).clamp(max=1.0)  # [B]
    along = across.clamp(min=s_min)
    rest = torch.hypot(dx[..., None] * across, dy[..., None] * along)  # [n, n, B]
    return torch.where(off_diag[..., None], rest.clamp_min(spacing), rest)


def pair_weights(pair_mask: Tensor, num_envs: int, device: torch.device) -> Tensor:
    """``[n, n, B]`` the weight of pair ``(i, j)`` in robot ``i``'s spring and damper terms:
    ``1 / (i's pairs)`` on the pairs of ``pair_mask`` ``[n, n]`` (bool), so that each term is
    a mean over the robot's pairs."""
    n = pair_mask.shape[0]
    w = pair_mask.float() / pair_mask.sum(-1, keepdim=True).clamp_min(1)
    return w.to(device)[:, :, None].expand(n, n, num_envs).contiguous()


def progress(velocity: Tensor, to_target: Tensor) -> Tensor:
    """``[n, B]`` speed along the unit vectors ``to_target`` ``[2, n, B]`` towards each robot's
    target point, for velocities ``[2, n, B]``."""
    return dot(velocity, to_target)


def within_goal(position: Tensor, goal: Tensor, goal_radius: float) -> Tensor:
    """``[n, B]`` robots at ``position`` ``[2, n, B]`` within ``goal_radius`` of their ``goal``
    ``[2, n, B]``."""
    to_goal = goal - position
    return dot(to_goal, to_goal) <= goal_radius**2


def gap(
    position: Tensor, wall_dist: Tensor, travel_dir: Tensor, in_corridor: Tensor, target: float
) -> Tensor:
    """``−|d_i − target|`` ``[n, B]`` for the two outermost robots while they are in the
    corridor, zero for the others.

    Outermost is along the lateral axis, the normal of the team's mean travel direction at its
    waypoints (the x axis in a straight corridor).

    Args:
        position: ``[2, n, B]``.
        wall_dist: ``d_i``, each robot's centre distance to the nearest wall ``[n, B]``.
        travel_dir: the travel direction at each robot's waypoint ``[2, n, B]``.
        in_corridor: robots past the entry and not yet past the exit ``[n, B]`` (bool).
        target: the centre distance the outermost robots aim for
            (:meth:`RewardConfig.gap_centre`).
    """
    heading = travel_dir.sum(dim=1)  # [2, B]; only its direction matters
    lat = heading[1] * position[0] - heading[0] * position[1]  # right-hand lateral coordinate
    outer = (lat == lat.amax(0)) | (lat == lat.amin(0))
    return (wall_dist - target).abs_().neg_().mul_(outer & in_corridor)


def spring(pair_d2: Tensor, desired: Tensor, weights: Tensor) -> Tensor:
    """``−Σ_j w_ij·|‖p_i − p_j‖ − d_ij|`` ``[n, B]`` for squared pair distances ``pair_d2``, the
    template's distances ``desired`` and the pair weights ``weights`` (all ``[n, n, B]``)."""
    return (pair_d2.sqrt() - desired).abs_().mul_(weights).sum(dim=1).neg_()


def damper(velocity: Tensor, weights: Tensor) -> Tensor:
    """``−Σ_j w_ij·‖v_i − v_j‖`` ``[n, B]`` for velocities ``[2, n, B]`` and pair weights
    ``[n, n, B]``."""
    return pair_sq_distances(velocity).add_(1e-12).sqrt_().mul_(weights).sum(dim=1).neg_()


def smooth(velocity: Tensor, previous: Tensor, max_dv: float) -> Tensor:
    """``−‖v_t − v_{t−1}‖ / (a_max·dt)`` ``[n, B]`` for the velocities ``[2, n, B]`` after and
    before the step: 0 for a robot that keeps its velocity, −1 for one that changes it as fast
    as its drive allows (``max_dv = a_max·dt``)."""
    # sqrt(dx² + dy²) elementwise: torch's norm over the leading (outermost) dim of the
    # [2, n, B] layout reduces with a strided kernel 20-25× slower (5 ms of a 31 ms step at 1,024
    # sub-envs); the two agree to 1 ulp (torch's norm itself differs by layout).
    dx, dy = (velocity - previous).unbind(0)
    return torch.addcmul(dx * dx, dy, dy).sqrt_().div_(max_dv).neg_()


def weighted_sum(terms: dict[str, Tensor], weights: dict[str, float]) -> Tensor:
    """``[n, B]`` ``Σ weight·term`` over the terms of ``weights`` (:meth:`RewardConfig.weights`,
    zero weights left out) from ``terms`` (``[n, B]`` each)."""
    reward = torch.zeros_like(next(iter(terms.values())))
    for name, weight in weights.items():
        reward.add_(terms[name], alpha=weight)
    return reward
