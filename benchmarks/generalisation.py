"""The generalisation report: trained policies on corridors and team sizes (SPEC §8).

    python benchmarks/generalisation.py --episodes 100 --sizes 3 5 7 9 \
        --run "wedge, n 3-9"=outputs/wedge_s0 --run "wedge, n 3-9"=outputs/wedge_s1 ... \
        --out results/generalisation

Each ``--run LABEL=DIR`` is one training run (its ``best_checkpoint.pt``, chosen on the
validation split, and its ``checkpoint.pt`` for the training time); runs with the same label
are the training seeds of one setting. Every policy is evaluated with the deterministic policy
on ``--episodes`` episodes per cell, from the test split's seeds (``afor_trl.evaluation``):
``narrowing``, ``bridge``, ``curved``, held-out ``random`` corridors and the user corridor of
the README, at each of ``--sizes`` and each formation of the run. A cell whose corridor the run
trained on is marked ``(trained)``. Writes ``OUT.md`` (means over seeds, with each seed's SR,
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

from afor_trl.checkpoint import BEST_CHECKPOINT_NAME, CHECKPOINT_NAME, load_checkpoint
from afor_trl.config import config_with_overrides, validate
from afor_trl.evaluation import TEST_PRESETS, USER, evaluate_cells, make_env
from afor_trl.modules import make_afor_actor_critic

CORRIDORS = (*TEST_PRESETS, "random", USER)


def evaluate_run(run_dir: Path, sizes: list[int], episodes: int) -> dict:
    best = load_checkpoint(run_dir / BEST_CHECKPOINT_NAME, "cpu")
    last = load_checkpoint(run_dir / CHECKPOINT_NAME, "cpu")
    config = validate(config_with_overrides(best["config"]))
    env = make_env(config, 1, 0)
    actor, _ = make_afor_actor_critic(env, **dataclasses.asdict(config.model))
    actor.load_state_dict(best["actor"])
    cells = [(c, f, n) for c in CORRIDORS for f in config.formation.names for n in sizes]
    tick = time.perf_counter()
    rows = evaluate_cells(actor, config, cells, episodes=episodes, split="test")
    history = last["history"]
    return {
        "run": str(run_dir),
        "seed": config.seed,
        "trained_corridor": config.corridor.name,
        "trained_sizes": list(config.team_sizes),
        "formations": list(config.formation.names),
        "frames": last["frames"],
        "train_minutes": history[-1]["time/elapsed_s"] / 60,
        "best_iteration": best["iteration"],
        "best_frames": best["frames"],
        "eval_seconds": time.perf_counter() - tick,
        "cells": rows,
    }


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
            f"{[round(r['best_frames'] / 1e6, 2) for r in runs]}M frames.",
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
    args = p.parse_args()
    torch.set_num_threads(1)
    results: dict[str, list[dict]] = defaultdict(list)
    for spec in args.run:
        label, sep, run_dir = spec.partition("=")
        if not sep or not Path(run_dir, BEST_CHECKPOINT_NAME).is_file():
            p.error(f"--run {spec!r}: need LABEL=DIR with DIR/{BEST_CHECKPOINT_NAME}")
        run = evaluate_run(Path(run_dir), args.sizes, args.episodes)
        print(
            f"{label} seed {run['seed']}: {len(run['cells'])} cells in {run['eval_seconds']:.0f} s"
        )
        results[label].append(run)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps(results, indent=1))
    text = f"# {args.title}\n\n" + report(results, args.episodes, args.sizes)
    args.out.with_suffix(".md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
