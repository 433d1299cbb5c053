"""Every study of this project from one command and one config each (``conf/tools/experiment/``).

    python -m afor_trl.experiments experiment=table1              # minutes on a CPU
    python -m afor_trl.experiments experiment=generalisation
    python -m afor_trl.experiments experiment=table1 source=train out=outputs/table1

An experiment is methods × formations × corridors × team sizes × conditions
(:class:`~afor_trl.conditions.Condition`: the braking layer, the robots' drive, noise, a stalled
robot, decentralised execution), each cell evaluated by
:func:`afor_trl.evaluation.evaluate_cells` (:func:`~afor_trl.evaluation.evaluate_cell` on
each, batched) and reported in one schema. The studies:
``table1`` (the paper's Table I, with its numbers and a verdict on its claims), ``team_sizes``
(AFOR's wedge at n = 3-9, CFI against δ), ``generalisation`` (the default recipe's policies on
held-out corridors and team sizes), ``braking_layer`` (every method with and without it),
``robustness``, ``decentralised`` and ``differential_drive``.

Each learned method is a recipe's policies over ``train_seeds``, found in ``checkpoints`` (its
policy files trained on ``random`` corridors for one formation). With ``source=checkpoints``
they are evaluated as they are (a missing one is reported, never invented); with
``source=train`` the missing ones are trained first (``python -m afor_trl.train algo=<m>
formation=<f> seed=<s> <train_overrides>``), into ``out/runs/``, and exported to
``out/checkpoints/``. Writes ``out/<name>.json`` (a list of rows of
:func:`afor_trl.evaluation.summarise`), ``out/<name>.md`` and the figures.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import hydra
import torch
from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from afor_trl.checkpoint import (
    BEST_CHECKPOINT_NAME,
    CHECKPOINT_NAME,
    _flatten,
    load_checkpoint,
    load_policy,
    policy_of,
    save_checkpoint,
)
from afor_trl.conditions import Condition
from afor_trl.config import (
    MAX_ROBOTS,
    MAX_SEED,
    ConfigError,
    compose_config,
    config_dir,
    config_with_overrides,
    stored_config_defaults,
    validate,
)
from afor_trl.evaluate import run_tool
from afor_trl.evaluation import (
    EVAL_SPLITS,
    LEARNED,
    METHODS,
    SCRIPTED,
    SEEDINGS,
    USER,
    Method,
    evaluate_cells,
    load_method,
    scripted_method,
)
from afor_trl.metrics import CFI_DELTAS, Episodes
from afor_trl.plots import plot_methods, plot_team_sizes
from afor_trl.reports import code_version, study_markdown, table1_markdown, team_sizes_markdown
from afor_trl.train import TEST_METRICS_NAME
from envs import CORRIDORS, FORMATIONS

__all__ = [
    "REPORTS",
    "ExperimentsConfig",
    "Recipe",
    "experiments_config",
    "export_run",
    "find_policies",
    "policy_name",
    "recipe_method",
    "run",
]

log = logging.getLogger(__name__)

REPORTS = {"table1": table1_markdown, "team_sizes": team_sizes_markdown, "study": study_markdown}
RECIPE_CORRIDOR = "random"  # the learned methods' training corridors (the generalising recipe)
ALL_RECIPES = "all"
SELECTED_ON = {  # the manifest's words for train.selection (afor_trl.selection)
    "formation": "validation split (SR >= train.select_min_sr first, then the formation score)",
    "sr": "validation split (best eval SR, team success, formation error)",
}


@dataclass
class Recipe:
    """One recipe of a study (``recipes.<name>`` of an experiment): how its learned methods'
    policies were trained and where they are, and what they are scored on. A field left
    ``None`` takes the experiment's own value of the same name.

    Attributes:
        description: what the recipe is, for the report.
        checkpoints: the folder of its policy files.
        corridor: the corridor its policies trained on (:func:`find_policies` keeps those).
        train_overrides: of ``python -m afor_trl.train`` for ``source=train``.
        formation_overrides: more of them for one formation (``formation: [overrides]``), e.g.
            the paper recipe's longer schedule for the line.
        corridors: the corridors it is scored on.
        sizes: the team sizes it is scored at.
        conditions: what every method is executed under.
        method_conditions: a method's own condition instead of ``conditions`` (e.g. the
            scripted references with the braking layer beside policies without it).
        requires: config values (dotted keys, e.g. ``env.eval_safety: brake``) a policy file
            must have been trained with to count as this recipe's (:func:`find_policies`).
    """

    description: str = ""
    checkpoints: str | None = None
    corridor: str = RECIPE_CORRIDOR
    train_overrides: list[str] | None = None
    formation_overrides: dict[str, list[str]] | None = None
    corridors: list[str] | None = None
    sizes: list[int] | None = None
    conditions: list[Condition] | None = None
    # Typed Any for Hydra (a typed dict of dataclasses refuses a key added on the command line,
    # `+method_conditions.lf.safety=brake`): made Conditions by __post_init__.
    method_conditions: dict[str, Any] | None = None
    requires: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.method_conditions is not None:
            self.method_conditions = _method_conditions(self.method_conditions)


def _method_conditions(values: dict[str, Any]) -> dict[str, Condition]:
    """``method: condition`` with each condition a :class:`Condition` (given as one or as its
    fields)."""
    out = {}
    for method, value in values.items():
        if isinstance(value, Condition):
            out[method] = value
            continue
        try:
            out[method] = Condition(**dict(value or {}))
        except TypeError as err:
            fields_ = [f.name for f in dataclasses.fields(Condition)]
            raise ValueError(
                f"method_conditions.{method}: {err}; a condition has the fields {fields_}"
            ) from None
    return out


@dataclass
class ExperimentsConfig:
    """``conf/tools/experiments.yaml`` and an ``experiment/<name>.yaml``: the keys of
    ``python -m afor_trl.experiments``."""

    name: str = "table1"  # the experiment (its files: out/<name>.json, .md)
    title: str = ""
    description: str = ""  # the question the report answers, its first paragraph
    report: str = "study"  # table1 | team_sizes | study (REPORTS)
    methods: list[str] = field(default_factory=lambda: ["afor"])
    formations: list[str] = field(default_factory=lambda: ["wedge"])
    corridors: list[str] = field(default_factory=lambda: ["narrowing", "random"])
    sizes: list[int] = field(default_factory=lambda: [5])
    conditions: list[Condition] = field(default_factory=lambda: [Condition()])
    seeding: str = "shared"  # shared | run (afor_trl.evaluation.SEEDINGS)
    split: str = "test"
    source: str = "checkpoints"  # checkpoints: evaluate what is there; train: train the rest
    checkpoints: str = "checkpoints/no_layer"  # folder of policy files
    out: str = "outputs/experiments"
    episodes: int = 100  # per cell and training seed
    seed: int = 0  # of the episodes (seeding=shared)
    train_seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    deltas: list[float] = field(default_factory=lambda: list(CFI_DELTAS))
    train_overrides: list[str] = field(default_factory=list)  # of the runs of source=train
    # More of them for one formation (formation: [overrides]), added after train_overrides.
    formation_overrides: dict[str, list[str]] = field(default_factory=dict)
    # A method's own condition instead of `conditions` (e.g. greedy: {safety: brake}); typed
    # Any as Recipe's, made Conditions by __post_init__.
    method_conditions: dict[str, Any] = field(default_factory=dict)
    # Recipes (name: Recipe): each one's policies scored on its own cells, every row tagged
    # with its recipe; `recipe` picks one of them, or all. None: the keys above alone.
    recipes: dict[str, Recipe] = field(default_factory=dict)
    recipe: str = ALL_RECIPES
    plots: bool = True
    device: str = "cpu"
    threads: int = 1

    def __post_init__(self) -> None:
        self.method_conditions = _method_conditions(self.method_conditions)
        if self.report not in REPORTS:
            raise ValueError(f"report must be one of {sorted(REPORTS)}, got {self.report!r}")
        if self.source not in ("checkpoints", "train"):
            raise ValueError(f"source must be checkpoints or train, got {self.source!r}")
        if self.seeding not in SEEDINGS:
            raise ValueError(f"seeding must be one of {SEEDINGS}, got {self.seeding!r}")
        if self.split not in EVAL_SPLITS:
            raise ValueError(f"split must be validation or test, got {self.split!r}")
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        if not self.train_seeds or len(set(self.train_seeds)) != len(self.train_seeds):
            raise ValueError(f"train_seeds must be distinct seeds, got {self.train_seeds}")
        if any(not 0 <= s < MAX_SEED for s in self.train_seeds):
            raise ValueError(f"train_seeds must lie in [0, {MAX_SEED}), got {self.train_seeds}")
        if not 0 <= self.seed < MAX_SEED:
            raise ValueError(f"seed must be in [0, {MAX_SEED}), got {self.seed}")
        if not self.deltas or any(not d > 0 for d in self.deltas):
            raise ValueError(f"deltas must be positive (m), got {list(self.deltas)}")
        for name, values, allowed in (
            ("methods", self.methods, METHODS),
            ("formations", self.formations, tuple(FORMATIONS)),
            ("corridors", self.corridors, (*CORRIDORS, USER)),
        ):
            bad = [v for v in values if v not in allowed]
            if bad or not values:
                raise ValueError(f"{name}: {bad or 'none'} not among {list(allowed)}")
        if not self.sizes or any(not 2 <= n <= MAX_ROBOTS for n in self.sizes):
            raise ValueError(f"sizes must be team sizes in [2, {MAX_ROBOTS}], got {self.sizes}")
        if not self.conditions:
            raise ValueError("conditions must list at least one condition ({} : as trained)")
        if self.seeding == "run" and any(m in SCRIPTED for m in self.methods):
            raise ValueError("seeding=run evaluates training runs: it takes no scripted method")
        if self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {self.threads}")
        names = [*self.recipes, ALL_RECIPES]
        if self.recipes and self.recipe not in names:
            raise ValueError(f"recipe must be one of {names}, got {self.recipe!r}")
        if not self.recipes and self.recipe != ALL_RECIPES:
            raise ValueError(f"recipe={self.recipe!r}: experiment {self.name} has no recipes")
        for name, r in self.recipes.items():
            if r.corridor not in CORRIDORS:
                raise ValueError(
                    f"recipes.{name}.corridor must be one of {list(CORRIDORS)}, got {r.corridor!r}"
                )
            bad = [c for c in r.corridors or [] if c not in (*CORRIDORS, USER)]
            if bad:
                raise ValueError(f"recipes.{name}.corridors: {bad} not among {[*CORRIDORS, USER]}")
            if r.sizes is not None and (
                not r.sizes or any(not 2 <= n <= MAX_ROBOTS for n in r.sizes)
            ):
                raise ValueError(f"recipes.{name}.sizes must be team sizes in [2, {MAX_ROBOTS}]")
        for where, extra in [("formation_overrides", self.formation_overrides)] + [
            (f"recipes.{n}.formation_overrides", r.formation_overrides or {})
            for n, r in self.recipes.items()
        ]:
            bad = [f for f in extra if f not in FORMATIONS]
            if bad:
                raise ValueError(f"{where}: {bad} not among the formations {list(FORMATIONS)}")
        if self.recipes and self.report != "table1":
            raise ValueError("recipes are reported by report=table1 only (a section per recipe)")
        for name in [*self.method_conditions] + [
            m for r in self.recipes.values() for m in (r.method_conditions or {})
        ]:
            if name not in METHODS:
                raise ValueError(f"method_conditions: {name!r} is not a method of {METHODS}")

    def for_recipe(self, name: str) -> ExperimentsConfig:
        """This config with recipe ``name``'s fields in place of the experiment's own."""
        recipe = self.recipes[name]
        values = {
            f: getattr(recipe, f)
            for f in (
                "checkpoints",
                "train_overrides",
                "formation_overrides",
                "corridors",
                "sizes",
                "conditions",
                "method_conditions",
            )
            if getattr(recipe, f) is not None
        }
        return dataclasses.replace(self, **values, recipes={name: recipe}, recipe=name)

    def recipe_configs(self) -> list[tuple[str | None, ExperimentsConfig]]:
        """``(recipe name, config)`` of each recipe this run scores (``(None, self)``: an
        experiment without recipes)."""
        if not self.recipes:
            return [(None, self)]
        names = list(self.recipes) if self.recipe == ALL_RECIPES else [self.recipe]
        return [(n, self.for_recipe(n)) for n in names]

    def condition_of(self, method: str) -> list[Condition]:
        """The conditions ``method`` is executed under."""
        if method in self.method_conditions:
            return [self.method_conditions[method]]
        return self.conditions

    def command(self) -> str:
        """The command line that makes this experiment (its Hydra overrides, when run so)."""
        overrides = [f"experiment={self.name}"]
        if HydraConfig.initialized():  # where it writes (out=) changes no figure
            given = [o for o in HydraConfig.get().overrides.task if not o.startswith("out=")]
            overrides = given or overrides
        return "python -m afor_trl.experiments " + " ".join(overrides)


ConfigStore.instance().store(name="experiments_schema", node=ExperimentsConfig)


def experiments_config(overrides: Sequence[str] = ()) -> ExperimentsConfig:
    """The config of ``python -m afor_trl.experiments <overrides>``, composed and validated
    (for the Python API and tests)."""
    cfg = compose_config(list(overrides), tool="experiments")
    try:
        return OmegaConf.to_object(cfg)
    except ValueError as err:
        raise ConfigError(f"invalid experiments config: {err}") from None


def policy_name(method: str, formation: str, sizes: Sequence[int], corridor: str, seed: int) -> str:
    """``afor_wedge_n3-5-7-9_random_s0.pt``: the file name of a shipped policy."""
    return f"{method}_{formation}_n{'-'.join(map(str, sizes))}_{corridor}_s{seed}.pt"


def find_policies(
    folders: Sequence[Path], corridor: str = RECIPE_CORRIDOR, requires: dict[str, Any] | None = None
) -> dict[tuple[str, str, int], list[Path]]:
    """The recipe's policies in ``folders``, by ``(method, formation, seed)``: those trained
    on ``corridor`` for a single formation with the config values ``requires`` (dotted keys;
    a key a stored config lacks counts as its :func:`stored_config_defaults` value), as policy
    files (``*.pt``) or as training runs' ``best_checkpoint.pt`` (a folder of run
    directories, e.g. a sweep's)."""
    defaults = _flatten(stored_config_defaults())
    found: dict[tuple[str, str, int], list[Path]] = {}
    for folder in folders:
        paths = [*Path(folder).glob("*.pt"), *Path(folder).glob(f"*/{BEST_CHECKPOINT_NAME}")]
        for path in sorted(p for p in paths if p.name != CHECKPOINT_NAME):
            try:
                state = load_policy(path, "cpu")
            except ConfigError as err:
                log.warning("skipping %s: %s", path, err)
                continue
            config = state["config"]
            formations = config["formation"]["name"]
            if config["corridor"]["name"] != corridor or isinstance(formations, list):
                continue
            flat = {**defaults, **_flatten(config)}
            if not all(_same(flat.get(k, "<absent>"), v) for k, v in (requires or {}).items()):
                continue
            key = (config["algo"]["name"], formations, int(config["seed"]))
            found.setdefault(key, []).append(path)
    return found


