"""PPO over every robot of a team, and over every task of a run (docs/definitions.md §5;
paper eq. 3): the clipped loss with a per-robot GAE, the optimiser and its LR schedule, and the
epochs of minibatch updates with their KL stop.

Nothing here depends on the corridor env: any TorchRL multi-agent env whose group ``"agents"``
holds per-robot rewards and values trains with these pieces (``notebooks/vmas_reuse.ipynb``
runs them on VMAS' navigation scenario).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.data import ReplayBuffer
from torchrl.modules import ProbabilisticActor
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from afor_trl.config import Schedule, TrainConfig
from afor_trl.env import TEACHER_KEY
from afor_trl.imitation import imitation_loss
from afor_trl.modules import shared_trunk_of, single_pass_loss_networks

__all__ = [
    "LOSS_METRICS",
    "LOSS_TERMS",
    "TrainingDiverged",
    "add_advantages",
    "approx_kl",
    "expand_done_to_agents",
    "loss_inputs",
    "make_loss_module",
    "make_optimizer",
    "make_scheduler",
    "mean_over_tasks",
    "optimizer_step",
    "ppo_update",
]

# The terms ClipPPOLoss returns apart and the imitation term ppo_update adds (each already
# weighted by its coefficient; the imitation term is 0 without a teacher).
LOSS_TERMS = ("loss_objective", "loss_critic", "loss_entropy", "loss_imitation")
# Loss outputs → metric names of afor_trl.run_log.METRICS.
LOSS_METRICS = {
    "loss_objective": "loss/objective",
    "loss_critic": "loss/critic",
    "loss_entropy": "loss/entropy",
    "loss_imitation": "loss/imitation",
    "entropy": "policy/entropy",
    "kl_approx": "policy/kl_approx",
    "clip_fraction": "policy/clip_fraction",
    "explained_variance": "value/explained_variance",
}


class TrainingDiverged(RuntimeError):
    """A loss or gradient turned non-finite: the run stops without taking that step, and its
    checkpoints keep the last good state."""


def make_scheduler(
    optimizer: torch.optim.Optimizer, schedule: Schedule, iterations: int
) -> torch.optim.lr_scheduler.LRScheduler:
    """An LR scheduler stepped once per iteration, over ``iterations`` iterations."""
    if schedule is Schedule.linear:
        return torch.optim.lr_scheduler.LinearLR(
            optimizer, start_factor=1.0, end_factor=0.0, total_iters=iterations
        )
    if schedule is Schedule.cosine:
        return torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=iterations)
    return torch.optim.lr_scheduler.ConstantLR(optimizer, factor=1.0, total_iters=0)


def make_loss_module(actor: ProbabilisticActor, critic: nn.Module, tc: TrainConfig) -> ClipPPOLoss:
    """Clipped PPO over every robot (paper eq. 3) with a per-robot GAE, on the group's keys.

    When actor and critic share their trunk (``model.shared_trunk=true``), the loss gets
    :func:`~afor_trl.modules.single_pass_loss_networks`, so that each minibatch runs the trunk
    once, and its value estimator (``loss_module.value_estimator``, used by
    :func:`add_advantages`) is a GAE on the full ``critic``: the value head alone needs the
    embedding, which rollouts do not hold."""
    loss_actor, loss_critic = (
        single_pass_loss_networks(actor, critic)
        if shared_trunk_of(actor, critic) is not None
        else (actor, critic)
    )
    loss_module = ClipPPOLoss(
        actor_network=loss_actor,
        critic_network=loss_critic,
        clip_epsilon=tc.clip_epsilon,
        entropy_coeff=tc.entropy_coef,
        critic_coeff=tc.critic_coef,
        separate_losses=tc.separate_losses,
        normalize_advantage=tc.normalize_advantage,
        # Advantages [minibatch, n, 1] are standardised with one mean and std over robots and
        # steps, since the robots share one policy. Naming the trailing size-1 dim leaves that
        # reduction as it is and tells ClipPPOLoss the multi-agent layout is intended.
        normalize_advantage_exclude_dims=(-1,),
        # The networks' own parameters, where the functional default swaps a copy of their
        # TensorDict into the modules on every call: the same losses, gradients and parameter
        # order for the optimiser (tested), 0.6 ms less per update. (Unlike the functional
        # mode, it would not detach parameters that a two-pass critic shares with the actor
        # under separate_losses; the single-pass critic is the value head, which shares none,
        # on the embedding that separate_losses detaches.)
        functional=False,
    )
    loss_module.set_keys(
        reward=("agents", "reward"),
        action=("agents", "action"),
        value=("agents", "state_value"),
        done=("agents", "done"),
        terminated=("agents", "terminated"),
        sample_log_prob=actor.log_prob_keys[0],
    )
    # GAE on the full critic, with the module's own parameters: they are the tensors that
    # loss_module.parameters() (and so the optimiser) holds. Without vmap it calls the critic
    # on the states and on the next states in turn: the same values (the modules are
    # vmap-safe, and tested so), 0.07 s -> 0.045 s per 6,000-frame batch.
    estimator = GAE(gamma=tc.gamma, lmbda=tc.lmbda, value_network=critic, deactivate_vmap=True)
    keys = loss_module.tensor_keys
    estimator.set_keys(
        advantage=keys.advantage,
        value_target=keys.value_target,
        value=keys.value,
        reward=keys.reward,
        done=keys.done,
        terminated=keys.terminated,
    )
    # Through the property's setter: for a Module value, nn.Module.__setattr__ would register it
    # as a submodule and leave the property returning the default estimator.
    ClipPPOLoss.value_estimator.fset(loss_module, estimator)
    return loss_module


def make_optimizer(loss_module: ClipPPOLoss, tc: TrainConfig) -> torch.optim.Adam:
    """Adam over the loss module's parameters (actor and critic, each once), with torch's fused
    kernel: one call per step for all the tensors, where the default runs several small ops on
    each of them (26 for an AFOR pair)."""
    return torch.optim.Adam(loss_module.parameters(), lr=tc.lr, fused=True)


def optimizer_step(
    loss_td: TensorDictBase | Sequence[TensorDictBase],
    loss_module: ClipPPOLoss,
    optimizer: torch.optim.Optimizer,
    max_grad_norm: float,
) -> torch.Tensor:
    """One step on the sum of a minibatch's PPO losses (the :data:`LOSS_TERMS` it holds), with
    the gradient clipped to ``max_grad_norm``; returns the norm before clipping. Given several
    minibatches' losses (one per task of a run), it steps on the mean of their sums."""
    if isinstance(loss_td, TensorDictBase):
        _total(loss_td).backward()
    else:
        (sum(_total(td) for td in loss_td) / len(loss_td)).backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(loss_module.parameters(), max_grad_norm)
    if not torch.isfinite(grad_norm):  # a non-finite loss gives a non-finite gradient too
        optimizer.zero_grad()
        terms = [loss_td] if isinstance(loss_td, TensorDictBase) else list(loss_td)
        bad = sorted({k for td in terms for k in _terms(td) if not torch.isfinite(td[k]).all()})
        raise TrainingDiverged(
            f"the gradient norm is {grad_norm.item()}"
            + (f" (non-finite {', '.join(bad)})" if bad else "")
            + "; the step was not taken"
        )
    optimizer.step()
    optimizer.zero_grad()
    return grad_norm


