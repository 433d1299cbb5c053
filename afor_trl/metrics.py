"""Episode metrics of SPEC §6 on ``CorridorFormationEnv`` data, and the evaluation rollout.

- SR: the fraction of robots that reach their goal within the episode with no collision event
  (robot–robot or robot–wall) in it; team success: every robot of the episode succeeds.
- formation error: ``mean_{i<j} |d_ij − ‖p_i − p_j‖|`` per step, ``d_ij`` from the template.

Data are TensorDicts shaped ``[B, T]`` (sub-env, time) as the collector and ``env.rollout``
return them, with the per-robot flags at ``("next", "agents", "info", flag)`` ``[B, T, n, 1]``.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

__all__ = ["SuccessTracker", "episode_metrics", "evaluate", "formation_error"]

COLLISION_FLAGS = ("robot_collision_event", "wall_collision_event")


def _flag(data: TensorDictBase, name: str) -> Tensor:
    """``[B, T, n]`` bool robot flag of each transition."""
    return data.get(("next", "agents", "info", name)).squeeze(-1)


def _collided(data: TensorDictBase) -> Tensor:
    """``[B, T, n]`` bool: robot had a collision event in the transition."""
    return _flag(data, COLLISION_FLAGS[0]) | _flag(data, COLLISION_FLAGS[1])


class SuccessTracker:
    """Per-robot success of the training episodes that end in each collector batch.

    An episode spans several batches, so each robot's "collided so far" flag is carried from
    one batch to the next (and saved in checkpoints, see :attr:`collided`).

    Args:
        num_envs: sub-envs ``B`` of the collector's env.
        n_robots: team size ``n``.
        device: where the flags live.
    """

    def __init__(self, num_envs: int, n_robots: int, device: torch.device | str) -> None:
        self.collided = torch.zeros(num_envs, n_robots, dtype=torch.bool, device=device)

    def update(self, batch: TensorDictBase) -> Tensor:
        """Consumes a ``[B, T]`` batch; returns ``[E, n]`` bool, the success of each robot in
        each of the ``E`` episodes that ended in the batch (in order of their last step)."""
        collided_at, at_goal = _collided(batch), _flag(batch, "at_goal")
        done = batch.get(("next", "done")).squeeze(-1)  # [B, T]
        collided, successes = self.collided, []
        for t in range(batch.shape[1]):
            collided = collided | collided_at[:, t]
            ended = done[:, t]
            successes.append((at_goal[:, t] & ~collided)[ended])
            collided = collided & ~ended.unsqueeze(-1)
        self.collided = collided
        return torch.cat(successes)


def formation_error(position: Tensor, desired: Tensor) -> Tensor:
    """``mean_{i<j} |d_ij − ‖p_i − p_j‖|`` of ``position`` ``[..., n, 2]`` against the template
    distances ``desired`` ``[n, n]``; returns ``[...]``."""
    n = position.shape[-2]
    i, j = torch.triu_indices(n, n, offset=1, device=position.device)
    distance = (position[..., i, :] - position[..., j, :]).norm(dim=-1)
    return (desired[i, j] - distance).abs().mean(-1)


def episode_metrics(rollout: TensorDictBase, desired: Tensor) -> dict[str, float]:
    """Metrics of the first episode of each sub-env of a ``[B, T]`` rollout in which every
    sub-env ends at least one episode (``T`` ≥ the env's ``max_steps``).

    Args:
        rollout: ``env.rollout(max_steps, policy, break_when_any_done=False)``.
        desired: ``[n, n]`` template distances ``d_ij``.

    Returns:
        ``sr``, ``team_success``, ``formation_error`` (mean over the episodes' steps),
        ``return`` (per robot, mean over robots and episodes) and ``episode_steps``.
    """
    done = rollout.get(("next", "done")).squeeze(-1)  # [B, T]
    if not done.any(-1).all():
        raise ValueError("every sub-env of the rollout must end an episode; roll out longer")
    # Steps up to and including each sub-env's first done.
    in_episode = (done.cumsum(-1) - done.long()) == 0  # [B, T]
    last = done.long().argmax(-1)  # [B]
    envs = torch.arange(done.shape[0], device=done.device)
    at_goal = _flag(rollout, "at_goal")[envs, last]  # [B, n]
    collided = (_collided(rollout) & in_episode.unsqueeze(-1)).any(1)  # [B, n]
    success = at_goal & ~collided
    steps = in_episode.float()
    error = formation_error(rollout.get(("next", "agents", "position")), desired)  # [B, T]
    reward = rollout.get(("next", "agents", "reward")).squeeze(-1)  # [B, T, n]
    return {
        "sr": success.float().mean().item(),
        "team_success": success.all(-1).float().mean().item(),
        "formation_error": ((error * steps).sum() / steps.sum()).item(),
        "return": (reward * steps.unsqueeze(-1)).sum(1).mean().item(),
        "episode_steps": steps.sum(-1).mean().item(),
    }


@torch.no_grad()
def evaluate(
    env: EnvBase,
    policy: Callable[[TensorDictBase], TensorDictBase],
    max_steps: int,
    desired: Tensor,
    seed: int,
) -> dict[str, float]:
    """One episode per sub-env of ``env`` with the deterministic policy (the mode of its
    distribution), from episodes fixed by ``seed``, so that evaluations are comparable across
    training. Draws nothing from the global torch RNG (training's stream is left as it is).

    Returns:
        :func:`episode_metrics` of the rollout.
    """
    env.set_seed(seed)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(max_steps, policy, break_when_any_done=False)
    return episode_metrics(rollout, desired)
