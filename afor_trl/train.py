"""Train AFOR, BL or DGNN with PPO on the corridor-formation env (docs/definitions.md §5;
paper §III-B).

    python -m afor_trl.train                      # AFOR, wedges of 3-9, random corridors
    python -m afor_trl.train formation=circle n_robots=7 algo=bl
    python -m afor_trl.train corridor=narrowing n_robots=5      # the authors' single task
    python -m afor_trl.train train=smoke env.max_steps=50       # two tiny iterations
    python -m afor_trl.train -m formation=circle,wedge,line seed=0,1
    python -m afor_trl.train resume=outputs/<run>/checkpoint.pt <the run's overrides>
    python -m afor_trl.train task=vmas/navigation  # a VMAS scenario (afor_trl.vmas_task)

:func:`train` reads top to bottom, as TorchRL's ``sota-implementations/multiagent/mappo_ippo.py``:
env → modules → loss → collector → for each batch: GAE into the replay buffers, epochs of
minibatch PPO updates over every robot (one loss trains both levels of the hierarchy, paper
eq. 3), the metrics row, the curriculum, periodic deterministic evaluation on the validation
split and selection of the best, checkpoints, and at the end the test split. A run over
several formations or team sizes has one env and collector per task
(:class:`~afor_trl.tasks.Task`), and each PPO step averages the tasks' minibatch losses
(:mod:`afor_trl.ppo`). The run directory (Hydra's) receives ``.hydra/``, ``metrics.csv``,
``checkpoint.pt``, ``best_checkpoint.pt``, ``learning_curve.png`` and ``test_metrics.json`` /
``.md``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torch import nn
from torchrl.objectives import ClipPPOLoss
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
from afor_trl.config import RESUME_AUTO, Config, ConfigError, TrainConfig, config_dir, validate
from afor_trl.evaluation import evaluate, make_env, policy_method, run_test_cells
from afor_trl.imitation import clone_teacher, teacher_rollouts, teacher_weight
from afor_trl.interrupts import Interrupted, InterruptFlag
from afor_trl.modules import make_afor_actor_critic
from afor_trl.ppo import (
    LOSS_METRICS,
    TrainingDiverged,
    add_advantages,
    expand_done_to_agents,
    loss_inputs,
    make_loss_module,
    make_optimizer,
    make_scheduler,
    mean_over_tasks,
    optimizer_step,
    ppo_update,
)
from afor_trl.reports import write_rows
from afor_trl.run_log import TEST_METRICS_NAME, RunLog
from afor_trl.selection import selection_score
from afor_trl.tasks import (
    Task,
    add_collectors,
    make_tasks,
    set_difficulty,
    task_objects,
    validate_policy,
)
from afor_trl.vmas_task import train_vmas
from envs import REWARD_TERMS

# The PPO pieces and the tasks are importable from here as well, where scripts found them.
__all__ = [
    "Curriculum",
    "Interrupted",
    "RunState",
    "Task",
    "TrainingDiverged",
    "add_advantages",
    "eval_score",
    "expand_done_to_agents",
    "loss_inputs",
    "main",
    "make_env",
    "make_loss_module",
    "make_optimizer",
    "make_scheduler",
    "make_tasks",
    "optimizer_step",
    "run_test",
    "train",
]

log = logging.getLogger(__name__)

EXIT_BAD_CONFIG = 2  # as argparse: the command line is wrong
EXIT_INTERRUPTED = 130  # the shell's code for a process ended by Ctrl-C (128 + SIGINT)
EXIT_TERMINATED = 143  # ended by SIGTERM (128 + 15), after its checkpoint
EXIT_DIVERGED = 3  # a loss or gradient turned non-finite


@dataclass
class Curriculum:
    """``train.curriculum=success`` on ``corridor=random``: the narrow parts start at
    ``train.curriculum_start`` of their drawn depth and deepen by ``step`` (up to ``top``, the
    corridor's own difficulty) once the training SR reaches ``threshold`` at a level that has
    lasted ``cooldown`` iterations, a whole episode's worth (so that the SR is of episodes
    drawn at that level)."""

    difficulty: float  # what the next resets draw with
    top: float
    step: float
    threshold: float
    cooldown: int


@dataclass
class RunState:
    """What the loop carries from one iteration to the next; a resumed run starts from its
    checkpoint's."""

    iteration: int = 0
    frames: int = 0
    # The best evaluation's eval_score so far (a resumed run's: the best of its history).
    best_score: tuple[float, float, float] | None = None  # selection_score
    curriculum: Curriculum | None = None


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
    config.resume = resume_path(config.resume, run_dir)
    device = torch.device(config.device)
    tc = config.train
    threads = torch.get_num_threads()
    torch.set_num_threads(config.threads)
    try:
        if config.task.is_vmas:
            return train_vmas(config, config_dict, run_dir, started)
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
    """:func:`train` once the config is validated and the checkpoint to resume is known."""
    torch.manual_seed(config.seed)
    checkpoint = load_checkpoint(config.resume, device) if config.resume else None

    # Environments: per task, the training batch and a separate one for validation.
    try:
        tasks = make_tasks(config)
    except ValueError as err:  # e.g. a corridor file too narrow or too small for the team
        raise ConfigError(f"cannot build the run's envs: {err}") from None
    env = tasks[0].env
    if checkpoint is not None:
        observation_dim = env.observation_spec["agents", "observation"].shape[-1]
        check_compatible(checkpoint, config_dict, observation_dim, config.resume)

    # Policy and critic: the AFOR hierarchy (or DGNN's aggregation), one set for all robots of
    # every task (the modules do not depend on the team size).
    actor, critic = make_afor_actor_critic(env, **dataclasses.asdict(config.model), device=device)
    if checkpoint is None and tc.teacher_frames:  # a fresh run starts from the teacher's commands
        clone_teacher(actor, teacher_rollouts(config), tc, env.sim.cfg.v_max)

    # Loss: clipped PPO over every robot, GAE per robot; Adam over actor and critic.
    loss_module = make_loss_module(actor, critic, tc)
    optimizer = make_optimizer(loss_module, tc)
    scheduler = make_scheduler(optimizer, tc.schedule, tc.iterations)
    learner = {"actor": actor, "critic": critic, "optimizer": optimizer, "scheduler": scheduler}

    # Collection: frames_per_batch team-steps per iteration, shared equally by the tasks.
    run = RunState(checkpoint["iteration"], checkpoint["frames"]) if checkpoint else RunState()
    start_iteration = run.iteration
    add_collectors(tasks, actor, tc, run.frames, device)

    # A resumed run goes on from its checkpoint: state, metrics, best score and difficulty.
    if checkpoint is not None:
        restore_training_state(checkpoint, **learner, **task_objects(tasks))
        log.info("resumed %s at iteration %d, %d frames", config.resume, run.iteration, run.frames)
    run_log = open_run_log(run_dir, config, config_dict, tasks, checkpoint)
    if run_log.history:  # a resumed run's clock goes on from its last row
        started -= run_log.history[-1].get("time/elapsed_s", 0.0)
    run.best_score = max(
        (eval_score(r, config.train) for r in run_log.history if "eval/sr" in r), default=None
    )
    run.curriculum = make_curriculum(config, tasks, checkpoint)
    checkpoint_path, best_path = run_dir / CHECKPOINT_NAME, run_dir / BEST_CHECKPOINT_NAME

    row = run_log.history[-1] if run_log.history else {}  # a finished run resumed: its last row
    progress = tqdm(total=tc.iterations * tc.frames_per_batch, initial=run.frames, unit="frame")
    interrupt = InterruptFlag()
    tick = time.perf_counter()
    finished = False
    try:
        for batches in zip(*(t.collector for t in tasks), strict=True):
            fill_replay_buffers(tasks, batches, loss_module)
            lr = scheduler.get_last_lr()[0]
            try:
                losses = ppo_update(
                    [t.replay_buffer for t in tasks],
                    loss_module,
                    optimizer,
                    tc,
                    teacher=(teacher_weight(tc, run.iteration), env.sim.cfg.v_max),
                )
            except TrainingDiverged as err:
                raise stopped_diverged(err, run.iteration + 1, checkpoint_path) from None
            scheduler.step()
            for task in tasks:
                task.collector.update_policy_weights_()
            numel = sum(batch.numel() for batch in batches)
            run.iteration, run.frames = run.iteration + 1, run.frames + numel

            row = metrics_row(tasks, batches, losses, lr, run, seconds=time.perf_counter() - tick)
            if run.curriculum is not None:
                advance_curriculum(run.curriculum, tasks, row, run_log.history)
            is_best = evaluate_and_select(row, run, tasks, actor, config)
            row["time/elapsed_s"] = time.perf_counter() - started
            run_log.log(row)
            show_progress(progress, run_log.history, numel)

            # Checkpoint at the end of an iteration: the state is consistent there.
            paths = checkpoint_paths(run_dir, run, tc, interrupt.requested, is_best)
            write_checkpoints(paths, config_dict, run, run_log.history, tasks, learner)
            if interrupt.requested:
                interrupt.hand_over()  # under submitit, SIGUSR2 requeues the job from here
                raise stopped_interrupted(interrupt.signum, checkpoint_path, run)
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
    already_tested = run.iteration == start_iteration and (run_dir / TEST_METRICS_NAME).is_file()
    if finished and tc.test_episodes and best_path.is_file() and not already_tested:
        run_test(config, actor, best_path, run_dir)
    return row


