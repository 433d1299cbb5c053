"""Formation templates (SPEC §3): wedge, line, circle, explicit offsets, neighbour edges."""

import math

import pytest
import torch

from envs import FORMATIONS, CorridorFormationSim, formation_offsets
from envs.formations import template_edges

A = 0.32  # wedge spacing


def edge_set(edges: torch.Tensor) -> set[tuple[int, int]]:
    return {(i, j) for i, j in edges.nonzero().tolist() if i < j}


@pytest.mark.parametrize("n", range(2, 10))
def test_wedge_rows_relative_to_the_apex(n: int) -> None:
    off = formation_offsets("wedge", n)
    rel = off - off[0]
    for k in range(1, n):
        m = (k + 1) // 2
        side = 1.0 if k % 2 == 1 else -1.0  # right arm first, then alternate
        assert rel[k].tolist() == pytest.approx([side * m * A, -m * A], abs=1e-6)
    assert off[:, 1].argmax().item() == 0  # apex in front


def test_wedge_neighbour_spacing() -> None:
    off = formation_offsets("wedge", 5)
    d = torch.cdist(off, off)
    assert d[0, 1].item() == pytest.approx(math.sqrt(2) * A, abs=1e-6)
    assert d[1, 3].item() == pytest.approx(0.4525, abs=1e-4)
    assert d[1, 2].item() == pytest.approx(2 * A, abs=1e-6)


@pytest.mark.parametrize("n", [2, 3, 5, 8])
def test_line_spacing(n: int) -> None:
    off = formation_offsets("line", n)
    assert off[:, 1].tolist() == [0.0] * n
    assert (off[1:, 0] - off[:-1, 0]).tolist() == pytest.approx([0.5] * (n - 1), abs=1e-6)
    assert off[0, 0].item() == pytest.approx(-0.25 * (n - 1), abs=1e-6)


def test_circle_radius_for_five() -> None:
    off = formation_offsets("circle", 5)
    assert off.norm(dim=-1).tolist() == pytest.approx([0.6] * 5, abs=1e-6)
    assert off[0].tolist() == pytest.approx([0.0, 0.6], abs=1e-6)  # robot 0 in front
    gap = 2 * 0.6 * math.sin(math.pi / 5)
    d = torch.cdist(off, off)
    assert d[0, 1].item() == pytest.approx(gap, abs=1e-6)


@pytest.mark.parametrize("n", range(2, 13))
def test_circle_neighbours_stay_apart(n: int) -> None:
    off = formation_offsets("circle", n)
    radius = off.norm(dim=-1)
    assert radius.tolist() == pytest.approx([radius[0].item()] * n, abs=1e-6)
    assert radius[0].item() >= 0.6 - 1e-6
    neighbour = (off - off.roll(1, dims=0)).norm(dim=-1)
    assert neighbour.min().item() >= 0.7 - 1e-6
    if n > 5:  # grown just enough: the gap is exactly 0.7 (or the n=5 radius is enough)
        assert neighbour.min().item() == pytest.approx(max(0.7, 2 * 0.6 * math.sin(math.pi / n)))


@pytest.mark.parametrize("name", sorted(FORMATIONS))
@pytest.mark.parametrize("n", [2, 3, 4, 5, 7, 9, 12])
def test_templates_are_centred(name: str, n: int) -> None:
    off = formation_offsets(name, n)
    assert off.shape == (n, 2)
    assert off.mean(0).abs().max().item() < 1e-6


def test_explicit_offsets_are_accepted_and_centred() -> None:
    raw = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    off = formation_offsets(raw, 3)
    expected = raw - torch.tensor([1 / 3, 1 / 3])
    torch.testing.assert_close(off, expected)
    sim = CorridorFormationSim(1, 3, raw, "bridge", seed=0)
    torch.testing.assert_close(sim.offsets, expected)
    torch.testing.assert_close(sim.desired, torch.cdist(expected, expected))
    assert formation_offsets([[0.0, 1.0], [0.0, -1.0]], 2).tolist() == [[0.0, 1.0], [0.0, -1.0]]


@pytest.mark.parametrize("name", sorted(FORMATIONS))
@pytest.mark.parametrize("n", [2, 3, 5, 8])
def test_template_edges_symmetric_without_self_loops(name: str, n: int) -> None:
    edges = template_edges(formation_offsets(name, n))
    assert edges.shape == (n, n) and edges.dtype == torch.bool
    assert torch.equal(edges, edges.t())
    assert not edges.diagonal().any()
    assert edges.any(dim=1).all()  # everyone has a neighbour


@pytest.mark.parametrize("n", [2, 4, 7])
def test_line_edges_are_a_chain(n: int) -> None:
    edges = template_edges(formation_offsets("line", n))
    assert edge_set(edges) == {(i, i + 1) for i in range(n - 1)}


def test_wedge_and_circle_edges() -> None:
    wedge = template_edges(formation_offsets("wedge", 5))
    # apex-row 1 (0.45 m), across row 1 (0.64 m <= 1.5·0.45), row 1-row 2 on each arm.
    assert edge_set(wedge) == {(0, 1), (0, 2), (1, 2), (1, 3), (2, 4)}
    circle = template_edges(formation_offsets("circle", 6))
    assert edge_set(circle) == {(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (0, 5)}
    sim = CorridorFormationSim(1, 5, "wedge", "narrowing", seed=0)
    assert torch.equal(sim.edges, wedge)


def test_unknown_formation_lists_the_allowed_ones() -> None:
    with pytest.raises(ValueError, match=r"hexagon.*\['circle', 'line', 'wedge'\]"):
        formation_offsets("hexagon", 4)
    with pytest.raises(ValueError, match="hexagon"):
        CorridorFormationSim(1, 4, "hexagon")


@pytest.mark.parametrize("n", [1, 0, -3, 2.5])
def test_too_few_robots(n) -> None:
    with pytest.raises(ValueError, match="n_robots"):
        formation_offsets("wedge", n)


@pytest.mark.parametrize(
    "offsets",
    [torch.zeros(3, 2), torch.zeros(4, 3), torch.zeros(4), torch.zeros(2, 4, 2)],
)
def test_explicit_offsets_of_the_wrong_shape(offsets: torch.Tensor) -> None:
    with pytest.raises(ValueError, match=r"\[4, 2\]"):
        formation_offsets(offsets, 4)


def test_explicit_offsets_must_be_finite() -> None:
    bad = torch.tensor([[0.0, 0.0], [float("nan"), 1.0]])
    with pytest.raises(ValueError, match="finite"):
        formation_offsets(bad, 2)


def test_overlapping_explicit_offsets_are_refused_by_the_sim() -> None:
    with pytest.raises(ValueError, match="overlap"):
        CorridorFormationSim(1, 2, torch.tensor([[0.0, 0.0], [0.1, 0.0]]), "bridge", seed=0)
