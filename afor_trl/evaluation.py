"""The one evaluation path: splits, cells, methods, and :func:`evaluate` (docs/definitions.md §8).

Every figure of this project comes from :func:`evaluate_cell` (or its loop :func:`evaluate`):
a :class:`Method` (the policies of one method's training seeds, or a scripted controller) on
``episodes`` episodes of a cell ``(corridor, formation, n_robots)``, executed under a
:class:`~afor_trl.conditions.Condition`, scored by :func:`afor_trl.metrics.episode_scores` and
summarised as one row of one schema (:func:`summarise`: SR and team SR in percent, CFI ×100,
oscillation, formation error, with 95 % intervals). The end-of-run test of a training run,
``python -m afor_trl.evaluate`` and every study of ``python -m afor_trl.experiments`` use it.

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
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import Tensor, nn

from afor_trl.checkpoint import RESUME_MAY_DIFFER, _flatten, load_policy
from afor_trl.conditions import Condition
from afor_trl.config import (
    MAX_SEED,
    MAX_TASKS,
    Config,
    ConfigError,
    compose_config,
    config_with_overrides,
    stored_config_defaults,
    validate,
)
from afor_trl.env import CorridorFormationEnv
from afor_trl.files import (
    FILE,
    FileSpecError,
    is_file_spec,
    load_corridor_file,
    load_formation_file,
)
from afor_trl.metrics import (
    CFI_DELTAS,
    Episodes,
    bootstrap_ci,
    collect_episodes,
    collect_many,
    episode_scores,
)
from afor_trl.modules import make_afor_actor_critic
from envs import CORRIDORS, Corridor, formation_offsets
from envs.heuristics import SCRIPTED

__all__ = [
    "LEARNED",
    "METHODS",
    "SCRIPTED",
    "SEEDINGS",
    "HELD_OUT_SHAPES",
    "EVAL_SPLITS",
    "SPLITS",
    "TEST_PRESETS",
    "Method",
    "ScriptedPolicy",
    "episode_seed",
    "evaluate",
    "evaluate_cell",
    "evaluate_cells",
    "formation_arg",
    "formation_template",
    "load_method",
    "refuse_vmas_policy",
    "make_env",
    "policy_method",
    "run_test_cells",
    "scripted_method",
    "split_seed",
    "summarise",
    "test_cells",
    "user_corridor",
]

# Offsets of the splits' seed blocks; validation keeps the offset that evaluations always used.
# train: the training envs' episodes; teacher: those the teacher drives before PPO
# (train.teacher_frames); validation selects the checkpoint, test scores it.
SPLITS = {"train": 0, "validation": 1_000_003, "test": 2_000_003, "teacher": 3_000_003}
EVAL_SPLITS = ("validation", "test")  # the splits a policy is scored on
TASK_STRIDE = 10_000_000  # > the largest offset + MAX_SEED: task blocks do not overlap
TEST_PRESETS = ("narrowing", "bridge", "curved")
USER = "user"  # the test cell of user_corridor()
# Presets of shapes no training distribution draws (three sharp alternating corners, a room
# between narrow doors), tested after the user corridor, so that the other cells keep their
# index (and a run's test seeds) whatever is added here.
HELD_OUT_SHAPES = ("zigzag",)
LEARNED = ("afor", "bl", "dgnn")
METHODS = (*LEARNED, *SCRIPTED)
# shared: a cell's episodes depend on its corridor and team size only, so that every method,
# formation and training seed meets the same corridors (comparisons); run: cell k of a list
# gets a training run's own k-th test seed, as the run's end-of-run test (a run's report).
SEEDINGS = ("shared", "run")
_CORRIDOR_IDS = {name: k for k, name in enumerate(("narrowing", "bridge", "curved", "random"))}
_CORRIDOR_IDS[USER] = 4
_FILE_ID = 5
_CORRIDOR_IDS["zigzag"] = 6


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
    teacher: str | None = None,
) -> CorridorFormationEnv:
    """The env of ``config`` (its simulator options and reward) for one task, with
    ``num_envs`` sub-envs seeded with ``seed``. ``formation``, ``n_robots`` and ``corridor``
    default to the config's (its first formation and team size); a ``"random"`` corridor
    draws from the config's distribution when the run trained on ``random``, else from the
    simulator's default one. ``corridor`` may also be ``"user"`` (:func:`user_corridor`),
    ``"file"`` (the config's corridor file) or a corridor file's path, and ``formation`` a
    formation file's path (:mod:`afor_trl.files`). ``teacher`` labels each state with a
    scripted controller's command (:class:`~afor_trl.env.CorridorFormationEnv`)."""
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
        teacher=teacher,
        corridor_params=params,
        reward=dataclasses.asdict(config.algo.reward),
        **config.env.options(),
    )


