"""The observation-feature registry: every entry's function returns the size it declares, the
public size tables are the registry's, and an observation is its features in order."""

import pytest
import torch

import envs.scenario
from envs import FEATURE_SETS, FEATURES, CorridorFormationSim
from envs.batched import self_pair_offset
from envs.features import (
    FEATURE_REGISTRY,
    RAY_FEATURES,
    feature_size,
    nearest_teammate_vector,
)
from envs.scenario import FEATURES as SCENARIO_FEATURES

N_RAYS = 5


def rolled_sim(
    corridor: str, n: int, features: list[str] | None = None, B: int = 3
) -> CorridorFormationSim:
    """A sim with ``features`` (default: every feature), a few steps into its episodes (robots
    moving, some blocked)."""
    features = list(FEATURE_REGISTRY) if features is None else features
    sim = CorridorFormationSim(B, n, "wedge", corridor, seed=2, features=features, n_rays=N_RAYS)
    g = torch.Generator().manual_seed(0)
    for _ in range(15):
        sim.step(2 * torch.rand(B, n, 2, generator=g) - 1)
    return sim


@pytest.mark.parametrize(("corridor", "n"), [("narrowing", 3), ("random", 5), ("curved", 2)])
def test_every_feature_returns_its_declared_size(corridor: str, n: int) -> None:
    sim = rolled_sim(corridor, n)
    for name, feature in FEATURE_REGISTRY.items():
        block = feature.compute(sim)
        size = N_RAYS if feature.size is None else feature.size
        assert block.shape == (size, n, 3), name
        assert block.dtype == torch.float32, name
        assert bool(torch.isfinite(block).all()), name
        assert feature_size(name, N_RAYS) == size
        assert feature.description


def test_the_size_tables_are_the_registry() -> None:
    assert FEATURES is SCENARIO_FEATURES
    assert FEATURES == {name: f.size for name, f in FEATURE_REGISTRY.items()}
    assert RAY_FEATURES == ("rays", "teammate_sectors")
    assert FEATURES["position"] == 2 and FEATURES["wall_distance"] == 1
    for features in FEATURE_SETS.values():
        assert set(features) <= set(FEATURE_REGISTRY)


def test_an_observation_is_its_features_in_order() -> None:
    names = ["wall_distance", "rays", "goal_relative", "blocked"]
    sim = rolled_sim("narrowing", 4, names)
    obs = sim.observation()
    assert obs.shape == (3, 4, 1 + N_RAYS + 2 + 2)
    expected = torch.cat([FEATURE_REGISTRY[f].compute(sim) for f in names]).permute(2, 1, 0)
    assert torch.equal(obs, expected)
    torch.testing.assert_close(obs[..., 0], sim.wall_dist)
    torch.testing.assert_close(obs[..., 1 : 1 + N_RAYS], sim.ray_distances())
    torch.testing.assert_close(obs[..., 1 + N_RAYS : 3 + N_RAYS], sim.goal - sim.pos)
    blocked = torch.stack([sim.robot_collision, sim.wall_collision], -1).float()
    assert torch.equal(obs[..., -2:], blocked)


@pytest.mark.parametrize("stack_from", [0, 1 << 40])
def test_both_interleavings_give_the_features_in_order(monkeypatch, stack_from) -> None:
    """observation() by one stack of the feature planes (0) and by one permuting copy (never
    a stack): the features in order, a fresh tensor each call."""
    monkeypatch.setattr(envs.scenario, "_STACK_FROM", stack_from)
    names = ["goal_relative", "velocity", "rays", "wall_vector"]
    sim = rolled_sim("narrowing", 4, names)
    obs = sim.observation()
    expected = torch.cat([FEATURE_REGISTRY[f].compute(sim) for f in names]).permute(2, 1, 0)
    assert obs.is_contiguous() and torch.equal(obs, expected)
    again = sim.observation()
    assert torch.equal(again, obs) and again.data_ptr() != obs.data_ptr()


def test_obs_dim_sums_the_declared_sizes() -> None:
    sim = CorridorFormationSim(
        2, 3, "line", "bridge", seed=0, features=["rays", "velocity", "in_corridor"], n_rays=7
    )
    assert sim.obs_dim == 7 + 2 + 1 == sim.observation().shape[-1]


def test_a_team_of_one_has_no_nearest_teammate() -> None:
    p = torch.tensor([[[0.3, -1.0]], [[0.2, 4.0]]])  # [2, n=1, B=2]
    vec = nearest_teammate_vector(p, self_pair_offset(1, 2, p.device))
    assert torch.equal(vec, torch.zeros(2, 1, 2))
