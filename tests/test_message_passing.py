"""Tests for the radius graph and AFOR's message passing (``afor_trl.message_passing``): the
per-robot formula, the radius, permutations, the degree-normalised and split forms."""

from __future__ import annotations

import pytest
import torch

from afor_trl.modules import AGGREGATIONS, AFORMessagePassing, AFORTrunk, radius_graph

N_AGENTS = 3
OBS_DIM = 6
# Small widths keep the file fast; the architecture is the same as with the defaults.
SMALL_TRUNK = {"encoder_cells": (16, 16, 16), "latent_dim": 16, "message_cells": 16}


def reference_message_passing(
    mp: AFORMessagePassing, z: torch.Tensor, positions: torch.Tensor
) -> torch.Tensor:
    """The paper's per-robot formula, written as loops over one team ([n, F])."""
    n = z.shape[0]
    rows = []
    for i in range(n):
        neighbours = [
            j for j in range(n) if j != i and (positions[i] - positions[j]).norm() <= mp.comm_radius
        ]
        if mp.aggregation in ("afor_split", "afor_mean"):
            # [W_s W_n] applied to [z_i, m_i]: the self and neighbour halves of one weight.
            half = z.shape[1]
            w_self, w_nbr = mp.weight.weight[:, :half], mp.weight.weight[:, half:]
            m = sum((z[j] - z[i] for j in neighbours), torch.zeros(half))
            mean = mp.aggregation == "afor_mean" or mp.normalize_by_degree
            if mean and neighbours:
                m = m / len(neighbours)
            rows.append(w_self @ z[i] + w_nbr @ m)
            continue
        message = mp.weight if mp.aggregation == "afor" else mp.message
        total = sum((message(z[j] - z[i]) for j in neighbours), torch.zeros(mp.weight.out_features))
        if mp.normalize_by_degree and neighbours:
            total = total / len(neighbours)
        rows.append(mp.weight(z[i]) + total)
    return torch.stack(rows)


# --- radius graph and message passing -------------------------------------------------------


def test_radius_graph_is_inclusive_symmetric_and_has_no_self_loops():
    positions = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 2.5], [0.0, 0.5]])
    adjacency = radius_graph(positions, comm_radius=1.0)
    expected = torch.tensor(
        [
            [False, True, False, True],  # ‖p0 − p1‖ = 1.0 is on the radius: an edge
            [True, False, False, False],  # ‖p1 − p3‖ ≈ 1.118
            [False, False, False, False],
            [True, False, False, False],
        ]
    )
    assert torch.equal(adjacency, expected)
    everyone = radius_graph(positions, comm_radius=float("inf"))
    assert torch.equal(everyone, ~torch.eye(4, dtype=torch.bool))


@pytest.mark.parametrize("aggregation", AGGREGATIONS)
@pytest.mark.parametrize("normalize_by_degree", [False, True])
def test_message_passing_matches_the_per_robot_formula(aggregation, normalize_by_degree):
    torch.manual_seed(0)
    mp = AFORMessagePassing(
        8, 5, comm_radius=1.2, aggregation=aggregation, normalize_by_degree=normalize_by_degree
    )
    z = torch.randn(6, 8)
    positions = torch.rand(6, 2) * 2.5  # a mix of isolated and connected robots
    assert 0 < radius_graph(positions, 1.2).sum() < 30
    expected = reference_message_passing(mp, z, positions)
    torch.testing.assert_close(mp(z, positions), expected, rtol=1e-5, atol=1e-5)


def test_afor_message_passing_is_w_of_z_plus_neighbour_differences():
    mp = AFORMessagePassing(2, comm_radius=1.0)
    with torch.no_grad():
        mp.weight.weight.copy_(torch.eye(2))
    z = torch.tensor([[1.0, 0.0], [3.0, 1.0], [10.0, 10.0]])
    positions = torch.tensor([[0.0, 0.0], [0.5, 0.0], [5.0, 0.0]])
    # Robots 0 and 1 see each other: h_0 = z_0 + (z_1 − z_0) = z_1, h_1 = z_0; 2 is alone.
    torch.testing.assert_close(mp(z, positions), torch.tensor([[3.0, 1.0], [1.0, 0.0], [10, 10.0]]))


@pytest.mark.parametrize("aggregation", AGGREGATIONS)
@pytest.mark.parametrize("batch", [(), (5,), (2, 3)])
def test_trunk_shapes_for_any_leading_dims_and_team_size(aggregation, batch):
    trunk = AFORTrunk(
        OBS_DIM, comm_radius=1.0, position_slice=slice(0, 2), aggregation=aggregation, **SMALL_TRUNK
    )
    for n_agents in (1, N_AGENTS, 7):
        observation = torch.randn(*batch, n_agents, OBS_DIM)
        assert trunk(observation).shape == (*batch, n_agents, SMALL_TRUNK["latent_dim"])