def test_cells(
    config: Config, team_sizes: Sequence[int] | None = None
) -> list[tuple[str, str, int]]:
    """``(corridor, formation, n_robots)`` of the test split: held-out ``random``, every preset
    of :data:`TEST_PRESETS` the run did not train on, the user corridor and the shapes of
    :data:`HELD_OUT_SHAPES`, for each formation of the run and each team size (the run's, or
    ``team_sizes``)."""
    presets = (c for c in TEST_PRESETS if c != config.corridor.name)
    shapes = (c for c in HELD_OUT_SHAPES if c != config.corridor.name)
    corridors = ["random", *presets, USER, *shapes]
    sizes = config.team_sizes if team_sizes is None else tuple(team_sizes)
    return [(c, f, n) for c in corridors for f in config.formation.names for n in sizes]


def run_test_cells(config: Config) -> list[tuple[str, str, int]]:
    """The cells of a training run's end-of-run test: :func:`test_cells` at the run's team
    sizes and its ``train.test_team_sizes``."""
    sizes = dict.fromkeys([*config.team_sizes, *(config.train.test_team_sizes or [])])
    return test_cells(config, list(sizes))


# ---------------------------------------------------------------------------------------------
# Methods: the policies of one method's training seeds, or a scripted controller


class ScriptedPolicy:
    """A scripted controller ``controller(sim) -> action [B, n, 2]`` (``envs.heuristics``) as a
    TensorDict policy of ``env``, usable wherever a trained actor is."""

    def __init__(self, env: CorridorFormationEnv, controller: Callable) -> None:
        self.env, self.controller = env, controller

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        td.set(self.env.action_key, self.controller(self.env.sim).to(td.device))
        return td


@dataclass
class Method:
    """The policies of one method: one actor per training seed (none for a scripted
    controller), with the config they are executed with (:meth:`Config.executed`: the braking
    layer they were selected with; scripted: the default config's simulator options)."""

    name: str
    config: Config
    actors: list[nn.Module]
    seeds: list[int]
    paths: list[str]


def _actor(config: Config, state: dict) -> nn.Module:
    actor, _ = make_afor_actor_critic(make_env(config, 1, 0), **dataclasses.asdict(config.model))
    actor.load_state_dict(state["actor"])
    return actor.eval()


_SEED_KEYS = ("seed", *RESUME_MAY_DIFFER)


def refuse_vmas_policy(config: Config, path: str | Path) -> None:
    """Raises ``ConfigError`` for a policy trained on a VMAS scenario (``task=vmas/...``): the
    corridor evaluation, experiments and export do not apply to it; its run's own test
    (``test_metrics.json``) scores it."""
    if config.task.is_vmas:
        raise ConfigError(
            f"{path} was trained on task={config.task.name}: evaluation, experiments and export "
            "take corridor policies; a VMAS run scores its policy in its own test_metrics.json"
        )


