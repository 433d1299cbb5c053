"""Dynamics (SPEC §1): speed and acceleration limits, blocked moves, the no-overlap invariant,
masked resets, termination versus truncation, seeding and input checks."""

import functools

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from envs import Corridor, CorridorFormationSim, segment_distance
from envs.heuristics import Greedy

DT = 0.05
R = 0.13
# Inside the narrowing's first section (free width 2.4 m over y in [-1.5, -1]).
ROW_Y = -1.35


def row(*xs: float) -> torch.Tensor:
    """``[1, n, 2]`` robots side by side at ``y = ROW_Y``."""
    return torch.tensor([[[x, ROW_Y] for x in xs]])


def narrowing_sim(**options) -> CorridorFormationSim:
    options.setdefault("start_jitter", 0.0)
    return CorridorFormationSim(1, 5, "wedge", "narrowing", seed=0, **options)


def rest(sim: CorridorFormationSim, pos: torch.Tensor) -> None:
    sim.pos = pos
    sim.vel = torch.zeros_like(pos)


# ---------------------------------------------------------------------------------------------
# hand-checked steps


def test_speed_is_clipped_to_v_max_by_norm() -> None:
    sim = narrowing_sim()
    p = row(-0.9, -0.45, 0.0, 0.45, 0.9)
    rest(sim, p)
    sim.vel = torch.tensor([[[0.6, 0.8]] + [[0.0, 0.0]] * 4])
    action = torch.tensor([[[3.0, 4.0]] + [[0.0, 0.0]] * 4])  # 5 m/s along (0.6, 0.8)
    sim.step(action)
    assert sim.vel[0, 0].tolist() == pytest.approx([0.6, 0.8], abs=1e-6)
    assert sim.pos[0, 0].tolist() == pytest.approx([-0.9 + 0.6 * DT, ROW_Y + 0.8 * DT], abs=1e-6)
    slow = narrowing_sim(v_max=0.5)
    rest(slow, p)
    slow.vel = torch.tensor([[[0.3, 0.4]] + [[0.0, 0.0]] * 4])
    slow.step(action)
    assert slow.vel[0, 0].tolist() == pytest.approx([0.3, 0.4], abs=1e-6)


def test_velocity_change_is_limited_to_a_max_dt() -> None:
    sim = narrowing_sim()
    rest(sim, row(-0.9, -0.45, 0.0, 0.45, 0.9))
    action = torch.tensor([[[1.0, 0.0], [0.03, 0.04], [0.0, -1.0], [0.0, 0.0], [-0.6, 0.8]]])
    sim.step(action)
    expected = [[0.05, 0.0], [0.03, 0.04], [0.0, -0.05], [0.0, 0.0], [-0.03, 0.04]]
    torch.testing.assert_close(sim.vel[0], torch.tensor(expected), atol=1e-6, rtol=0)
    sim.step(action)
    assert sim.vel[0, 0].tolist() == pytest.approx([0.1, 0.0], abs=1e-6)
    fast = narrowing_sim(a_max=4.0, dt=0.1)
    rest(fast, row(-0.9, -0.45, 0.0, 0.45, 0.9))
    fast.step(action)
    assert fast.vel[0, 0].tolist() == pytest.approx([0.4, 0.0], abs=1e-6)


def test_free_move_is_p_plus_v_dt() -> None:
    sim = narrowing_sim()
    p = row(-0.9, -0.45, 0.0, 0.45, 0.9)
    rest(sim, p)
    sim.vel = torch.tensor([[[0.0, 0.4], [0.0, 0.4], [0.3, 0.0], [0.0, 0.0], [0.0, 0.0]]])
    action = torch.tensor([[[0.0, 0.4], [0.0, 1.0], [0.3, 0.0], [0.0, 0.0], [0.0, 0.0]]])
    sim.step(action)
    v = torch.tensor([[[0.0, 0.4], [0.0, 0.45], [0.3, 0.0], [0.0, 0.0], [0.0, 0.0]]])
    torch.testing.assert_close(sim.vel, v, atol=1e-6, rtol=0)
    torch.testing.assert_close(sim.pos, p + v * DT, atol=1e-6, rtol=0)
    assert not sim.robot_collision.any() and not sim.wall_collision.any()
    assert sim.steps.tolist() == [1]


