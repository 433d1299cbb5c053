"""Evaluation splits and the generalisation test (SPEC §8).

Three disjoint streams of episodes, each from its own seeds (:func:`split_seed`):

- ``train``: the training sub-envs (for a single task, the run's ``seed`` itself);
- ``validation``: the periodic evaluation and the choice of ``best_checkpoint.pt``, on the
  training corridor (``random``: fresh draws of the training distribution) at the run's
  formations and team sizes;
- ``test``: reported once, at the end: held-out ``random`` corridors, every preset the run did
  not train on, and one user corridor built through the public API (:func:`user_corridor`),
  at every formation and team size asked for. Nothing selects on it.

Seeds are ``offset(split) + seed + TASK_STRIDE · task``, with ``seed < MAX_SEED``: the three
splits' blocks never overlap (tested), so no validation or test episode is a training one.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from afor_trl.config import MAX_SEED, MAX_TASKS, Config
from afor_trl.env import CorridorFormationEnv
from afor_trl.files import FILE, is_file_spec, load_corridor_file, load_formation_file
from afor_trl.metrics import evaluate
from envs import Corridor, formation_offsets

__all__ = [
    "SPLITS",
    "TEST_PRESETS",
    "evaluate_cells",
    "formation_arg",
    "formation_template",
    "make_env",
    "split_seed",
    "test_cells",
    "user_corridor",
    "write_test_report",
]

# Offsets of the splits' seed blocks; validation keeps the offset that evaluations always used.
SPLITS = {"train": 0, "validation": 1_000_003, "test": 2_000_003}
TASK_STRIDE = 10_000_000  # > the largest offset + MAX_SEED: task blocks do not overlap
TEST_PRESETS = ("narrowing", "bridge", "curved")
USER = "user"  # the test cell of user_corridor()


def split_seed(split: str, seed: int, task: int = 0) -> int:
    """The seed of ``split``'s episodes for run seed ``seed`` and task index ``task``."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {sorted(SPLITS)}, got {split!r}")
    if not 0 <= seed < MAX_SEED:
        raise ValueError(f"seed must be in [0, {MAX_SEED}), got {seed}")
    if not 0 <= task < MAX_TASKS:
        raise ValueError(f"task must be in [0, {MAX_TASKS}), got {task}")
    return SPLITS[split] + seed + TASK_STRIDE * task


def user_corridor() -> Corridor:
    """A corridor built as a user would (README): a centreline with a bend and two narrow
    parts (1.0 m at the bend, 0.9 m before the exit), in a world large enough for 9 robots in
    any formation. No training distribution contains it by construction."""
    centreline = torch.tensor(
        [[0.0, -2.0], [0.0, -1.3], [0.35, -0.4], [0.35, 0.4], [0.0, 1.2], [0.0, 2.0]]
    )
    widths = torch.tensor([1.8, 1.6, 1.0, 1.5, 0.9, 1.6])
    return Corridor.from_centreline(centreline, widths, world=(-3.0, 3.0, -5.0, 5.0))


def formation_arg(config: Config, formation: str | None) -> str | Tensor:
    """What the simulator takes for ``formation``: a name of ``envs.FORMATIONS``, or the
    offsets of ``"file"`` (the config's formation file) or of a formation file's path."""
    formation = config.formation.names[0] if formation is None else formation
    if formation == FILE:
        return load_formation_file(config.formation.path)
    if is_file_spec(formation):
        return load_formation_file(formation)
    return formation


def formation_template(config: Config, formation: str, n_robots: int) -> Tensor:
    """The template offsets ``[n, 2]`` of ``formation`` (as :func:`formation_arg`)."""
    return formation_offsets(formation_arg(config, formation), n_robots)