def load_method(paths: Sequence[str | Path], device: str = "cpu") -> Method:
    """The policies of ``paths`` (the training seeds of one setting).

    Raises:
        ConfigError: a file that holds no policy, or policies trained with different setups
            (other than the seed), or the same seed twice.
    """
    configs, actors, seeds = [], [], []
    reference = None
    for path in paths:
        state = load_policy(path, device)
        config = validate(config_with_overrides(state["config"], [f"device={device}"]))
        refuse_vmas_policy(config, path)
        # A key added after a file was written counts as its default (what its version did).
        stored = {**_flatten(stored_config_defaults()), **_flatten(state["config"])}
        flat = {k: v for k, v in stored.items() if k not in _SEED_KEYS}
        if reference is None:
            reference = (path, flat)
        elif flat != reference[1]:
            keys = sorted(
                k for k in flat.keys() | reference[1].keys() if flat.get(k) != reference[1].get(k)
            )
            raise ConfigError(
                f"checkpoints {reference[0]} and {path} were trained with different setups "
                f"({', '.join(keys)}): a list of checkpoints is the training seeds of one method"
            )
        configs.append(config.executed())  # with the braking layer it was selected with
        actors.append(_actor(config, state))
        seeds.append(config.seed)
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"the checkpoints repeat a training seed: seeds {seeds}")
    return Method(configs[0].algo.name, configs[0], actors, seeds, [str(p) for p in paths])


def policy_method(actor: nn.Module, config: Config, path: str | Path = "") -> Method:
    """One trained ``actor`` of ``config`` (a run's own policy) as a :class:`Method`, executed
    as it was selected (:meth:`Config.executed`)."""
    executed = config.executed()
    return Method(executed.algo.name, executed, [actor], [config.seed], [str(path)] if path else [])


def scripted_method(formation: str, n_robots: int, device: str = "cpu", name: str = "lf") -> Method:
    """L&F (or ``name``, another scripted controller of :data:`SCRIPTED`) with the default
    config's simulator options (those the policies train with), without the braking layer
    (``env.safety="none"``, as in the paper; a :class:`Condition` may turn it on)."""
    if name not in SCRIPTED:
        raise ConfigError(f"{name!r} is not a scripted controller: one of {sorted(SCRIPTED)}")
    base = "wedge" if is_file_spec(formation) else formation  # a file: passed to the env
    config = validate(
        compose_config([f"formation={base}", f"n_robots={n_robots}", f"device={device}"])
    )
    config.env.safety, config.env.eval_safety = "none", None
    return Method(name, config, [], [], [])


# ---------------------------------------------------------------------------------------------
# Evaluation: a method on a cell, one row of the schema


def episode_seed(split: str, seed: int, corridor: str, n_robots: int) -> int:
    """The seed of a cell's episodes under ``seeding="shared"``: the same for every method,
    formation and training seed, different between corridors and team sizes."""
    task = _CORRIDOR_IDS.get(corridor, _FILE_ID) * 8 + (n_robots - 2) % 8
    return split_seed(split, seed, task)


def _cell_env(
    config: Config, cell: tuple[str, str, int], episodes: int, seed: int
) -> CorridorFormationEnv:
    corridor, formation, n = cell
    try:
        return make_env(config, episodes, seed, formation=formation, n_robots=n, corridor=corridor)
    except FileSpecError as err:
        raise ConfigError(str(err)) from None
    except ValueError as err:
        raise ConfigError(
            f"cannot set up {n} robots in formation {formation!r} on corridor {corridor!r}: {err}"
        ) from None


def _cell_seeds(
    method: Method, cell: tuple[str, str, int], split: str, seed: int, seeding: str
) -> list[int]:
    """The episode seed of ``cell`` for each of ``method``'s policies (:func:`evaluate_cell`)."""
    if seeding not in SEEDINGS:
        raise ConfigError(f"seeding must be one of {SEEDINGS}, got {seeding!r}")
    if seeding == "run" and not method.actors:
        raise ConfigError(f"seeding=run needs trained policies; {method.name} has none")
    if seeding == "shared":
        return [episode_seed(split, seed, cell[0], cell[2])] * max(len(method.actors), 1)
    cells = run_test_cells(method.config)
    if tuple(cell) not in cells:
        raise ConfigError(f"seeding=run: {tuple(cell)} is not among the runs' test cells {cells}")
    index = cells.index(tuple(cell)) % MAX_TASKS
    return [split_seed(split, s, index) for s in method.seeds]