def _terms(loss_td: TensorDictBase) -> list[str]:
    """The :data:`LOSS_TERMS` of ``loss_td`` (ClipPPOLoss's own output lacks the imitation
    term, which :func:`ppo_update` adds)."""
    return [key for key in LOSS_TERMS if key in loss_td.keys()]


def _total(loss_td: TensorDictBase) -> torch.Tensor:
    return sum(loss_td[key] for key in _terms(loss_td))


def expand_done_to_agents(batch: TensorDictBase, n_robots: int) -> None:
    """Copies the root ``("next", "done" | "terminated")`` ``[B, T, 1]`` to every robot,
    ``("next", "agents", ...)`` ``[B, T, n, 1]``, where the per-robot GAE reads them. Truncation
    stays out of ``terminated``, so GAE bootstraps from the value of a truncated episode's last
    state."""
    for key in ("done", "terminated"):
        flag = batch.get(("next", key))
        batch.set(("next", "agents", key), flag.unsqueeze(-2).expand(*batch.shape, n_robots, 1))


def add_advantages(batch: TensorDictBase, loss_module: ClipPPOLoss, n_robots: int) -> None:
    """GAE over the ``[B, T]`` batch, per robot: writes the advantage and value target (the
    keys of ``loss_module.tensor_keys``) with the critic's current parameters."""
    expand_done_to_agents(batch, n_robots)
    with torch.no_grad():
        loss_module.value_estimator(batch)


