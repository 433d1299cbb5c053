"""Corridor geometry: point-to-segment distances, staircase walls, flanges, projection,
waypoints, input checks, presets and the random corridor's redraws (SPEC §2)."""

import math

import pytest
import torch

import envs.walls as walls_module
from envs import CorridorFormationSim
from envs.corridor import (
    NARROWING_BREAKS,
    NARROWING_CIRCLE_BREAKS,
    NARROWING_CIRCLE_WIDTHS,
    NARROWING_WIDTHS,
    Corridor,
    s_curve,
    segment_distance,
    staircase,
)
from envs.walls import WallTable

REF_WORLD = (-2.0, 2.0, -2.5, 2.5)
RADIUS = 0.13


def narrowing_corridor() -> Corridor:
    return Corridor.from_centreline(*staircase(NARROWING_BREAKS, NARROWING_WIDTHS), REF_WORLD)


def one_segment(a: tuple[float, float], b: tuple[float, float]) -> torch.Tensor:
    """``[1, 1, 2, 2]`` one segment from ``a`` to ``b``."""
    return torch.tensor([[[a, b]]])


def close(actual: torch.Tensor, expected, atol: float = 1e-6) -> None:
    torch.testing.assert_close(actual, torch.tensor(expected), atol=atol, rtol=0)


def on_box(points: torch.Tensor, world: torch.Tensor) -> torch.Tensor:
    """``[B, M]`` whether points ``[B, M, 2]`` lie on the boundary of their world box ``[B, 4]``."""
    x, y = points[..., 0], points[..., 1]
    x0, x1, y0, y1 = (world[:, k, None] for k in range(4))
    tol = 1e-5
    inside = (x >= x0 - tol) & (x <= x1 + tol) & (y >= y0 - tol) & (y <= y1 + tol)
    edge = (
        ((x - x0).abs() < tol)
        | ((x - x1).abs() < tol)
        | ((y - y0).abs() < tol)
        | ((y - y1).abs() < tol)
    )
    return inside & edge


# ---------------------------------------------------------------------------------------------
# segment_distance


@pytest.mark.parametrize(
    ("point", "distance", "vector"),
    [
        ((1.0, 1.0), 1.0, (0.0, -1.0)),  # projects inside the segment
        ((0.5, -0.25), 0.25, (0.0, 0.25)),  # inside, from below
        ((-1.0, 1.0), math.sqrt(2.0), (1.0, -1.0)),  # beyond the start
        ((3.0, -1.0), math.sqrt(2.0), (-1.0, 1.0)),  # beyond the end
        ((2.0, 0.0), 0.0, (0.0, 0.0)),  # on the end point
    ],
)
def test_segment_distance_single_segment(point, distance: float, vector) -> None:
    d, v = segment_distance(torch.tensor([[point]]), one_segment((0.0, 0.0), (2.0, 0.0)))
    assert d.shape == (1, 1) and v.shape == (1, 1, 2)
    assert d.item() == pytest.approx(distance, abs=1e-6)
    assert v[0, 0].tolist() == pytest.approx(vector, abs=1e-6)


def test_segment_distance_zero_length_segment_is_a_point() -> None:
    d, v = segment_distance(torch.tensor([[[4.0, 5.0]]]), one_segment((1.0, 1.0), (1.0, 1.0)))
    assert d.item() == pytest.approx(5.0)
    assert v[0, 0].tolist() == pytest.approx([-3.0, -4.0])


def test_segment_distance_takes_the_nearest_segment() -> None:
    segs = torch.tensor([[[[0.0, 0.0], [0.0, 4.0]], [[3.0, 0.0], [3.0, 4.0]], [[9.0, 9.0]] * 2]])
    pts = torch.tensor([[[1.0, 2.0], [2.5, 5.0], [8.0, 9.0]]])
    d, v = segment_distance(pts, segs)
    assert d[0].tolist() == pytest.approx([1.0, math.hypot(0.5, 1.0), 1.0])
    close(v[0], [[-1.0, 0.0], [0.5, -1.0], [1.0, 0.0]])


