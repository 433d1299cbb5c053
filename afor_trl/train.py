"""Train AFOR, BL or DGNN with PPO on the corridor-formation env (SPEC §5; paper §III-B).

    python -m afor_trl.train                      # AFOR, wedges of 3-9, random corridors
    python -m afor_trl.train formation=circle n_robots=7 algo=bl
    python -m afor_trl.train corridor=narrowing n_robots=5      # the authors' single task
    python -m afor_trl.train train=smoke env.max_steps=50       # two tiny iterations
    python -m afor_trl.train -m formation=circle,wedge,line seed=0,1
    python -m afor_trl.train resume=outputs/<run>/checkpoint.pt <the run's overrides>

The loop reads top to bottom, as TorchRL's ``sota-implementations/multiagent/mappo_ippo.py``:
env → modules → loss → collector → for each batch: GAE, epochs of minibatch PPO updates over
every robot (one loss trains both levels of the hierarchy, paper eq. 3), metrics, periodic
deterministic evaluation on the validation split, checkpoints, and at the end the test split.
A run over several formations or team sizes has one env and collector per task (a
:class:`Task`), and each PPO step averages the tasks' minibatch losses. The run directory
(Hydra's) receives ``.hydra/``, ``metrics.csv``, ``checkpoint.pt``, ``best_checkpoint.pt``,
``learning_curve.png`` and ``test_metrics.json`` / ``.md``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import signal
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.modules import ProbabilisticActor
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE
from tqdm import tqdm

from afor_trl.checkpoint import (
    BEST_CHECKPOINT_NAME,
    CHECKPOINT_NAME,
    capture_training_state,
    check_compatible,
    load_checkpoint,
    restore_training_state,
    save_checkpoint,
)
from afor_trl.config import (
    RESUME_AUTO,
    Config,
    ConfigError,
    Schedule,
    TrainConfig,
    config_dir,
    validate,
)
from afor_trl.env import CorridorFormationEnv
from afor_trl.evaluation import (
    evaluate_cells,
    formation_template,
    make_env,
    split_seed,
    test_cells,
    write_test_report,
)
from afor_trl.metrics import SuccessTracker, evaluate
from afor_trl.modules import make_afor_actor_critic, shared_trunk_of, single_pass_loss_networks
from afor_trl.run_log import RunLog
from envs import REWARD_TERMS

__all__ = [
    "add_advantages",
    "expand_done_to_agents",
    "Interrupted",
    "Task",
    "TrainingDiverged",
    "main",
    "make_env",
    "make_loss_module",
    "make_scheduler",
    "train",
]

log = logging.getLogger(__name__)

TEST_METRICS_NAME = "test_metrics.json"  # the end-of-run test of best_checkpoint.pt
# The terms ClipPPOLoss returns apart (each already weighted by its coefficient).
LOSS_TERMS = ("loss_objective", "loss_critic", "loss_entropy")
# ClipPPOLoss outputs → metric names of afor_trl.run_log.METRICS.
LOSS_METRICS = {
    "loss_objective": "loss/objective",
    "loss_critic": "loss/critic",
    "loss_entropy": "loss/entropy",
    "entropy": "policy/entropy",
    "kl_approx": "policy/kl_approx",
    "clip_fraction": "policy/clip_fraction",
    "explained_variance": "value/explained_variance",
}
EXIT_BAD_CONFIG = 2  # as argparse: the command line is wrong
EXIT_INTERRUPTED = 130  # the shell's code for a process ended by Ctrl-C (128 + SIGINT)
EXIT_TERMINATED = 143  # ended by SIGTERM (128 + 15), after its checkpoint
EXIT_DIVERGED = 3  # a loss or gradient turned non-finite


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
    """One step on the sum of a minibatch's PPO losses (:data:`LOSS_TERMS`), with the gradient
    clipped to ``max_grad_norm``; returns the norm before clipping. Given several minibatches'
    losses (one per task of a run), it steps on the mean of their sums."""
    if isinstance(loss_td, TensorDictBase):
        sum(loss_td[key] for key in LOSS_TERMS).backward()
    else:
        (sum(sum(td[key] for key in LOSS_TERMS) for td in loss_td) / len(loss_td)).backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(loss_module.parameters(), max_grad_norm)
    if not torch.isfinite(grad_norm):  # a non-finite loss gives a non-finite gradient too
        optimizer.zero_grad()
        terms = [loss_td] if isinstance(loss_td, TensorDictBase) else list(loss_td)
        bad = sorted({k for td in terms for k in LOSS_TERMS if not torch.isfinite(td[k]).all()})
        raise TrainingDiverged(
            f"the gradient norm is {grad_norm.item()}"
            + (f" (non-finite {', '.join(bad)})" if bad else "")
            + "; the step was not taken"
        )
    optimizer.step()
    optimizer.zero_grad()
    return grad_norm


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
    ]
    if loss_module.clip_value is not None:  # the clipped value loss reads the rollout's values
        wanted.append(keys.value)
    # Keys an earlier network of the loss writes (the single-pass embedding) are not in batch.
    present = set(batch.keys(include_nested=True, leaves_only=True))
    return batch.select(*dict.fromkeys(key for key in wanted if key in present))


class Interrupted(KeyboardInterrupt):
    """The run stopped on a signal (Ctrl-C, or the SIGTERM a cluster sends before preemption)
    after writing the checkpoint of its last iteration."""

    def __init__(self, signum: int = signal.SIGINT) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class TrainingDiverged(RuntimeError):
    """A loss or gradient turned non-finite: the run stops without taking that step, and its
    checkpoints keep the last good state."""


class InterruptFlag:
    """From construction to :meth:`restore`, the first Ctrl-C (SIGINT) or SIGTERM (what Slurm
    sends before preemption or at the time limit) only sets :attr:`requested`, so that the loop
    can end its iteration and save a consistent checkpoint; a second one of the same signal
    acts at once. (A KeyboardInterrupt raised inside TorchRL's functional calls can surface as
    another exception and leave the modules half swapped.) Outside the main thread, where
    signals cannot be caught, it does nothing."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.requested = False
        self.signum: int | None = None
        self._previous: dict[int, object] = {}
        if threading.current_thread() is threading.main_thread():
            for signum in self.SIGNALS:
                self._previous[signum] = signal.signal(signum, self._handle)

    def _handle(self, signum: int, frame: object) -> None:
        self.requested, self.signum = True, signum
        signal.signal(signum, self._previous[signum])
        name = signal.Signals(signum).name
        log.warning(
            "%s: stopping after this iteration, with a checkpoint; %s again stops at once, unsaved",
            name,
            name,
        )

    def restore(self) -> None:
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        self._previous = {}