@pytest.mark.parametrize("aggregation", AGGREGATIONS)
def test_robots_outside_the_radius_have_no_effect(aggregation):
    torch.manual_seed(0)
    mp = AFORMessagePassing(4, comm_radius=1.0, aggregation=aggregation)
    z = torch.randn(2, 3, 4)
    positions = torch.tensor([[0.0, 0.0], [0.8, 0.0], [3.0, 0.0]]).expand(2, 3, 2)
    h = mp(z, positions)
    far_changed = z.clone()
    far_changed[:, 2] += 5.0
    h_far_changed = mp(far_changed, positions)
    torch.testing.assert_close(h_far_changed[:, :2], h[:, :2], rtol=0, atol=0)
    assert not torch.allclose(h_far_changed[:, 2], h[:, 2])
    moved_in = positions.clone()
    moved_in[:, 2] = torch.tensor([0.0, 0.9])
    h_moved_in = mp(z, moved_in)
    assert (h_moved_in[:, 0] - h[:, 0]).abs().max() > 1e-3
    assert torch.allclose(h_moved_in[:, 1], h[:, 1])  # ‖p1 − p2‖ ≈ 1.2: still apart


@pytest.mark.parametrize("aggregation", AGGREGATIONS)
@pytest.mark.parametrize("normalize_by_degree", [False, True])
def test_permuting_robots_permutes_embeddings(aggregation, normalize_by_degree):
    torch.manual_seed(1)
    trunk = AFORTrunk(
        OBS_DIM,
        comm_radius=1.0,
        aggregation=aggregation,
        normalize_by_degree=normalize_by_degree,
        **SMALL_TRUNK,
    )
    observation = torch.randn(4, 5, OBS_DIM)
    positions = torch.rand(4, 5, 2) * 2
    permutation = torch.tensor([3, 0, 4, 1, 2])
    h = trunk(observation, positions)
    h_permuted = trunk(observation[:, permutation], positions[:, permutation])
    torch.testing.assert_close(h_permuted, h[:, permutation], rtol=1e-5, atol=1e-6)


def test_normalized_sum_is_the_mean_over_neighbours():
    torch.manual_seed(2)
    plain = AFORMessagePassing(3, comm_radius=1.0)
    mean = AFORMessagePassing(3, comm_radius=1.0, normalize_by_degree=True)
    mean.load_state_dict(plain.state_dict())
    z = torch.randn(3, 3)
    positions = torch.tensor([[0.0, 0.0], [0.5, 0.0], [-0.5, 0.0]])
    # Robot 0 has two neighbours; 1 and 2 (1.0 apart) see each other and robot 0.
    mean_difference = (z[1] + z[2]) / 2 - z[0]
    torch.testing.assert_close(mean(z, positions)[0], plain.weight(z[0] + mean_difference))
    torch.testing.assert_close(
        plain(z, positions)[0], plain.weight(z[0] + 2 * mean_difference), rtol=1e-5, atol=1e-6
    )


@pytest.mark.parametrize("aggregation", ["afor_split", "afor_mean"])
def test_split_forms_keep_a_robots_own_weight_whatever_its_degree(aggregation):
    """Eq. (1) read literally gives z_i the weight (1 − deg_i) W; the split forms give it W_s
    at any degree: a team whose robots all hold the same z has h_i = W_s z_i for n = 2 or 9,
    connected or not. With different neighbours, the mean form's h_i does not grow with n."""
    torch.manual_seed(0)
    mp = AFORMessagePassing(6, comm_radius=10.0, aggregation=aggregation)
    w_self = mp.weight.weight[:, :6]
    for n in (2, 5, 9):
        z = torch.randn(1, 1, 6).expand(1, n, 6)
        h = mp(z, torch.randn(1, n, 2))
        torch.testing.assert_close(h, (z @ w_self.T), atol=1e-5, rtol=0)
    literal = AFORMessagePassing(6, comm_radius=10.0, aggregation="afor")
    z = torch.randn(1, 1, 6).expand(1, 9, 6)
    torch.testing.assert_close(  # (1 − 8) W z + 8 W z = W z: the literal form agrees here ...
        literal(z, torch.randn(1, 9, 2)), z @ literal.weight.weight.T, atol=1e-4, rtol=0
    )
    if aggregation == "afor_mean":  # ... but only the mean keeps the scale as the team grows
        z3, z9 = torch.randn(1, 3, 6), None
        z9 = torch.cat([z3[:, :1], z3[:, 1:].repeat(1, 4, 1)], 1)  # same neighbours, 4 times
        h3 = mp(z3, torch.zeros(1, 3, 2))[:, 0]
        h9 = mp(z9, torch.zeros(1, 9, 2))[:, 0]
        torch.testing.assert_close(h3, h9, atol=1e-5, rtol=0)
