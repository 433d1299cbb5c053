"""Matplotlib drawing of one sub-env: walls, robots, goals and trails; episode GIFs.

``draw_frame(sim)`` draws the current state; ``record_episode(sim, policy)`` rolls a policy and
keeps every position; ``animate(...)`` turns that into a ``FuncAnimation`` or a GIF. Works in
notebooks (``%matplotlib inline``) and headless (the Agg backend).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import matplotlib.pyplot as plt
import torch
from matplotlib.animation import FuncAnimation, PillowWriter
from matplotlib.collections import LineCollection
from matplotlib.patches import Circle
from torch import Tensor

from envs.corridor import Corridor
from envs.scenario import CorridorFormationSim

WALL_COLOUR = "0.25"


def _colours(n: int):
    """``n`` distinct robot colours."""
    cmap = plt.get_cmap("tab10" if n <= 10 else "tab20")
    return [cmap(i % cmap.N) for i in range(n)]


def _setup(ax, sim: CorridorFormationSim, env_index: int):
    """Draws sub-env ``env_index``'s corridor and goals on ``ax``; returns the robots'
    colours."""
    return setup_axes(ax, sim.corridor, sim.goal[env_index], env_index)


def setup_axes(ax, corridor: Corridor, goals: Tensor, env_index: int = 0):
    """Draws corridor ``env_index``'s walls (grey), centreline and the goals ``[n, 2]`` (one
    colour per robot) on ``ax``; returns the robots' colours."""
    walls = corridor.walls[env_index].detach().cpu()
    ax.add_collection(LineCollection(walls.numpy(), colors=WALL_COLOUR, linewidths=2))
    x0, x1, y0, y1 = corridor.world[env_index].tolist()
    ax.set_xlim(x0 - 0.1, x1 + 0.1)
    ax.set_ylim(y0 - 0.1, y1 + 0.1)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    c = corridor.centreline[env_index].cpu()
    ax.plot(c[:, 0], c[:, 1], ls=":", color="0.6", lw=1)
    colours = _colours(goals.shape[0])
    goals = goals.detach().cpu()
    ax.scatter(goals[:, 0], goals[:, 1], marker="x", c=colours, s=40, zorder=3)
    return colours


def draw_frame(
    sim: CorridorFormationSim,
    env_index: int = 0,
    ax: plt.Axes | None = None,
    trails: Tensor | None = None,
    title: str | None = None,
) -> plt.Axes:
    """Draws sub-env ``env_index`` now; ``trails`` ``[T, n, 2]`` are past positions."""
    if ax is None:
        _, ax = plt.subplots(figsize=(4, 5))
    colours = _setup(ax, sim, env_index)
    if trails is not None:
        for i in range(sim.n):
            ax.plot(trails[:, i, 0], trails[:, i, 1], color=colours[i], lw=1, alpha=0.8)
    pos = sim.pos[env_index].cpu()
    hit = (sim.robot_collision | sim.wall_collision)[env_index].cpu()
    for i in range(sim.n):
        ax.add_patch(
            Circle(pos[i].tolist(), sim.cfg.radius, fc=colours[i], ec="red" if hit[i] else "k")
        )
    ax.set_title(title or f"step {int(sim.steps[env_index])}")
    return ax


def record_episode(
    sim: CorridorFormationSim,
    policy: Callable[[CorridorFormationSim], Tensor],
    max_steps: int | None = None,
    env_index: int = 0,
) -> Tensor:
    """Resets ``sim``, runs ``policy(sim) -> action [B, n, 2]`` until sub-env ``env_index`` ends
    (or ``max_steps``), and returns its positions ``[T + 1, n, 2]`` (the sim keeps its last state).
    """
    sim.reset()
    frames = [sim.pos[env_index].detach().cpu().clone()]
    for _ in range(sim.cfg.max_steps if max_steps is None else max_steps):
        _, terminated, truncated = sim.step(policy(sim))
        frames.append(sim.pos[env_index].detach().cpu().clone())
        if bool(terminated[env_index] | truncated[env_index]):
            break
    return torch.stack(frames)


def animate(
    sim: CorridorFormationSim,
    positions: Tensor,
    env_index: int = 0,
    path: str | Path | None = None,
    fps: int = 20,
    stride: int = 2,
) -> FuncAnimation:
    """Animates ``positions`` ``[T, n, 2]`` over sub-env ``env_index``'s corridor; saves a GIF at
    ``path`` when given (every ``stride``-th frame, at ``fps``)."""
    return animate_positions(
        sim.corridor,
        sim.goal[env_index],
        positions,
        sim.cfg.radius,
        sim.cfg.dt,
        env_index=env_index,
        path=path,
        fps=fps,
        stride=stride,
    )


def animate_positions(
    corridor: Corridor,
    goals: Tensor,
    positions: Tensor,
    radius: float,
    dt: float,
    env_index: int = 0,
    path: str | Path | None = None,
    fps: int = 20,
    stride: int = 2,
) -> FuncAnimation:
    """:func:`animate` without a sim: ``positions`` ``[T, n, 2]`` in corridor ``env_index`` of
    ``corridor``, towards ``goals`` ``[n, 2]``, robots of ``radius``, frames ``dt`` apart."""
    positions = positions.detach().cpu()
    fig, ax = plt.subplots(figsize=(4, 5))
    colours = setup_axes(ax, corridor, goals, env_index)
    discs = [Circle((0, 0), radius, fc=c, ec="k") for c in colours]
    for d in discs:
        ax.add_patch(d)
    lines = [ax.plot([], [], color=c, lw=1)[0] for c in colours]
    frames = list(range(0, positions.shape[0], stride))
    if frames[-1] != positions.shape[0] - 1:
        frames.append(positions.shape[0] - 1)  # always show how the episode ended

    def update(t: int):
        for i, (d, ln) in enumerate(zip(discs, lines, strict=True)):
            d.center = positions[t, i].tolist()
            ln.set_data(positions[: t + 1, i, 0], positions[: t + 1, i, 1])
        ax.set_title(f"t = {t * dt:.2f} s")
        return [*discs, *lines]

    anim = FuncAnimation(fig, update, frames=frames, blit=False)
    if path is not None:
        anim.save(str(path), writer=PillowWriter(fps=fps))
    plt.close(fig)
    return anim
