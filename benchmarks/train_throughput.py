"""Frames per second of whole PPO iterations: AFOR on the corridor env, and TorchRL's MAPPO
recipe on VMAS ``navigation`` (when ``vmas`` is installed), with the same settings.

One iteration = collect 6,000 frames (60 sub-envs × 100 steps), GAE, 10 epochs of 400-frame
minibatches (150 Adam steps), as TorchRL's ``sota-implementations/multiagent/mappo_ippo.yaml``.
Both run the same loop, built from the training script's own pieces (``make_loss_module``,
``add_advantages``); evaluation, metrics and checkpoints are left out. The two setups take
turns, one iteration each, so that both see the same load on a shared machine; the script
prints each one's median over the timed iterations and the median of the paired ratios.

    python benchmarks/train_throughput.py [--iterations 5] [--warmup 1] [--no-vmas] [--set ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import logging
import statistics
import time
from collections.abc import Iterator
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs import EnvBase
from torchrl.modules import ProbabilisticActor
from torchrl.objectives import ClipPPOLoss

from afor_trl.config import TrainConfig, compose_config, validate
from afor_trl.modules import make_afor_actor_critic
from afor_trl.train import (
    add_advantages,
    loss_inputs,
    make_env,
    make_loss_module,
    make_optimizer,
    optimizer_step,
)
from afor_trl.vmas_task import make_mappo_actor_critic

# TorchRL's MAPPO recipe's PPO shape; the AFOR modules and features are the shipped
# defaults (conf/model/gnn.yaml, conf/env/default.yaml) unless --wide pins the 128-wide modules and
# plain invariant features the first figures in results/train_throughput.md were taken with.
PPO_OVERRIDES = ["train.epochs=10", "train.minibatch_size=400"]
# The setup of the recorded comparisons (results/train_throughput.md): one task, a wedge of 5 on
# `narrowing` with 60 sub-envs, the paper's eq. (1) and point waypoints, whatever the training
# defaults are now (a run over team sizes on random corridors).
PPO_OVERRIDES += [
    "corridor=narrowing",
    "n_robots=5",
    "train.num_envs=60",
    "env.waypoints=point",
    "model.aggregation=afor",
]
WIDE_OVERRIDES = [
    "model.encoder_cells=[128,128,128]",
    "model.latent_dim=128",
    "model.head_cells=128",
    "model.message_cells=128",
    "model.critic_encoder_cells=null",
    "model.critic_latent_dim=null",
    "model.critic_head_cells=null",
    "env.features=invariant",
    "env.n_rays=0",
]
VMAS_AGENTS = 5
VMAS_MAX_STEPS = 100
MAPPO_CELLS = 256  # mappo_ippo.py: depth 2, 256 cells, Tanh


@dataclass
class PPOParts:
    """The pieces of ``afor_trl.train``'s loop for one setup."""

    loss_module: ClipPPOLoss
    optimizer: torch.optim.Optimizer
    collector: Collector
    replay_buffer: ReplayBuffer
    n_agents: int
    max_grad_norm: float

    def store(self, batch: TensorDictBase) -> None:
        """GAE over a collected batch, then its loss inputs into the replay buffer."""
        add_advantages(batch, self.loss_module, self.n_agents)
        self.replay_buffer.extend(loss_inputs(batch, self.loss_module).reshape(-1))

    def update(self) -> None:
        """One PPO update on a fresh minibatch of the stored batch."""
        loss_td = self.loss_module(self.replay_buffer.sample())
        optimizer_step(loss_td, self.loss_module, self.optimizer, self.max_grad_norm)


def ppo_parts(
    env: EnvBase,
    actor: ProbabilisticActor,
    critic: nn.Module,
    tc: TrainConfig,
    n_agents: int,
    iterations: int,
) -> PPOParts:
    """Loss, optimiser, a collector of ``iterations`` batches and the replay buffer, built as
    ``afor_trl.train`` builds them."""
    loss_module = make_loss_module(actor, critic, tc)
    collector = Collector(
        env,
        actor,
        frames_per_batch=tc.frames_per_batch,
        total_frames=iterations * tc.frames_per_batch,
        track_traj_ids=False,
        auto_register_policy_transforms=False,
    )
    replay_buffer = ReplayBuffer(
        storage=LazyTensorStorage(tc.frames_per_batch),
        sampler=SamplerWithoutReplacement(),
        batch_size=tc.minibatch_size,
    )
    optimizer = make_optimizer(loss_module, tc)
    return PPOParts(loss_module, optimizer, collector, replay_buffer, n_agents, tc.max_grad_norm)


