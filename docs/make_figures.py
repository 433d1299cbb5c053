"""Draws the README's pictures: every corridor preset with a team at its start, and a
leader-follower episode as a GIF.

    python docs/make_figures.py   # writes docs/corridors.png and docs/leader_follower.gif
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from envs import CORRIDORS, CorridorFormationSim  # noqa: E402
from envs.heuristics import LeaderFollower  # noqa: E402
from envs.render import animate, draw_frame, record_episode  # noqa: E402

HERE = Path(__file__).resolve().parent
FORMATION_OF = {"narrowing": "wedge", "bridge": "line", "curved": "circle", "random": "wedge"}


def main() -> None:
    fig, axes = plt.subplots(1, len(CORRIDORS), figsize=(3.2 * len(CORRIDORS), 4.6))
    for ax, name in zip(axes, CORRIDORS, strict=True):
        sim = CorridorFormationSim(1, 5, FORMATION_OF[name], name, seed=3)
        trails = record_episode(sim, LeaderFollower(), max_steps=400)
        draw_frame(sim, 0, ax, trails=trails, title=f"{name} ({FORMATION_OF[name]}, L&F)")
    fig.tight_layout()
    fig.savefig(HERE / "corridors.png", dpi=80)
    sim = CorridorFormationSim(1, 5, "wedge", "narrowing", seed=0)
    positions = record_episode(sim, LeaderFollower(), max_steps=300)
    animate(sim, positions, path=HERE / "leader_follower.gif", fps=15, stride=6)


if __name__ == "__main__":
    main()
