"""Reports of the evaluation: the rows of :func:`afor_trl.evaluation.evaluate` as JSON and
Markdown tables, with the command, date, machine and code version that made them, and the
paper's Table I beside ours."""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

if TYPE_CHECKING:
    from afor_trl.experiments import ExperimentsConfig

__all__ = [
    "PAPER_TABLE1",
    "claims",
    "code_version",
    "format_ci",
    "header",
    "machine",
    "study_markdown",
    "table1_markdown",
    "table_lines",
    "team_sizes_markdown",
    "write_rows",
]

# The paper's Table I (Gazebo, 5 robots, one run per cell; docs/definitions.md §7): SR and CFI
# at δ = 0.5, 0.3, 0.1, 0.03, under the paper's own CFI (ours is docs/definitions.md §6's:
# compare rankings, not digits).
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


def format_ci(value: float, ci: Sequence[float], digits: int = 1) -> str:
    """``mean [low, high]`` for a table; ``–`` for an undefined (NaN) mean."""
    if math.isnan(value):
        return "–"
    return f"{value:.{digits}f} [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"


def _seeds(row: dict[str, Any]) -> str:
    """The training seeds' SR of a row (``–``: a scripted controller)."""
    per_seed = row["per_seed"]["sr"]
    if not row["train_seeds"]:
        return "–"
    return " / ".join(f"{v:.0f}" for v in per_seed)