def _same(a: Any, b: Any) -> bool:
    """Whether a stored config value equals a required one (lists and tuples alike)."""
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return list(a) == list(b)
    return a == b


def export_run(run_dir: Path, folder: Path, **notes: Any) -> dict[str, Any]:
    """The best checkpoint of a training run (chosen on the validation split) as a policy file
    of ``folder`` (:func:`policy_name`), and its entry in ``folder/manifest.json`` (config,
    seed, frames, wall time, ``notes`` such as the command and code version)."""
    last = load_checkpoint(run_dir / CHECKPOINT_NAME, "cpu")
    best = policy_of(load_checkpoint(run_dir / BEST_CHECKPOINT_NAME, "cpu"), last)
    config = validate(config_with_overrides(best["config"]))
    folder.mkdir(parents=True, exist_ok=True)
    name = policy_name(
        config.algo.name,
        "-".join(config.formation.names),
        config.team_sizes,
        config.corridor.name,
        config.seed,
    )
    save_checkpoint(best, folder / name)
    history = last["history"]
    entry = {
        "file": name,
        "method": config.algo.name,
        "formation": list(config.formation.names),
        "team_sizes": list(config.team_sizes),
        "corridor": config.corridor.name,
        "seed": config.seed,
        "frames": last["frames"],
        "train_minutes": round(history[-1]["time/elapsed_s"] / 60, 2) if history else None,
        "policy_iteration": best["iteration"],
        "policy_frames": best["frames"],
        "selected_on": SELECTED_ON[config.train.selection],
        **notes,
        "config": best["config"],
    }
    manifest_path = folder / "manifest.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.is_file() else []
    manifest = [e for e in manifest if e["file"] != name] + [entry]
    tmp = manifest_path.with_suffix(".tmp")
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, manifest_path)
    return entry


