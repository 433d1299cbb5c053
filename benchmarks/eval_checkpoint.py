"""Evaluates a training checkpoint with the deterministic policy on fresh seeded episodes.

    python benchmarks/eval_checkpoint.py outputs/<run>/best_checkpoint.pt \
        --episodes 200 --seeds 123 456 --max-steps 400 750 [env.features=... overrides]

The run's own config comes from the checkpoint; ``key=value`` overrides after it change the
evaluation setup (e.g. ``corridor=curved``), not the model. ``--max-steps`` sets
``env.max_steps``. Prints SR, team success, formation error, return and episode length.
"""

from __future__ import annotations

import argparse
import dataclasses

import torch

from afor_trl.checkpoint import load_checkpoint
from afor_trl.config import config_with_overrides, validate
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
    p.add_argument("overrides", nargs="*", help="key=value changes to the run's config")
    args = p.parse_intermixed_args()
    if any(o.split("=")[0].lstrip("+~").startswith("model.") for o in args.overrides):
        p.error("the model is the checkpoint's: model.* cannot be overridden")
    state = load_checkpoint(args.checkpoint, torch.device("cpu"))
    print(f"{args.checkpoint}: iteration {state['iteration']}, {state['frames']} frames")
    for max_steps in args.max_steps:
        overrides = [*args.overrides, f"env.max_steps={max_steps}"]
        config = validate(config_with_overrides(state["config"], overrides))
        for formation, n in config.tasks:  # each formation and team size of the run
            offsets = formation_offsets(formation, n)
            for seed in args.seeds:
                env = make_env(config, args.episodes, seed, formation=formation, n_robots=n)
                actor, _ = make_afor_actor_critic(env, **dataclasses.asdict(config.model))
                actor.load_state_dict(state["actor"])
                metrics = evaluate(env, actor, max_steps, torch.cdist(offsets, offsets), seed)
                shown = ", ".join(f"{k} {v:.3f}" for k, v in metrics.items())
                print(
                    f"{formation} n={n}, max_steps {max_steps}, seed {seed}, {args.episodes} "
                    f"episodes: {shown}"
                )


if __name__ == "__main__":
    main()