# --- setting the run up -----------------------------------------------------------------------


def resume_path(resume: str | None, run_dir: Path) -> str | None:
    """The checkpoint the run continues, for ``resume`` as given: ``auto`` finds
    ``run_dir``'s own, so that a requeued job (the same command, the same run directory) goes
    on by itself.

    Raises:
        ConfigError: ``resume=null`` where ``run_dir`` holds a checkpoint, which a new run
            would overwrite.
    """
    existing = run_dir / CHECKPOINT_NAME
    if resume == RESUME_AUTO:
        return str(existing) if existing.is_file() else None
    if resume is None and existing.is_file():
        raise ConfigError(
            f"{run_dir} already holds the checkpoint of a run; resume=auto continues it, "
            "another hydra.run.dir starts afresh (nothing was overwritten)"
        )
    return resume


def open_run_log(
    run_dir: Path,
    config: Config,
    config_dict: dict[str, Any],
    tasks: list[Task],
    checkpoint: dict[str, Any] | None,
) -> RunLog:
    """The run's metrics log, which starts with the history of the run it resumes; a run
    over several tasks adds a column ``eval/sr/<task>`` per task."""
    extra = [f"eval/sr/{t.name}" for t in tasks] if len(tasks) > 1 else []
    return RunLog(
        run_dir,
        config.logger,
        checkpoint["history"] if checkpoint else [],
        extra_metrics=extra,
        options=config.logger_options,
        hparams=config_dict,
    )