def make_env(
    config: Config,
    num_envs: int,
    seed: int,
    *,
    formation: str | None = None,
    n_robots: int | None = None,
    corridor: str | Corridor | None = None,
) -> CorridorFormationEnv:
    """The env of ``config`` (its simulator options and reward) for one task, with
    ``num_envs`` sub-envs seeded with ``seed``. ``formation``, ``n_robots`` and ``corridor``
    default to the config's (its first formation and team size); a ``"random"`` corridor
    draws from the config's distribution when the run trained on ``random``, else from the
    simulator's default one. ``corridor`` may also be ``"user"`` (:func:`user_corridor`),
    ``"file"`` (the config's corridor file) or a corridor file's path, and ``formation`` a
    formation file's path (:mod:`afor_trl.files`)."""
    corridor = config.corridor.name if corridor is None else corridor
    params = None
    if corridor == "random":
        params = config.corridor.params()
    elif corridor == USER:
        corridor = user_corridor()
    elif corridor == FILE:
        corridor = config.corridor.build()
    elif is_file_spec(corridor):
        corridor = load_corridor_file(corridor)
    return CorridorFormationEnv(
        num_envs=num_envs,
        n_robots=config.team_sizes[0] if n_robots is None else n_robots,
        formation=formation_arg(config, formation),
        corridor=corridor,
        device=config.device,
        seed=seed,
        corridor_params=params,
        reward=dataclasses.asdict(config.algo.reward),
        **config.env.options(),
    )


def test_cells(
    config: Config, team_sizes: Sequence[int] | None = None
) -> list[tuple[str, str, int]]:
    """``(corridor, formation, n_robots)`` of the test split: held-out ``random``, every preset
    of :data:`TEST_PRESETS` the run did not train on and the user corridor, for each formation
    of the run and each team size (the run's, or ``team_sizes``)."""
    corridors = ["random", *(c for c in TEST_PRESETS if c != config.corridor.name), USER]
    sizes = config.team_sizes if team_sizes is None else tuple(team_sizes)
    return [(c, f, n) for c in corridors for f in config.formation.names for n in sizes]


@torch.no_grad()
def evaluate_cells(
    actor: nn.Module,
    config: Config,
    cells: Iterable[tuple[str, str, int]],
    *,
    episodes: int,
    split: str = "test",
    max_steps: int | None = None,
) -> list[dict[str, Any]]:
    """The deterministic policy ``actor`` on ``episodes`` episodes of each cell
    ``(corridor, formation, n_robots)``, from ``split``'s seeds (cell ``k`` uses task index
    ``k``, so cells draw different random corridors). Returns one row per cell: the cell,
    ``episodes``, ``seed`` and :func:`afor_trl.metrics.episode_metrics`."""
    max_steps = config.env.max_steps if max_steps is None else max_steps
    rows = []
    for k, (corridor, formation, n) in enumerate(cells):
        seed = split_seed(split, config.seed, k % MAX_TASKS)
        env = make_env(config, episodes, seed, formation=formation, n_robots=n, corridor=corridor)
        offsets = formation_template(config, formation, n).to(env.device)
        metrics = evaluate(env, actor, max_steps, torch.cdist(offsets, offsets), seed)
        rows.append(
            {
                "corridor": corridor,
                "formation": formation,
                "n_robots": n,
                "episodes": episodes,
                "seed": seed,
                **metrics,
            }
        )
    return rows


def write_test_report(rows: list[dict[str, Any]], path: str | Path, title: str) -> None:
    """``rows`` of :func:`evaluate_cells` as ``path`` (JSON) and the same name ``.md``."""
    path = Path(path)
    path.write_text(json.dumps(rows, indent=1))
    lines = [
        f"# {title}",
        "",
        "| corridor | formation | n | episodes | SR | team success | formation error (m) |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['corridor']} | {r['formation']} | {r['n_robots']} | {r['episodes']} | "
            f"{r['sr']:.3f} | {r['team_success']:.3f} | {r['formation_error']:.3f} |"
        )
    sr = [r["sr"] for r in rows]
    lines += ["", f"Mean SR over the cells: {sum(sr) / len(sr):.3f}" if sr else "", ""]
    path.with_suffix(".md").write_text("\n".join(lines))