def approx_kl(loss_td: TensorDictBase) -> torch.Tensor:
    """KL(rollout policy ‖ current policy) of a minibatch, by the non-negative estimator
    ``mean((r − 1) − log r)`` (r the probability ratio), from ClipPPOLoss's ``mean_ratio`` and
    ``kl_approx`` (``mean(−log r)``, which alone can be negative)."""
    return loss_td["mean_ratio"] - 1 + loss_td["kl_approx"]


def eval_score(row: dict[str, float]) -> tuple[float, float, float]:
    """How a metrics row's evaluation ranks (higher is better): SR, then team success, then
    the formation error (lower is better)."""
    return (row["eval/sr"], row["eval/team_success"], -row["eval/formation_error"])


def _mean(values: torch.Tensor) -> float:
    return values.float().mean().item() if values.numel() else math.nan


@dataclass
class Task:
    """One formation at one team size of a run: its training env, collector, replay buffer and
    success tracker, and its validation env. A run over several formations or team sizes
    trains one policy on all its tasks at once (each batch holds an equal share of every
    task's frames; each PPO step averages their losses)."""

    formation: str
    n_robots: int
    env: CorridorFormationEnv
    eval_env: CorridorFormationEnv
    eval_seed: int
    desired: torch.Tensor  # [n, n] template distances, for the formation error
    collector: Collector | None = None
    replay_buffer: ReplayBuffer | None = None
    tracker: SuccessTracker | None = None

    @property
    def name(self) -> str:
        return f"{self.formation}_n{self.n_robots}"