def test_move_into_a_wall_is_blocked() -> None:
    sim = narrowing_sim()
    x0 = -1.2 + 0.135  # 5 mm of clearance to the left wall
    p = row(x0, -0.45, 0.0, 0.45, 0.9)
    rest(sim, p)
    assert sim.wall_dist[0, 0].item() == pytest.approx(0.135, abs=1e-6)
    sim.vel = torch.tensor([[[-1.0, 0.0]] + [[0.0, 0.0]] * 4])
    sim.step(torch.tensor([[[-1.0, 0.0]] + [[0.0, 0.0]] * 4]))
    torch.testing.assert_close(sim.pos, p)
    assert sim.vel[0, 0].tolist() == [0.0, 0.0]
    assert sim.wall_collision[0].tolist() == [True, False, False, False, False]
    assert not sim.robot_collision.any()
    assert sim.wall_dist[0, 0].item() == pytest.approx(0.135, abs=1e-6)
    # Moving away from the wall is free again.
    sim.step(torch.tensor([[[1.0, 0.0]] + [[0.0, 0.0]] * 4]))
    assert sim.pos[0, 0, 0].item() == pytest.approx(x0 + 0.05 * DT, abs=1e-6)
    assert not sim.wall_collision.any()


def test_robots_moving_into_each_other_are_both_blocked() -> None:
    sim = narrowing_sim()
    p = row(-0.9, -0.14, 0.14, 0.6, 0.9)  # robots 1 and 2 are 0.28 m apart
    rest(sim, p)
    v = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [0.0, 0.5], [0.0, 0.0]]])
    sim.vel = v
    sim.step(v)
    assert sim.robot_collision[0].tolist() == [False, True, True, False, False]
    assert not sim.wall_collision.any()
    torch.testing.assert_close(sim.pos[0, :3], p[0, :3])
    assert sim.vel[0, 1:3].abs().sum().item() == 0.0
    # Robot 3 was free and moved.
    assert sim.pos[0, 3].tolist() == pytest.approx([0.6, ROW_Y + 0.5 * DT], abs=1e-6)


def test_a_robot_at_rest_that_is_run_into_is_not_flagged() -> None:
    sim = narrowing_sim()
    p = row(-0.9, -0.14, 0.14, 0.6, 0.9)  # robots 1 and 2 are 0.28 m apart
    rest(sim, p)
    v = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]])
    sim.vel = v
    sim.step(v)
    # Robot 1 is blocked by robot 2, which made no move and keeps a clean record (SR).
    assert sim.robot_collision[0].tolist() == [False, True, False, False, False]
    torch.testing.assert_close(sim.pos[0], p[0])


def test_step_leaves_a_contiguous_action_tensor_unchanged() -> None:
    sim = CorridorFormationSim(2, 3, "line", "narrowing", seed=0)
    action = torch.tensor([0.0, 3.0]).expand(2, 3, 2).contiguous()
    keep = action.clone()
    sim.step(action)
    assert torch.equal(action, keep)
    assert sim.vel[0, 0].tolist() == pytest.approx([0.0, 0.05])


def test_step_leaves_an_action_computed_from_sim_state_unchanged() -> None:
    sim = CorridorFormationSim(2, 3, "line", "narrowing", seed=0)
    to_goal = sim.goal - sim.pos  # as every scripted heuristic computes its command
    action = 3.0 * to_goal / to_goal.norm(dim=-1, keepdim=True)
    keep = action.clone()
    sim.step(action)
    assert torch.equal(action, keep)


def test_velocity_set_from_an_expression_of_sim_state_is_kept() -> None:
    sim = CorridorFormationSim(1, 3, "line", "narrowing", seed=0, start_jitter=0.0)
    to_entry = torch.tensor([0.0, -1.5]) - sim.pos
    v = 0.5 * to_entry / to_entry.norm(dim=-1, keepdim=True)
    expected = v.clone()
    sim.vel = v
    sim.step(v)  # commanded = current velocity: no change
    torch.testing.assert_close(sim.vel, expected)


