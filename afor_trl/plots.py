"""Every figure of training and evaluation: a run's learning curve, episodes in the style of
the paper's Fig. 5, one episode per method, and CFI against δ by team size. A bare
``matplotlib.figure.Figure`` draws to files through Agg without pyplot: no display, no global
backend switch."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from afor_trl.metrics import CFI_DELTAS, Episodes, free_width, template_width

if TYPE_CHECKING:
    from afor_trl.experiments import ExperimentsConfig

__all__ = [
    "draw_episode",
    "formation_changes",
    "plot_learning_curve",
    "plot_methods",
    "plot_team_sizes",
    "plot_trajectories",
]

# The formation counts as changed while its width is below 80 % of the template's, and back
# above 90 % (hysteresis): the markers of plot_trajectories().
SQUEEZED, RECOVERED = 0.8, 0.9


def formation_changes(episodes: Episodes, index: int) -> list[int]:
    """The steps of episode ``index`` at which the team squeezes (its width on the corridor's
    lateral axis falls below 80 % of the template's) or recovers (back above 90 %)."""
    T = int(episodes.steps[index])
    pos = episodes.position[index : index + 1, : T + 1]
    corridor = episodes.corridor.index(index)
    _, lateral = free_width(corridor, pos)
    lat = (pos * lateral.unsqueeze(-2)).sum(-1)[0]  # [T + 1, n]
    ratio = (lat.amax(-1) - lat.amin(-1)) / max(template_width(episodes.template), 1e-6)
    changes, squeezed = [], bool(ratio[0] < SQUEEZED)
    for t in range(1, T + 1):
        if not squeezed and ratio[t] < SQUEEZED or squeezed and ratio[t] > RECOVERED:
            squeezed = not squeezed
            changes.append(t)
    return changes


def draw_episode(episodes: Episodes, k: int, ax, title: str = "") -> None:
    """Episode ``k`` on ``ax`` in the style of the paper's Fig. 5: one colour per robot, walls
    in grey, goals as crosses, and the formation (template neighbours joined) at the start, at
    each :func:`formation_changes` step (◆ squeezing, ■ recovering) and at the end."""
    from matplotlib.collections import LineCollection

    from envs.formations import template_edges
    from envs.render import setup_axes

    ei, ej = template_edges(episodes.template.cpu()).triu(1).nonzero(as_tuple=True)
    T = int(episodes.steps[k])
    pos = episodes.position[k, : T + 1].cpu()
    colours = setup_axes(ax, episodes.corridor, episodes.goal[k], k)
    for i, c in enumerate(colours):
        ax.plot(pos[:, i, 0], pos[:, i, 1], color=c, lw=1.2)
    marks, squeezing = [(0, "o")], True
    for t in formation_changes(episodes, k):
        marks.append((t, "D" if squeezing else "s"))
        squeezing = not squeezing
    marks.append((T, "o"))
    for t, marker in marks:
        p = pos[t]
        segments = torch.stack([p[ei], p[ej]], 1).numpy()
        ax.add_collection(LineCollection(segments, colors="0.4", linewidths=0.6, ls="--"))
        ax.scatter(p[:, 0], p[:, 1], c=colours, marker=marker, s=22, edgecolors="k", lw=0.4)
    # Zoom on where the team went (and the corridor between).
    seen = torch.cat([pos.reshape(-1, 2), episodes.corridor.centreline[k].cpu()])
    lo, hi = seen.min(0).values, seen.max(0).values
    margin = 0.6
    ax.set_xlim(lo[0].item() - margin, hi[0].item() + margin)
    ax.set_ylim(lo[1].item() - margin, hi[1].item() + margin)
    reached = int((episodes.arrived_at[k] >= 0).sum())
    ok = int(episodes.success[k].sum())
    head = f"{title}\n" if title else ""
    ax.set_title(
        f"{head}{reached}/{len(colours)} at goal, {ok} without collision, {T * episodes.dt:.1f} s",
        fontsize=8,
    )


def plot_trajectories(episodes: Episodes, path: str | Path, title: str, count: int = 3) -> None:
    """The first ``count`` episodes side by side (:func:`draw_episode`), saved at ``path``."""
    from matplotlib.figure import Figure

    count = min(count, episodes.position.shape[0])
    fig = Figure(figsize=(3.4 * count, 5.2))
    for k, ax in enumerate(fig.subplots(1, count, squeeze=False)[0]):
        draw_episode(episodes, k, ax)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def plot_methods(
    shown: dict[tuple, Episodes], formation: str, cfg: ExperimentsConfig, path: Path
) -> None:
    """One episode per method (columns) and corridor (rows), the same episode for each, in
    the style of the paper's Fig. 5."""
    from matplotlib.figure import Figure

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


def plot_learning_curve(history: Sequence[dict[str, float]], path: Path) -> None:
    """A run's metrics rows (``metrics.csv``) against frames: reward, success rates, losses
    and the validation formation error, saved at ``path``; for a ``task=vmas/<scenario>`` run
    (rows with ``eval/episode_return``), reward, returns, losses and the PPO diagnostics."""
    from matplotlib.figure import Figure

    frames = [row["frames"] for row in history]

    def series(name: str) -> tuple[list[float], list[float]]:
        pairs = [
            (f, row[name])
            for f, row in zip(frames, history, strict=True)
            if name in row and not math.isnan(row[name])
        ]
        return [p[0] for p in pairs], [p[1] for p in pairs]

    fig = Figure(figsize=(14, 7))
    axes = fig.subplots(2, 3, sharex=True)
    panels = (
        ("reward per robot-step", ("train/reward",)),
        ("success rate", ("train/sr", "eval/sr", "eval/team_success")),
        ("losses (symlog)", ("loss/objective", "loss/critic")),
        ("eval CFI and shape integrity", (*(f"eval/cfi/{d:g}" for d in CFI_DELTAS), "eval/shape")),
        ("eval smoothness", ("eval/osc_accel", "eval/osc_reversals")),
        ("eval formation error (m)", ("eval/formation_error",)),
    )
    if any("train/episode_return" in row for row in history):  # a task=vmas/<scenario> run
        panels = (
            ("reward per agent-step", ("train/reward",)),
            ("episode return (mean over agents)", ("train/episode_return", "eval/episode_return")),
            ("losses (symlog)", ("loss/objective", "loss/critic")),
            ("policy", ("policy/entropy", "policy/kl_approx", "policy/clip_fraction")),
            ("value", ("value/explained_variance",)),
            ("gradient norm", ("optim/grad_norm",)),
        )
    for ax, (title, names) in zip(axes.flat, panels, strict=True):
        for name in names:
            ax.plot(*series(name), marker="." if name.startswith("eval") else None, label=name)
        ax.set_title(title)
        if title.startswith("losses"):
            ax.set_yscale("symlog", linthresh=1e-2)
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    for ax in axes[1]:
        ax.set_xlabel("frames")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
