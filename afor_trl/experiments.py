"""The paper's experiments in one command: Table I and the team-size study (SPEC §5–7).

    python -m afor_trl.experiments experiment=table1 source=checkpoints   # minutes on a CPU
    python -m afor_trl.experiments experiment=team_sizes source=checkpoints
    python -m afor_trl.experiments experiment=table1 source=train out=outputs/table1

- ``table1``: AFOR, BL, DGNN and L&F × circle, wedge and line, 5 robots, on ``narrowing`` (the
  paper's corridor) and on held-out ``random`` corridors (our extension): SR, team SR, CFI at
  δ ∈ {0.5, 0.3, 0.1, 0.03} and the oscillation figures, with the paper's numbers beside ours
  and a plain verdict on each of its claims.
- ``team_sizes``: AFOR's wedge at n = 3, 5, 7, 9, CFI against δ, one curve per size.

Each learned method is the generalising recipe (``python -m afor_trl.train algo=<m>
formation=<f> seed=<s>``: random corridors, n = 3, 5, 7, 9) over ``train_seeds``. With
``source=checkpoints`` the policy files of ``checkpoints`` are evaluated as they are (a missing
one is reported, never invented); with ``source=train`` the missing ones are trained first,
into ``out/runs/``, and exported to ``out/checkpoints/``. Every method and seed meets the same
episodes (:func:`afor_trl.evaluate.episode_seed`). Writes ``out/<experiment>.json`` (a list of
rows: ``method, formation, corridor, n_robots, train_seeds, episodes, sr, sr_ci, team_sr, cfi,
cfi_ci, osc_accel, osc_reversals, path_efficiency`` and their intervals; SR and CFI in percent),
``out/<experiment>.md`` and the figures.
"""

from __future__ import annotations

import json
import logging
import os
import platform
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
from omegaconf import DictConfig

from afor_trl.checkpoint import (
    BEST_CHECKPOINT_NAME,
    CHECKPOINT_NAME,
    load_checkpoint,
    load_policy,
    policy_of,
    save_checkpoint,
)
from afor_trl.config import MAX_SEED, ConfigError, config_dir, config_with_overrides, validate
from afor_trl.evaluate import (
    LEARNED,
    METHODS,
    SCRIPTED,
    Method,
    episode_seed,
    evaluate_method,
    format_ci,
    lf_method,
    load_method,
    run_tool,
    summarise,
)
from afor_trl.metrics import CFI_DELTAS, Episodes
from afor_trl.train import TEST_METRICS_NAME
from envs import CORRIDORS, FORMATIONS

__all__ = [
    "EXPERIMENTS",
    "PAPER_TABLE1",
    "ExperimentsConfig",
    "export_run",
    "find_policies",
    "policy_name",
    "shipped_method",
    "run",
]

log = logging.getLogger(__name__)

EXIT_BAD_CONFIG = 2
EXPERIMENTS = {
    "table1": {
        "methods": [*LEARNED, "lf"],  # the paper's four
        "formations": ["circle", "wedge", "line"],
        "corridors": ["narrowing", "random"],
        "sizes": [5],
    },
    "team_sizes": {
        "methods": ["afor"],
        "formations": ["wedge"],
        "corridors": ["narrowing", "random"],
        "sizes": [3, 5, 7, 9],
    },
}
# The paper's Table I (Gazebo, 5 robots, one run per cell; SPEC §7): SR and CFI at δ = 0.5,
# 0.3, 0.1, 0.03, under the paper's own CFI (ours is SPEC §6's: compare rankings, not digits).
PAPER_TABLE1 = {
    ("lf", "circle"): (80, (75.1, 69.1, 70.1, 66.0)),
    ("lf", "wedge"): (60, (81.4, 68.3, 66.7, 62.9)),
    ("lf", "line"): (60, (63.8, 59.9, 55.6, 55.6)),
    ("dgnn", "circle"): (100, (60.4, 59.3, 58.9, 58.9)),
    ("dgnn", "wedge"): (60, (47.9, 44.9, 42.3, 41.9)),
    ("dgnn", "line"): (100, (27.9, 22.1, 20.2, 20.2)),
    ("bl", "circle"): (100, (84.5, 84.1, 80.5, 79.9)),
    ("bl", "wedge"): (100, (86.5, 76.5, 68.2, 66.7)),
    ("bl", "line"): (100, (82.9, 81.7, 64.3, 64.4)),
    ("afor", "circle"): (100, (92.9, 90.9, 90.4, 88.7)),
    ("afor", "wedge"): (100, (91.4, 91.8, 90.4, 88.0)),
    ("afor", "line"): (100, (88.6, 84.5, 85.1, 72.9)),
}
RECIPE_CORRIDOR = "random"  # the learned methods' training corridors (the generalising recipe)