def test_pos_and_vel_setters_copy_their_value() -> None:
    sim = CorridorFormationSim(1, 3, "line", "narrowing", seed=0)
    p = sim.pos + 0.01
    expected_p = p.clone()
    sim.pos = p
    expected_d = sim.wall_dist.clone()
    p.add_(1.0)
    torch.testing.assert_close(sim.pos, expected_p)
    torch.testing.assert_close(sim.wall_dist, expected_d)
    v = sim.pos * 0.0 + 0.1
    sim.vel = v
    v.zero_()
    assert sim.vel.abs().min().item() == pytest.approx(0.1)


# ---------------------------------------------------------------------------------------------
# properties over random action sequences

SCENES = [
    ("narrowing", "wedge", 5),
    ("narrowing", "line", 4),
    ("bridge", "circle", 5),
    ("curved", "wedge", 6),
    ("random", "line", 3),
]


@functools.cache
def scene_sim(corridor: str, formation: str, n: int) -> CorridorFormationSim:
    return CorridorFormationSim(4, n, formation, corridor, seed=0)


actions_strategy = {
    "scene": st.sampled_from(SCENES),
    "seed": st.integers(0, 2**31 - 1),
    "drift": st.tuples(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5)),
    "noise": st.floats(0.0, 3.0),
    "steps": st.integers(1, 30),
}