def recipe_method(method: str, formation: str, folder: str | Path) -> Method | None:
    """Every training seed of ``method``'s recipe policies for ``formation`` in ``folder``
    (:func:`find_policies`), as one :class:`Method`; ``None`` when there is none."""
    found = find_policies([Path(folder)])
    paths = [v[0] for (m, f, _), v in sorted(found.items()) if (m, f) == (method, formation)]
    return load_method(paths) if paths else None


def train_overrides(method: str, formation: str, seed: int, cfg: ExperimentsConfig) -> list[str]:
    """The overrides of ``python -m afor_trl.train`` with which ``source=train`` trains
    ``method``'s policy for ``formation`` and ``seed`` (``cfg`` of one recipe, or none)."""
    run = [f"algo={method}", f"formation={formation}", f"seed={seed}"]
    return [*run, *cfg.train_overrides, *cfg.formation_overrides.get(formation, [])]


def _train(method: str, formation: str, seed: int, cfg: ExperimentsConfig, out: Path) -> Path:
    """Trains one missing policy with the recipe (a subprocess, as a user would run it) and
    exports its best checkpoint (chosen on the validation split) to ``out/checkpoints``."""
    run_dir = out / "runs" / f"{method}_{formation}_s{seed}"
    notes = {}
    if cfg.recipes:  # one recipe (ExperimentsConfig.for_recipe)
        (recipe,) = cfg.recipes
        run_dir = out / "runs" / recipe / run_dir.name
        notes["recipe"] = f"{recipe}: {cfg.recipes[recipe].description}".strip()
    overrides = train_overrides(method, formation, seed, cfg)
    command = [sys.executable, "-m", "afor_trl.train", *overrides, f"hydra.run.dir={run_dir}"]
    finished = all((run_dir / name).is_file() for name in (BEST_CHECKPOINT_NAME, TEST_METRICS_NAME))
    if not finished:
        log.info("training: %s", " ".join(command[1:]))
        env = {**os.environ, "OMP_NUM_THREADS": str(cfg.threads)}
        done = subprocess.run(command, env=env, check=False)
        if done.returncode != 0:
            raise RuntimeError(f"training failed (exit {done.returncode}): {' '.join(command)}")
    folder = _export_folder(cfg, out)
    entry = export_run(
        run_dir,
        folder,
        command="python -m afor_trl.train " + " ".join(overrides),
        code_version=code_version(),
        **notes,
    )
    return folder / entry["file"]


