"""Tests for the episode metrics of docs/definitions.md §6 (``afor_trl.metrics``): success,
formation error, shape integrity, CFI, oscillation and bootstrap intervals, on constructed
trajectories with hand-computed values."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from afor_trl.env import CorridorFormationEnv
from afor_trl.metrics import (
    SuccessTracker,
    bootstrap_ci,
    cfi,
    collect_episodes,
    episode_scores,
    formation_error,
    free_width,
    oscillation,
    shape_integrity,
    template_width,
)
from afor_trl.modules import make_afor_actor_critic
from envs import Corridor, formation_offsets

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


def test_collected_episodes_are_repeatable_and_leave_the_global_rng_alone():
    torch.manual_seed(0)
    env = CorridorFormationEnv(num_envs=3, n_robots=N, formation="line", seed=0, max_steps=15)
    actor, _ = make_afor_actor_critic(env, comm_radius=2.0, **SMALL)
    rng = torch.get_rng_state()
    first = episode_scores(collect_episodes(env, actor, seed=7))
    assert torch.equal(torch.get_rng_state(), rng)
    env.rollout(5)  # moves the env's own generator on
    again = episode_scores(collect_episodes(env, actor, seed=7))
    assert first.keys() == again.keys()
    for key, value in first.items():
        torch.testing.assert_close(value, again[key], equal_nan=True)
    assert first["steps"].tolist() == [15] * 3  # no team reaches its goal in 15 steps
    assert first["sr"].tolist() == [0.0] * 3
    assert 0 <= first["shape"].min() and first["shape"].max() <= 1


R = 0.13


def straight(width: float = 1.0) -> Corridor:
    """A straight corridor along +y from y = −2 to 2, of constant free width."""
    return Corridor.from_centreline(
        torch.tensor([[0.0, -2.0], [0.0, 2.0]]), width, world=(-3.0, 3.0, -4.0, 4.0)
    )


def line_template(n: int = 3, spacing: float = 0.5) -> torch.Tensor:
    x = (torch.arange(n, dtype=torch.float32) - (n - 1) / 2) * spacing
    return torch.stack([x, torch.zeros(n)], -1)


# ------------------------------------------------------------------------------------------
# shape integrity (Procrustes without reflection)


def test_a_perfect_formation_scores_one_whatever_its_pose_and_scale():
    template = formation_offsets("wedge", 5)
    angle = torch.tensor(0.7)
    rot = torch.stack(
        [torch.stack([angle.cos(), -angle.sin()]), torch.stack([angle.sin(), angle.cos()])]
    )
    moved = 1.7 * template @ rot.T + torch.tensor([3.0, -1.0])
    assert shape_integrity(template, template).item() == pytest.approx(1.0, abs=1e-6)
    assert shape_integrity(moved, template).item() == pytest.approx(1.0, abs=1e-6)


def test_a_reflected_or_scrambled_formation_does_not():
    # A triangle mirrored left-right is robots 0 and 1 swapped: by hand, with the centred
    # points as complex numbers, |Σ conj(x) y|² / (‖x‖²‖y‖²) = (16/9) / (64/9) = 1/4.
    template = torch.tensor([[-1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    mirrored = template * torch.tensor([-1.0, 1.0])
    assert shape_integrity(mirrored, template).item() == pytest.approx(0.25, abs=1e-6)
    wedge = formation_offsets("wedge", 5)
    assert shape_integrity(wedge * torch.tensor([-1.0, 1.0]), wedge).item() < 0.9
    assert shape_integrity(wedge[[3, 0, 4, 1, 2]], wedge).item() < 0.9
    # A team collapsed onto one point has no shape.
    assert shape_integrity(torch.zeros(5, 2), wedge).item() == 0.0


def test_shape_integrity_is_batched():
    template = formation_offsets("circle", 6)
    batch = torch.stack([template, template * torch.tensor([-1.0, 1.0]), template + 1.0])
    values = shape_integrity(batch.view(3, 1, 6, 2), template)
    assert values.shape == (3, 1)
    assert values[0].item() == pytest.approx(1.0, abs=1e-6) and values[2].item() == pytest.approx(
        1.0, abs=1e-6
    )


# ------------------------------------------------------------------------------------------
# CFI


def test_a_team_at_the_target_width_scores_one_for_every_delta():
    # Free width 1.0: τ = 1.0 − 4r = 0.48 < W* = 1.0, so the target is 0.48.
    template = line_template()
    assert template_width(template) == pytest.approx(1.0)
    squeezed = line_template(spacing=0.24)  # W = 0.48, the same shape
    position = squeezed.view(1, 1, 3, 2).expand(1, 4, 3, 2)
    valid = torch.ones(1, 4, dtype=torch.bool)
    scores = cfi(position, valid, straight(1.0), template, R, deltas=(0.5, 0.3, 0.1, 0.03))
    for value in scores.values():
        assert value.item() == pytest.approx(1.0, abs=1e-5)


def test_the_gap_term_falls_linearly_from_delta_to_two_delta():
    template = line_template()
    valid = torch.ones(1, 1, dtype=torch.bool)
    # 0.15 m too wide: 1.5 δ for δ = 0.1, so gap = 0.5 and CFI = 0.5·0.5 + 0.5·1 = 0.75; for
    # δ = 0.5 the miss is inside the band (CFI 1), for δ = 0.05 it is 3δ away (CFI 0.5).
    wide = line_template(spacing=(0.48 + 0.15) / 2).view(1, 1, 3, 2)
    scores = cfi(wide, valid, straight(1.0), template, R, deltas=(0.5, 0.1, 0.05))
    assert scores[0.5].item() == pytest.approx(1.0, abs=1e-5)
    assert scores[0.1].item() == pytest.approx(0.75, abs=1e-5)
    assert scores[0.05].item() == pytest.approx(0.5, abs=1e-5)
    # β weighs the two terms.
    only_gap = cfi(wide, valid, straight(1.0), template, R, deltas=(0.1,), beta=1.0)
    assert only_gap[0.1].item() == pytest.approx(0.5, abs=1e-5)


def test_in_open_space_the_nominal_formation_is_the_target():
    template = line_template()
    # Behind the corridor's entry (y < −2): no robot inside, the target is W* = 1.0.
    nominal = (template + torch.tensor([0.0, -3.0])).view(1, 1, 3, 2)
    valid = torch.ones(1, 1, dtype=torch.bool)
    assert cfi(nominal, valid, straight(1.0), template, R, (0.03,))[0.03].item() == pytest.approx(
        1.0, abs=1e-5
    )
    squeezed = (line_template(spacing=0.24) + torch.tensor([0.0, -3.0])).view(1, 1, 3, 2)
    assert cfi(squeezed, valid, straight(1.0), template, R, (0.03,))[0.03].item() == pytest.approx(
        0.5, abs=1e-5
    )


def test_the_free_width_is_the_narrowest_over_the_teams_extent():
    # Width 2.0 up to y = 0, then a step to 0.8: a team straddling y = 0 meets the 0.8.
    corridor = Corridor.from_centreline(
        torch.tensor([[0.0, -2.0], [0.0, 0.0], [0.0, 0.0], [0.0, 2.0]]),
        torch.tensor([2.0, 2.0, 0.8, 0.8]),
        world=(-3.0, 3.0, -4.0, 4.0),
    )
    rear = torch.tensor([[[0.0, -1.5], [0.0, -0.5]]])  # [1, n=2, 2], all in the wide part
    straddling = torch.tensor([[[0.0, -0.5], [0.0, 0.5]]])
    w, lateral = free_width(corridor, torch.stack([rear, straddling], 1))  # [1, 2, 2, 2]
    assert w[0].tolist() == pytest.approx([2.0, 0.8])
    assert lateral[0, 0].abs().tolist() == pytest.approx([1.0, 0.0])


def test_cfi_counts_only_the_episodes_steps_and_checks_its_inputs():
    template = line_template()
    good = line_template(spacing=0.24).view(1, 1, 3, 2)
    collapsed = torch.zeros(1, 1, 3, 2)
    position = torch.cat([good, collapsed], 1)
    first_only = torch.tensor([[True, False]])
    assert cfi(position, first_only, straight(1.0), template, R, (0.1,))[
        0.1
    ].item() == pytest.approx(1.0, abs=1e-5)
    both = torch.ones(1, 2, dtype=torch.bool)
    # The collapsed step: W = 0, 0.48 off the target (gap 0) and no shape (ε 0).
    assert cfi(position, both, straight(1.0), template, R, (0.1,))[0.1].item() == pytest.approx(
        0.5, abs=1e-5
    )
    with pytest.raises(ValueError, match="delta"):
        cfi(position, both, straight(1.0), template, R, (0.0,))
    with pytest.raises(ValueError, match="valid step"):
        cfi(position, torch.zeros(1, 2, dtype=torch.bool), straight(1.0), template, R)


# ------------------------------------------------------------------------------------------
# oscillation


def test_steady_motion_does_not_oscillate():
    dt, T = 0.05, 20
    t = torch.arange(T + 1, dtype=torch.float32) * dt
    path = torch.stack([torch.zeros_like(t), -1.0 + 0.5 * t], -1)  # 0.5 m/s along +y
    position = (path.view(1, T + 1, 1, 2) + line_template(2).view(1, 1, 2, 2)).contiguous()
    valid = torch.ones(1, T, dtype=torch.bool)
    out = oscillation(position, valid, torch.tensor([[T - 1, T - 1]]), straight(2.0), dt)
    assert out["osc_accel"].item() == pytest.approx(0.0, abs=1e-4)
    assert out["osc_reversals"].item() == 0.0
    assert out["path_efficiency"].item() == pytest.approx(1.0, abs=1e-5)


def test_a_zigzag_reverses_every_step():
    # Lateral velocity ±0.2 m/s alternating each step, 0.5 m/s forward: every step after the
    # first reverses (19 in 1 s), each change of velocity is 0.4 m/s in 0.05 s (8 m/s²), and
    # the path is √(0.01² + 0.025²) per step for 0.025 of progress.
    dt, T = 0.05, 20
    vx = torch.tensor([0.2 if k % 2 == 0 else -0.2 for k in range(T)])
    steps = torch.stack([vx * dt, torch.full((T,), 0.5 * dt)], -1)
    path = torch.cat([torch.tensor([[0.0, -1.0]]), torch.tensor([[0.0, -1.0]]) + steps.cumsum(0)])
    position = path.view(1, T + 1, 1, 2).contiguous()
    valid = torch.ones(1, T, dtype=torch.bool)
    out = oscillation(position, valid, torch.tensor([[T - 1]]), straight(2.0), dt)
    assert out["osc_accel"].item() == pytest.approx(8.0, rel=1e-4)
    assert out["osc_reversals"].item() == pytest.approx(19 / (T * dt), rel=1e-6)
    straight_line = (path[-1] - path[0]).norm().item()
    assert out["path_efficiency"].item() == pytest.approx(
        straight_line / (T * math.hypot(0.01, 0.025)), rel=1e-4
    )
    # Below the deadband sideways motion has no sign; a robot that never arrives has no
    # path efficiency.
    slow = oscillation(position, valid, torch.tensor([[-1]]), straight(2.0), dt, deadband=0.3)
    assert slow["osc_reversals"].item() == 0.0 and math.isnan(slow["path_efficiency"].item())


# ------------------------------------------------------------------------------------------
# confidence intervals


def test_bootstrap_intervals():
    constant = torch.full((3, 50), 0.7)
    mean, (lo, hi) = bootstrap_ci(constant)
    assert mean == pytest.approx(0.7) and lo == pytest.approx(0.7) and hi == pytest.approx(0.7)
    g = torch.Generator().manual_seed(0)
    same = torch.rand(1, 300, generator=g).expand(3, 300)
    apart = same + torch.tensor([[-0.2], [0.0], [0.2]])
    mean, (lo, hi) = bootstrap_ci(apart)
    assert lo < mean < hi
    # Seeds that disagree widen the interval beyond the episodes' spread.
    _, (lo1, hi1) = bootstrap_ci(same)
    assert hi - lo > 3 * (hi1 - lo1)
    # Reproducible, and NaN scores are left out.
    assert bootstrap_ci(apart) == bootstrap_ci(apart)
    with_nan = torch.tensor([[1.0, float("nan"), 1.0]])
    assert bootstrap_ci(with_nan)[0] == 1.0
    assert math.isnan(bootstrap_ci(torch.full((2, 3), float("nan")))[0])
    with pytest.raises(ValueError, match="seeds, episodes"):
        bootstrap_ci(torch.ones(4))