def make_tasks(config: Config) -> list[Task]:
    """The run's tasks with their envs: training sub-envs from the ``train`` split's seeds,
    validation episodes from the ``validation`` split's (:func:`~afor_trl.evaluation.split_seed`;
    a single task's are the run's ``seed`` and ``seed + 1_000_003``, as in earlier versions)."""
    tc, tasks = config.train, []
    share, executed = len(config.tasks), config.executed()
    for k, (formation, n) in enumerate(config.tasks):
        eval_seed = split_seed("validation", config.seed, k)
        offsets = formation_template(config, formation, n).to(config.device)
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
                ),
                eval_env=make_env(
                    executed,
                    math.ceil(tc.eval_episodes / share),
                    eval_seed,
                    formation=formation,
                    n_robots=n,
                ),
                eval_seed=eval_seed,
                desired=torch.cdist(offsets, offsets),
            )
        )
    return tasks


def set_difficulty(tasks: list[Task], difficulty: float) -> None:
    """Sets the difficulty of every task's training corridors (``random``), for the corridors
    drawn at their next resets."""
    for task in tasks:
        task.env.sim.corridor_params.difficulty = difficulty


def validate_policy(tasks: list[Task], actor: nn.Module, max_steps: int) -> dict[str, float]:
    """The validation metrics of ``actor`` on every task's episodes: each metric's mean over the
    tasks, and with several tasks ``sr/<task>`` for each."""
    per_task = [evaluate(t.eval_env, actor, max_steps, t.desired, t.eval_seed) for t in tasks]
    metrics = {k: sum(m[k] for m in per_task) / len(per_task) for k in per_task[0]}
    if len(tasks) > 1:
        metrics.update({f"sr/{t.name}": m["sr"] for t, m in zip(tasks, per_task, strict=True)})
    return metrics


def train(cfg: DictConfig, run_dir: str | Path) -> dict[str, float]:
    """Runs the training of a composed config (see ``conf/config.yaml``), writing its outputs
    in ``run_dir``.

    Returns:
        the metrics of the last iteration (names of :data:`afor_trl.run_log.METRICS`).

    Raises:
        ConfigError: a bad value in ``cfg``, before anything is built; a ``resume``
            checkpoint of a different setup, before training.
        KeyboardInterrupt: on Ctrl-C, at the end of the iteration, after writing its
            checkpoint (a second Ctrl-C stops at once, leaving the last periodic checkpoint).
    """
    started = time.perf_counter()
    config = validate(cfg)
    config_dict = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    existing = run_dir / CHECKPOINT_NAME
    if config.resume == RESUME_AUTO:
        # A requeued job (the same command, the same run directory) goes on by itself.
        config.resume = str(existing) if existing.is_file() else None
    elif config.resume is None and existing.is_file():
        raise ConfigError(
            f"{run_dir} already holds the checkpoint of a run; resume=auto continues it, "
            "another hydra.run.dir starts afresh (nothing was overwritten)"
        )
    device = torch.device(config.device)
    tc = config.train
    threads = torch.get_num_threads()
    torch.set_num_threads(config.threads)
    try:
        return _train(config, config_dict, run_dir, device, tc, started)
    finally:
        torch.set_num_threads(threads)


