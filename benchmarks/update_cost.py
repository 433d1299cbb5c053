"""Milliseconds per PPO update (one minibatch: loss forward, backward, gradient clipping, Adam
step) of several AFOR model settings, and of TorchRL's MAPPO recipe on VMAS, timed in
alternation in one process.

Each setting gets its own modules, loss, optimiser and one collected 6,000-frame batch with its
advantages; then the settings take turns, one update each, for ``--rounds`` rounds, so that
all of them see the same machine load. Prints each one's median and its ratio to the first.
Run it with ``OMP_NUM_THREADS=1`` to time one core.

    python benchmarks/update_cost.py \\
        --variant "64-wide critic=model.critic_encoder_cells=null model.critic_latent_dim=null \\
                   model.critic_head_cells=null" \\
        --variant "shipped=" [--mappo] [--rounds 150] [--minibatch 400]

A variant is ``NAME=OVERRIDES``, the overrides separated by spaces (none: the shipped model).
"""

from __future__ import annotations

import argparse
import logging
import statistics
import time

import torch
from train_throughput import VMAS_AGENTS, PPOParts, afor_setup, ppo_parts, vmas_mappo_setup


def make_setup(overrides: list[str] | None, minibatch: int) -> PPOParts:
    """An AFOR setting (``overrides`` for Hydra), or MAPPO on VMAS when ``overrides`` is None,
    with one collected batch stored."""
    minibatch_override = f"train.minibatch_size={minibatch}"
    env, actor, critic, tc, n_agents = afor_setup(False, [*(overrides or []), minibatch_override])
    if overrides is None:
        env, actor, critic = vmas_mappo_setup(tc)
        n_agents = VMAS_AGENTS
    parts = ppo_parts(env, actor, critic, tc, n_agents, iterations=1)
    parts.store(next(iter(parts.collector)))
    parts.collector.shutdown()
    return parts


def timed_update(parts: PPOParts) -> float:
    tick = time.perf_counter()
    parts.update()
    return time.perf_counter() - tick


def parse_variant(text: str) -> tuple[str, list[str]]:
    name, sep, overrides = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"a variant is NAME=OVERRIDES, got {text!r}")
    return name, overrides.split()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--variant",
        type=parse_variant,
        action="append",
        default=[],
        help='NAME=OVERRIDES, e.g. "critic 32=model.critic_latent_dim=32"; repeatable',
    )
    parser.add_argument("--mappo", action="store_true", help="also TorchRL's MAPPO on VMAS")
    parser.add_argument("--rounds", type=int, default=150, help="updates per setting")
    parser.add_argument("--warmup", type=int, default=10, help="untimed rounds first")
    parser.add_argument(
        "--minibatch", type=int, default=400, help="frames per minibatch (divides 6,000)"
    )
    args = parser.parse_args()
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    variants = dict(args.variant or [("shipped", [])])
    if args.mappo:
        variants[f"MAPPO, VMAS navigation, {VMAS_AGENTS} agents"] = None
    setups = {}
    for name, overrides in variants.items():
        torch.manual_seed(0)
        setups[name] = make_setup(overrides, args.minibatch)

    seconds: dict[str, list[float]] = {name: [] for name in setups}
    for _ in range(args.warmup + args.rounds):
        for name, setup in setups.items():
            seconds[name].append(timed_update(setup))
    print(
        f"PPO update, {args.minibatch}-frame minibatch; torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads; median of {args.rounds} alternated updates\n"
    )
    print("| setting | ms / update | ratio to the first |")
    print("|---|---:|---:|")
    first = None
    for name, values in seconds.items():
        median = statistics.median(values[args.warmup :])
        first = median if first is None else first
        print(f"| {name} | {1000 * median:.2f} | {median / first:.3f} |")


if __name__ == "__main__":
    main()