def _row(
    method: Method,
    cell: tuple[str, str, int],
    scores: list[dict[str, Tensor]],
    deltas: Sequence[float],
    seeds: list[int],
    seeding: str,
    condition: Condition,
    config: Config,
) -> dict[str, Any]:
    row = summarise(method, cell, scores, deltas)
    row["episode_seed"] = seeds[0] if seeding == "shared" else seeds
    row["condition"] = condition.describe(config)
    row["safety"], row["drive"] = config.env.safety, config.env.drive
    return row


@torch.no_grad()
def evaluate_cell(
    method: Method,
    cell: tuple[str, str, int],
    *,
    episodes: int = 100,
    seed: int = 0,
    split: str = "test",
    deltas: Sequence[float] = CFI_DELTAS,
    max_steps: int | None = None,
    condition: Condition | None = None,
    seeding: str = "shared",
) -> tuple[dict[str, Any], Episodes]:
    """Every policy of ``method`` (a scripted one: its controller) on ``episodes`` episodes of
    ``cell = (corridor, formation, n_robots)``, deterministic, under ``condition``.

    Args:
        seed: of the episodes (``seeding="shared"``); with ``"run"`` each training seed's
            policy meets its own run's test episodes of the cell (``split_seed(split,
            train_seed, k)`` for the cell's index ``k`` in :func:`run_test_cells`, as the
            run's end-of-run test).
        max_steps: the episode limit; the method's ``env.max_steps`` by default.

    Returns:
        ``(row, episodes)``: the cell's row of :func:`summarise`, and the first policy's
        :class:`~afor_trl.metrics.Episodes` (for plots).

    Raises:
        ConfigError: the cell cannot be set up (e.g. a world too small for the team), or
            ``seeding="run"`` for a scripted controller (it has no training run) or for a
            cell that is not among the run's test cells.
    """
    seeds = _cell_seeds(method, cell, split, seed, seeding)
    condition = condition or Condition()
    config = condition.config(method.config)
    steps = config.env.max_steps if max_steps is None else max_steps
    scores, first, env = [], None, None
    for k, episode_seed_ in enumerate(seeds):
        if env is None or seeds[k] != seeds[k - 1]:
            env = _cell_env(config, cell, episodes, episode_seed_)
        if method.actors:
            policy = condition.policy(method.actors[k], env, learned=True)
        else:
            policy = condition.policy(ScriptedPolicy(env, SCRIPTED[method.name]()), env, False)
        collected = collect_episodes(env, policy, episode_seed_, steps)
        scores.append(episode_scores(collected, deltas))
        first = collected if first is None else first
    return _row(method, cell, scores, deltas, seeds, seeding, condition, config), first


@torch.no_grad()
def evaluate(
    method: Method, cells: Sequence[tuple[str, str, int]], **options: Any
) -> list[dict[str, Any]]:
    """The rows of :func:`evaluate_cell` on each of ``cells`` (same keyword arguments), the
    same to the bit (tested), computed batched where the policies allow
    (:func:`evaluate_cells`)."""
    return [row for row, _ in evaluate_cells(method, cells, **options)]