def _train(
    config: Config,
    config_dict: dict,
    run_dir: Path,
    device: torch.device,
    tc: TrainConfig,
    started: float,
) -> dict[str, float]:
    torch.manual_seed(config.seed)
    checkpoint = load_checkpoint(config.resume, device) if config.resume else None

    # Environments: per task, the training batch and a separate one for validation.
    try:
        tasks = make_tasks(config)
    except ValueError as err:  # e.g. a corridor file too narrow or too small for the team
        raise ConfigError(f"cannot build the run's envs: {err}") from None
    env = tasks[0].env
    observation_dim = env.observation_spec["agents", "observation"].shape[-1]
    if checkpoint is not None:
        check_compatible(checkpoint, config_dict, observation_dim, config.resume)

    # Policy and critic: the AFOR hierarchy (or DGNN's aggregation), one set for all robots of
    # every task (the modules do not depend on the team size).
    actor, critic = make_afor_actor_critic(env, **dataclasses.asdict(config.model), device=device)

    # Loss: clipped PPO over every robot, GAE per robot; Adam over actor and critic.
    loss_module = make_loss_module(actor, critic, tc)
    optimizer = make_optimizer(loss_module, tc)
    scheduler = make_scheduler(optimizer, tc.schedule, tc.iterations)

    # Collection: frames_per_batch team-steps per iteration, shared equally by the tasks.
    iteration, frames = (checkpoint["iteration"], checkpoint["frames"]) if checkpoint else (0, 0)
    start_iteration = iteration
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

    def training_objects() -> dict:
        return {
            "env": [t.env for t in tasks],
            "collector": [t.collector for t in tasks],
            "replay_buffer": [t.replay_buffer for t in tasks],
            "tracker": [t.tracker for t in tasks],
        }

    if checkpoint is not None:
        restore_training_state(
            checkpoint,
            actor=actor,
            critic=critic,
            optimizer=optimizer,
            scheduler=scheduler,
            **training_objects(),
        )
        log.info("resumed %s at iteration %d, %d frames", config.resume, iteration, frames)
    extra = [f"eval/sr/{t.name}" for t in tasks] if share > 1 else []
    run_log = RunLog(
        run_dir,
        config.logger,
        checkpoint["history"] if checkpoint else [],
        extra_metrics=extra,
        options=config.logger_options,
        hparams=config_dict,
    )
    if run_log.history:  # a resumed run's clock goes on from its last row
        started -= run_log.history[-1].get("time/elapsed_s", 0.0)
    checkpoint_path = run_dir / CHECKPOINT_NAME
    best_path = run_dir / BEST_CHECKPOINT_NAME
    # Evaluations rank by SR, then team success, then formation error; a resumed run keeps
    # the best score of its history.
    best_score = max((eval_score(r) for r in run_log.history if "eval/sr" in r), default=None)

    # The curriculum's difficulty, as the last logged row left it (a resumed run goes on there).
    difficulty = None
    if tc.curriculum is not None and config.corridor.name != "random":
        log.info("train.curriculum: corridor=%s is fixed, no curriculum", config.corridor.name)
    elif tc.curriculum is not None:
        top = config.corridor.params().difficulty
        difficulty = min(top, tc.curriculum_start)
        if checkpoint is not None:
            difficulty = checkpoint.get("difficulty", difficulty)
        set_difficulty(tasks, difficulty)
        cooldown = math.ceil(config.env.max_steps * tc.num_envs / tc.frames_per_batch)

    row = run_log.history[-1] if run_log.history else {}  # a finished run resumed: its last row
    progress = tqdm(total=tc.iterations * tc.frames_per_batch, initial=frames, unit="frame")
    last_sr = last_eval_sr = math.nan
    interrupt = InterruptFlag()
    tick = time.perf_counter()
    finished = False
    try:
        for batches in zip(*(t.collector for t in tasks), strict=True):
            for task, batch in zip(tasks, batches, strict=True):
                add_advantages(batch, loss_module, task.n_robots)
                task.replay_buffer.extend(loss_inputs(batch, loss_module).reshape(-1))

            # PPO epochs over minibatches of whole teams, each step over every task.
            lr = scheduler.get_last_lr()[0]
            loss_logs = []
            kl_stop = math.inf if tc.target_kl is None else 1.5 * tc.target_kl
            stopped = False
            for _ in range(tc.epochs):
                for _ in range(minibatches):
                    loss_tds = [loss_module(t.replay_buffer.sample()) for t in tasks]
                    # KL early stop, checked before the step (never before the first one).
                    if loss_logs and _task_mean([approx_kl(td) for td in loss_tds]) > kl_stop:
                        stopped = True
                        break
                    try:
                        grad_norm = optimizer_step(
                            loss_tds[0] if share == 1 else loss_tds,
                            loss_module,
                            optimizer,
                            tc.max_grad_norm,
                        )
                    except TrainingDiverged as err:
                        kept = f"{checkpoint_path} keeps the last saved iteration"
                        if not checkpoint_path.is_file():
                            kept = "no checkpoint was saved yet"
                        raise TrainingDiverged(
                            f"iteration {iteration + 1}: {err}. Stopped; {kept}. Lower "
                            "train.lr or train.max_grad_norm, or check the reward weights."
                        ) from None
                    logged = [td.select(*LOSS_METRICS).detach() for td in loss_tds]
                    if share > 1:  # per-robot entries (explained variance) differ in size
                        logged = TensorDict(
                            {
                                key: torch.stack([td[key].float().mean() for td in logged]).mean()
                                for key in LOSS_METRICS
                            }
                        )
                    else:
                        logged = logged[0]
                    loss_logs.append(logged.set("grad_norm", grad_norm))
                if stopped:
                    break
            scheduler.step()
            for task in tasks:
                task.collector.update_policy_weights_()
            iteration += 1
            numel = sum(batch.numel() for batch in batches)
            frames += numel

            # Metrics of the iteration (means over the tasks' batches).
            successes = [t.tracker.update(b) for t, b in zip(tasks, batches, strict=True)]
            robot_success = torch.cat([s.reshape(-1) for s in successes])
            team_success = torch.cat([s.all(-1) for s in successes])
            losses = torch.stack(loss_logs)
            now = time.perf_counter()

            row = {
                "iteration": iteration,
                "frames": frames,
                "time/iteration_s": now - tick,
                "time/fps": numel / (now - tick),
                "optim/lr": lr,
                "train/reward": _batch_mean(batches, ("next", "agents", "reward")),
                **{
                    f"train/term/{term}": _batch_mean(batches, ("next", "agents", "info", term))
                    for term in REWARD_TERMS
                },
                "train/episodes": team_success.shape[0],
                "train/sr": _mean(robot_success),
                "train/team_success": _mean(team_success),
                **{name: losses[key].mean().item() for key, name in LOSS_METRICS.items()},
                "optim/grad_norm": losses["grad_norm"].mean().item(),
                "optim/updates": len(loss_logs),
            }
            if difficulty is not None:
                row["train/difficulty"] = difficulty  # what this iteration's resets drew with
                # A raise waits until the episodes begun before the last one have ended (their
                # success is of the old difficulty): a whole episode's worth of iterations.
                waited = (
                    all(
                        r.get("train/difficulty") == difficulty for r in run_log.history[-cooldown:]
                    )
                    and len(run_log.history) >= cooldown
                )
                if waited and robot_success.numel() and row["train/sr"] >= tc.curriculum_threshold:
                    difficulty = min(top, round(difficulty + tc.curriculum_step, 6))
                    set_difficulty(tasks, difficulty)
            is_best = False
            if (tc.eval_every and iteration % tc.eval_every == 0) or iteration == tc.iterations:
                metrics = validate_policy(tasks, actor, config.env.max_steps)
                row.update({f"eval/{name}": value for name, value in metrics.items()})
                score = eval_score(row)
                is_best = best_score is None or score > best_score
                best_score = score if is_best else best_score
                log.info(
                    "iteration %d, %d frames: eval SR %.3f, team success %.3f, formation "
                    "error %.3f m",
                    iteration,
                    frames,
                    metrics["sr"],
                    metrics["team_success"],
                    metrics["formation_error"],
                )
            row["time/elapsed_s"] = time.perf_counter() - started
            run_log.log(row)
            last_sr = row["train/sr"] if robot_success.numel() else last_sr
            last_eval_sr = row.get("eval/sr", last_eval_sr)
            progress.set_postfix(
                reward=f"{row['train/reward']:.3f}",
                sr=f"{last_sr:.2f}",
                eval_sr=f"{last_eval_sr:.2f}",
                refresh=False,
            )
            progress.update(numel)

            # Checkpoint at the end of an iteration: the state is consistent there.
            periodic = (
                iteration % tc.checkpoint_every == 0
                or iteration == tc.iterations
                or interrupt.requested
            )
            if periodic or is_best:
                state = capture_training_state(
                    config=config_dict,
                    iteration=iteration,
                    frames=frames,
                    actor=actor,
                    critic=critic,
                    optimizer=optimizer,
                    scheduler=scheduler,
                    history=run_log.history,
                    **training_objects(),
                )
                if difficulty is not None:  # the next iteration's, for a resumed run
                    state["difficulty"] = difficulty
                if periodic:
                    save_checkpoint(state, checkpoint_path)
                if is_best:
                    save_checkpoint(state, best_path)
                    log.info("iteration %d: best evaluation so far, in %s", iteration, best_path)
            if interrupt.requested:
                log.warning(
                    "interrupted; %s holds iteration %d (%d frames): the same command (same "
                    "run directory) continues it, or resume=%s",
                    checkpoint_path,
                    iteration,
                    frames,
                    checkpoint_path,
                )
                raise Interrupted(interrupt.signum)
            tick = time.perf_counter()
        finished = True
    finally:
        interrupt.restore()
        progress.close()
        for task in tasks:
            task.collector.shutdown()
        if run_log.history:
            run_log.plot()
        run_log.close()
    already_tested = iteration == start_iteration and (run_dir / TEST_METRICS_NAME).is_file()
    if finished and tc.test_episodes and best_path.is_file() and not already_tested:
        run_test(config, actor, best_path, run_dir)
    return row