def _export_folder(cfg: ExperimentsConfig, out: Path) -> Path:
    """Where ``source=train`` exports the policies it trains: ``out/checkpoints``, or with a
    recipe ``out/checkpoints/<recipe>``."""
    return out / "checkpoints" / (next(iter(cfg.recipes)) if cfg.recipes else "")


def _methods(cfg: ExperimentsConfig, out: Path) -> tuple[dict[tuple[str, str], Method], list[str]]:
    """The policies of every learned method × formation (missing ones trained with
    ``source=train``) and the list of what is missing."""
    folders = [Path(cfg.checkpoints), _export_folder(cfg, out)]
    recipe = next(iter(cfg.recipes.values())) if cfg.recipes else Recipe()
    found = find_policies([f for f in folders if f.is_dir()], recipe.corridor, recipe.requires)
    methods, missing = {}, []
    for m in (m for m in cfg.methods if m in LEARNED):
        for f in cfg.formations:
            paths = []
            for s in cfg.train_seeds:
                if (m, f, s) in found:
                    paths.append(found[(m, f, s)][0])
                elif cfg.source == "train":
                    paths.append(_train(m, f, s, cfg, out))
                else:
                    missing.append(f"{m} {f} seed {s}")
            if paths:
                methods[(m, f)] = load_method(paths, cfg.device)
    for (m, f), method in methods.items():
        for n in cfg.sizes:
            if n not in method.config.team_sizes:
                log.warning("%s's %s policies never trained with %d robots", m, f, n)
    return methods, missing