def random_actions(seed: int, drift, noise: float, steps: int, shape) -> list[torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    return [torch.tensor(drift) + noise * torch.randn(shape, generator=gen) for _ in range(steps)]


@settings(max_examples=25, deadline=None)
@given(**actions_strategy)
def test_speed_and_acceleration_limits_hold(scene, seed, drift, noise, steps) -> None:
    sim = scene_sim(*scene)
    sim.seed(seed)
    sim.reset()
    B, n = sim.num_envs, sim.n
    gen = torch.Generator().manual_seed(seed)
    v0 = torch.randn(B, n, 2, generator=gen)
    sim.vel = v0 / v0.norm(dim=-1, keepdim=True).clamp_min(1.0)  # any speed up to v_max
    for action in random_actions(seed, drift, noise, steps, (B, n, 2)):
        before = sim.vel.clone()
        sim.step(action)
        assert (sim.vel.norm(dim=-1) <= sim.cfg.v_max + 1e-6).all()
        moved = ~(sim.robot_collision | sim.wall_collision)
        change = (sim.vel - before).norm(dim=-1)
        assert (change[moved] <= sim.cfg.a_max * sim.cfg.dt + 1e-6).all()
        assert (sim.vel[~moved] == 0).all()


@settings(max_examples=25, deadline=None)
@given(**actions_strategy)
def test_no_robot_ever_inside_a_wall_or_a_teammate(scene, seed, drift, noise, steps) -> None:
    sim = scene_sim(*scene)
    sim.seed(seed)
    sim.reset()
    B, n, r = sim.num_envs, sim.n, sim.cfg.radius
    eye = 1e9 * torch.eye(n)
    for action in random_actions(seed, drift, noise, steps, (B, n, 2)):
        before = sim.pos.clone()
        sim.step(action)
        wall, _ = segment_distance(sim.pos.contiguous(), sim.corridor.walls)
        assert wall.min() >= r - 1e-6
        assert (torch.cdist(sim.pos, sim.pos) + eye).min() >= 2 * r - 1e-6
        blocked = sim.robot_collision | sim.wall_collision
        assert torch.equal(sim.pos[blocked], before[blocked])


# ---------------------------------------------------------------------------------------------
# the braking layer (safety="brake")


def test_brake_keeps_a_command_that_can_still_stop() -> None:
    sim = narrowing_sim(safety="brake")
    p = row(-0.9, -0.45, 0.0, 0.45, 0.9)
    rest(sim, p)
    v = torch.tensor([[[0.0, 0.3], [-0.2, 0.1], [0.0, -0.4], [0.1, 0.0], [0.3, 0.2]]])
    sim.vel = v
    sim.step(v)
    torch.testing.assert_close(sim.vel, v)


def test_brake_removes_the_approach_and_keeps_the_slide() -> None:
    sim = narrowing_sim(safety="brake")
    p = row(-0.9, -0.13, 0.131, 0.6, 0.9)  # robots 1 and 2: 1 mm apart, inside the margin
    rest(sim, p)
    command = torch.tensor([[[0.0, 0.0], [0.7071, 0.7071], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]])
    sim.step(command)
    # Robot 1 may not close in on robot 2 at all: it slides past, at the full a_max·dt.
    assert not sim.robot_collision.any()
    assert sim.vel[0, 1].tolist() == pytest.approx([0.0, sim.cfg.a_max * DT], abs=1e-6)
    # Without the layer the same command is a blocked move.
    plain = narrowing_sim()
    rest(plain, p)
    plain.step(command)
    assert plain.robot_collision[0].tolist() == [False, True, False, False, False]


def test_brake_slows_a_robot_running_at_a_wall_in_time() -> None:
    sim = narrowing_sim(safety="brake")
    p = row(-0.6, -0.2, 0.2, 0.6, 0.9)
    rest(sim, p)
    v = torch.tensor([[[-1.0, 0.0]] + [[0.0, 0.0]] * 4])
    for _ in range(40):  # 0.47 m of clearance, 2 s at full speed towards the wall
        sim.step(v)
        assert not sim.wall_collision.any()
    gap = sim.wall_dist[0, 0].item() - sim.cfg.radius
    assert 0.0 < gap < 0.03  # it stopped at the margin
    assert sim.vel[0, 0].norm().item() < 0.05


def test_brake_prevents_the_collisions_of_a_greedy_team() -> None:
    """Every robot heading straight for its waypoint at full speed: without the layer the
    team collides on the bridge, with it the team crosses with no blocked move."""
    counts = {}
    for safety in ("none", "brake"):
        sim = CorridorFormationSim(8, 5, "wedge", "bridge", seed=0, waypoints="gate", safety=safety)
        hits = torch.zeros(8, 5, dtype=torch.bool)
        for _ in range(300):
            sim.step(Greedy()(sim))
            hits |= sim.robot_collision | sim.wall_collision
        counts[safety] = (int(hits.sum()), float(sim.reached.float().mean()))
    assert counts["none"][0] > 5
    assert counts["brake"] == (0, 1.0)


# ---------------------------------------------------------------------------------------------
# reset, termination, truncation


def test_reset_by_mask_resets_only_the_masked_sub_envs() -> None:
    sim = CorridorFormationSim(4, 4, "wedge", "narrowing", seed=0)
    start_centre = sim.pos.mean(1)
    gen = torch.Generator().manual_seed(0)
    for _ in range(6):
        sim.step(torch.tensor([0.2, 1.0]) + 0.3 * torch.randn(4, 4, 2, generator=gen))
    pos, vel, steps = sim.pos.clone(), sim.vel.clone(), sim.steps.clone()
    assert steps.tolist() == [6] * 4 and vel.abs().sum() > 0
    sim.reset(torch.tensor([True, False, True, False]))
    assert sim.steps.tolist() == [0, 6, 0, 6]
    for i in (1, 3):
        assert torch.equal(sim.pos[i], pos[i]) and torch.equal(sim.vel[i], vel[i])
    for i in (0, 2):
        assert sim.vel[i].abs().sum().item() == 0.0
        assert not sim.reached[i].any()
        centred = sim.pos[i] - sim.pos[i].mean(0)
        torch.testing.assert_close(centred, sim.offsets, atol=1e-5, rtol=0)
        assert (sim.pos[i].mean(0) - start_centre[i]).abs().max() <= 2 * sim.cfg.start_jitter
        for term in sim.reward_terms.values():
            assert term[i].abs().sum().item() == 0.0
    sim.reset(torch.zeros(4, dtype=torch.bool))  # no-op
    assert sim.steps.tolist() == [0, 6, 0, 6]


@pytest.mark.parametrize(
    "mask", [torch.tensor([1, 0, 1, 0]), torch.tensor([True, False]), torch.ones(5, dtype=bool)]
)
def test_reset_mask_must_be_bool_of_num_envs(mask: torch.Tensor) -> None:
    sim = CorridorFormationSim(4, 3, "line", "bridge", seed=0)
    with pytest.raises(ValueError, match="reset mask"):
        sim.reset(mask)


def test_terminated_when_every_robot_reached_its_goal() -> None:
    sim = CorridorFormationSim(2, 4, "wedge", "narrowing", seed=0)
    pos = sim.goal.clone()
    pos[1, 0, 1] -= 1.0  # env 1: the apex is 1 m short of its goal
    sim.pos = pos
    _, terminated, truncated = sim.step(torch.zeros(2, 4, 2))
    assert terminated.tolist() == [True, False]
    assert truncated.tolist() == [False, False]
    assert sim.reached.tolist() == [[True] * 4, [False, True, True, True]]


def test_truncated_at_max_steps_and_kept_apart_from_terminated() -> None:
    sim = CorridorFormationSim(2, 3, "line", "bridge", seed=0, max_steps=3)
    still = torch.zeros(2, 3, 2)
    for t in (1, 2):
        _, terminated, truncated = sim.step(still)
        assert sim.steps.tolist() == [t, t]
        assert truncated.tolist() == [False, False] and terminated.tolist() == [False, False]
    _, terminated, truncated = sim.step(still)
    assert sim.steps.tolist() == [3, 3]
    assert truncated.tolist() == [True, True] and terminated.tolist() == [False, False]
    sim.reset(torch.tensor([True, False]))
    _, _, truncated = sim.step(still)
    assert sim.steps.tolist() == [1, 4] and truncated.tolist() == [False, True]
    # Reaching the goal on the last step is a termination, not a truncation.
    last = CorridorFormationSim(1, 3, "line", "bridge", seed=0, max_steps=1)
    last.pos = last.goal
    _, terminated, truncated = last.step(torch.zeros(1, 3, 2))
    assert terminated.tolist() == [True] and truncated.tolist() == [False]


# ---------------------------------------------------------------------------------------------
# seeding


def rollout_positions(sim: CorridorFormationSim, steps: int = 15) -> torch.Tensor:
    gen = torch.Generator().manual_seed(123)
    out = [sim.pos.clone()]
    for _ in range(steps):
        sim.step(torch.tensor([0.0, 1.0]) + 0.5 * torch.randn(sim.pos.shape, generator=gen))
        out.append(sim.pos.clone())
    return torch.stack(out)


@pytest.mark.parametrize("corridor", ["narrowing", "random"])
def test_same_seed_same_rollout(corridor: str) -> None:
    a = rollout_positions(CorridorFormationSim(3, 4, "wedge", corridor, seed=7))
    b = rollout_positions(CorridorFormationSim(3, 4, "wedge", corridor, seed=7))
    assert torch.equal(a, b)


def test_different_seeds_different_start_jitter() -> None:
    a = CorridorFormationSim(2, 4, "wedge", "narrowing", seed=7)
    b = CorridorFormationSim(2, 4, "wedge", "narrowing", seed=8)
    shift = (a.pos - b.pos).abs()
    assert shift.max() > 1e-3
    assert shift.max() <= 2 * a.cfg.start_jitter + 1e-6
    # The jitter moves the team as a whole.
    torch.testing.assert_close(a.pos - a.pos.mean(1, keepdim=True), b.pos - b.pos.mean(1, True))
    still = CorridorFormationSim(2, 4, "wedge", "narrowing", seed=7, start_jitter=0.0)
    centred = still.pos - still.offsets
    torch.testing.assert_close(centred[0], centred[1])


def test_seed_then_reset_repeats_the_start() -> None:
    sim = CorridorFormationSim(2, 4, "circle", "narrowing", seed=3)
    first = sim.pos.clone()
    sim.reset()
    assert not torch.equal(sim.pos, first)
    assert sim.seed(3) == 3
    sim.reset()
    assert torch.equal(sim.pos, first)


# ---------------------------------------------------------------------------------------------
# input checks


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"formation": "hexagon"}, r"hexagon.*circle"),
        ({"corridor": "maze"}, r"maze.*narrowing"),
        ({"corridor": 42}, "corridor must be"),
        ({"flux": 1.0}, r"flux.*radius"),
        ({"reward": {"bonus": 1.0}}, r"bonus.*progress"),
        ({"n_robots": 1}, "n_robots"),
        ({"num_envs": 0}, "num_envs"),
        ({"radius": 0.0}, "radius"),
        ({"v_max": -1.0}, "v_max"),
        ({"a_max": 0.0}, "a_max"),
        ({"dt": 0.0}, "dt"),
        ({"max_steps": 0}, "max_steps"),
        ({"max_steps": 2.5}, "max_steps"),
        ({"start_jitter": -0.1}, "start_jitter"),
        ({"features": "fancy"}, r"fancy.*invariant"),
        ({"features": ("position", "smell")}, r"smell.*position"),
        ({"features": ("rays",)}, "n_rays"),
        ({"features": ("teammate_sectors",)}, "teammate_sectors"),
        ({"n_rays": -1}, "n_rays"),
        ({"safety": "airbag"}, r"safety.*brake"),
        ({"safety_margin": -0.01}, "safety_margin"),
    ],
)
def test_bad_construction_raises(kwargs: dict, match: str) -> None:
    args = {"num_envs": 1, "n_robots": 3, "formation": "wedge", "corridor": "narrowing"}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        CorridorFormationSim(**args)