def run_test(config: Config, actor: nn.Module, best_path: Path, run_dir: Path) -> list[dict]:
    """The test split (:func:`~afor_trl.evaluation.test_cells`) on the policy of
    ``best_path`` (chosen on the validation split), written to ``run_dir/test_metrics.json``
    and ``.md``; the test never feeds back into training or selection."""
    tc = config.train
    actor.load_state_dict(load_checkpoint(best_path, config.device)["actor"])
    sizes = dict.fromkeys([*config.team_sizes, *(tc.test_team_sizes or [])])
    cells = test_cells(config, list(sizes))
    tick = time.perf_counter()
    rows = evaluate_cells(actor, config.executed(), cells, episodes=tc.test_episodes, split="test")
    path = run_dir / TEST_METRICS_NAME
    write_test_report(rows, path, f"Test split of {best_path}")
    log.info(
        "test split: %d cells of %d episodes in %.0f s, mean SR %.3f, in %s",
        len(rows),
        tc.test_episodes,
        time.perf_counter() - tick,
        sum(r["sr"] for r in rows) / len(rows),
        path,
    )
    return rows


def _batch_mean(batches: Sequence[TensorDictBase], key: tuple[str, ...]) -> float:
    """The mean of ``key`` over each task's batch, then over the tasks."""
    return _task_mean([b[key].mean().item() for b in batches])


def _task_mean(values: list) -> float:
    """The mean over tasks; a single task's value as it is."""
    return values[0] if len(values) == 1 else sum(values) / len(values)


@hydra.main(config_path=str(config_dir()), config_name="config", version_base=None)
def main(cfg: DictConfig) -> None:
    """``python -m afor_trl.train [overrides]``; outputs in Hydra's run directory. A bad
    config value exits with status 2 and its message, a non-finite loss with 3, Ctrl-C with
    130 and SIGTERM with 143, each after the checkpoint of its last iteration."""
    try:
        train(cfg, HydraConfig.get().runtime.output_dir)
    except ConfigError as err:
        log.error("%s", err)
        sys.exit(EXIT_BAD_CONFIG)
    except TrainingDiverged as err:
        log.error("%s", err)
        sys.exit(EXIT_DIVERGED)
    except KeyboardInterrupt as err:
        sys.exit(128 + getattr(err, "signum", signal.SIGINT))


if __name__ == "__main__":
    main()
