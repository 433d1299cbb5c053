"""``python -m afor_trl.train task=vmas/<scenario>``: this project's PPO loop on a VMAS scenario
(docs/vmas.md).

The loop is :func:`afor_trl.train.train`'s, on TorchRL's ``VmasEnv`` instead of the corridor
env: the collector, GAE per agent (:func:`~afor_trl.ppo.add_advantages`), the epochs of clipped
PPO minibatch steps (:func:`~afor_trl.ppo.ppo_update`, ``train.*`` as for the corridor), the
metrics row, periodic deterministic validation, ``best_checkpoint.pt`` on the best validation
return, checkpoints, and at the end the test episodes. The models are the ``model/`` modules
(``task.model=gnn``: AFOR's hierarchy, or DGNN's message passing with ``algo=dgnn``, over a
graph of the agents' positions) or MAPPO's multi-agent MLPs (``task.model=mlp``, as TorchRL's
``sota-implementations/multiagent/mappo_ippo.py`` builds them). The reward is the scenario's:
``algo.reward`` is the corridor env's and goes unused, so ``algo=bl`` trains the same model as
``algo=afor`` here.

The return of an episode is the sum over its steps of the agents' mean reward, up to and
including the step that ends it (VMAS ends an episode when its scenario is done or after
``task.max_steps``). Validation and test run ``train.eval_episodes`` / ``train.test_episodes``
episodes at once, each from its split's seed (:func:`~afor_trl.evaluation.split_seed`), the
same episodes at every validation; VMAS seeds torch's global generator, so the training
generator's state is set aside meanwhile.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import time
import warnings
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs import EnvBase, ExplorationType, RewardSum, TransformedEnv, set_exploration_type
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal, ValueOperator

from afor_trl.checkpoint import (
    BEST_CHECKPOINT_NAME,
    CHECKPOINT_NAME,
    FORMAT_VERSION,
    check_compatible,
    load_checkpoint,
    save_checkpoint,
)
from afor_trl.config import Config, ConfigError
from afor_trl.evaluation import split_seed
from afor_trl.interrupts import Interrupted, InterruptFlag
from afor_trl.modules import make_afor_actor_critic
from afor_trl.ppo import (
    LOSS_METRICS,
    TrainingDiverged,
    add_advantages,
    loss_inputs,
    make_loss_module,
    make_optimizer,
    make_scheduler,
    ppo_update,
)
from afor_trl.run_log import TEST_METRICS_NAME, RunLog

__all__ = [
    "RETURN_METRICS",
    "deterministic_rollout",
    "ended_returns",
    "episode_returns",
    "make_mappo_actor_critic",
    "make_vmas_actor_critic",
    "make_vmas_env",
    "train_vmas",
]

log = logging.getLogger(__name__)

EPISODE_RETURN_KEY = ("agents", "episode_reward")  # RewardSum's running sum per agent
# The columns a VMAS run adds to metrics.csv (afor_trl.run_log.METRICS' corridor ones stay empty).
RETURN_METRICS = ("train/episode_return", "eval/episode_return", "eval/episode_return_std")


def make_vmas_env(config: Config, num_envs: int, seed: int) -> TransformedEnv:
    """``task.scenario`` in ``num_envs`` sub-envs seeded with ``seed``, continuous actions,
    ``task.max_steps`` per episode, with the scenario's kwargs; ``RewardSum`` keeps each agent's
    running return in ``("agents", "episode_reward")``."""
    from torchrl.envs.libs.vmas import VmasEnv

    task = config.task
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            env = VmasEnv(
                scenario=task.scenario,
                num_envs=num_envs,
                continuous_actions=True,
                max_steps=task.max_steps,
                device=config.device,
                seed=seed,
                **task.scenario_kwargs,
            )
        except TypeError as err:  # a kwarg the scenario's signature does not take
            raise ConfigError(f"task.scenario_kwargs for {task.scenario}: {err}") from None
    for warning in caught:
        # VMAS only warns of kwargs a scenario leaves unread ("will turn into an error").
        if "not used by the scenario" in str(warning.message):
            unread = str(warning.message).split(" This will")[0]
            raise ConfigError(f"task.scenario_kwargs for {task.scenario}: {unread}")
        warnings.warn_explicit(warning.message, warning.category, warning.filename, warning.lineno)
    if list(env.group_map) != ["agents"]:
        raise ConfigError(
            f"task={task.name}: its agents form the groups {list(env.group_map)}; this trainer "
            "takes scenarios whose agents form one group, 'agents'"
        )
    return TransformedEnv(env, RewardSum(in_keys=[env.reward_key], out_keys=[EPISODE_RETURN_KEY]))


def make_vmas_actor_critic(env: EnvBase, config: Config) -> tuple[ProbabilisticActor, nn.Module]:
    """The actor and critic of ``task.model``: the ``model/`` modules on the agents' graph
    (``gnn``), or MAPPO's (``mlp``): a shared-parameter MLP actor and an MLP critic that is
    centralised (over every agent's observation) with ``task.centralised_critic``, each of two
    ``task.mlp_cells``-wide Tanh layers, the TanhNormal policy of TorchRL's recipe."""
    task = config.task
    if task.model == "gnn":
        start, stop = task.position_slice
        return make_afor_actor_critic(
            env,
            **dataclasses.asdict(config.model),
            position_slice=slice(start, stop),
            device=config.device,
        )
    return make_mappo_actor_critic(env, task.mlp_cells, task.centralised_critic, config.device)


def make_mappo_actor_critic(
    env: EnvBase,
    num_cells: int = 256,
    centralised_critic: bool = True,
    device: torch.device | str | None = None,
) -> tuple[ProbabilisticActor, ValueOperator]:
    """MAPPO's actor and critic, as TorchRL's ``mappo_ippo.py`` builds them for a multi-agent
    env with the group ``"agents"``: a shared-parameter MultiAgentMLP actor (two ``num_cells``
    Tanh layers) with a TanhNormal policy in the action bounds, and a MultiAgentMLP critic of
    the same widths that reads every agent's observation when ``centralised_critic`` (MAPPO;
    IPPO otherwise), writing ``("agents", "state_value")``."""
    observation_dim = env.observation_spec["agents", "observation"].shape[-1]
    action_spec = env.full_action_spec_unbatched[env.action_key]

    def mlp(outputs: int, centralised: bool) -> MultiAgentMLP:
        return MultiAgentMLP(
            n_agent_inputs=observation_dim,
            n_agent_outputs=outputs,
            n_agents=action_spec.shape[-2],
            centralised=centralised,
            share_params=True,
            device=device,
            depth=2,
            num_cells=num_cells,
            activation_class=nn.Tanh,
        )

    actor = ProbabilisticActor(
        module=TensorDictModule(
            nn.Sequential(mlp(2 * action_spec.shape[-1], False), NormalParamExtractor()),
            in_keys=[("agents", "observation")],
            out_keys=[("agents", "loc"), ("agents", "scale")],
        ),
        spec=action_spec,
        in_keys=[("agents", "loc"), ("agents", "scale")],
        out_keys=[env.action_key],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
        return_log_prob=True,
    )
    critic = ValueOperator(
        mlp(1, centralised_critic),
        in_keys=[("agents", "observation")],
        out_keys=[("agents", "state_value")],
    )
    return actor, critic


def episode_returns(rollout: TensorDictBase) -> torch.Tensor:
    """The return of each sub-env's first episode in a ``[B, T]`` rollout, ``[B]``: the sum of
    the agents' mean reward over the steps up to and including its first done (all ``T``
    when it does not end)."""
    reward = rollout["next", "agents", "reward"].mean(dim=(-2, -1))  # [B, T]
    done = rollout["next", "done"].squeeze(-1)  # [B, T]
    before_end = (done.cumsum(-1) - done.long()) == 0  # steps up to the first done, inclusive
    return (reward * before_end).sum(-1)


def ended_returns(batch: TensorDictBase) -> torch.Tensor:
    """The returns (the agents' mean of ``RewardSum``'s sums) of the episodes that ended in a
    collected ``[B, T]`` batch, in no particular order."""
    ended = batch["next", "done"].squeeze(-1)
    return batch.get(("next", *EPISODE_RETURN_KEY)).mean(dim=(-2, -1))[ended]


def deterministic_rollout(
    env: EnvBase, actor: nn.Module, seed: int, max_steps: int
) -> TensorDictBase:
    """``[B, max_steps]`` steps of ``env``'s sub-envs under the deterministic ``actor``, from
    episodes seeded with ``seed``; torch's global generator is left as it was."""
    with torch.random.fork_rng(devices=[]), torch.no_grad():
        env.set_seed(seed)
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            return env.rollout(max_steps, actor, break_when_any_done=False)


def rollout_returns(env: EnvBase, actor: nn.Module, seed: int, max_steps: int) -> torch.Tensor:
    """The returns (:func:`episode_returns`) of :func:`deterministic_rollout`."""
    return episode_returns(deterministic_rollout(env, actor, seed, max_steps))


def train_vmas(
    config: Config, config_dict: dict[str, Any], run_dir: Path, started: float
) -> dict[str, float]:
    """:func:`afor_trl.train.train` for ``task=vmas/<scenario>`` (see the module docstring);
    writes ``metrics.csv``, ``checkpoint.pt``, ``best_checkpoint.pt``, ``learning_curve.png``
    and ``test_metrics.json`` in ``run_dir``. A resumed run continues its checkpoint's
    networks, optimiser, schedule and log from fresh episodes (VMAS's state is not saved).

    Returns:
        the metrics of the last iteration."""
    tc, device = config.train, torch.device(config.device)
    torch.manual_seed(config.seed)
    checkpoint = load_checkpoint(config.resume, device) if config.resume else None
    env = make_vmas_env(config, tc.num_envs, split_seed("train", config.seed))
    eval_env = make_vmas_env(config, tc.eval_episodes, split_seed("validation", config.seed))
    n_agents = env.full_action_spec[env.action_key].shape[-2]
    observation_dim = env.observation_spec["agents", "observation"].shape[-1]
    if checkpoint is not None:
        check_compatible(checkpoint, config_dict, observation_dim, config.resume)

    actor, critic = make_vmas_actor_critic(env, config)
    loss_module = make_loss_module(actor, critic, tc)
    optimizer = make_optimizer(loss_module, tc)
    scheduler = make_scheduler(optimizer, tc.schedule, tc.iterations)
    iteration = frames = 0
    if checkpoint is not None:
        for name, obj in (("actor", actor), ("critic", critic), ("optimizer", optimizer)):
            obj.load_state_dict(checkpoint[name])
        scheduler.load_state_dict(checkpoint["scheduler"])
        torch.set_rng_state(checkpoint["rng"]["torch"])
        iteration, frames = checkpoint["iteration"], checkpoint["frames"]
        log.info("resumed %s at iteration %d, %d frames", config.resume, iteration, frames)
    history = checkpoint["history"] if checkpoint else []
    run_log = RunLog(
        run_dir,
        config.logger,
        history,
        options=config.logger_options,
        extra_metrics=RETURN_METRICS,
        hparams=config_dict,
    )
    if run_log.history:
        started -= run_log.history[-1].get("time/elapsed_s", 0.0)
    best = max(
        (r["eval/episode_return"] for r in run_log.history if "eval/episode_return" in r),
        default=-math.inf,
    )

    collector = Collector(
        env,
        actor,
        frames_per_batch=tc.frames_per_batch,
        total_frames=tc.iterations * tc.frames_per_batch - frames,
        device=device,
        storing_device=device,
        track_traj_ids=False,
        auto_register_policy_transforms=False,
    )
    replay_buffer = ReplayBuffer(
        storage=LazyTensorStorage(tc.frames_per_batch, device=device),
        sampler=SamplerWithoutReplacement(),
        batch_size=tc.minibatch_size,
    )
    state = {"actor": actor, "critic": critic, "optimizer": optimizer, "scheduler": scheduler}
    checkpoint_path, best_path = run_dir / CHECKPOINT_NAME, run_dir / BEST_CHECKPOINT_NAME
    interrupt, row, finished, tick = InterruptFlag(), {}, False, time.perf_counter()
    try:
        for batch in collector:
            add_advantages(batch, loss_module, n_agents)
            replay_buffer.extend(loss_inputs(batch, loss_module).reshape(-1))
            lr = scheduler.get_last_lr()[0]
            try:
                losses = ppo_update([replay_buffer], loss_module, optimizer, tc)
            except TrainingDiverged as err:
                raise TrainingDiverged(
                    f"iteration {iteration + 1}: {err}. Stopped; {checkpoint_path} keeps the "
                    "last saved iteration. Lower train.lr or train.max_grad_norm."
                ) from None
            scheduler.step()
            collector.update_policy_weights_()
            iteration, frames = iteration + 1, frames + batch.numel()
            seconds = time.perf_counter() - tick
            returns = ended_returns(batch)
            row = {
                "iteration": iteration,
                "frames": frames,
                "time/iteration_s": seconds,
                "time/fps": batch.numel() / seconds,
                "optim/lr": lr,
                "train/reward": batch["next", "agents", "reward"].mean().item(),
                "train/episodes": returns.numel(),
                "train/episode_return": returns.mean().item() if returns.numel() else math.nan,
                **{name: losses[key].mean().item() for key, name in LOSS_METRICS.items()},
                "optim/grad_norm": losses["grad_norm"].mean().item(),
                "optim/updates": losses.shape[0],
            }
            is_best = False
            if (tc.eval_every and iteration % tc.eval_every == 0) or iteration == tc.iterations:
                values = rollout_returns(
                    eval_env, actor, split_seed("validation", config.seed), config.task.max_steps
                )
                row["eval/episode_return"] = values.mean().item()
                row["eval/episode_return_std"] = values.std().item()
                is_best = row["eval/episode_return"] > best
                best = max(best, row["eval/episode_return"])
                log.info(
                    "iteration %d, %d frames: validation return %.3f ± %.3f%s",
                    iteration,
                    frames,
                    row["eval/episode_return"],
                    row["eval/episode_return_std"],
                    " (best so far)" if is_best else "",
                )
            row["time/elapsed_s"] = time.perf_counter() - started
            run_log.log(row)
            periodic = iteration % tc.checkpoint_every == 0 or iteration == tc.iterations
            paths = [checkpoint_path] * (periodic or interrupt.requested)
            paths += [best_path] * is_best
            if paths:
                saved = _training_state(config_dict, iteration, frames, observation_dim, state)
                saved["history"] = run_log.history
                for path in paths:
                    save_checkpoint(saved, path)
            if interrupt.requested:
                interrupt.hand_over()
                log.warning("interrupted; %s holds iteration %d", checkpoint_path, iteration)
                raise Interrupted(interrupt.signum)
            tick = time.perf_counter()
        finished = True
    finally:
        interrupt.restore()
        collector.shutdown()
        if run_log.history:
            run_log.plot()
        run_log.close()
    if finished and tc.test_episodes and best_path.is_file():
        run_test_vmas(config, actor, best_path, run_dir)
    return row


def _training_state(
    config_dict: dict[str, Any],
    iteration: int,
    frames: int,
    observation_dim: int,
    state: dict[str, Any],
) -> dict[str, Any]:
    """A VMAS run's checkpoint: the networks, optimiser and schedule, config, counters and
    torch's generator (the collector's episodes are not kept)."""
    return {
        "format_version": FORMAT_VERSION,
        "config": config_dict,
        "observation_dim": observation_dim,
        "iteration": iteration,
        "frames": frames,
        **{name: obj.state_dict() for name, obj in state.items()},
        "rng": {"torch": torch.get_rng_state()},
    }


def run_test_vmas(config: Config, actor: nn.Module, best_path: Path, run_dir: Path) -> dict:
    """The returns of ``best_path``'s deterministic policy on ``train.test_episodes`` test
    episodes (the test split's seed), in ``run_dir/test_metrics.json``: mean, standard
    deviation, a 95 % interval of the mean (normal) and every episode's return."""
    tc = config.train
    actor.load_state_dict(load_checkpoint(best_path, config.device)["actor"])
    seed = split_seed("test", config.seed)
    env = make_vmas_env(config, tc.test_episodes, seed)
    values = rollout_returns(env, actor, seed, config.task.max_steps)
    half = 1.96 * values.std().item() / math.sqrt(values.numel())
    result = {
        "task": config.task.name,
        "model": config.task.model,
        "checkpoint": str(best_path),
        "episodes": values.numel(),
        "return": values.mean().item(),
        "return_std": values.std().item(),
        "return_ci95": [values.mean().item() - half, values.mean().item() + half],
        "returns": values.tolist(),
    }
    (run_dir / TEST_METRICS_NAME).write_text(json.dumps(result, indent=1))
    log.info(
        "test: %d episodes, return %.3f [%.3f, %.3f], in %s",
        result["episodes"],
        result["return"],
        *result["return_ci95"],
        run_dir / TEST_METRICS_NAME,
    )
    return result