def _evaluate_all(
    cfg: ExperimentsConfig, methods: dict[tuple[str, str], Method]
) -> tuple[list[dict[str, Any]], dict[tuple, Episodes]]:
    """Every cell × method × condition of ``cfg``: the rows, and the first episodes of each
    method and cell (for the figures)."""
    # Each method and condition on all its cells at once (evaluate_cells batches them), the
    # rows then in the order of the loops: corridor, formation, size, method, condition.
    jobs: dict[tuple, list[tuple[int, tuple[str, str, int]]]] = {}
    order = 0
    for corridor in cfg.corridors:
        for formation in cfg.formations:
            for n in cfg.sizes:
                for m in cfg.methods:
                    if m not in SCRIPTED and (m, formation) not in methods:
                        continue
                    for c, _ in enumerate(cfg.condition_of(m)):
                        key = (m, formation, n if m in SCRIPTED else None, c)
                        jobs.setdefault(key, []).append((order, (corridor, formation, n)))
                        order += 1
    placed: dict[int, tuple[dict[str, Any], Episodes, tuple]] = {}
    for (m, formation, n, c), cells in jobs.items():
        if m in SCRIPTED:
            method = scripted_method(formation, n, cfg.device, m)
        else:
            method = methods[(m, formation)]
        condition = cfg.condition_of(m)[c]
        results = evaluate_cells(
            method,
            [cell for _, cell in cells],
            episodes=cfg.episodes,
            seed=cfg.seed,
            split=cfg.split,
            deltas=cfg.deltas,
            condition=condition,
            seeding=cfg.seeding,
        )
        for (k, (corridor, _, size)), (row, episodes) in zip(cells, results, strict=True):
            if cfg.recipes:
                row["recipe"] = next(iter(cfg.recipes))
            placed[k] = (row, episodes, (m, formation, corridor, size))
            log.info(
                "%s %s %s n=%d (%s): SR %.1f, CFI(%g) %.1f",
                m,
                formation,
                corridor,
                size,
                row["condition"],
                row["sr"],
                cfg.deltas[0],
                row["cfi"][f"{cfg.deltas[0]:g}"],
            )
    rows, shown = [], {}
    for k in sorted(placed):
        row, episodes, shown_as = placed[k]
        rows.append(row)
        shown.setdefault(shown_as, episodes)
    return rows, shown


