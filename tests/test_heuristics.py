"""The scripted leader-follower solves a wide corridor (the env is solvable) and jams where the
corridor is narrower than its rigid formation, as the paper's L&F does."""

import pytest
import torch

from envs import Corridor, CorridorFormationSim
from envs.heuristics import LeaderFollower


def run(sim: CorridorFormationSim, policy, steps: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Rolls ``policy``; returns (robots that reached their goal with no collision event [B, n],
    sub-envs terminated [B])."""
    collided = torch.zeros_like(sim.reached)
    terminated = torch.zeros(sim.num_envs, dtype=torch.bool)
    for _ in range(steps):
        _, term, _ = sim.step(policy(sim))
        collided |= sim.robot_collision | sim.wall_collision
        terminated |= term
        if bool(terminated.all()):
            break
    return sim.reached & ~collided, terminated


def wide_corridor() -> Corridor:
    return Corridor.from_centreline(torch.tensor([[0.0, -1.5], [0.0, 0.7]]), 3.0, (-2, 2, -3, 3))


@pytest.mark.parametrize("formation", ["circle", "wedge", "line"])
def test_leader_follower_solves_a_wide_corridor(formation):
    sim = CorridorFormationSim(8, 5, formation, wide_corridor(), seed=0)
    success, terminated = run(sim, LeaderFollower(), 300)
    assert bool(terminated.all()), "every team should reach its goals within 15 s"
    assert float(success.float().mean()) == 1.0, "no robot should collide on the way"


@pytest.mark.parametrize("n", [3, 7])
def test_leader_follower_solves_a_wide_corridor_for_other_team_sizes(n):
    sim = CorridorFormationSim(4, n, "wedge", wide_corridor(), seed=1)
    _, terminated = run(sim, LeaderFollower(), 400)
    assert bool(terminated.all())


def test_leader_follower_jams_where_the_rigid_wedge_does_not_fit():
    # The narrowing staircase ends 1.1 m wide; the rigid 5-wedge is 1.54 m wide.
    sim = CorridorFormationSim(4, 5, "wedge", "narrowing", seed=0)
    success, terminated = run(sim, LeaderFollower(), 750)
    assert not bool(terminated.any())
    assert 0.0 < float(success.float().mean()) < 1.0
