"""Evaluates a training checkpoint with the deterministic policy on fresh seeded episodes.

    python benchmarks/eval_checkpoint.py outputs/<run>/checkpoint.pt formation=wedge n_robots=5 \
        --episodes 200 --seeds 123 456 --max-steps 400 750

The Hydra overrides after the checkpoint must be the run's own (the checkpoint's actor is
loaded into the modules they build). Prints SR, team success, formation error, return and
episode length.
"""

from __future__ import annotations

import argparse
import dataclasses

import torch

from afor_trl.checkpoint import load_checkpoint
from afor_trl.config import compose_config, validate
from afor_trl.metrics import evaluate
from afor_trl.modules import make_afor_actor_critic
from afor_trl.train import make_env
from envs import formation_offsets


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--seeds", type=int, nargs="+", default=[123, 456])
    p.add_argument("--max-steps", type=int, nargs="+", default=[400])
    p.add_argument("overrides", nargs="*", help="the run's Hydra overrides")
    args = p.parse_intermixed_args()
    state = load_checkpoint(args.checkpoint, torch.device("cpu"))
    for max_steps in args.max_steps:
        config = validate(compose_config([*args.overrides, f"env.max_steps={max_steps}"]))
        offsets = formation_offsets(config.formation.name, config.n_robots)
        for seed in args.seeds:
            env = make_env(config, args.episodes, seed=seed)
            actor, _ = make_afor_actor_critic(env, **dataclasses.asdict(config.model))
            actor.load_state_dict(state["actor"])
            metrics = evaluate(env, actor, max_steps, torch.cdist(offsets, offsets), seed)
            shown = ", ".join(f"{k} {v:.3f}" for k, v in metrics.items())
            print(f"max_steps {max_steps}, seed {seed}, {args.episodes} episodes: {shown}")


if __name__ == "__main__":
    main()
