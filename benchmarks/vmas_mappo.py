"""TorchRL's MAPPO recipe on a VMAS scenario: the reference that ``task=vmas/<scenario>`` runs
are compared with (results/vmas.md).

The loop and the models are those of TorchRL's ``sota-implementations/multiagent/mappo_ippo.py``
(written here, since pip's torchrl does not ship it): a shared-parameter MultiAgentMLP actor
(2 × 256 Tanh) with a TanhNormal policy, a centralised MultiAgentMLP critic, ClipPPOLoss
(clip 0.2, no entropy bonus, advantages not normalised) with GAE (γ = 0.9, λ = 0.9), Adam at
5e-5 and the gradient clipped at 40, the recipe's ``mappo_ippo.yaml``; the batch is 6,000 frames
(60 sub-envs × 100 steps) of 10 epochs of 400-frame minibatches, the recipe's earlier shape,
which the corridor runs share (benchmarks/train_throughput.py), where today's yaml collects
60,000 frames per batch. Validation and test are ``afor_trl.vmas_task``'s: the same episodes
(split seeds), the same deterministic returns; the recipe keeps its last policy, which is the one
tested.

    python benchmarks/vmas_mappo.py --scenario navigation --seed 0 --frames 300000 --out DIR
    python benchmarks/vmas_mappo.py --scenario passage --scenario-kwargs '{}' --out DIR

``DIR`` receives ``metrics.csv`` (iteration, frames, elapsed s, train and validation return) and
``test_metrics.json`` (as a ``task=vmas`` run's).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import time
from pathlib import Path

import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs import RewardSum, TransformedEnv
from torchrl.envs.libs.vmas import VmasEnv
from torchrl.objectives import ClipPPOLoss, ValueEstimators

from afor_trl.evaluation import split_seed
from afor_trl.vmas_task import (
    EPISODE_RETURN_KEY,
    ended_returns,
    make_mappo_actor_critic,
    rollout_returns,
)

RECIPE = {
    "max_steps": 100,
    "frames_per_batch": 6_000,
    "num_epochs": 10,
    "minibatch_size": 400,
    "lr": 5e-5,
    "max_grad_norm": 40.0,
    "gamma": 0.9,
    "lmbda": 0.9,
    "clip_epsilon": 0.2,
    "entropy_eps": 0.0,
    "num_cells": 256,
}


def make_env(scenario: str, num_envs: int, seed: int, kwargs: dict) -> TransformedEnv:
    env = VmasEnv(
        scenario=scenario,
        num_envs=num_envs,
        continuous_actions=True,
        max_steps=RECIPE["max_steps"],
        device="cpu",
        seed=seed,
        **kwargs,
    )
    return TransformedEnv(env, RewardSum(in_keys=[env.reward_key], out_keys=[EPISODE_RETURN_KEY]))


def expand_done(batch):
    """The recipe's DoneTransform: the root done flags copied to every agent."""
    for key in ("done", "terminated"):
        flag = batch.get(("next", key))
        shape = batch.get(("next", "agents", "reward")).shape
        batch.set(("next", "agents", key), flag.unsqueeze(-1).expand(shape))
    return batch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="navigation")
    parser.add_argument(
        "--scenario-kwargs",
        type=json.loads,
        default={"n_agents": 5},
        help='the scenario\'s kwargs as JSON (passage: "{}", its team is always 5 agents)',
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frames", type=int, default=300_000)
    parser.add_argument("--eval-every", type=int, default=5, help="iterations")
    parser.add_argument("--eval-episodes", type=int, default=100)
    parser.add_argument("--test-episodes", type=int, default=200)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    kwargs = args.scenario_kwargs
    started = time.perf_counter()

    fpb = RECIPE["frames_per_batch"]
    train_seed = split_seed("train", args.seed)
    env = make_env(args.scenario, fpb // RECIPE["max_steps"], train_seed, kwargs)
    eval_env = make_env(
        args.scenario, args.eval_episodes, split_seed("validation", args.seed), kwargs
    )
    actor, critic = make_mappo_actor_critic(env, RECIPE["num_cells"], centralised_critic=True)
    iterations = math.ceil(args.frames / fpb)
    collector = Collector(
        env,
        actor,
        frames_per_batch=fpb,
        total_frames=iterations * fpb,
        postproc=expand_done,
        auto_register_policy_transforms=False,  # the policy is not recurrent
    )
    replay_buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(fpb),
        sampler=SamplerWithoutReplacement(),
        batch_size=RECIPE["minibatch_size"],
    )
    loss_module = ClipPPOLoss(
        actor_network=actor,
        critic_network=critic,
        clip_epsilon=RECIPE["clip_epsilon"],
        entropy_coeff=RECIPE["entropy_eps"],
        normalize_advantage=False,
    )
    loss_module.set_keys(
        reward=env.reward_key,
        action=env.action_key,
        value=("agents", "state_value"),
        done=("agents", "done"),
        terminated=("agents", "terminated"),
    )
    loss_module.make_value_estimator(
        ValueEstimators.GAE, gamma=RECIPE["gamma"], lmbda=RECIPE["lmbda"]
    )
    optim = torch.optim.Adam(loss_module.parameters(), RECIPE["lr"])

    rows, frames = [], 0
    with open(args.out / "metrics.csv", "w", newline="") as f:
        columns = ["iteration", "frames", "time/elapsed_s"]
        writer = csv.DictWriter(f, [*columns, "train/episode_return", "eval/episode_return"])
        writer.writeheader()
        for i, batch in enumerate(collector, start=1):
            with torch.no_grad():
                loss_module.value_estimator(
                    batch,
                    params=loss_module.critic_network_params,
                    target_params=loss_module.target_critic_network_params,
                )
            frames += batch.numel()
            replay_buffer.extend(batch.reshape(-1))
            for _ in range(RECIPE["num_epochs"]):
                for _ in range(fpb // RECIPE["minibatch_size"]):
                    loss_vals = loss_module(replay_buffer.sample())
                    loss = (
                        loss_vals["loss_objective"]
                        + loss_vals["loss_critic"]
                        + loss_vals["loss_entropy"]
                    )
                    loss.backward()
                    torch.nn.utils.clip_grad_norm_(
                        loss_module.parameters(), RECIPE["max_grad_norm"]
                    )
                    optim.step()
                    optim.zero_grad()
            collector.update_policy_weights_()
            returns = ended_returns(batch)
            row = {
                "iteration": i,
                "frames": frames,
                "train/episode_return": returns.mean().item() if returns.numel() else math.nan,
                "eval/episode_return": "",
            }
            if i % args.eval_every == 0 or i == iterations:
                row["eval/episode_return"] = (
                    rollout_returns(
                        eval_env, actor, split_seed("validation", args.seed), RECIPE["max_steps"]
                    )
                    .mean()
                    .item()
                )
                value = row["eval/episode_return"]
                print(f"iteration {i}, {frames} frames: validation return {value:.3f}")
            row["time/elapsed_s"] = time.perf_counter() - started
            writer.writerow(row)
            f.flush()
            rows.append(row)
    collector.shutdown()
    train_seconds = time.perf_counter() - started
    test_seed = split_seed("test", args.seed)
    values = rollout_returns(
        make_env(args.scenario, args.test_episodes, test_seed, kwargs),
        actor,
        test_seed,
        RECIPE["max_steps"],
    )
    half = 1.96 * values.std().item() / math.sqrt(values.numel())
    result = {
        "task": f"vmas/{args.scenario}",
        "model": "torchrl-mappo-recipe",
        "recipe": RECIPE,
        "frames": frames,
        "train_seconds": train_seconds,
        "total_seconds": time.perf_counter() - started,
        "episodes": values.numel(),
        "return": values.mean().item(),
        "return_std": values.std().item(),
        "return_ci95": [values.mean().item() - half, values.mean().item() + half],
        "returns": values.tolist(),
    }
    (args.out / "test_metrics.json").write_text(json.dumps(result, indent=1))
    print(f"test: {values.numel()} episodes, return {result['return']:.3f} ± {half:.3f}")


if __name__ == "__main__":
    main()
