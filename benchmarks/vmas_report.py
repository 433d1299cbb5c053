"""The table and curves of results/vmas.md from finished runs: this trainer's
(``python -m afor_trl.train task=vmas/<scenario> seed=<k>
hydra.run.dir=DIR/<name>_<scenario>_s<k>``) and TorchRL's MAPPO recipe's
(``benchmarks/vmas_mappo.py --out DIR/mappo_<scenario>_s<k>``).

    python benchmarks/vmas_report.py DIR --scenario navigation --plot results/vmas_navigation.png

For each setup (the run directories' name before ``_<scenario>_s<k>``) it prints the seeds, the
test return of each seed's tested policy (200 test-split episodes) with the mean and a two-stage
bootstrap 95 % interval over seeds and episodes, the last validation return, the validation
return each seed had reached within the quickest setup's wall time, and the training wall time
(median over seeds, evaluations included, the end-of-run test not); the plot has the
validation return against frames and against wall time, one line per seed. With
``--goal-distance`` it replays each run's test episodes with its best checkpoint (the recipe's
runs keep none) and tables how far the agents end from their goals.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
from collections import defaultdict
from pathlib import Path

import torch

from afor_trl.metrics import bootstrap_ci


def read_rows(run: Path) -> list[dict[str, float]]:
    with open(run / "metrics.csv", newline="") as f:
        return [
            {k: float(v) for k, v in row.items() if v not in ("", None)}
            for row in csv.DictReader(f)
        ]


def goal_distance_row(run: Path) -> str:
    """A table row: ``run``'s best checkpoint replayed on its test episodes (the test split's
    seed, deterministic, as its end-of-run test), with the agents' distance to their goals at
    the start and at the end of each episode."""
    from afor_trl.checkpoint import load_checkpoint
    from afor_trl.config import config_with_overrides, validate
    from afor_trl.evaluation import split_seed
    from afor_trl.vmas_task import deterministic_rollout, make_vmas_actor_critic, make_vmas_env

    state = load_checkpoint(run / "best_checkpoint.pt", "cpu")
    config = validate(config_with_overrides(state["config"]))
    seed = split_seed("test", config.seed)
    env = make_vmas_env(config, config.train.test_episodes, seed)
    actor, _ = make_vmas_actor_critic(env, config)
    actor.load_state_dict(state["actor"])
    rollout = deterministic_rollout(env, actor, seed, config.task.max_steps)
    start = rollout["agents", "observation"][:, 0, :, 4:6].norm(dim=-1)  # [episodes, agents]
    end = rollout["next", "agents", "observation"][:, -1, :, 4:6].norm(dim=-1)
    near = end < 0.1
    return (
        f"| {run.name} | {start.mean():.2f} | {end.mean():.2f} | {100 * near.float().mean():.1f} % "
        f"| {100 * near.all(-1).float().mean():.1f} % |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path)
    parser.add_argument("--scenario", default="navigation")
    parser.add_argument("--plot", type=Path)
    parser.add_argument(
        "--goal-distance",
        action="store_true",
        help="also replay each run's test episodes with its best checkpoint and report how far "
        "the agents end from their goals (observation features 4:6, the goal relative to the "
        "agent, in navigation and passage)",
    )
    args = parser.parse_args()
    setups: dict[str, list[Path]] = defaultdict(list)
    for run in sorted(args.runs.glob(f"*_{args.scenario}_s[0-9]")):
        if (run / "test_metrics.json").is_file():
            setups[run.name.rsplit(f"_{args.scenario}_s", 1)[0]].append(run)
    print(f"VMAS `{args.scenario}`: test return (mean over agents, sum over the episode)\n")
    done = {name: runs for name, runs in setups.items()}
    rows_of = {name: [read_rows(r) for r in runs] for name, runs in done.items()}
    walls = {
        name: statistics.median(rs[-1]["time/elapsed_s"] for rs in rows)
        for name, rows in rows_of.items()
    }
    budget = min(walls.values(), default=0.0)  # the quickest setup's wall time
    print(
        "| setup | seeds | test return per seed | mean [95 % interval] | last validation "
        f"return | validation return at {budget / 60:.1f} min | training wall time (median) |"
    )
    print("|---|---|---|---|---|---|---|")
    curves = {}
    for name, runs in done.items():
        tests = [json.loads((r / "test_metrics.json").read_text()) for r in runs]
        rows = rows_of[name]
        returns = torch.tensor([t["returns"] for t in tests])
        mean, (low, high) = bootstrap_ci(returns)
        evals = [[r for r in rs if "eval/episode_return" in r] for rs in rows]
        last = statistics.mean(e[-1]["eval/episode_return"] for e in evals)
        # The last validation each seed had reached by the quickest setup's wall time.
        by_budget = [
            [r["eval/episode_return"] for r in e if r["time/elapsed_s"] <= budget] for e in evals
        ]
        at_budget = statistics.mean(v[-1] for v in by_budget if v) if any(by_budget) else None
        per_seed = ", ".join(f"{t['return']:.2f}" for t in tests)
        at_text = f"{at_budget:.2f}" if at_budget is not None else "–"
        print(
            f"| {name} | {len(runs)} | {per_seed} | {mean:.2f} [{low:.2f}, {high:.2f}] | "
            f"{last:.2f} | {at_text} | {walls[name] / 60:.1f} min |"
        )
        curves[name] = rows
    if args.goal_distance:
        print(
            "\n| run | agents' start distance to goal (m) | at the end (m) | agents within 0.1 m | "
            "episodes with every agent within 0.1 m |"
        )
        print("|---|---|---|---|---|")
        for runs in done.values():
            for run in runs:
                if (run / "best_checkpoint.pt").is_file():
                    print(goal_distance_row(run))
    if args.plot:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(11, 4))
        by_frames, by_time = fig.subplots(1, 2, sharey=True)
        for (name, rows), colour in zip(curves.items(), ("C0", "C1", "C2", "C3"), strict=False):
            for k, rs in enumerate(rows):
                evals = [r for r in rs if "eval/episode_return" in r]
                y = [r["eval/episode_return"] for r in evals]
                label = name if k == 0 else None
                by_frames.plot([r["frames"] for r in evals], y, color=colour, label=label)
                by_time.plot([r["time/elapsed_s"] / 60 for r in evals], y, color=colour)
        by_frames.set_xlabel("frames")
        by_time.set_xlabel("wall time (min)")
        by_frames.set_ylabel("validation return")
        by_frames.legend()
        for ax in (by_frames, by_time):
            ax.grid(alpha=0.3)
        fig.suptitle(f"VMAS {args.scenario}: validation return, one line per training seed")
        fig.tight_layout()
        fig.savefig(args.plot, dpi=100)
        print(f"\n{args.plot}")


if __name__ == "__main__":
    main()
