"""Small ops on the simulator's internal layout: components first, sub-envs innermost.

Inside the simulator a vector quantity of every robot is ``[2, n, B]`` (``x`` and ``y`` planes,
robots, sub-envs), a scalar one ``[n, B]`` and a pairwise one ``[n, n, B]``: every batched op is
then a contiguous loop over the ``B`` sub-envs. The public attributes of
:class:`~envs.scenario.CorridorFormationSim` are ``[B, n, ...]`` views of these tensors.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["SELF_PAIR", "clip_scale", "dot", "pair_sq_distances", "self_pair_offset"]

# Squared-distance offset on a robot's pair with itself, so that a robot is never its own
# nearest teammate nor clashes with itself (1000 m, beyond any world).
SELF_PAIR = 1e6


def dot(a: Tensor, b: Tensor) -> Tensor:
    """Dot product over the leading component axis: ``[2, ...] · [2, ...] -> [...]``."""
    return (a * b).sum(dim=0)


def clip_scale(v: Tensor, limit: float) -> Tensor:
    """``min(1, limit / |v|)`` ``[...]`` for vectors ``v`` ``[2, ...]``: the factor that clips
    ``v`` to norm ``limit``."""
    return dot(v, v).clamp_min_(limit * limit).rsqrt_().mul_(limit)


def pair_sq_distances(p: Tensor) -> Tensor:
    """``[n, n, B]`` squared distances between the robots at ``p`` ``[2, n, B]``."""
    diff = p.unsqueeze(2) - p.unsqueeze(1)
    diff.mul_(diff)
    return diff[0] + diff[1]


def self_pair_offset(n: int, num_envs: int, device: torch.device) -> Tensor:
    """``[n, n, B]`` :data:`SELF_PAIR` on the diagonal, zero elsewhere: added to pairwise
    squared distances to leave each robot's pair with itself out of minima."""
    eye = torch.eye(n, device=device) * SELF_PAIR
    return eye[:, :, None].expand(n, n, num_envs).contiguous()
