"""The generalisation report: trained policies on corridors and team sizes (SPEC §8).

    python benchmarks/generalisation.py --episodes 100 --sizes 3 5 7 9 \
        --run "wedge, n 3-9"=outputs/wedge_s0 --run "wedge, n 3-9"=outputs/wedge_s1 ... \
        --out results/generalisation

Each ``--run LABEL=DIR`` is one training run (its ``best_checkpoint.pt``, chosen on the
validation split, and its ``checkpoint.pt`` for the training time), or ``LABEL=FILE`` a policy
file of ``checkpoints/`` (``--export DIR`` writes them); runs with the same label
are the training seeds of one setting. Every policy is evaluated with the deterministic policy
on ``--episodes`` episodes per cell, from the test split's seeds (``afor_trl.evaluation``):
``narrowing``, ``bridge``, ``curved``, held-out ``random`` corridors and the user corridor of
the README, at each of ``--sizes`` and each formation of the run. A cell whose corridor the run
trained on is marked ``(trained)``. Where the run's own end-of-run test
(``test_metrics.json``, the same split and policy) holds every cell with ``--episodes``
episodes, its rows are taken as they are. Writes ``OUT.md`` (means over seeds, with each seed's SR,
failures included) and ``OUT.json`` (every run's every cell).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections import defaultdict
from pathlib import Path

import torch
from torch import nn

from afor_trl.checkpoint import (
    BEST_CHECKPOINT_NAME,
    CHECKPOINT_NAME,
    load_checkpoint,
    load_policy,
    policy_of,
)
from afor_trl.config import Config, config_with_overrides, validate
from afor_trl.evaluation import TEST_PRESETS, USER, evaluate_cells, make_env
from afor_trl.experiments import export_run
from afor_trl.modules import make_afor_actor_critic
from afor_trl.train import TEST_METRICS_NAME

CORRIDORS = (*TEST_PRESETS, "random", USER)


def load_run(source: Path) -> tuple[dict, Config, nn.Module]:
    """The policy of a run directory (its best checkpoint, with the final one's history) or of
    a policy file of ``checkpoints/``: the policy dict, its config and its actor."""
    if source.is_dir():
        last = load_checkpoint(source / CHECKPOINT_NAME, "cpu")
        best = policy_of(load_checkpoint(source / BEST_CHECKPOINT_NAME, "cpu"), last)
    else:
        best = load_policy(source, "cpu")
    config = validate(config_with_overrides(best["config"]))
    actor, _ = make_afor_actor_critic(make_env(config, 1, 0), **dataclasses.asdict(config.model))
    actor.load_state_dict(best["actor"])
    return best, config, actor


def evaluate_run(source: Path, sizes: list[int], episodes: int, safety: str | None = None) -> dict:
    """A run directory (its best and final checkpoints) or a policy file of ``checkpoints/``,
    executed with its own ``env.safety`` or with ``safety``."""
    best, config, actor = load_run(source)
    trained_safety = config.env.safety
    config = config.executed()
    tested_safety = config.env.safety  # the layer of the run's own test
    if safety is not None:
        config.env.safety = safety
    cells = [(c, f, n) for c in CORRIDORS for f in config.formation.names for n in sizes]
    tick = time.perf_counter()
    # The run's own end-of-run test (the same split, the same policy) where it holds the cells.
    tested = source / TEST_METRICS_NAME
    done = json.loads(tested.read_text()) if tested.is_file() else []
    if config.env.safety != tested_safety:  # that test ran with the run's own layer
        done = []
    done = {(r["corridor"], r["formation"], r["n_robots"]): r for r in done}
    if all(cell in done and done[cell]["episodes"] == episodes for cell in cells):
        rows = [done[cell] for cell in cells]
    else:
        rows = evaluate_cells(actor, config, cells, episodes=episodes, split="test")
    history = best.get("run_history", [])
    return {
        "run": str(source),
        "seed": config.seed,
        "trained_corridor": config.corridor.name,
        "trained_sizes": list(config.team_sizes),
        "formations": list(config.formation.names),
        "trained_safety": trained_safety,
        "safety": config.env.safety,
        "frames": best.get("run_frames", best["frames"]),
        "train_minutes": history[-1]["time/elapsed_s"] / 60 if history else float("nan"),
        "best_iteration": best["iteration"],
        "best_frames": best["frames"],
        "eval_seconds": time.perf_counter() - tick,
        "cells": rows,
    }


@torch.no_grad()
def draw_episodes(source: Path, n: int, path: Path, safety: str | None = None) -> None:
    """One test-split episode of the policy of ``source`` on each corridor of the report, with
    ``n`` robots: trails of the whole episode, robots at its end (red rims: blocked moves)."""
    from matplotlib.figure import Figure
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from afor_trl.evaluation import split_seed
    from envs.render import draw_frame

    _, config, actor = load_run(source)
    config = config.executed()
    config.env.safety = safety or config.env.safety
    fig = Figure(figsize=(3.2 * len(CORRIDORS), 5.5))
    axes = fig.subplots(1, len(CORRIDORS))
    for k, (ax, corridor) in enumerate(zip(axes, CORRIDORS, strict=True)):
        seed = split_seed("test", config.seed, 63 - k)  # test-split episodes, none reported
        env = make_env(config, 1, seed, n_robots=n, corridor=corridor)
        td = env.reset()
        trail = [env.sim.pos[0].clone()]
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            for _ in range(config.env.max_steps):
                td = env.step(actor(td))
                trail.append(env.sim.pos[0].clone())
                if td["next", "done"].any():
                    break
                td = td["next"]
        reached = int(env.sim.reached[0].sum())
        draw_frame(
            env.sim,
            0,
            ax,
            trails=torch.stack(trail),
            title=f"{corridor}: {reached}/{n} at goal, {len(trail) - 1} steps",
        )
    fig.tight_layout()
    fig.savefig(path, dpi=70)


def report(results: dict[str, list[dict]], episodes: int, sizes: list[int]) -> str:
    lines = [
        "Deterministic policies (best_checkpoint.pt, chosen on the validation split), "
        f"{episodes} test-split episodes per cell and seed. SR: robots at their goal with no "
        "collision; team: every robot of the episode. Mean over training seeds, with each "
        "seed's SR in brackets.",
        "",
    ]
    for label, runs in results.items():
        minutes = [r["train_minutes"] for r in runs]
        lines += [
            f"## {label}",
            "",
            f"Training seeds {[r['seed'] for r in runs]}; trained on "
            f"`{runs[0]['trained_corridor']}` with n = {runs[0]['trained_sizes']}; "
            f"{runs[0]['frames'] / 1e6:.1f}M frames in "
            f"{min(minutes):.1f}–{max(minutes):.1f} min each; best checkpoints at "
            f"{[round(r['best_frames'] / 1e6, 2) for r in runs]}M frames. "
            f"Trained with env.safety={runs[0].get('trained_safety', 'none')}, executed with "
            f"env.safety={runs[0].get('safety', 'none')}.",
            "",
            "| formation | corridor | "
            + " | ".join(f"n={n} SR (seeds) / team" for n in sizes)
            + " | formation error (m) |",
            "|---|---|" + "---|" * len(sizes) + "---:|",
        ]
        cells = defaultdict(list)
        for run in runs:
            for row in run["cells"]:
                cells[(row["formation"], row["corridor"], row["n_robots"])].append(row)
        for formation in runs[0]["formations"]:
            for corridor in CORRIDORS:
                trained = ""
                if corridor == runs[0]["trained_corridor"]:
                    trained = " (held-out draws)" if corridor == "random" else " (trained)"
                parts, errors = [], []
                for n in sizes:
                    rows = cells[(formation, corridor, n)]
                    sr = [r["sr"] for r in rows]
                    team = sum(r["team_success"] for r in rows) / len(rows)
                    errors += [r["formation_error"] for r in rows]
                    seeds = " ".join(f"{100 * v:.0f}" for v in sr)
                    parts.append(f"**{100 * sum(sr) / len(sr):.1f}** ({seeds}) / {100 * team:.0f}")
                error = sum(errors) / len(errors)
                lines.append(
                    f"| {formation} | {corridor}{trained} | "
                    + " | ".join(parts)
                    + f" | {error:.3f} |"
                )
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", action="append", required=True, help="LABEL=RUN_DIR, repeatable")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--sizes", type=int, nargs="+", default=[3, 5, 7, 9])
    p.add_argument("--out", type=Path, required=True, help="OUT.md and OUT.json are written")
    p.add_argument("--title", default="Generalisation")
    p.add_argument("--preamble", type=Path, help="markdown placed after the title")
    p.add_argument("--export", type=Path, help="write each run's policy file to this folder")
    p.add_argument(
        "--safety",
        choices=["none", "brake"],
        help="execute every policy with (brake) or without (none) the braking layer; "
        "default: each run's own env.safety",
    )
    p.add_argument(
        "--figure", type=int, metavar="N", help="also draw OUT_<label>.png: an episode per corridor"
    )
    args = p.parse_args()
    torch.set_num_threads(1)
    results: dict[str, list[dict]] = defaultdict(list)
    for spec in args.run:
        label, sep, source = spec.partition("=")
        source = Path(source)
        if not sep or not (source.is_file() or (source / BEST_CHECKPOINT_NAME).is_file()):
            p.error(f"--run {spec!r}: need LABEL=DIR with DIR/{BEST_CHECKPOINT_NAME}, or a file")
        run = evaluate_run(source, args.sizes, args.episodes, args.safety)
        print(
            f"{label} seed {run['seed']}: {len(run['cells'])} cells in {run['eval_seconds']:.0f} s"
        )
        results[label].append(run)
        if args.export and source.is_dir():
            entry = export_run(source, args.export)
            run["policy_file"] = str(args.export / entry["file"])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if args.figure:
        for label, runs in results.items():
            slug = "".join(c if c.isalnum() else "_" for c in label).strip("_")
            figure = args.out.with_name(f"{args.out.name}_{slug}.png")
            draw_episodes(Path(runs[0]["run"]), args.figure, figure, args.safety)
            print(f"{label}: {figure}")
    args.out.with_suffix(".json").write_text(json.dumps(results, indent=1))
    preamble = args.preamble.read_text().strip() + "\n\n" if args.preamble else ""
    text = f"# {args.title}\n\n{preamble}" + report(results, args.episodes, args.sizes)
    args.out.with_suffix(".md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