def test_segment_distance_batched_over_envs_with_different_segments() -> None:
    segs = torch.tensor([[[[0.0, 0.0], [2.0, 0.0]]], [[[0.0, 0.0], [0.0, 2.0]]]])  # [2, 1, 2, 2]
    pts = torch.tensor([[[1.0, 1.0], [-1.0, 0.0]], [[1.0, 1.0], [-1.0, 0.0]]])  # same points
    d, v = segment_distance(pts, segs)
    close(d, [[1.0, 1.0], [1.0, 1.0]])
    close(v, [[[0.0, -1.0], [1.0, 0.0]], [[-1.0, 0.0], [1.0, 0.0]]])
    far = torch.tensor([[[5.0, 0.0]], [[5.0, 0.0]]])
    assert segment_distance(far, segs)[0][:, 0].tolist() == pytest.approx([3.0, 5.0])


@pytest.mark.parametrize(
    ("corridor", "formation"),
    [("narrowing", "wedge"), ("narrowing", "circle"), ("bridge", "line"), ("curved", "wedge")],
)
def test_sim_wall_distance_agrees_with_segment_distance(corridor: str, formation: str) -> None:
    sim = CorridorFormationSim(3, 6, formation, corridor, seed=0)
    assert_hot_path_agrees(sim, torch.Generator().manual_seed(1))


def assert_hot_path_agrees(sim: CorridorFormationSim, gen: torch.Generator) -> None:
    """``sim.wall_dist``/``wall_vec`` (recomputed by the ``pos`` setter) against
    :func:`segment_distance` on random points: half uniform in the world, half near walls."""
    walls, world = sim.corridor.walls, sim.corridor.world
    B, n = sim.num_envs, sim.n
    for _ in range(10):
        u = torch.rand(B, n, 2, generator=gen)
        lo, hi = world[:, None, [0, 2]], world[:, None, [1, 3]]
        uniform = lo + (hi - lo) * u
        k = torch.randint(walls.shape[1], (B, n), generator=gen)
        seg = walls.gather(1, k[..., None, None].expand(B, n, 2, 2))
        t = torch.rand(B, n, 1, generator=gen)
        near = seg[:, :, 0] + t * (seg[:, :, 1] - seg[:, :, 0])
        near = near + 0.2 * (torch.rand(B, n, 2, generator=gen) - 0.5)
        for pts in (uniform, near):
            sim.pos = pts
            d, _ = segment_distance(pts, walls)
            torch.testing.assert_close(sim.wall_dist, d, atol=1e-5, rtol=0)
            torch.testing.assert_close(sim.wall_vec.norm(dim=-1), d, atol=1e-5, rtol=0)
            on_wall, _ = segment_distance(pts + sim.wall_vec, walls)
            assert on_wall.max() < 1e-5


# ---------------------------------------------------------------------------------------------
# Corridor.from_centreline with a staircase


def test_staircase_centreline_repeats_vertices_at_steps() -> None:
    c, w = staircase((0.0, 1.0, 3.0), (2.0, 1.0))
    assert c.tolist() == [[0.0, 0.0], [0.0, 1.0], [0.0, 1.0], [0.0, 3.0]]
    assert w.tolist() == [2.0, 2.0, 1.0, 1.0]
    with pytest.raises(ValueError, match="len"):
        staircase((0.0, 1.0), (2.0, 1.0))