def iteration_seconds(parts: PPOParts, tc: TrainConfig, iterations: int) -> Iterator[float]:
    """Yields the wall-clock seconds of each of ``iterations`` PPO iterations (collection
    included), one per ``next``, so that two setups can be timed in alternation."""
    batches = iter(parts.collector)
    try:
        for _ in range(iterations):
            tick = time.perf_counter()
            parts.store(next(batches))
            for _ in range(tc.epochs * (tc.frames_per_batch // tc.minibatch_size)):
                parts.update()
            parts.collector.update_policy_weights_()
            yield time.perf_counter() - tick
    finally:  # also when the caller closes the generator early
        parts.collector.shutdown()


def afor_setup(
    wide: bool = False, extra: list[str] | None = None
) -> tuple[EnvBase, ProbabilisticActor, nn.Module, TrainConfig, int]:
    """AFOR, wedge of 5, narrowing corridor, the shipped model with :data:`PPO_OVERRIDES`
    (and :data:`WIDE_OVERRIDES` when ``wide``, then the Hydra overrides ``extra``)."""
    overrides = PPO_OVERRIDES + (WIDE_OVERRIDES if wide else []) + (extra or [])
    config = validate(compose_config(overrides))
    env = make_env(config, config.train.num_envs, seed=0)
    actor, critic = make_afor_actor_critic(env, **dataclasses.asdict(config.model))
    return env, actor, critic, config.train, config.n_robots


def vmas_mappo_setup(tc: TrainConfig) -> tuple[EnvBase, ProbabilisticActor, nn.Module]:
    """TorchRL's MAPPO recipe on VMAS navigation: shared-parameter MultiAgentMLP actor,
    centralised MultiAgentMLP critic."""
    from torchrl.envs.libs.vmas import VmasEnv

    env = VmasEnv(
        scenario="navigation",
        num_envs=tc.frames_per_batch // VMAS_MAX_STEPS,
        continuous_actions=True,
        max_steps=VMAS_MAX_STEPS,
        device="cpu",
        seed=0,
        n_agents=VMAS_AGENTS,
    )
    actor, critic = make_mappo_actor_critic(env, MAPPO_CELLS)
    return env, actor, critic


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=5, help="timed iterations")
    parser.add_argument("--warmup", type=int, default=1, help="untimed iterations first")
    parser.add_argument("--no-vmas", action="store_true", help="AFOR only")
    parser.add_argument(
        "--wide", action="store_true", help="128-wide AFOR modules, invariant features, no rays"
    )
    parser.add_argument(
        "--set",
        nargs="*",
        default=[],
        help="more Hydra overrides for AFOR, e.g. model.shared_trunk=true",
    )
    args = parser.parse_args()
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # keeps its INFO lines out of the table
    torch.manual_seed(0)

    env, actor, critic, tc, n_robots = afor_setup(args.wide, args.set)
    width = " ".join(["128-wide" if args.wide else "default", *args.set])
    setups = {
        f"AFOR ({width} modules), corridor env, wedge of {n_robots}": (
            env,
            actor,
            critic,
            n_robots,
        )
    }
    if not args.no_vmas and importlib.util.find_spec("vmas") is not None:
        setups[f"MAPPO (TorchRL recipe), VMAS navigation, {VMAS_AGENTS} agents"] = (
            *vmas_mappo_setup(tc),
            VMAS_AGENTS,
        )

    print(
        f"PPO iteration: {tc.frames_per_batch} frames, {tc.epochs} epochs of "
        f"{tc.minibatch_size}-frame minibatches; torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads; median of {args.iterations} iterations after "
        f"{args.warmup} warm-up\n"
    )
    print("| setup | s / iteration | frames / s |")
    print("|---|---:|---:|")
    # The setups take turns, one iteration each, so that both see the same machine load; the
    # ratio is the median of the paired ratios.
    iterations = args.warmup + args.iterations
    timers = {
        name: iteration_seconds(
            ppo_parts(env, actor, critic, tc, n_agents, iterations), tc, iterations
        )
        for name, (env, actor, critic, n_agents) in setups.items()
    }
    seconds: dict[str, list[float]] = {name: [] for name in setups}
    for _ in range(iterations):
        for name, timer in timers.items():
            seconds[name].append(next(timer))
    for timer in timers.values():
        timer.close()
    for name, values in seconds.items():
        median = statistics.median(values[args.warmup :])
        print(f"| {name} | {median:.2f} | {tc.frames_per_batch / median:,.0f} |")
    if len(seconds) == 2:
        afor, mappo = (values[args.warmup :] for values in seconds.values())
        ratios = sorted(m / a for a, m in zip(afor, mappo, strict=True))
        print(
            f"\nAFOR / MAPPO-on-VMAS throughput ratio: {statistics.median(ratios):.2f} "
            f"(median of {len(ratios)} paired iterations; range {ratios[0]:.2f}–{ratios[-1]:.2f})"
        )


if __name__ == "__main__":
    main()