def make_curriculum(
    config: Config, tasks: list[Task], checkpoint: dict[str, Any] | None
) -> Curriculum | None:
    """The run's :class:`Curriculum`, its difficulty set in the tasks' training corridors (a
    resumed run's, as its last iteration left it); ``None`` without ``train.curriculum`` or
    on a fixed corridor, which has no difficulty to raise."""
    tc = config.train
    if tc.curriculum is None:
        return None
    if config.corridor.name != "random":
        log.info("train.curriculum: corridor=%s is fixed, no curriculum", config.corridor.name)
        return None
    top = config.corridor.params().difficulty
    difficulty = min(top, tc.curriculum_start)
    if checkpoint is not None:
        difficulty = checkpoint.get("difficulty", difficulty)
    set_difficulty(tasks, difficulty)
    return Curriculum(
        difficulty=difficulty,
        top=top,
        step=tc.curriculum_step,
        threshold=tc.curriculum_threshold,
        cooldown=math.ceil(config.env.max_steps * tc.num_envs / tc.frames_per_batch),
    )


# --- the steps of an iteration ----------------------------------------------------------------


def fill_replay_buffers(
    tasks: list[Task], batches: Sequence[TensorDictBase], loss_module: ClipPPOLoss
) -> None:
    """GAE on each task's ``[B, T]`` batch with the critic's current parameters, then the
    entries the loss reads into the task's replay buffer, flat over sub-envs and steps."""
    for task, batch in zip(tasks, batches, strict=True):
        add_advantages(batch, loss_module, task.n_robots)
        task.replay_buffer.extend(loss_inputs(batch, loss_module).reshape(-1))


