"""Tests for the episode metrics of SPEC §6 (``afor_trl.metrics``)."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from afor_trl.env import CorridorFormationEnv
from afor_trl.metrics import SuccessTracker, episode_metrics, evaluate, formation_error
from afor_trl.modules import make_afor_actor_critic
from envs import formation_offsets

N = 3
SMALL = {"encoder_cells": (8,), "latent_dim": 8, "head_cells": 8}


def transitions(done, at_goal, robot_hit=None, wall_hit=None, position=None, reward=None):
    """A ``[B, T]`` batch with the keys the metrics read; flags ``[B, T, n]``, done ``[B, T]``."""
    done = torch.as_tensor(done, dtype=torch.bool)
    B, T = done.shape
    at_goal = torch.as_tensor(at_goal, dtype=torch.bool)
    zeros = torch.zeros(B, T, N, dtype=torch.bool)
    robot_hit = zeros if robot_hit is None else torch.as_tensor(robot_hit, dtype=torch.bool)
    wall_hit = zeros if wall_hit is None else torch.as_tensor(wall_hit, dtype=torch.bool)
    position = torch.zeros(B, T, N, 2) if position is None else position
    reward = torch.zeros(B, T, N) if reward is None else reward
    info = {
        "at_goal": at_goal.unsqueeze(-1),
        "robot_collision_event": robot_hit.unsqueeze(-1),
        "wall_collision_event": wall_hit.unsqueeze(-1),
    }
    agents = {"info": info, "position": position, "reward": reward.unsqueeze(-1)}
    return TensorDict({"next": {"done": done.unsqueeze(-1), "agents": agents}}, batch_size=[B, T])


def per_robot(*rows):
    """``[B=1, T, n]`` from T rows of n flags."""
    return [list(rows)]


def test_success_needs_the_goal_and_no_collision_in_the_whole_episode():
    # One env, two episodes ending at t=1 and t=3; robot 1 collides at t=0, robot 2 never
    # reaches its goal; in the second episode only robot 0 collides (t=2).
    done = [[False, True, False, True]]
    at_goal = per_robot([0, 0, 0], [1, 1, 0], [0, 1, 1], [1, 1, 1])
    robot_hit = per_robot([0, 1, 0], [0, 0, 0], [1, 0, 0], [0, 0, 0])
    success = SuccessTracker(1, N, "cpu").update(transitions(done, at_goal, robot_hit))
    assert success.tolist() == [[True, False, False], [False, True, True]]


def test_wall_collisions_count_too():
    done = [[True]]
    success = SuccessTracker(1, N, "cpu").update(
        transitions(done, per_robot([1, 1, 1]), wall_hit=per_robot([0, 0, 1]))
    )
    assert success.tolist() == [[True, True, False]]


def test_an_episode_spanning_batches_remembers_its_collisions():
    tracker = SuccessTracker(1, N, "cpu")
    first = tracker.update(transitions([[False]], per_robot([0, 0, 0]), per_robot([1, 0, 0])))
    assert first.shape == (0, N)
    second = tracker.update(transitions([[True]], per_robot([1, 1, 1])))
    assert second.tolist() == [[False, True, True]]
    # The next episode starts clean.
    third = tracker.update(transitions([[True]], per_robot([1, 1, 1])))
    assert third.tolist() == [[True, True, True]]


def test_formation_error_is_zero_on_the_template_and_grows_with_a_stretch():
    offsets = formation_offsets("wedge", 5)
    desired = torch.cdist(offsets, offsets)
    assert formation_error(offsets + torch.tensor([3.0, -1.0]), desired).item() == pytest.approx(
        0.0, abs=1e-6
    )
    stretched = formation_error(offsets * 1.5, desired).item()
    i, j = torch.triu_indices(5, 5, offset=1)
    assert stretched == pytest.approx(0.5 * desired[i, j].mean().item(), rel=1e-5)


def test_episode_metrics_read_each_envs_first_episode_only():
    # env 0: team succeeds at t=1, then a second (failing) episode starts; env 1: robot 0
    # collides, the episode is truncated at t=3.
    done = [[False, True, False, True], [False, False, False, True]]
    at_goal = [
        [[0, 0, 0], [1, 1, 1], [0, 0, 0], [0, 0, 0]],
        [[0, 0, 0], [0, 1, 0], [1, 1, 0], [1, 1, 0]],
    ]
    robot_hit = [
        [[0, 0, 0], [0, 0, 0], [1, 1, 1], [0, 0, 0]],
        [[0, 0, 0], [1, 0, 0], [0, 0, 0], [0, 0, 0]],
    ]
    reward = torch.ones(2, 4, N)
    offsets = formation_offsets("line", N)
    position = offsets.expand(2, 4, N, 2).clone()
    position[1] *= 2  # env 1 holds its formation at twice the spacing
    data = transitions(done, at_goal, robot_hit, position=position, reward=reward)
    metrics = episode_metrics(data, torch.cdist(offsets, offsets))
    assert metrics["sr"] == pytest.approx((3 + 1) / 6)
    assert metrics["team_success"] == pytest.approx(0.5)
    assert metrics["episode_steps"] == pytest.approx((2 + 4) / 2)
    assert metrics["return"] == pytest.approx((2 + 4) / 2)
    line_error = torch.cdist(offsets, offsets)[torch.triu_indices(N, N, 1).unbind()].mean()
    assert metrics["formation_error"] == pytest.approx(4 * line_error.item() / 6, rel=1e-5)


def test_episode_metrics_refuse_a_rollout_too_short_for_an_episode():
    data = transitions([[False, False]], per_robot([0, 0, 0], [0, 0, 0]))
    with pytest.raises(ValueError, match="roll out longer"):
        episode_metrics(data, torch.zeros(N, N))


def test_evaluate_is_repeatable_and_leaves_the_global_rng_alone():
    torch.manual_seed(0)
    env = CorridorFormationEnv(num_envs=3, n_robots=N, formation="line", seed=0, max_steps=15)
    actor, _ = make_afor_actor_critic(env, comm_radius=2.0, **SMALL)
    offsets = formation_offsets("line", N)
    desired = torch.cdist(offsets, offsets)
    rng = torch.get_rng_state()
    first = evaluate(env, actor, 15, desired, seed=7)
    assert torch.equal(torch.get_rng_state(), rng)
    env.rollout(5)  # moves the env's own generator on
    assert evaluate(env, actor, 15, desired, seed=7) == first
    assert first["episode_steps"] == 15  # no team reaches its goal in 15 steps
    assert first["sr"] == 0.0
    assert all(math.isfinite(v) for v in first.values())
