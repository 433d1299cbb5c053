"""Learning from a teacher (``train.teacher``): a scripted controller of
:data:`envs.heuristics.SCRIPTED` (the reference) labels states with its command, and the policy
learns from the labels in two ways, both optional and both on the training split only:

- **cloning before PPO** (``train.teacher_frames`` > 0): the teacher drives episodes of every
  task, executed as the policy will be (:meth:`~afor_trl.config.Config.executed`: with the
  braking layer of the default recipe), on seeds of their own (the ``teacher`` split), and
  the actor is fitted to its commands by maximum likelihood for ``train.teacher_epochs``
  epochs (:func:`clone_teacher`);
- **an imitation term during PPO** (``train.teacher_coef`` > 0): the training envs label the
  states the policy itself visits, and every PPO step adds the weighted
  :func:`imitation_loss` (:func:`teacher_weight`), as DAgger relabels the learner's states.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from torch import nn

from afor_trl.config import Config, TrainConfig
from afor_trl.env import TEACHER_KEY
from afor_trl.evaluation import make_env, split_seed

__all__ = [
    "clone_teacher",
    "imitation_loss",
    "teacher_nll",
    "teacher_rollouts",
    "teacher_weight",
]

log = logging.getLogger(__name__)


def _teacher_dist(actor: nn.Module, minibatch: TensorDictBase):
    """``actor``'s action distribution on ``minibatch``'s observations and the teacher's
    command at :data:`TEACHER_KEY`."""
    if TEACHER_KEY not in minibatch.keys(include_nested=True):
        raise KeyError(
            f"the minibatch holds no {TEACHER_KEY}: build the training env with a teacher "
            "(train.teacher) to train with an imitation term"
        )
    return actor.get_dist(minibatch.copy()), minibatch.get(TEACHER_KEY)


def _squared_gap(action: torch.Tensor, target: torch.Tensor, v_max: float) -> torch.Tensor:
    return ((action - target) / v_max).pow(2).sum(-1).mean()


def _nll(dist, target: torch.Tensor, v_max: float) -> torch.Tensor:
    bound = (1 - 1e-3) * v_max
    return -dist.log_prob(target.clamp(-bound, bound)).mean()


def imitation_loss(actor: nn.Module, minibatch: TensorDictBase, v_max: float) -> torch.Tensor:
    """The mean over robots and steps of ``‖(ā − a*) / v_max‖²``: ``ā`` the deterministic
    action of ``actor`` (a probabilistic actor, as the loss module holds it) on
    ``minibatch``'s observations, ``a*`` the teacher's command at :data:`TEACHER_KEY`."""
    dist, target = _teacher_dist(actor, minibatch)
    return _squared_gap(dist.deterministic_sample, target, v_max)


def teacher_nll(actor: nn.Module, minibatch: TensorDictBase, v_max: float) -> torch.Tensor:
    """The mean over robots and steps of ``−log π(a* | s)``: the teacher's command ``a*`` at
    :data:`TEACHER_KEY` (kept 0.1 % inside the action box, where the TanhNormal's density is
    finite) under ``actor``'s distribution. Unlike :func:`imitation_loss` it fits the
    policy's spread too, so that a cloned policy explores around the teacher's commands."""
    return _nll(*_teacher_dist(actor, minibatch), v_max)


def teacher_weight(tc: TrainConfig, iteration: int) -> float:
    """The imitation term's weight at (0-based) PPO ``iteration`` of ``tc.iterations``:
    ``tc.teacher_coef``, falling linearly to 0 at ``tc.teacher_until`` of the run (constant
    without it); 0 without ``tc.teacher``."""
    if tc.teacher is None:
        return 0.0
    if tc.teacher_until is None:
        return tc.teacher_coef
    return tc.teacher_coef * max(0.0, 1 - iteration / (tc.teacher_until * tc.iterations))


def teacher_rollouts(config: Config) -> list[TensorDictBase]:
    """Per task of ``config``, ``train.teacher_frames / len(tasks)`` team-steps (rounded up to
    whole steps of ``train.num_envs / len(tasks)`` sub-envs) driven by ``train.teacher``,
    executed as the policy is (:meth:`Config.executed`), on the ``teacher`` split's seeds:
    flat TensorDicts of the actor's inputs and the teacher's command at :data:`TEACHER_KEY`.
    Finished sub-envs start new episodes."""
    tc, executed = config.train, config.executed()
    share = len(config.tasks)
    num_envs = max(1, tc.num_envs // share)
    steps = -(-tc.teacher_frames // (share * num_envs))
    data = []
    for k, (formation, n) in enumerate(config.tasks):
        env = make_env(
            executed,
            num_envs,
            split_seed("teacher", config.seed, k),
            formation=formation,
            n_robots=n,
            teacher=tc.teacher,
        )
        keys = [("agents", "observation"), ("agents", "position"), TEACHER_KEY]
        td, frames = env.reset(), []
        for _ in range(steps):
            frames.append(td.select(*keys).clone())
            td["agents", "action"] = td.get(TEACHER_KEY)
            _, td = env.step_and_maybe_reset(td)
        data.append(torch.stack(frames).reshape(-1))
    return data


def clone_teacher(
    actor: nn.Module, data: Sequence[TensorDictBase], tc: TrainConfig, v_max: float
) -> list[float]:
    """Fits ``actor`` to the teacher's commands of ``data`` (one flat TensorDict per task,
    :func:`teacher_rollouts`) by maximum likelihood (:func:`teacher_nll`): ``tc.teacher_epochs``
    epochs of Adam at ``tc.lr``, each step on the mean of one minibatch per task of
    ``tc.minibatch_size / len(data)`` team-steps, every frame once per epoch. Returns each
    epoch's mean :func:`imitation_loss` (the deterministic action's squared gap), of the
    minibatches as each step met them."""
    optimizer = torch.optim.Adam(actor.parameters(), lr=tc.lr)
    size = max(1, tc.minibatch_size // len(data))
    steps = max(1, min(len(d) for d in data) // size)
    losses = []
    for epoch in range(tc.teacher_epochs):
        orders = [torch.randperm(len(d), device=d.device) for d in data]
        total = 0.0
        for i in range(steps):
            batches = [
                d[order[i * size : (i + 1) * size]] for d, order in zip(data, orders, strict=True)
            ]
            labelled = [_teacher_dist(actor, b) for b in batches]  # one forward each
            loss = sum(_nll(dist, target, v_max) for dist, target in labelled) / len(batches)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            with torch.no_grad():
                gaps = [_squared_gap(d.deterministic_sample, t, v_max) for d, t in labelled]
                total += sum(gaps).item() / len(batches)
        losses.append(total / steps)
        log.info("teacher cloning, epoch %d: imitation loss %.4f", epoch + 1, losses[-1])
    return losses