def stopped_diverged(
    err: TrainingDiverged, iteration: int, checkpoint_path: Path
) -> TrainingDiverged:
    """The error that stops a run whose PPO step in ``iteration`` diverged, with what the
    run directory still holds and what to change."""
    kept = f"{checkpoint_path} keeps the last saved iteration"
    if not checkpoint_path.is_file():
        kept = "no checkpoint was saved yet"
    return TrainingDiverged(
        f"iteration {iteration}: {err}. Stopped; {kept}. Lower train.lr or "
        "train.max_grad_norm, or check the reward weights."
    )


def metrics_row(
    tasks: list[Task],
    batches: Sequence[TensorDictBase],
    losses: TensorDictBase,
    lr: float,
    run: RunState,
    seconds: float,
) -> dict[str, float]:
    """The iteration's row of :data:`afor_trl.run_log.METRICS`: means over the tasks'
    batches, the episodes that ended in them (each task's success tracker consumes its
    batch), and the means of the PPO steps' ``losses`` ``[updates]``; ``seconds``: the
    iteration so far (collection, GAE, updates)."""
    successes = [t.tracker.update(b) for t, b in zip(tasks, batches, strict=True)]
    robot_success = torch.cat([s.reshape(-1) for s in successes])
    team_success = torch.cat([s.all(-1) for s in successes])
    return {
        "iteration": run.iteration,
        "frames": run.frames,
        "time/iteration_s": seconds,
        "time/fps": sum(batch.numel() for batch in batches) / seconds,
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
        "optim/updates": losses.shape[0],
    }


def advance_curriculum(
    curriculum: Curriculum, tasks: list[Task], row: dict[str, float], history: list[dict]
) -> None:
    """Logs the difficulty this iteration's resets drew with in ``row``, then raises it by a
    step when the iteration's training SR reaches the threshold and the level has lasted
    ``cooldown`` iterations of ``history`` (the episodes begun before the last one have ended,
    so their success is of this level)."""
    row["train/difficulty"] = curriculum.difficulty
    waited = len(history) >= curriculum.cooldown and all(
        r.get("train/difficulty") == curriculum.difficulty for r in history[-curriculum.cooldown :]
    )
    if waited and row["train/episodes"] and row["train/sr"] >= curriculum.threshold:
        curriculum.difficulty = min(
            curriculum.top, round(curriculum.difficulty + curriculum.step, 6)
        )
        set_difficulty(tasks, curriculum.difficulty)


def evaluate_and_select(
    row: dict[str, float], run: RunState, tasks: list[Task], actor: nn.Module, config: Config
) -> bool:
    """Every ``train.eval_every`` iterations and after the last, the deterministic policy on
    the validation split (:func:`~afor_trl.tasks.validate_policy`), into ``row`` as
    ``eval/*``; returns whether it ranks best so far by :func:`eval_score` (the policy
    ``best_checkpoint.pt`` keeps)."""
    tc = config.train
    if not (
        (tc.eval_every and run.iteration % tc.eval_every == 0) or run.iteration == tc.iterations
    ):
        return False
    metrics = validate_policy(tasks, actor, config.env.max_steps)
    row.update({f"eval/{name}": value for name, value in metrics.items()})
    score = eval_score(row, tc)
    is_best = run.best_score is None or score > run.best_score
    run.best_score = score if is_best else run.best_score
    log.info(
        "iteration %d, %d frames: eval SR %.3f, team success %.3f, CFI(0.5/0.1) %.3f/%.3f, "
        "shape %.3f, acceleration %.2f m/s², reversals %.2f /s%s",
        run.iteration,
        run.frames,
        metrics["sr"],
        metrics["team_success"],
        metrics["cfi/0.5"],
        metrics["cfi/0.1"],
        metrics["shape"],
        metrics["osc_accel"],
        metrics["osc_reversals"],
        " (best so far)" if is_best else "",
    )
    return is_best


def eval_score(row: dict[str, float], tc: TrainConfig) -> tuple[float, float, float]:
    """How a metrics row's evaluation ranks (higher is better), by ``tc.selection``
    (:func:`afor_trl.selection.selection_score`)."""
    return selection_score(row, tc.selection, tc.select_min_sr)