@torch.no_grad()
def evaluate_cells(
    method: Method,
    cells: Sequence[tuple[str, str, int]],
    *,
    episodes: int = 100,
    seed: int = 0,
    split: str = "test",
    deltas: Sequence[float] = CFI_DELTAS,
    max_steps: int | None = None,
    condition: Condition | None = None,
    seeding: str = "shared",
) -> list[tuple[dict[str, Any], Episodes]]:
    """:func:`evaluate_cell` on each of ``cells``: its ``(row, episodes)``, the same to the bit
    (tested), computed batched where the policies allow: a trained policy executed centrally
    without perturbations steps the cells of one formation, team size and segment class
    (:data:`~afor_trl.metrics.PAD_SEGMENTS_UP_TO`) as one env, and drops the sub-envs whose
    episodes have ended (:func:`~afor_trl.metrics.collect_many`). Scripted controllers
    (which read their env's simulator) and perturbed or decentralised execution are evaluated
    cell by cell."""
    options = dict(
        episodes=episodes,
        seed=seed,
        split=split,
        deltas=deltas,
        max_steps=max_steps,
        condition=condition,
        seeding=seeding,
    )
    condition = condition or Condition()
    if not method.actors or condition.wraps_policy:
        return [evaluate_cell(method, cell, **options) for cell in cells]
    config = condition.config(method.config)
    steps = config.env.max_steps if max_steps is None else max_steps
    seeds = {i: _cell_seeds(method, cell, split, seed, seeding) for i, cell in enumerate(cells)}
    scores: dict[int, list] = {i: [] for i in seeds}
    first: dict[int, Episodes] = {}
    for k, actor in enumerate(method.actors):
        envs = []
        for i, cell in enumerate(cells):
            env = _cell_env(config, cell, episodes, seeds[i][k])
            env.set_seed(seeds[i][k])
            env.reset()
            envs.append(env)
        for i, collected in enumerate(collect_many(envs, actor, steps)):
            scores[i].append(episode_scores(collected, deltas))
            first.setdefault(i, collected)
    return [
        (_row(method, cell, scores[i], deltas, seeds[i], seeding, condition, config), first[i])
        for i, cell in enumerate(cells)
    ]


def summarise(
    method: Method,
    cell: tuple[str, str, int],
    scores: list[dict[str, Tensor]],
    deltas: Sequence[float] = CFI_DELTAS,
) -> dict[str, Any]:
    """One row of the schema from the per-episode ``scores`` of each training seed
    (:func:`afor_trl.metrics.episode_scores`): means with 95 % intervals of a two-stage
    bootstrap over training seeds and episodes (:func:`~afor_trl.metrics.bootstrap_ci`);
    ``sr`` (robots at their goal with no collision event) and ``team_sr`` (episodes in which
    every robot is) in percent, ``cfi`` ×100 by δ, ``shape`` (ε ×100), the oscillation
    figures, ``formation_error`` (m, over every episode step, without an interval),
    ``episode_steps``, and each seed's means (``per_seed``)."""

    def stat(key: str, scale: float = 1.0) -> tuple[float, list[float]]:
        mean, (lo, hi) = bootstrap_ci([s[key] for s in scores])
        return mean * scale, [lo * scale, hi * scale]

    corridor, formation, n = cell
    row: dict[str, Any] = {
        "method": method.name,
        "formation": formation,
        "corridor": corridor if corridor in CORRIDORS or corridor == USER else str(corridor),
        "n_robots": n,
        "train_seeds": list(method.seeds),
        "episodes": int(scores[0]["sr"].numel()),
    }
    row["sr"], row["sr_ci"] = stat("sr", 100)
    row["team_sr"], row["team_sr_ci"] = stat("team_sr", 100)
    row["cfi"], row["cfi_ci"] = {}, {}
    for d in deltas:
        row["cfi"][f"{d:g}"], row["cfi_ci"][f"{d:g}"] = stat(f"cfi/{d:g}", 100)
    row["shape"], row["shape_ci"] = stat("shape", 100)
    for key in ("osc_accel", "osc_reversals", "path_efficiency"):
        row[key], row[f"{key}_ci"] = stat(key)
    steps = torch.cat([s["steps"] for s in scores]).double()
    error = torch.cat([s["formation_error"] for s in scores]).double()
    row["formation_error"] = ((error * steps).sum() / steps.sum()).item()
    row["episode_steps"] = steps.mean().item()
    row["per_seed"] = {
        key: [s[key].nanmean().item() * scale for s in scores]
        for key, scale in (("sr", 100), ("team_sr", 100), (f"cfi/{deltas[0]:g}", 100))
    }
    row["per_seed"]["osc_accel"] = [s["osc_accel"].nanmean().item() for s in scores]
    row["checkpoints"] = list(method.paths)
    return row