def test_corridor_narrower_than_one_robot() -> None:
    c = torch.tensor([[0.0, -1.0], [0.0, 1.0]])
    tight = Corridor.from_centreline(c, 0.2, (-2.0, 2.0, -3.0, 3.0))
    with pytest.raises(ValueError, match="narrower than one robot"):
        CorridorFormationSim(1, 2, "line", tight)
    ok = Corridor.from_centreline(c, 0.8, (-2.0, 2.0, -3.0, 3.0))
    sim = CorridorFormationSim(2, 2, "line", ok, seed=0)
    assert sim.corridor.walls.shape == (2, 10, 2, 2)
    assert sim.goal.mean(1).tolist() == [[0.0, 2.0], [0.0, 2.0]]
    batch3 = Corridor.from_centreline(c.expand(3, 2, 2), 0.8, (-2.0, 2.0, -3.0, 3.0))
    with pytest.raises(ValueError, match="batch size"):
        CorridorFormationSim(2, 2, "line", batch3)


def test_start_formation_touching_a_wall_is_refused() -> None:
    c = torch.tensor([[0.0, -1.0], [0.0, 1.0]])
    small_world = Corridor.from_centreline(c, 0.8, (-0.5, 0.5, -1.8, 3.0))
    with pytest.raises(ValueError, match="start formation"):
        CorridorFormationSim(1, 3, "line", small_world)