def run(cfg: ExperimentsConfig, out: Path) -> list[dict[str, Any]]:
    """The experiment of ``cfg``; writes ``out/`` and returns its rows."""
    torch.set_num_threads(cfg.threads)
    out.mkdir(parents=True, exist_ok=True)
    tick = time.perf_counter()
    rows, shown, missing = [], [], []
    for name, recipe_cfg in cfg.recipe_configs():
        methods, lacking = _methods(recipe_cfg, out)
        missing += [f"{name}: {m}" if name else m for m in lacking]
        recipe_rows, recipe_shown = _evaluate_all(recipe_cfg, methods)
        rows += recipe_rows
        shown.append((name, recipe_cfg, recipe_shown))
    if missing:
        log.warning("no policy file for: %s (use source=train)", "; ".join(missing))
    seconds = time.perf_counter() - tick
    (out / f"{cfg.name}.json").write_text(json.dumps(rows, indent=1))
    (out / f"{cfg.name}.md").write_text(REPORTS[cfg.report](rows, cfg, missing, seconds))
    if cfg.plots and cfg.report == "table1":
        for name, recipe_cfg, episodes in shown:
            for formation in cfg.formations:
                stem = "_".join([cfg.name, *([name] if name else []), "trajectories", formation])
                plot_methods(episodes, formation, recipe_cfg, out / f"{stem}.png")
    elif cfg.plots and cfg.report == "team_sizes":
        plot_team_sizes(rows, cfg, out / f"{cfg.name}.png")
    log.info("%d rows in %.0f s; wrote %s", len(rows), seconds, out)
    return rows


@hydra.main(config_path=str(config_dir() / "tools"), config_name="experiments", version_base=None)
def main(cfg: DictConfig) -> None:
    """``python -m afor_trl.experiments [key=value ...]``; a bad value exits with status 2."""
    run_tool(cfg, run, "experiments")


if __name__ == "__main__":
    main()