@dataclass
class ExperimentsConfig:
    """``conf/tools/experiments.yaml``: the keys of ``python -m afor_trl.experiments``."""

    experiment: str = "table1"  # table1 | team_sizes
    source: str = "checkpoints"  # checkpoints: evaluate what is there; train: train the rest
    checkpoints: str = "checkpoints/no_layer"  # folder of policy files
    out: str = "outputs/experiments"
    episodes: int = 100  # per cell and training seed
    seed: int = 0  # of the episodes
    train_seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    deltas: list[float] = field(default_factory=lambda: list(CFI_DELTAS))
    # null: the experiment's own (EXPERIMENTS)
    methods: list[str] | None = None
    formations: list[str] | None = None
    corridors: list[str] | None = None
    sizes: list[int] | None = None
    train_overrides: list[str] = field(default_factory=list)  # for the runs of source=train
    plots: bool = True
    device: str = "cpu"
    threads: int = 1

    def __post_init__(self) -> None:
        if self.experiment not in EXPERIMENTS:
            raise ValueError(
                f"experiment must be one of {sorted(EXPERIMENTS)}, got {self.experiment!r}"
            )
        if self.source not in ("checkpoints", "train"):
            raise ValueError(f"source must be checkpoints or train, got {self.source!r}")
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        if not self.train_seeds or len(set(self.train_seeds)) != len(self.train_seeds):
            raise ValueError(f"train_seeds must be distinct seeds, got {self.train_seeds}")
        if any(not 0 <= s < MAX_SEED for s in self.train_seeds):
            raise ValueError(f"train_seeds must lie in [0, {MAX_SEED}), got {self.train_seeds}")
        if not self.deltas or any(not d > 0 for d in self.deltas):
            raise ValueError(f"deltas must be positive (m), got {list(self.deltas)}")
        spec = EXPERIMENTS[self.experiment]
        self.methods = list(self.methods or spec["methods"])
        self.formations = list(self.formations or spec["formations"])
        self.corridors = list(self.corridors or spec["corridors"])
        self.sizes = list(self.sizes or spec["sizes"])
        for name, values, allowed in (
            ("methods", self.methods, METHODS),
            ("formations", self.formations, tuple(FORMATIONS)),
            ("corridors", self.corridors, tuple(CORRIDORS)),
        ):
            bad = [v for v in values if v not in allowed]
            if bad:
                raise ValueError(f"{name}: {bad} not among {list(allowed)}")
        if any(not 2 <= n <= 16 for n in self.sizes):
            raise ValueError(f"sizes must be team sizes in [2, 16], got {self.sizes}")
        if self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {self.threads}")


ConfigStore.instance().store(name="experiments_schema", node=ExperimentsConfig)


def policy_name(method: str, formation: str, sizes: Sequence[int], corridor: str, seed: int) -> str:
    """``afor_wedge_n3-5-7-9_random_s0.pt``: the file name of a shipped policy."""
    return f"{method}_{formation}_n{'-'.join(map(str, sizes))}_{corridor}_s{seed}.pt"