def test_narrowing_walls_are_the_staircase_flanges_and_box() -> None:
    corr = narrowing_corridor()
    K = 2 * len(NARROWING_WIDTHS)
    assert corr.walls.shape == (1, 2 * K + 6, 2, 2)
    # Left wall (x < 0) vertex by vertex: half widths 1.2, 1.0, 0.8, 0.6, 0.55.
    left = [
        (-1.2, -1.5),
        (-1.2, -1.0),
        (-1.0, -1.0),
        (-1.0, -0.5),
        (-0.8, -0.5),
        (-0.8, 0.0),
        (-0.6, 0.0),
        (-0.6, 0.5),
        (-0.55, 0.5),
        (-0.55, 0.7),
    ]
    right = [(-x, y) for x, y in left]
    expected = [[a, b] for a, b in zip(left[:-1], left[1:], strict=True)]
    expected += [[a, b] for a, b in zip(right[:-1], right[1:], strict=True)]
    expected += [  # flanges: left entry, left exit, right entry, right exit
        [(-1.2, -1.5), (-2.0, -1.5)],
        [(-0.55, 0.7), (-2.0, 0.7)],
        [(1.2, -1.5), (2.0, -1.5)],
        [(0.55, 0.7), (2.0, 0.7)],
    ]
    expected += [  # world box
        [(-2.0, -2.5), (2.0, -2.5)],
        [(2.0, -2.5), (2.0, 2.5)],
        [(2.0, 2.5), (-2.0, 2.5)],
        [(-2.0, 2.5), (-2.0, -2.5)],
    ]
    torch.testing.assert_close(corr.walls[0], torch.tensor(expected), atol=1e-6, rtol=0)
    # The first step: a vertical wall at x = -1.2 over y in [-1.5, -1], then a horizontal step
    # at y = -1 from x = -1.2 to -1.0 (SPEC §2 widths 2.4 then 2.0).
    close(corr.walls[0, 0], [[-1.2, -1.5], [-1.2, -1.0]])
    close(corr.walls[0, 1], [[-1.2, -1.0], [-1.0, -1.0]])


def test_side_walls_of_each_narrowing_section() -> None:
    corr = narrowing_corridor()
    # 5 cm inside each section's side walls, half-way along it.
    mids = [(-1.25, 2.4), (-0.75, 2.0), (-0.25, 1.6), (0.25, 1.2), (0.6, 1.1)]
    pts = [[side * (w / 2 - 0.05), y] for y, w in mids for side in (-1.0, 1.0)]
    d, v = corr.wall_distance(torch.tensor([pts]))
    assert d[0].tolist() == pytest.approx([0.05] * 10, abs=1e-6)
    close(v[0], [[0.05 * side, 0.0] for _ in mids for side in (-1.0, 1.0)])


@pytest.mark.parametrize("corridor", ["narrowing", "bridge", "curved", "random", "zigzag"])
def test_walls_close_the_world_from_box_to_box(corridor: str) -> None:
    """Each side wall is one connected chain, and its flanges run from its mouths to the world
    box: there is no way around the corridor."""
    corr = CorridorFormationSim(4, 5, "wedge", corridor, seed=0).corridor
    K = corr.centreline.shape[1]
    walls = corr.walls
    assert walls.shape[1] == 2 * K + 6
    for side in range(2):
        chain = walls[:, side * (K - 1) : (side + 1) * (K - 1)]
        torch.testing.assert_close(chain[:, 1:, 0], chain[:, :-1, 1])
        entry_flange, exit_flange = walls[:, 2 * (K - 1) + 2 * side], walls[:, 2 * K - 1 + 2 * side]
        torch.testing.assert_close(entry_flange[:, 0], chain[:, 0, 0])
        torch.testing.assert_close(exit_flange[:, 0], chain[:, -1, 1])
        ends = torch.stack([entry_flange[:, 1], exit_flange[:, 1]], 1)
        assert on_box(ends, corr.world).all()
    box = walls[:, -4:]
    x0, x1, y0, y1 = corr.world.unbind(-1)
    torch.testing.assert_close(box[:, 0, 0], torch.stack([x0, y0], -1))
    torch.testing.assert_close(box[:, 2, 0], torch.stack([x1, y1], -1))


def test_circle_narrowing_uses_the_circle_widths() -> None:
    sim = CorridorFormationSim(1, 5, "circle", "narrowing", seed=0)
    c, w = sim.corridor.centreline[0], sim.corridor.widths[0]
    assert sorted(set(w.tolist())) == pytest.approx(sorted(NARROWING_CIRCLE_WIDTHS))
    assert c[0].tolist() == pytest.approx([0.0, -1.5])
    assert c[-1].tolist() == pytest.approx([0.0, 1.0])
    assert NARROWING_CIRCLE_WIDTHS == (2.4, 2.2, 2.0, 1.8, 1.6)
    assert NARROWING_CIRCLE_BREAKS[-1] == 1.0
    # The first step: x = -1.2 over [-1.5, -1], then y = -1 from x = -1.2 to -1.1.
    walls = sim.corridor.walls[0]
    close(walls[1], [[-1.2, -1.0], [-1.1, -1.0]])
    wedge = CorridorFormationSim(1, 5, "wedge", "narrowing", seed=0).corridor
    assert sorted(set(wedge.widths[0].tolist())) == pytest.approx(sorted(NARROWING_WIDTHS))
    assert wedge.centreline[0, -1].tolist() == pytest.approx([0.0, 0.7])
    assert wedge.world[0].tolist() == pytest.approx([-2.0, 2.0, -2.514, 2.614], abs=1e-5)