def show_progress(progress: tqdm, history: list[dict[str, float]], frames: int) -> None:
    """Advances the bar by ``frames``, showing the last row's reward and the last training and
    validation SR logged."""
    progress.set_postfix(
        reward=f"{history[-1]['train/reward']:.3f}",
        sr=f"{_last_logged(history, 'train/sr'):.2f}",
        eval_sr=f"{_last_logged(history, 'eval/sr'):.2f}",
        refresh=False,
    )
    progress.update(frames)


def checkpoint_paths(
    run_dir: Path, run: RunState, tc: TrainConfig, interrupted: bool, is_best: bool
) -> list[Path]:
    """Where the iteration's state goes: ``checkpoint.pt`` every ``train.checkpoint_every``
    iterations, after the last one and on a signal; ``best_checkpoint.pt`` after the best
    evaluation so far."""
    periodic = (
        run.iteration % tc.checkpoint_every == 0 or run.iteration == tc.iterations or interrupted
    )
    return [run_dir / CHECKPOINT_NAME] * periodic + [run_dir / BEST_CHECKPOINT_NAME] * is_best


def write_checkpoints(
    paths: Sequence[Path],
    config_dict: dict[str, Any],
    run: RunState,
    history: list[dict[str, float]],
    tasks: list[Task],
    learner: dict[str, Any],
) -> None:
    """The training state at the end of the iteration (``learner``: actor, critic, optimizer
    and scheduler), saved to each of ``paths`` (none: nothing to do)."""
    if not paths:
        return
    state = capture_training_state(
        config=config_dict,
        iteration=run.iteration,
        frames=run.frames,
        history=history,
        **learner,
        **task_objects(tasks),
    )
    if run.curriculum is not None:  # the next iteration's, for a resumed run
        state["difficulty"] = run.curriculum.difficulty
    for path in paths:
        save_checkpoint(state, path)
        if path.name == BEST_CHECKPOINT_NAME:
            log.info("iteration %d: best evaluation so far, in %s", run.iteration, path)


def stopped_interrupted(signum: int, checkpoint_path: Path, run: RunState) -> Interrupted:
    """The exception that ends a run on a signal, once ``checkpoint_path`` holds its last
    iteration; logs how to continue it."""
    log.warning(
        "interrupted; %s holds iteration %d (%d frames): the same command (same run "
        "directory) continues it, or resume=%s",
        checkpoint_path,
        run.iteration,
        run.frames,
        checkpoint_path,
    )
    return Interrupted(signum)


def run_test(config: Config, actor: nn.Module, best_path: Path, run_dir: Path) -> list[dict]:
    """The test split (:func:`~afor_trl.evaluation.run_test_cells`) on the policy of
    ``best_path`` (chosen on the validation split), executed as it was selected, through
    :func:`~afor_trl.evaluation.evaluate` (the rows of every report), written to
    ``run_dir/test_metrics.json`` and ``.md``; the test never feeds back into training or
    selection."""
    tc = config.train
    actor.load_state_dict(load_checkpoint(best_path, config.device)["actor"])
    method = policy_method(actor, config, best_path)
    tick = time.perf_counter()
    rows = evaluate(
        method, run_test_cells(config), episodes=tc.test_episodes, split="test", seeding="run"
    )
    path = run_dir / TEST_METRICS_NAME
    note = (
        f"{tc.test_episodes} test-split episodes per cell (the run's own test seeds), the "
        f"deterministic policy, executed with env.safety={method.config.env.safety}."
    )
    write_rows(rows, path, f"Test split of {best_path}", note)
    log.info(
        "test split: %d cells of %d episodes in %.0f s, mean SR %.1f %%, in %s",
        len(rows),
        tc.test_episodes,
        time.perf_counter() - tick,
        sum(r["sr"] for r in rows) / len(rows),
        path,
    )
    return rows


def _batch_mean(batches: Sequence[TensorDictBase], key: tuple[str, ...]) -> float:
    """The mean of ``key`` over each task's batch, then over the tasks."""
    return mean_over_tasks([b[key].mean().item() for b in batches])


def _mean(values: torch.Tensor) -> float:
    return values.float().mean().item() if values.numel() else math.nan


def _last_logged(history: list[dict[str, float]], name: str) -> float:
    """The last value of ``name`` in ``history`` that is a number (NaN: none)."""
    return next(
        (r[name] for r in reversed(history) if not math.isnan(r.get(name, math.nan))), math.nan
    )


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