def find_policies(folders: Sequence[Path]) -> dict[tuple[str, str, int], list[Path]]:
    """The recipe's policy files in ``folders``, by ``(method, formation, seed)``: those
    trained on ``random`` corridors for a single formation."""
    found: dict[tuple[str, str, int], list[Path]] = {}
    for folder in folders:
        for path in sorted(Path(folder).glob("*.pt")):
            try:
                state = load_policy(path, "cpu")
            except ConfigError as err:
                log.warning("skipping %s: %s", path, err)
                continue
            config = state["config"]
            formations = config["formation"]["name"]
            if config["corridor"]["name"] != RECIPE_CORRIDOR or isinstance(formations, list):
                continue
            key = (config["algo"]["name"], formations, int(config["seed"]))
            found.setdefault(key, []).append(path)
    return found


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
        "selected_on": "validation split (best eval SR, team success, formation error)",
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


def shipped_method(
    method: str, formation: str, folder: str | Path = "checkpoints/no_layer"
) -> Method | None:
    """Every training seed of ``method``'s recipe policies for ``formation`` in ``folder``
    (:func:`find_policies`), as one :class:`Method`; ``None`` when there is none."""
    found = find_policies([Path(folder)])
    paths = [v[0] for (m, f, _), v in sorted(found.items()) if (m, f) == (method, formation)]
    return load_method(paths) if paths else None


def _train(method: str, formation: str, seed: int, cfg: ExperimentsConfig, out: Path) -> Path:
    """Trains one missing policy with the recipe (a subprocess, as a user would run it) and
    exports its best checkpoint (chosen on the validation split) to ``out/checkpoints``."""
    run_dir = out / "runs" / f"{method}_{formation}_s{seed}"
    # The paper's setting: no braking layer in training, selection or test (the default
    # recipe has one), as for L&F; the user's train_overrides come last and may turn it on.
    overrides = [
        f"algo={method}",
        f"formation={formation}",
        f"seed={seed}",
        "env.safety=none",
        "env.eval_safety=null",
        *cfg.train_overrides,
    ]
    command = [sys.executable, "-m", "afor_trl.train", *overrides, f"hydra.run.dir={run_dir}"]
    finished = all((run_dir / name).is_file() for name in (BEST_CHECKPOINT_NAME, TEST_METRICS_NAME))
    if not finished:
        log.info("training: %s", " ".join(command[1:]))
        env = {**os.environ, "OMP_NUM_THREADS": str(cfg.threads)}
        done = subprocess.run(command, env=env, check=False)
        if done.returncode != 0:
            raise RuntimeError(f"training failed (exit {done.returncode}): {' '.join(command)}")
    entry = export_run(
        run_dir,
        out / "checkpoints",
        command="python -m afor_trl.train " + " ".join(overrides),
        code_version=_code_version(),
    )
    return out / "checkpoints" / entry["file"]


def _code_version() -> str:
    """The git commit of the source tree, when it is a checkout (else the package version)."""
    try:
        done = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            check=True,
        )
        return done.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        from importlib.metadata import version

        return f"afor_trl {version('afor_trl')}"


def _methods(cfg: ExperimentsConfig, out: Path) -> tuple[dict[tuple[str, str], Method], list[str]]:
    """The policies of every learned method × formation (missing ones trained with
    ``source=train``) and the list of what is missing."""
    folders = [Path(cfg.checkpoints), out / "checkpoints"]
    found = find_policies([f for f in folders if f.is_dir()])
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
    return methods, missing