# ---------------------------------------------------------------------------------------------
# project, waypoints, tangents


def test_project_on_the_staircase() -> None:
    corr = narrowing_corridor()
    pts = torch.tensor([[[0.3, -1.25], [-0.2, 0.25], [0.1, 0.6], [0.0, -2.0], [0.0, 1.0]]])
    s, width, lateral, inside = corr.project(pts)
    assert s[0].tolist() == pytest.approx([0.25, 1.75, 2.1, 0.0, 2.2], abs=1e-6)
    # Outside the corridor the free width is the world's (4 m).
    assert width[0].tolist() == pytest.approx([2.4, 1.2, 1.1, 4.0, 4.0], abs=1e-6)
    close(lateral[0], [[-1.0, 0.0]] * 5)
    assert inside[0].tolist() == [True, True, True, False, False]


def test_project_on_a_diagonal_with_a_width_ramp() -> None:
    corr = Corridor.from_centreline(
        torch.tensor([[0.0, 0.0], [1.0, 1.0]]), torch.tensor([1.0, 2.0]), (-3.0, 3.0, -3.0, 3.0)
    )
    s, width, lateral, inside = corr.project(torch.tensor([[[1.0, 0.0], [-1.0, -1.0], [2.0, 2.5]]]))
    h = math.sqrt(0.5)
    assert s[0, 0].item() == pytest.approx(h)
    assert width[0].tolist() == pytest.approx([1.5, 6.0, 6.0])
    assert lateral[0, 0].tolist() == pytest.approx([-h, h])
    assert inside[0].tolist() == [True, False, False]
    assert s[0, 2].item() == pytest.approx(math.sqrt(2.0))


def test_waypoints_and_tangents_at_a_bend() -> None:
    c = torch.tensor([[0.0, 0.0], [0.0, 1.0], [1.0, 2.0]])
    corr = Corridor.from_centreline(c, 0.5, (-3.0, 3.0, -3.0, 3.0))
    pts, tang = corr.waypoints()
    torch.testing.assert_close(pts[0], c)
    half = math.radians(22.5)
    expected = [[0.0, 1.0], [math.sin(half), math.cos(half)], [math.sqrt(0.5), math.sqrt(0.5)]]
    close(tang[0], expected)
    seg = corr.segment_tangents()
    close(seg[0], [[0.0, 1.0], [math.sqrt(0.5), math.sqrt(0.5)]])


def test_staircase_tangents_are_along_y_including_steps() -> None:
    corr = narrowing_corridor()
    close(corr.segment_tangents()[0], [[0.0, 1.0]] * 9)
    pts, tang = corr.waypoints()
    assert pts.shape == (1, 10, 2)
    close(tang[0], [[0.0, 1.0]] * 10)
    assert corr.min_width().tolist() == pytest.approx([1.1])


def test_s_curve_enters_and_leaves_along_y() -> None:
    c, w = s_curve(-2.0, 2.0, 0.45, (1.8, 1.0, 1.6))
    assert c[0].tolist() == [0.0, -2.0] and c[-1].tolist() == [0.0, 2.0]
    assert c[1].tolist() == pytest.approx([0.0, -1.75], abs=1e-6)
    assert c[-2].tolist() == pytest.approx([0.0, 1.75], abs=1e-6)
    assert w[0].item() == pytest.approx(1.8) and w[-1].item() == pytest.approx(1.6)
    assert c[:, 0].abs().max() > 0.1  # it does bend


# ---------------------------------------------------------------------------------------------
# input checks

LINE = torch.tensor([[0.0, 0.0], [0.0, 1.0], [0.0, 2.0]])