def loss_inputs(batch: TensorDictBase, loss_module: ClipPPOLoss) -> TensorDictBase:
    """The entries of ``batch`` that ``loss_module`` reads once the advantages are in (the
    networks' inputs, the action and its log-probability, the advantage and value target): a
    minibatch drawn from them costs one index per entry, where the whole batch holds about
    seven times as many (next states, reward terms, done flags)."""
    keys = loss_module.tensor_keys
    wanted = [
        *loss_module.actor_network.in_keys,
        *loss_module.critic_network.in_keys,
        keys.action,
        keys.sample_log_prob,
        keys.advantage,
        keys.value_target,
        TEACHER_KEY,  # where the env labels its states (train.teacher)
    ]
    if loss_module.clip_value is not None:  # the clipped value loss reads the rollout's values
        wanted.append(keys.value)
    # Keys an earlier network of the loss writes (the single-pass embedding) are not in batch.
    present = set(batch.keys(include_nested=True, leaves_only=True))
    return batch.select(*dict.fromkeys(key for key in wanted if key in present))


def approx_kl(loss_td: TensorDictBase) -> torch.Tensor:
    """KL(rollout policy ‖ current policy) of a minibatch, by the non-negative estimator
    ``mean((r − 1) − log r)`` (r the probability ratio), from ClipPPOLoss's ``mean_ratio`` and
    ``kl_approx`` (``mean(−log r)``, which alone can be negative)."""
    return loss_td["mean_ratio"] - 1 + loss_td["kl_approx"]


def ppo_update(
    replay_buffers: Sequence[ReplayBuffer],
    loss_module: ClipPPOLoss,
    optimizer: torch.optim.Optimizer,
    tc: TrainConfig,
    teacher: tuple[float, float] | None = None,
) -> TensorDictBase:
    """``tc.epochs`` epochs of ``tc.frames_per_batch // tc.minibatch_size`` minibatch steps,
    each on the mean of the losses of one minibatch per task (``replay_buffers``, one per task,
    filled with :func:`loss_inputs`). With ``tc.target_kl``, the epochs stop before a step
    whose minibatches' mean :func:`approx_kl` exceeds ``1.5 × target_kl`` (never before the
    first step), as Stable-Baselines3 does. ``teacher``: ``(weight, v_max)`` adds ``weight ×``
    :func:`imitation_loss` to every step's loss (``loss_imitation``; 0 without).

    Returns:
        the logs of the steps taken, ``[updates]``: :data:`LOSS_METRICS`' entries (with several
        tasks, each the mean over the tasks of its mean) and ``grad_norm``.

    Raises:
        TrainingDiverged: from :func:`optimizer_step`, with that step not taken.
    """
    minibatches = tc.frames_per_batch // tc.minibatch_size
    kl_stop = math.inf if tc.target_kl is None else 1.5 * tc.target_kl
    weight, v_max = teacher if teacher is not None else (0.0, 1.0)
    logs = []
    for _ in range(tc.epochs):
        for _ in range(minibatches):
            samples = [rb.sample() for rb in replay_buffers]
            loss_tds = [loss_module(sample) for sample in samples]
            if logs and mean_over_tasks([approx_kl(td) for td in loss_tds]) > kl_stop:
                return torch.stack(logs)
            for td, sample in zip(loss_tds, samples, strict=True):
                td["loss_imitation"] = (
                    weight * imitation_loss(loss_module.actor_network, sample, v_max)
                    if weight > 0
                    else td["loss_objective"].new_zeros(())
                )
            grad_norm = optimizer_step(
                loss_tds[0] if len(loss_tds) == 1 else loss_tds,
                loss_module,
                optimizer,
                tc.max_grad_norm,
            )
            logged = [td.select(*LOSS_METRICS).detach() for td in loss_tds]
            # Several tasks' per-robot entries (explained variance) differ in size: their means.
            step_log = (
                logged[0]
                if len(logged) == 1
                else TensorDict(
                    {
                        key: torch.stack([td[key].float().mean() for td in logged]).mean()
                        for key in LOSS_METRICS
                    }
                )
            )
            logs.append(step_log.set("grad_norm", grad_norm))
    return torch.stack(logs)


def mean_over_tasks(values: list) -> float:
    """The mean over tasks; a single task's value as it is."""
    return values[0] if len(values) == 1 else sum(values) / len(values)