def run(cfg: ExperimentsConfig, out: Path) -> list[dict[str, Any]]:
    """The experiment of ``cfg``; writes ``out/`` and returns its rows."""
    torch.set_num_threads(cfg.threads)
    out.mkdir(parents=True, exist_ok=True)
    tick = time.perf_counter()
    methods, missing = _methods(cfg, out)
    if missing:
        log.warning("no policy file for: %s (use source=train)", "; ".join(missing))
    for (m, f), method in methods.items():
        for n in cfg.sizes:
            if n not in method.config.team_sizes:
                log.warning("%s's %s policies never trained with %d robots", m, f, n)
    rows, shown = [], {}
    for corridor in cfg.corridors:
        for formation in cfg.formations:
            for n in cfg.sizes:
                for m in cfg.methods:
                    method = (
                        lf_method(formation, n, cfg.device, m)
                        if m in SCRIPTED
                        else methods.get((m, formation))
                    )
                    if method is None:
                        continue
                    scores, episodes = evaluate_method(
                        method,
                        formation,
                        corridor,
                        n,
                        episodes=cfg.episodes,
                        seed=cfg.seed,
                        deltas=cfg.deltas,
                    )
                    seed = episode_seed("test", cfg.seed, corridor, n)
                    rows.append(summarise(method, formation, corridor, n, scores, cfg.deltas, seed))
                    shown[(m, formation, corridor, n)] = episodes
                    r = rows[-1]
                    log.info(
                        "%s %s %s n=%d: SR %.1f, CFI(%g) %.1f",
                        m,
                        formation,
                        corridor,
                        n,
                        r["sr"],
                        cfg.deltas[0],
                        r["cfi"][f"{cfg.deltas[0]:g}"],
                    )
    seconds = time.perf_counter() - tick
    (out / f"{cfg.experiment}.json").write_text(json.dumps(rows, indent=1))
    if cfg.experiment == "table1":
        text = table1_markdown(rows, cfg, missing, seconds)
        if cfg.plots:
            for formation in cfg.formations:
                plot_methods(shown, formation, cfg, out / f"table1_trajectories_{formation}.png")
    else:
        text = team_sizes_markdown(rows, cfg, missing, seconds)
        if cfg.plots:
            plot_team_sizes(rows, cfg, out / "team_sizes.png")
    (out / f"{cfg.experiment}.md").write_text(text)
    log.info("%d cells in %.0f s; wrote %s", len(rows), seconds, out)
    return rows


def _machine(cfg: ExperimentsConfig) -> str:
    where = cfg.device
    if where.startswith("cuda"):
        where = torch.cuda.get_device_name(torch.device(where))
    return (
        f"{platform.machine()} CPU, {os.cpu_count()} cores, {cfg.threads} torch thread(s), "
        f"{where}; torch {torch.__version__}"
    )


def _header(cfg: ExperimentsConfig, missing: list[str], seconds: float) -> list[str]:
    lines = [
        f"Date {time.strftime('%Y-%m-%d')}; machine: {_machine(cfg)}; code {_code_version()[:12]}.",
        "",
        f"Command: `python -m afor_trl.experiments experiment={cfg.experiment} "
        f"source={cfg.source}`; {cfg.episodes} test-split episodes per cell and training seed "
        f"(the same episodes for every method), deterministic policies; evaluation took "
        f"{seconds / 60:.1f} min. Means with 95 % intervals of a two-stage bootstrap over "
        "training seeds and episodes. SR: robots at their goal with no collision; CFI: SPEC §6 "
        "(×100), read beside SR, since a team that never moves keeps its shape. accel: mean "
        "‖Δv‖/dt (m/s²); reversals: lateral velocity sign changes per robot-second; path eff.: "
        "straight distance / path length of the robots that arrived. A row of fewer than "
        "three training seeds holds less of the spread between training runs (one seed: none, "
        "its interval is over episodes only), so its interval understates the uncertainty.",
        "",
    ]
    if missing:
        lines += [f"**Missing policies** (not evaluated): {'; '.join(missing)}.", ""]
    return lines


def _overlap(a: Sequence[float], b: Sequence[float]) -> bool:
    return not (a[1] < b[0] or b[1] < a[0])


