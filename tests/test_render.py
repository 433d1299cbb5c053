"""``envs.render``: what a frame draws, recorded episodes, GIF export (headless, Agg)."""

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import pytest
import torch
from matplotlib.collections import LineCollection, PathCollection
from matplotlib.colors import to_rgba
from matplotlib.patches import Circle
from PIL import Image

from envs import CorridorFormationSim
from envs.render import animate, draw_frame, record_episode

# Headless: switching before any figure exists is allowed after pyplot is imported.
matplotlib.use("Agg")


def goal_seeking(sim: CorridorFormationSim) -> torch.Tensor:
    """``[B, n, 2]`` full speed towards each robot's goal."""
    return (4.0 * (sim.goal - sim.pos)).clamp(-1.0, 1.0)


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


@pytest.mark.parametrize(("corridor", "env_index"), [("narrowing", 0), ("curved", 1)])
def test_draw_frame_draws_walls_robots_and_goals(corridor: str, env_index: int) -> None:
    sim = CorridorFormationSim(2, 4, "wedge", corridor, seed=0)
    ax = draw_frame(sim, env_index)
    walls = [c for c in ax.collections if isinstance(c, LineCollection)]
    assert len(walls) == 1
    segments = walls[0].get_segments()
    assert len(segments) == sim.corridor.walls.shape[1]
    expected = sim.corridor.walls[env_index].numpy()
    for seg, wall in zip(segments, expected, strict=True):
        np.testing.assert_allclose(seg, wall)
    discs = [p for p in ax.patches if isinstance(p, Circle)]
    assert len(discs) == sim.n
    for disc, pos in zip(discs, sim.pos[env_index].tolist(), strict=True):
        assert disc.center == pytest.approx(pos)
        assert disc.radius == sim.cfg.radius
    goals = [c for c in ax.collections if isinstance(c, PathCollection)]
    assert len(goals) == 1
    np.testing.assert_allclose(np.asarray(goals[0].get_offsets()), sim.goal[env_index].numpy())
    assert ax.get_title() == "step 0"


def test_draw_frame_outlines_colliding_robots_in_red() -> None:
    sim = CorridorFormationSim(1, 2, "line", "narrowing", seed=0)
    push_left = torch.tensor([[[-1.0, 0.0], [-1.0, 0.0]]])
    for _ in range(100):
        sim.step(push_left)
        if sim.wall_collision.any():
            break
    hit = (sim.robot_collision | sim.wall_collision)[0].tolist()
    assert any(hit)
    discs = [p for p in draw_frame(sim).patches if isinstance(p, Circle)]
    for disc, h in zip(discs, hit, strict=True):
        assert disc.get_edgecolor() == to_rgba("red" if h else "k")


def test_draw_frame_trails_one_line_per_robot() -> None:
    sim = CorridorFormationSim(1, 3, "circle", "narrowing", seed=0, max_steps=4)
    positions = record_episode(sim, goal_seeking)
    ax = draw_frame(sim, trails=positions)
    trails = ax.lines[1:]  # the first line is the dotted centreline
    assert len(trails) == sim.n
    for i, line in enumerate(trails):
        np.testing.assert_allclose(line.get_xydata(), positions[:, i].numpy())


def test_record_episode_keeps_every_position_from_reset() -> None:
    sim = CorridorFormationSim(2, 3, "wedge", "narrowing", seed=0, max_steps=6)
    sim.seed(5)
    sim.reset()
    start = sim.pos.clone()
    sim.seed(5)
    positions = record_episode(sim, goal_seeking, env_index=1)
    assert positions.shape == (sim.cfg.max_steps + 1, sim.n, 2)  # ends at truncation
    torch.testing.assert_close(positions[0], start[1])
    torch.testing.assert_close(positions[-1], sim.pos[1])  # the sim keeps its last state
    # The recorded path is the one a plain loop over the same seed gives.
    twin = CorridorFormationSim(2, 3, "wedge", "narrowing", max_steps=6)
    twin.seed(5)
    twin.reset()
    for t in range(1, positions.shape[0]):
        twin.step(goal_seeking(twin))
        torch.testing.assert_close(positions[t], twin.pos[1])
    assert (positions[1:, :, 1] > positions[:-1, :, 1]).all()  # heading up the corridor


def test_record_episode_max_steps_cuts_the_episode_short() -> None:
    sim = CorridorFormationSim(1, 3, "line", "narrowing", seed=0)
    assert record_episode(sim, goal_seeking, max_steps=3).shape == (4, 3, 2)
    assert int(sim.steps[0]) == 3


def test_animate_writes_a_multi_frame_gif(tmp_path) -> None:
    sim = CorridorFormationSim(1, 3, "wedge", "narrowing", seed=0, max_steps=8)
    positions = record_episode(sim, goal_seeking)
    path = tmp_path / "ep.gif"
    anim = animate(sim, positions, path=path, fps=10, stride=2)
    assert anim is not None
    with Image.open(path) as gif:
        assert gif.format == "GIF"
        assert gif.n_frames == len(range(0, positions.shape[0], 2))
        assert gif.n_frames > 1