def table_lines(rows: list[dict[str, Any]], delta: str | None = None) -> list[str]:
    """``rows`` of :func:`afor_trl.evaluation.evaluate` as a Markdown table: the cell, the
    method, SR with each training seed's, team SR, CFI at every δ of the rows (or only at
    ``delta``), the formation error and the oscillation figures; where the rows hold several
    conditions, the condition each was executed under and ΔSR against the row of the same
    method and cell under the first condition."""
    if not rows:
        return []
    deltas = [delta] if delta is not None else list(rows[0]["cfi"])
    conditions = len({r["condition"] for r in rows}) > 1
    head = (
        "| formation | corridor | n | method | seeds | "
        + ("condition | " if conditions else "")
        + "SR % | SR by seed | "
        + ("ΔSR | " if conditions else "")
        + "team SR % | "
        + " | ".join(f"CFI δ={d}" for d in deltas)
        + " | formation error (m) | accel (m/s²) | reversals (1/s) | path eff. |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    first: dict[tuple, float] = {}
    for r in rows:
        key = (r["formation"], r["corridor"], r["n_robots"], r["method"])
        base = first.setdefault(key, r["sr"])
        cells = [
            r["formation"],
            r["corridor"],
            str(r["n_robots"]),
            r["method"],
            str(len(r["train_seeds"]) or "–"),
            *([r["condition"]] if conditions else []),
            format_ci(r["sr"], r["sr_ci"]),
            _seeds(r),
            *([f"{r['sr'] - base:+.1f}"] if conditions else []),
            format_ci(r["team_sr"], r["team_sr_ci"]),
            *(format_ci(r["cfi"][d], r["cfi_ci"][d]) for d in deltas),
            f"{r['formation_error']:.3f}",
            format_ci(r["osc_accel"], r["osc_accel_ci"], 3),
            format_ci(r["osc_reversals"], r["osc_reversals_ci"], 3),
            format_ci(r["path_efficiency"], r["path_efficiency_ci"], 3),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


DEFINITIONS = (
    "Means with 95 % intervals of a two-stage bootstrap over training seeds and episodes. "
    "SR: robots at their goal with no collision event; team SR: episodes in which every robot "
    "is; CFI: docs/definitions.md §6 (×100), read beside SR, since a team that never moves "
    "keeps its shape. accel: mean ‖Δv‖/dt (m/s²); reversals: lateral velocity sign changes "
    "per robot-second; path eff.: straight distance / path length of the robots that arrived."
)


def write_rows(rows: list[dict[str, Any]], path: str | Path, title: str, note: str = "") -> str:
    """``rows`` as ``path`` (JSON) and the same name ``.md`` (:func:`table_lines` under
    ``title`` and ``note``); returns the Markdown."""
    path = Path(path)
    path.write_text(json.dumps(rows, indent=1))
    text = "\n".join([f"# {title}", "", note, "", DEFINITIONS, "", *table_lines(rows), ""])
    path.with_suffix(".md").write_text(text)
    return text


def code_version() -> str:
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


def machine(device: str, threads: int) -> str:
    """The machine in words: CPU, cores, torch threads, the device (a GPU by name)."""
    where = device
    if where.startswith("cuda"):
        where = torch.cuda.get_device_name(torch.device(where))
    return (
        f"{platform.machine()} CPU, {os.cpu_count()} cores, {threads} torch thread(s), "
        f"{where}; torch {torch.__version__}"
    )


def header(cfg: ExperimentsConfig, missing: list[str], seconds: float) -> list[str]:
    """The lines under a study's title: its question, date, machine, code version, command,
    episodes and definitions."""
    lines = [
        cfg.description.strip(),
        "",
        f"Date {time.strftime('%Y-%m-%d')}; machine: {machine(cfg.device, cfg.threads)}; "
        f"code {code_version()[:12]}.",
        "",
        f"Command: `{cfg.command()}`; {cfg.episodes} {cfg.split}-split episodes per cell and "
        f"training seed ({SEEDING_TEXT[cfg.seeding]}), deterministic policies, "
        + ("each recipe's policies" if cfg.recipes else f"policies of `{cfg.checkpoints}`")
        + f"; evaluation took {seconds / 60:.1f} min. {DEFINITIONS} A row of "
        "fewer than three training seeds holds less of the spread between training runs (one "
        "seed: none, its interval is over episodes only), so its interval understates the "
        "uncertainty.",
        "",
    ]
    if missing:
        lines += [f"**Missing policies** (not evaluated): {'; '.join(missing)}.", ""]
    return lines


SEEDING_TEXT = {
    "shared": "the same episodes for every method and training seed",
    "run": "each training seed on its own run's test episodes, as its end-of-run test",
}


def study_markdown(
    rows: list[dict[str, Any]], cfg: ExperimentsConfig, missing: list[str], seconds: float
) -> str:
    """A study's report: :func:`header`, then one table per formation."""
    lines = [f"# {cfg.title}", "", *header(cfg, missing, seconds)]
    for formation in cfg.formations:
        chosen = [r for r in rows if r["formation"] == formation]
        if chosen:
            lines += [f"## {formation}", "", *table_lines(chosen), ""]
    return "\n".join(lines)


def _overlap(a: Sequence[float], b: Sequence[float]) -> bool:
    return not (a[1] < b[0] or b[1] < a[0])


def claims(rows: list[dict[str, Any]], deltas: Sequence[float]) -> list[str]:
    """The paper's claims (a) and (b) checked on ``rows``: AFOR's CFI above every other
    method's (BL, DGNN, L&F and greedy where present) at every δ, and AFOR's acceleration below
    BL's, each cell by cell; a difference counts only where the 95 % intervals do not overlap.
    Where the scripted reference is present, also whether AFOR's CFI is within 5 points of
    its at every δ."""
    lines = []
    by = {(r["method"], r["formation"], r["corridor"], r["n_robots"]): r for r in rows}
    for (m, f, c, n), afor in sorted(by.items()):
        if m != "afor":
            continue
        verdicts = []
        for other in ("bl", "dgnn", "lf", "greedy"):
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
        ref = by.get(("reference", f, c, n))
        if ref is not None:
            gaps = {d: ref["cfi"][d] - afor["cfi"][d] for d in (f"{d:g}" for d in deltas)}
            worst = max(gaps.values())
            verdicts.append(
                "within 5 points of the reference's CFI at every δ: "
                + ("**holds**" if worst <= 5 else "**does not hold**")
                + " (reference − AFOR: "
                + ", ".join(f"{gap:+.1f} at δ = {d}" for d, gap in gaps.items())
                + ")"
            )
        sr = "SR 100 %: " + (
            "**holds**" if afor["sr"] >= 100 else f"**does not hold** ({afor['sr']:.1f} %)"
        )
        lines.append(f"- {f}, {c}, n = {n}: {sr}; " + "; ".join(verdicts) + ".")
    return lines


def _table1_section(rows: list[dict[str, Any]], deltas: Sequence[float], level: str) -> list[str]:
    """One recipe's part of :func:`table1_markdown`: a table per corridor, then the claims."""
    ds = [f"{d:g}" for d in deltas]
    lines = []
    for corridor in dict.fromkeys(r["corridor"] for r in rows):
        paper = corridor == "narrowing" and ds == ["0.5", "0.3", "0.1", "0.03"]
        title = "the paper's corridor" if corridor == "narrowing" else "held-out"
        head = (
            "| formation | n | method | seeds | SR % | team SR % | "
            + " | ".join(f"CFI δ={d}" for d in ds)
            + " | shape ε | accel | reversals | path eff. |"
            + (" paper SR | paper CFI .5/.3/.1/.03 |" if paper else "")
        )
        lines += [f"{level} `{corridor}` ({title})", "", head, "|" + "---|" * (head.count("|") - 1)]
        for r in (r for r in rows if r["corridor"] == corridor):
            cells = [
                r["formation"],
                str(r["n_robots"]),
                r["method"],
                str(len(r["train_seeds"]) or "–"),
                format_ci(r["sr"], r["sr_ci"]),
                format_ci(r["team_sr"], r["team_sr_ci"]),
                *(format_ci(r["cfi"][d], r["cfi_ci"][d]) for d in ds),
                format_ci(r["shape"], r["shape_ci"]) if "shape" in r else "–",
                format_ci(r["osc_accel"], r["osc_accel_ci"], 3),
                format_ci(r["osc_reversals"], r["osc_reversals_ci"], 3),
                format_ci(r["path_efficiency"], r["path_efficiency_ci"], 3),
            ]
            if paper:
                sr, cfi = PAPER_TABLE1.get((r["method"], r["formation"]), ("–", ("–",) * 4))
                cells += [str(sr) if r["n_robots"] == 5 else "–", "/".join(map(str, cfi))]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    lines += [f"{level} The paper's claims, cell by cell", "", *claims(rows, deltas), ""]
    return lines


def table1_markdown(
    rows: list[dict[str, Any]], cfg: ExperimentsConfig, missing: list[str], seconds: float
) -> str:
    """Table I: per recipe (when the study has recipes), a table per corridor with the paper's
    numbers beside ours on ``narrowing``, then the paper's claims checked (:func:`claims`)."""
    lines = [f"# {cfg.title}", "", *header(cfg, missing, seconds)]
    recipes = list(dict.fromkeys(r.get("recipe") for r in rows))
    for recipe in recipes:
        chosen = [r for r in rows if r.get("recipe") == recipe]
        level = "##"
        if recipe is not None:
            folder = cfg.for_recipe(recipe).checkpoints
            about = cfg.recipes[recipe].description.strip()
            lines += [f"## Recipe `{recipe}`", "", f"{about} Policies: `{folder}`.", ""]
            level = "###"
        lines += _table1_section(chosen, cfg.deltas, level)
    return "\n".join(lines)


def team_sizes_markdown(
    rows: list[dict[str, Any]], cfg: ExperimentsConfig, missing: list[str], seconds: float
) -> str:
    ds = [f"{d:g}" for d in cfg.deltas]
    lines = [f"# {cfg.title}", "", *header(cfg, missing, seconds)]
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
    lines += ["", "The paper's Fig. 7: n = 3 keeps > 90 % CFI, n = 9 at least 80 %.", ""]
    return "\n".join(lines)