def claims(rows: list[dict[str, Any]], deltas: Sequence[float]) -> list[str]:
    """The paper's claims (a) and (b) checked on ``rows``: AFOR's CFI above every other
    method's at every δ, and AFOR's acceleration below BL's, each cell by cell; a difference
    counts only where the 95 % intervals do not overlap."""
    lines = []
    by = {(r["method"], r["formation"], r["corridor"], r["n_robots"]): r for r in rows}
    for (m, f, c, n), afor in sorted(by.items()):
        if m != "afor":
            continue
        verdicts = []
        for other in ("bl", "dgnn", "lf"):
            r = by.get((other, f, c, n))
            if r is None:
                continue
            ds = [f"{d:g}" for d in deltas]
            above = [d for d in ds if afor["cfi_ci"][d][0] > r["cfi_ci"][d][1]]
            below = [d for d in ds if afor["cfi_ci"][d][1] < r["cfi_ci"][d][0]]
            seeds = len(r.get("train_seeds", [])) if "train_seeds" in r else None
            few = (
                f" ({other}: {seeds} training seed{'s' * (seeds != 1)})"
                if seeds and seeds < 3
                else ""
            )
            if len(above) == len(deltas):
                verdicts.append(f"CFI above {other} at every δ: **holds**{few}")
            else:
                verdicts.append(
                    f"CFI above {other} at every δ: **does not hold** (clearly above at δ = "
                    f"{', '.join(above) or 'none'}; clearly below at {', '.join(below) or 'none'})"
                    + few
                )
        bl = by.get(("bl", f, c, n))
        if bl is not None:
            if afor["osc_accel_ci"][1] < bl["osc_accel_ci"][0]:
                verdicts.append("less acceleration than BL: **holds**")
            elif _overlap(afor["osc_accel_ci"], bl["osc_accel_ci"]):
                verdicts.append("less acceleration than BL: **not shown** (intervals overlap)")
            else:
                verdicts.append("less acceleration than BL: **does not hold** (AFOR's is higher)")
        sr = "SR 100 %: " + (
            "**holds**" if afor["sr"] >= 100 else f"**does not hold** ({afor['sr']:.1f} %)"
        )
        lines.append(f"- {f}, {c}, n = {n}: {sr}; " + "; ".join(verdicts) + ".")
    return lines


def table1_markdown(
    rows: list[dict[str, Any]], cfg: ExperimentsConfig, missing: list[str], seconds: float
) -> str:
    ds = [f"{d:g}" for d in cfg.deltas]
    lines = ["# Table I: methods × formations, 5 robots", "", *_header(cfg, missing, seconds)]
    for corridor in cfg.corridors:
        paper = corridor == "narrowing" and ds == ["0.5", "0.3", "0.1", "0.03"]
        title = "the paper's corridor" if corridor == "narrowing" else "held-out corridors"
        head = (
            "| formation | method | seeds | SR % | team SR % | "
            + " | ".join(f"CFI δ={d}" for d in ds)
            + " | accel | reversals | path eff. |"
            + (" paper SR | paper CFI .5/.3/.1/.03 |" if paper else "")
        )
        lines += [f"## `{corridor}` ({title})", "", head, "|" + "---|" * (head.count("|") - 1)]
        for r in (r for r in rows if r["corridor"] == corridor):
            cells = [
                r["formation"],
                r["method"],
                str(len(r["train_seeds"]) or "–"),
                format_ci(r["sr"], r["sr_ci"]),
                format_ci(r["team_sr"], r["team_sr_ci"]),
                *(format_ci(r["cfi"][d], r["cfi_ci"][d]) for d in ds),
                format_ci(r["osc_accel"], r["osc_accel_ci"], 3),
                format_ci(r["osc_reversals"], r["osc_reversals_ci"], 3),
                format_ci(r["path_efficiency"], r["path_efficiency_ci"], 3),
            ]
            if paper:
                sr, cfi = PAPER_TABLE1[(r["method"], r["formation"])]
                cells += [str(sr), "/".join(map(str, cfi))]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["## The paper's claims, cell by cell", "", *claims(rows, cfg.deltas), ""]
    return "\n".join(lines)