@pytest.mark.parametrize(
    "action",
    [
        torch.zeros(2, 3, 3),
        torch.zeros(2, 2, 2),
        torch.zeros(3, 3, 2),
        torch.zeros(6, 2),
        torch.tensor([[[0.0, float("nan")]] * 3] * 2),
        torch.tensor([[[float("inf"), 0.0]] * 3] * 2),
    ],
)
def test_bad_action_raises(action: torch.Tensor) -> None:
    sim = CorridorFormationSim(2, 3, "line", "bridge", seed=0)
    before = sim.pos.clone()
    with pytest.raises(ValueError, match="action"):
        sim.step(action)
    assert torch.equal(sim.pos, before) and sim.steps.tolist() == [0, 0]


def test_stagger_episodes_spreads_truncation_over_time() -> None:
    sim = CorridorFormationSim(64, 3, "line", "narrowing", seed=0, max_steps=20)
    sim.stagger_episodes()
    offsets = sim.steps.clone()
    assert int(offsets.min()) >= 0 and int(offsets.max()) < 20
    assert offsets.unique().numel() > 5
    first_truncation = torch.full((64,), -1)
    for t in range(20):
        _, _, truncated = sim.step(torch.zeros(64, 3, 2))
        first_truncation[truncated & (first_truncation < 0)] = t
    # Each sub-env is truncated after exactly max_steps - offset steps.
    assert torch.equal(first_truncation, 19 - offsets)
    again = CorridorFormationSim(64, 3, "line", "narrowing", seed=0, max_steps=20)
    again.stagger_episodes()
    assert torch.equal(again.steps, offsets)  # from the seeded generator


def test_an_action_that_requires_grad_is_accepted() -> None:
    sim = CorridorFormationSim(2, 3, "line", "narrowing", seed=0)
    weight = torch.ones((), requires_grad=True)
    action = weight * torch.tensor([0.0, 1.0]).expand(2, 3, 2)
    sim.step(action)
    assert not sim.pos.requires_grad
    assert sim.vel[0, 0].tolist() == pytest.approx([0.0, 0.05])
