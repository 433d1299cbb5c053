"""The training tasks of a run: one formation at one team size each, with its training env,
collector, replay buffer and success tracker, and its validation env.

A run over several formations or team sizes trains one policy on all its tasks at once: each
batch holds an equal share of every task's frames (``train.frames_per_batch`` team-steps in
all, ``train.num_envs`` sub-envs in all), each PPO step averages the tasks' minibatch losses
(:func:`afor_trl.ppo.ppo_update`), and each validation averages the tasks' metrics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement

from afor_trl.config import Config, TrainConfig
from afor_trl.env import CorridorFormationEnv
from afor_trl.evaluation import make_env, split_seed
from afor_trl.metrics import CFI_DELTAS, SuccessTracker, collect_many, episode_scores
from afor_trl.selection import formation_score

__all__ = [
    "Task",
    "add_collectors",
    "make_tasks",
    "set_difficulty",
    "task_objects",
    "validate_policy",
    "VALIDATION_METRICS",
]


@dataclass
class Task:
    """One formation at one team size of a run: its training env, and its validation env with
    the seed of its episodes.
    :func:`add_collectors` adds the collector, replay buffer and success tracker, which need
    the policy."""

    formation: str
    n_robots: int
    env: CorridorFormationEnv
    eval_env: CorridorFormationEnv
    eval_seed: int
    collector: Collector | None = None
    replay_buffer: ReplayBuffer | None = None
    tracker: SuccessTracker | None = None

    @property
    def name(self) -> str:
        return f"{self.formation}_n{self.n_robots}"


def make_tasks(config: Config) -> list[Task]:
    """The run's tasks (``config.tasks``, formation × team size) with their envs, the sub-envs
    shared equally: training sub-envs seeded from the ``train`` split, validation episodes
    from the ``validation`` split, task ``k`` at :func:`~afor_trl.evaluation.split_seed`'s
    ``k``-th stride (a single task's are the run's ``seed`` and ``seed + 1_000_003``)."""
    tc, tasks = config.train, []
    share, executed = len(config.tasks), config.executed()
    for k, (formation, n) in enumerate(config.tasks):
        eval_seed = split_seed("validation", config.seed, k)
        tasks.append(
            Task(
                formation=formation,
                n_robots=n,
                env=make_env(
                    config,
                    tc.num_envs // share,
                    split_seed("train", config.seed, k),
                    formation=formation,
                    n_robots=n,
                    teacher=tc.teacher if tc.teacher_coef > 0 else None,
                ),
                eval_env=make_env(
                    executed,
                    math.ceil(tc.eval_episodes / share),
                    eval_seed,
                    formation=formation,
                    n_robots=n,
                ),
                eval_seed=eval_seed,
            )
        )
    return tasks


def add_collectors(
    tasks: list[Task], actor: nn.Module, tc: TrainConfig, frames: int, device: torch.device
) -> None:
    """Gives each task its collector of ``tc.frames_per_batch / len(tasks)`` team-steps per
    batch, up to its share of ``tc.iterations`` batches (``frames``: those a resumed run has
    already collected), its replay buffer, which draws the task's share of every minibatch
    without replacement, and its success tracker."""
    share = len(tasks)
    task_frames = tc.frames_per_batch // share
    minibatches = tc.frames_per_batch // tc.minibatch_size
    for task in tasks:
        task.collector = Collector(
            task.env,
            actor,
            frames_per_batch=task_frames,
            total_frames=(tc.iterations * tc.frames_per_batch - frames) // share,
            device=device,
            storing_device=device,
            # Trajectory ids are unused (GAE reads the done flags) and need no checkpointing.
            track_traj_ids=False,
            # The policy is not recurrent: the env stays as built (no InitTracker appended).
            auto_register_policy_transforms=False,
        )
        if tc.stagger_episodes:  # after the collector's reset; a resumed run restores its own
            task.env.sim.stagger_episodes()
        task.replay_buffer = ReplayBuffer(
            storage=LazyTensorStorage(task_frames, device=device),
            sampler=SamplerWithoutReplacement(drop_last=task_frames % minibatches != 0),
            batch_size=task_frames // minibatches,
        )
        task.tracker = SuccessTracker(task.env.batch_size[0], task.n_robots, device)


def task_objects(tasks: list[Task]) -> dict[str, list[Any]]:
    """The per-task objects a checkpoint captures and restores, as the keyword arguments of
    :func:`~afor_trl.checkpoint.capture_training_state` (one list entry per task)."""
    return {
        "env": [t.env for t in tasks],
        "collector": [t.collector for t in tasks],
        "replay_buffer": [t.replay_buffer for t in tasks],
        "tracker": [t.tracker for t in tasks],
    }


def set_difficulty(tasks: list[Task], difficulty: float) -> None:
    """Sets the difficulty of every task's training corridors (``random``), for the corridors
    drawn at their next resets."""
    for task in tasks:
        task.env.sim.corridor_params.difficulty = difficulty


VALIDATION_METRICS = {  # validation name: episode_scores key
    "sr": "sr",
    "team_success": "team_sr",
    "formation_error": "formation_error",
    "episode_steps": "steps",
    **{f"cfi/{d:g}": f"cfi/{d:g}" for d in CFI_DELTAS},
    "shape": "shape",
    "osc_accel": "osc_accel",
    "osc_reversals": "osc_reversals",
}


def validate_policy(tasks: list[Task], actor: nn.Module, max_steps: int) -> dict[str, float]:
    """The validation metrics of ``actor`` on every task's episodes (deterministic, through
    the evaluation path's :func:`~afor_trl.metrics.collect_many`, the episodes of
    :func:`~afor_trl.metrics.collect_episodes`, and
    :func:`~afor_trl.metrics.episode_scores`): SR and team success (fractions), formation
    error (m), episode steps, CFI at every δ and shape integrity ε (in [0, 1]), mean
    acceleration (m/s²) and lateral reversals (per robot-second), each the mean over the
    tasks of its mean over episodes, and the :func:`~afor_trl.selection.formation_score` of
    those; with several tasks also ``sr/<task>``."""
    for t in tasks:
        t.eval_env.set_seed(t.eval_seed)
        t.eval_env.reset()
    per_task = []
    for episodes in collect_many([t.eval_env for t in tasks], actor, max_steps):
        scores = episode_scores(episodes)
        per_task.append({k: scores[v].nanmean().item() for k, v in VALIDATION_METRICS.items()})
    metrics = {k: sum(m[k] for m in per_task) / len(per_task) for k in VALIDATION_METRICS}
    metrics["formation_score"] = formation_score(metrics, prefix="")
    if len(tasks) > 1:
        metrics.update({f"sr/{t.name}": m["sr"] for t, m in zip(tasks, per_task, strict=True)})
    return metrics