@pytest.mark.parametrize(
    ("centreline", "widths", "world", "match"),
    [
        (LINE, 0.0, REF_WORLD, "positive"),
        (LINE, torch.tensor([1.0, -0.5, 1.0]), REF_WORLD, "positive"),
        (LINE, torch.tensor([1.0, float("nan"), 1.0]), REF_WORLD, "finite"),
        (torch.tensor([[0.0, 0.0], [float("nan"), 1.0]]), 1.0, REF_WORLD, "finite"),
        (torch.zeros(3, 3), 1.0, REF_WORLD, "centreline must be"),
        (torch.zeros(1, 2), 1.0, REF_WORLD, "centreline must be"),
        (torch.zeros(2, 3, 4, 2), 1.0, REF_WORLD, "centreline must be"),
        (LINE, torch.ones(2, 3), REF_WORLD, "widths must be"),
        (torch.zeros(3, 2), 1.0, REF_WORLD, "zero length"),
        (LINE, 1.0, (2.0, -2.0, -2.5, 2.5), "world box"),
        (LINE, 1.0, (-2.0, 2.0, 2.5, 2.5), "world box"),
    ],
)
def test_from_centreline_rejects_bad_input(centreline, widths, world, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Corridor.from_centreline(centreline, widths, world)


def test_from_centreline_rejects_widths_of_the_wrong_length() -> None:
    with pytest.raises(ValueError, match="widths must be"):
        Corridor.from_centreline(LINE, torch.ones(2), REF_WORLD)


def test_from_centreline_rejects_a_world_box_of_the_wrong_size() -> None:
    with pytest.raises(ValueError, match="world box"):
        Corridor.from_centreline(LINE, 1.0, (-2.0, 2.0, -2.5))


def test_from_centreline_rejects_a_non_finite_world_box() -> None:
    with pytest.raises(ValueError, match="world box"):
        Corridor.from_centreline(LINE, 1.0, (-2.0, 2.0, float("nan"), 2.5))


# ---------------------------------------------------------------------------------------------
# presets


@pytest.mark.parametrize("corridor", ["narrowing", "bridge", "curved", "random", "zigzag"])
@pytest.mark.parametrize("formation", ["wedge", "line", "circle"])
def test_presets_fit_every_team_from_3_to_9(corridor: str, formation: str) -> None:
    """Start and goal formations are clear of every wall and of each other, goals are the
    template at the goal centre, and the world grows for wide teams."""
    B = 8 if corridor == "random" else 2
    for n in range(3, 10):
        sim = CorridorFormationSim(B, n, formation, corridor, seed=n)
        r = sim.cfg.radius
        assert sim.wall_dist.min() >= r
        goal_dist, _ = segment_distance(sim.goal.contiguous(), sim.corridor.walls)
        assert goal_dist.min() >= r
        off_diag = 1e9 * torch.eye(n)
        assert (torch.cdist(sim.pos, sim.pos) + off_diag).min() >= 2 * r
        assert (torch.cdist(sim.goal, sim.goal) + off_diag).min() >= 2 * r
        centred = sim.goal - sim.goal.mean(1, keepdim=True)
        torch.testing.assert_close(centred, sim.offsets.expand_as(centred), atol=1e-5, rtol=0)
        half_width = float(sim.offsets[:, 0].abs().max()) + r
        assert (sim.corridor.world[:, 1] >= half_width + 0.5 - 1e-6).all()
        assert (sim.corridor.world[:, 1] >= 2.0).all()


def test_random_corridors_differ_between_sub_envs_and_enter_along_y() -> None:
    corr = CorridorFormationSim(4, 4, "wedge", "random", seed=0).corridor
    c = corr.centreline
    for i in range(1, 4):
        assert not torch.allclose(c[0], c[i])
        assert not torch.allclose(corr.widths[0], corr.widths[i])
    tang = corr.segment_tangents()
    close(tang[:, 0], [[0.0, 1.0]] * 4)
    close(tang[:, -1], [[0.0, 1.0]] * 4)
    # The default distribution: narrow parts 0.7-1.3 m, open 1.2-2.6 m (a 4-robot wedge is
    # narrower than 2.6 m - margin), nothing narrower than a narrow part but at tight bends.
    assert (corr.widths >= 0.5).all() and (corr.widths <= 2.6 + 1e-6).all()
    assert (corr.min_width() <= 1.3 + 1e-6).all()


def test_random_corridor_redrawn_only_for_the_reset_sub_envs() -> None:
    sim = CorridorFormationSim(4, 4, "wedge", "random", seed=0)
    before = {k: getattr(sim.corridor, k).clone() for k in ("centreline", "widths", "walls")}
    sim.reset(torch.tensor([True, False, True, False]))
    for name, old in before.items():
        new = getattr(sim.corridor, name)
        for i in (0, 2):
            assert not torch.allclose(new[i], old[i]), name
        for i in (1, 3):
            assert torch.equal(new[i], old[i]), name
    # The new walls are the ones the robots collide with.
    assert_hot_path_agrees(sim, torch.Generator().manual_seed(2))
    sim.reset()
    d, _ = segment_distance(sim.pos.contiguous(), sim.corridor.walls)
    torch.testing.assert_close(sim.wall_dist, d, atol=1e-5, rtol=0)


def test_random_corridor_repeatable_under_the_same_seed() -> None:
    a = CorridorFormationSim(3, 4, "line", "random", seed=5)
    b = CorridorFormationSim(3, 4, "line", "random", seed=5)
    c = CorridorFormationSim(3, 4, "line", "random", seed=6)
    assert torch.equal(a.corridor.walls, b.corridor.walls)
    assert torch.equal(a.pos, b.pos)
    assert not torch.allclose(a.corridor.widths, c.corridor.widths)
    mask = torch.tensor([False, True, False])
    a.reset(mask)
    b.reset(mask)
    assert torch.equal(a.corridor.walls, b.corridor.walls)


@pytest.mark.parametrize(
    ("corridor", "num_envs", "n"),
    [("random", 48, 5), ("zigzag", 300, 9), ("narrowing", 40, 3), ("bridge", 16, 7)],
)
def test_ray_ranges_are_the_masked_definition_bit_for_bit(corridor: str, num_envs: int, n: int):
    """The arithmetic hit test of ``WallTable.ray_ranges``, in chunks of sub-envs (zigzag's 168
    segments at 300 sub-envs of 9 robots: four chunks, the last one partial), gives the bits of
    the boolean masks of ``ray_ranges_masked``, at the robots' positions and at points moved
    off them (inside walls, outside the world), after partial resets too."""
    sim = CorridorFormationSim(num_envs, n, "wedge", corridor, seed=n, n_rays=8, ray_range=2.0)
    walls = sim._walls
    if corridor == "zigzag":
        R, S = walls._safe.shape[:2]
        assert -(-num_envs // (walls_module._RAY_CHUNK // (R * S * n))) == 4
    gen = torch.Generator().manual_seed(4)
    for k in range(12):
        sim.step(torch.rand(num_envs, n, 2, generator=gen) * 2 - 1)
        if k == 5:
            sim.reset(torch.rand(num_envs, generator=gen) < 0.5)
        for shift in (0.0, 0.3, 3.0):
            p = sim._p + shift * torch.randn(sim._p.shape, generator=gen)
            fast, masked = walls.ray_ranges(p, 2.0), walls.ray_ranges_masked(p, 2.0)
            assert torch.equal(fast.view(torch.int32), masked.view(torch.int32))
            assert bool((masked < 2.0).any()) and bool((masked == 2.0).any())


def test_wall_table_refuses_key_widths_that_do_not_fit_its_segments():
    walls = CorridorFormationSim(2, 3, "wedge", "narrowing", seed=0).corridor.walls  # 26
    assert WallTable(walls, 3).key_bits.tolist() == [5, 5]
    assert WallTable(walls, 3, key_bits=torch.tensor([3, 5])).key_bits.tolist() == [3, 5]
    for bad in (torch.tensor([6, 5]), torch.tensor([0, 5]), torch.tensor([5, 5, 5])):
        with pytest.raises(ValueError, match="key_bits"):
            WallTable(walls, 3, key_bits=bad)
