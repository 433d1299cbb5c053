"""Reward terms of the corridor-formation task (docs/definitions.md §4) and their weights.

Every term is computed per robot with its natural sign (penalties negative) in the simulator's
layout (:mod:`envs.batched`, ``[n, B]``), and the reward is the sum of the terms weighted by
:class:`RewardConfig`. The task's reward hook
(``CorridorFormationSim._compute_rewards`` in :mod:`envs.scenario`) assembles them in
:data:`REWARD_TERMS` order:

- ``progress``: speed towards the robot's current target point (its waypoint or gate);
- ``goal``: 1 on the step a robot first comes within ``goal_radius`` of its goal;
- ``robot_collision`` / ``wall_collision``: −1 for a move blocked by a teammate / a wall;
- ``gap``: ``−|d_i − (radius + gap_target)|`` for the two outermost robots in the corridor,
  ``d_i`` the wall distance (:func:`gap`);
- ``spring``: minus the mean deviation of the robot's pair distances from the template's
  (:func:`spring`);
- ``damper``: minus the mean relative speed of the robot's pairs (:func:`damper`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from envs.batched import dot, pair_sq_distances

__all__ = [
    "REWARD_TERMS",
    "RewardConfig",
    "damper",
    "gap",
    "pair_weights",
    "progress",
    "spring",
    "weighted_sum",
    "within_goal",
]

REWARD_TERMS = (
    "progress",
    "goal",
    "robot_collision",
    "wall_collision",
    "gap",
    "spring",
    "damper",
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
    pairs: str = "all"  # "all" robot pairs (paper) or template neighbour "edges" (authors' code)
    gap_target: float = 0.1  # outermost robots aim for this clearance from the wall (surface)
    goal_radius: float = 0.2

    def __post_init__(self) -> None:
        for f in ("progress", "goal", "robot_collision", "wall_collision", "gap", "adapt_weight"):
            v = getattr(self, f)
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"reward weight {f} must be finite and >= 0, got {v!r}")
        if not 0.0 <= self.alpha <= 1.0:
            raise ValueError(f"alpha must be in [0, 1], got {self.alpha!r}")
        if self.pairs not in ("all", "edges"):
            raise ValueError(f"pairs must be 'all' or 'edges', got {self.pairs!r}")
        if self.goal_radius <= 0:
            raise ValueError(f"goal_radius must be > 0, got {self.goal_radius!r}")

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
        }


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
        target: the centre distance the outermost robots aim for (``radius + gap_target``).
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


def weighted_sum(terms: dict[str, Tensor], weights: dict[str, float]) -> Tensor:
    """``[n, B]`` ``Σ weight·term`` over the terms of ``weights`` (:meth:`RewardConfig.weights`,
    zero weights left out) from ``terms`` (``[n, B]`` each)."""
    reward = torch.zeros_like(next(iter(terms.values())))
    for name, weight in weights.items():
        reward.add_(terms[name], alpha=weight)
    return reward