def team_sizes_markdown(
    rows: list[dict[str, Any]], cfg: ExperimentsConfig, missing: list[str], seconds: float
) -> str:
    ds = [f"{d:g}" for d in cfg.deltas]
    lines = ["# Team sizes: CFI against δ", "", *_header(cfg, missing, seconds)]
    head = (
        "| method | formation | corridor | n | seeds | SR % | team SR % | "
        + " | ".join(f"CFI δ={d}" for d in ds)
        + " | accel | reversals |"
    )
    lines += [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        lines.append(
            f"| {r['method']} | {r['formation']} | {r['corridor']} | {r['n_robots']} | "
            f"{len(r['train_seeds']) or '–'} | {format_ci(r['sr'], r['sr_ci'])} | "
            f"{format_ci(r['team_sr'], r['team_sr_ci'])} | "
            + " | ".join(format_ci(r["cfi"][d], r["cfi_ci"][d]) for d in ds)
            + f" | {format_ci(r['osc_accel'], r['osc_accel_ci'], 3)} | "
            f"{format_ci(r['osc_reversals'], r['osc_reversals_ci'], 3)} |"
        )
    lines += [
        "",
        "Goals (issue 10): CFI (δ = 0.5) ≥ 90 at n = 3 and ≥ 80 at n = 9, SR ≥ 95 % throughout; "
        "the paper's Fig. 7: n = 3 keeps > 90 % CFI, n = 9 at least 80 %.",
        "",
    ]
    return "\n".join(lines)


def plot_methods(
    shown: dict[tuple, Episodes], formation: str, cfg: ExperimentsConfig, path: Path
) -> None:
    """One episode per method (columns) and corridor (rows), the same episode for each, in
    the style of the paper's Fig. 5."""
    from matplotlib.figure import Figure

    from afor_trl.evaluate import draw_episode

    keys = [(m, c) for c in cfg.corridors for m in cfg.methods]
    keys = [(m, c) for m, c in keys if (m, formation, c, cfg.sizes[0]) in shown]
    if not keys:
        return
    cols = len([m for m in cfg.methods if any(k[0] == m for k in keys)])
    rows_ = len(cfg.corridors)
    fig = Figure(figsize=(3.0 * cols, 4.6 * rows_))
    axes = fig.subplots(rows_, cols, squeeze=False)
    methods = [m for m in cfg.methods if any(k[0] == m for k in keys)]
    for a, c in enumerate(cfg.corridors):
        for b, m in enumerate(methods):
            ax = axes[a][b]
            episodes = shown.get((m, formation, c, cfg.sizes[0]))
            if episodes is None:
                ax.set_axis_off()
                continue
            draw_episode(episodes, 0, ax, f"{m}, {c}")
    fig.suptitle(f"{formation} of {cfg.sizes[0]}: the first test episode per method", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=80)


def plot_team_sizes(rows: list[dict[str, Any]], cfg: ExperimentsConfig, path: Path) -> None:
    """CFI against δ, one curve per team size (with its 95 % band), a panel per corridor."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.2 * len(cfg.corridors), 3.4))
    axes = fig.subplots(1, len(cfg.corridors), squeeze=False)[0]
    ds = [f"{d:g}" for d in cfg.deltas]
    for ax, corridor in zip(axes, cfg.corridors, strict=True):
        for r in (r for r in rows if r["corridor"] == corridor):
            mean = [r["cfi"][d] for d in ds]
            lo = [r["cfi_ci"][d][0] for d in ds]
            hi = [r["cfi_ci"][d][1] for d in ds]
            label = f"{r['method']} n={r['n_robots']} (SR {r['sr']:.0f} %)"
            (line,) = ax.plot(cfg.deltas, mean, marker="o", label=label)
            ax.fill_between(cfg.deltas, lo, hi, color=line.get_color(), alpha=0.2)
        ax.set_xscale("log")
        ax.set_xticks(list(cfg.deltas), [f"{d:g}" for d in cfg.deltas])
        ax.minorticks_off()
        ax.set_xlabel("δ (m)")
        ax.set_ylabel("CFI (×100)")
        ax.set_ylim(0, 100)
        ax.set_title(corridor, fontsize=9)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


@hydra.main(config_path=str(config_dir() / "tools"), config_name="experiments", version_base=None)
def main(cfg: DictConfig) -> None:
    """``python -m afor_trl.experiments [key=value ...]``; a bad value exits with status 2."""
    run_tool(cfg, run, "experiments")


if __name__ == "__main__":
    main()
