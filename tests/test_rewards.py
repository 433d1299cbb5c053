"""Reward terms (SPEC §4) on constructed states: each term's sign and size, the weighting, and
``RewardConfig``'s checks. ``reward_terms`` are unweighted; ``reward`` is Σ weight·term."""

import math

import pytest
import torch

from envs import REWARD_TERMS, CorridorFormationSim, RewardConfig, formation_offsets

DT = 0.05
ONLY = {k: 0.0 for k in ("progress", "goal", "robot_collision", "wall_collision", "gap")}


def weighted_sum(sim: CorridorFormationSim) -> torch.Tensor:
    weights = sim.cfg.reward.weights()
    return sum(weights[k] * t for k, t in sim.reward_terms.items())


def still(sim: CorridorFormationSim) -> torch.Tensor:
    return torch.zeros(sim.num_envs, sim.n, 2)


def line3(corridor: str = "narrowing", **options) -> CorridorFormationSim:
    return CorridorFormationSim(1, 3, "line", corridor, seed=0, start_jitter=0.0, **options)


def test_weights_defaults_and_adapt_split() -> None:
    assert RewardConfig().weights() == pytest.approx(
        {
            "progress": 4.0,
            "goal": 10.0,
            "robot_collision": 1.5,
            "wall_collision": 0.5,
            "gap": 2.0,
            "spring": 2.0,
            "damper": 1.0,
            "smooth": 0.0,
        }
    )
    assert set(RewardConfig().weights()) == set(REWARD_TERMS)


@pytest.mark.parametrize(
    ("adapt_weight", "alpha", "spring", "damper"),
    [(3.0, 1.0, 3.0, 0.0), (3.0, 0.0, 0.0, 3.0), (0.0, 0.5, 0.0, 0.0), (1.5, 0.5, 0.75, 0.75)],
)
def test_alpha_and_adapt_weight_map_to_spring_and_damper(adapt_weight, alpha, spring, damper):
    w = RewardConfig(adapt_weight=adapt_weight, alpha=alpha).weights()
    assert w["spring"] == pytest.approx(spring) and w["damper"] == pytest.approx(damper)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"progress": -1.0}, "progress"),
        ({"goal": float("nan")}, "goal"),
        ({"wall_collision": float("inf")}, "wall_collision"),
        ({"adapt_weight": -0.1}, "adapt_weight"),
        ({"alpha": 1.5}, "alpha"),
        ({"alpha": -0.1}, "alpha"),
        ({"pairs": "some"}, "pairs"),
        ({"goal_radius": 0.0}, "goal_radius"),
    ],
)
def test_reward_config_rejects_bad_values(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        RewardConfig(**kwargs)
    with pytest.raises(ValueError, match=match):
        line3(reward=kwargs)


# ---------------------------------------------------------------------------------------------
# progress


def test_waypoints_are_entry_then_exit_then_own_goal() -> None:
    sim = CorridorFormationSim(1, 5, "wedge", "narrowing", seed=0, start_jitter=0.0)
    K = sim.corridor.centreline.shape[1]
    assert sim.waypoint[0].tolist() == [0] * 5
    assert sim.target()[0].tolist() == [[0.0, -1.5]] * 5
    sim.pos = torch.tensor([[[x, -1.35] for x in (-0.9, -0.45, 0.0, 0.45, 0.9)]])
    sim.step(torch.zeros(1, 5, 2))
    # The staircase's inner vertices are collinear: the next waypoint is the exit.
    assert sim.waypoint[0].tolist() == [K - 1] * 5
    torch.testing.assert_close(sim.target()[0], torch.tensor([[0.0, 0.7]] * 5))
    assert sim.in_corridor()[0].all()
    sim.pos = torch.tensor([[[x, 1.0] for x in (-0.9, -0.45, 0.0, 0.45, 0.9)]])
    sim.step(torch.zeros(1, 5, 2))
    assert sim.waypoint[0].tolist() == [K] * 5
    torch.testing.assert_close(sim.target(), sim.goal)
    assert not sim.in_corridor().any()


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_progress_is_speed_towards_the_waypoint(sign: float) -> None:
    sim = line3()
    assert sim.pos[0].tolist() == [[-0.5, -2.0], [0.0, -2.0], [0.5, -2.0]]
    entry = torch.tensor([0.0, -1.5])
    assert sim.target()[0].tolist() == [entry.tolist()] * 3
    u = (entry - sim.pos).contiguous()
    v = sign * 0.5 * u / u.norm(dim=-1, keepdim=True)
    sim.vel = v
    sim.step(v)
    torch.testing.assert_close(sim.vel, v)
    assert sim.reward_terms["progress"][0].tolist() == pytest.approx([sign * 0.5] * 3, abs=1e-6)
    torch.testing.assert_close(sim.reward, weighted_sum(sim))
    # Sideways: only the component along the new direction to the waypoint counts.
    side = torch.tensor([[[0.0, 0.0], [0.4, 0.0], [0.0, 0.0]]])
    sim.vel = side
    sim.step(side)
    dx, dy = 0.4 * DT, -1.5 - (-2.0 + sign * 0.5 * DT)
    expected = -0.4 * dx / math.hypot(dx, dy)
    assert sim.reward_terms["progress"][0, 1].item() == pytest.approx(expected, abs=1e-6)
    assert sim.reward_terms["progress"][0, 0].item() == 0.0  # standing still


def test_progress_weight_is_four() -> None:
    sim = line3(reward=ONLY | {"progress": 4.0, "adapt_weight": 0.0})
    v = torch.tensor([[[0.0, 0.3]] * 3])
    sim.vel = v
    sim.step(v)
    dy = 0.5 - 0.3 * DT  # from y = -2 + 0.3·dt to the entry at y = -1.5
    outer = 4 * 0.3 * dy / math.hypot(0.5, dy)
    expected = [outer, 4 * 0.3, outer]
    assert sim.reward[0].tolist() == pytest.approx(expected, abs=1e-5)


# ---------------------------------------------------------------------------------------------
# goal bonus


def test_goal_bonus_exactly_once() -> None:
    sim = CorridorFormationSim(1, 4, "wedge", "narrowing", seed=0)
    sim.pos = sim.goal + torch.tensor([0.19, 0.0])
    sim.step(still(sim))
    assert sim.reward_terms["goal"][0].tolist() == [1.0] * 4
    assert sim.reached[0].all()
    assert sim.reward[0].tolist() == pytest.approx(weighted_sum(sim)[0].tolist())
    for _ in range(2):
        sim.step(still(sim))
        assert sim.reward_terms["goal"][0].tolist() == [0.0] * 4
        assert sim.reached[0].all()
    sim.reset()
    sim.pos = sim.goal
    sim.step(still(sim))
    assert sim.reward_terms["goal"][0].tolist() == [1.0] * 4  # again after a reset


def test_goal_bonus_needs_the_goal_radius() -> None:
    sim = CorridorFormationSim(1, 4, "wedge", "narrowing", seed=0)
    sim.pos = sim.goal + torch.tensor([0.21, 0.0])
    sim.step(still(sim))
    assert sim.reward_terms["goal"][0].tolist() == [0.0] * 4
    assert not sim.reached.any()
    wide = CorridorFormationSim(1, 4, "wedge", "narrowing", seed=0, reward={"goal_radius": 0.3})
    wide.pos = wide.goal + torch.tensor([0.0, -0.25])
    wide.step(still(wide))
    assert wide.reward_terms["goal"][0].tolist() == [1.0] * 4
    only = CorridorFormationSim(
        1, 4, "wedge", "narrowing", seed=0, reward=ONLY | {"goal": 10.0, "adapt_weight": 0.0}
    )
    only.pos = only.goal
    only.step(still(only))
    assert only.reward[0].tolist() == [10.0] * 4


# ---------------------------------------------------------------------------------------------
# collisions and gap use (robots in the narrowing's first section, free width 2.4 m)

ROW_Y = -1.35


def row_sim(xs, **reward) -> CorridorFormationSim:
    sim = CorridorFormationSim(1, 5, "wedge", "narrowing", seed=0, reward=reward)
    sim.pos = torch.tensor([[[x, ROW_Y] for x in xs]])
    sim.vel = torch.zeros(1, 5, 2)
    return sim


def test_collision_terms_are_minus_one_per_blocked_move() -> None:
    xs = (-1.2 + 0.135, -0.14, 0.14, 0.6, 0.9)
    v = torch.tensor([[[-1.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [0.0, 0.0], [0.0, 0.0]]])
    sim = row_sim(xs)
    sim.vel = v
    sim.step(v)
    terms = sim.reward_terms
    assert terms["wall_collision"][0].tolist() == [-1.0, 0.0, 0.0, 0.0, 0.0]
    assert terms["robot_collision"][0].tolist() == [0.0, -1.0, -1.0, 0.0, 0.0]
    torch.testing.assert_close(sim.reward, weighted_sum(sim))
    only = row_sim(xs, **{**ONLY, "robot_collision": 1.5, "wall_collision": 0.5}, adapt_weight=0)
    only.vel = v
    only.step(v)
    assert only.reward[0].tolist() == pytest.approx([-0.5, -1.5, -1.5, 0.0, 0.0])
    # No collision once the robots keep still.
    only.step(torch.zeros(1, 5, 2))
    assert only.reward[0].tolist() == [0.0] * 5


def test_gap_term_for_the_outermost_robots_in_the_corridor() -> None:
    sim = row_sim((-0.9, -0.45, 0.0, 0.45, 0.9))
    sim.step(torch.zeros(1, 5, 2))
    assert sim.in_corridor()[0].all()
    # The outer robots are 0.3 m from the side walls (x = ±1.2); target 2r = 0.26, CFI's.
    assert sim.wall_dist[0, [0, 4]].tolist() == pytest.approx([0.3, 0.3], abs=1e-6)
    assert sim.reward_terms["gap"][0].tolist() == pytest.approx([-0.04, 0, 0, 0, -0.04], abs=1e-6)
    torch.testing.assert_close(sim.reward, weighted_sum(sim))
    target = row_sim((-0.9, -0.45, 0.0, 0.45, 0.9), gap_target=0.2)
    target.step(torch.zeros(1, 5, 2))
    assert target.reward_terms["gap"][0].tolist() == pytest.approx(
        [-0.03, 0, 0, 0, -0.03], abs=1e-6
    )
    only = row_sim((-1.0, -0.45, 0.0, 0.45, 0.8), **{**ONLY, "gap": 2.0}, adapt_weight=0.0)
    only.step(torch.zeros(1, 5, 2))
    # Centres 0.2 and 0.4 m from the walls: -2·|0.2 - 0.26| and -2·|0.4 - 0.26|.
    assert only.reward[0].tolist() == pytest.approx([-0.12, 0, 0, 0, -0.28], abs=1e-6)


def test_the_gap_terms_optimum_is_cfis_target_width() -> None:
    """A team whose outermost robots sit where the gap-use term is zero (its optimum) is at
    CFI's target width τ = w − 4r: its gap score is 1 even at δ = 0.03."""
    from afor_trl.metrics import cfi
    from envs.rewards import wall_margin

    half = 1.2 - wall_margin(0.13)  # narrowing's 2.4 m part: walls at x = ±1.2
    xs = torch.linspace(-half, half, 5).tolist()
    sim = row_sim(xs)
    sim.step(torch.zeros(1, 5, 2))
    assert sim.reward_terms["gap"][0].abs().max().item() < 1e-6
    position = sim.pos[:, None]  # [E=1, T=1, n, 2]
    # A line template as wide as the team, so that shape integrity is 1 and only the gap term
    # is scored.
    template = torch.stack([torch.tensor(xs), torch.zeros(5)], -1)
    corridor = sim.corridor
    scores = cfi(position, torch.ones(1, 1, dtype=torch.bool), corridor, template * 2, 0.13)
    assert scores[0.03].item() == pytest.approx(1.0, abs=1e-5)
    # 6 cm wider, as the gap target before the two agreed: 0 at δ = 0.03.
    wider = position.clone()
    wider[..., 0] *= (half + 0.03) / half
    scores = cfi(wider, torch.ones(1, 1, dtype=torch.bool), corridor, template * 2, 0.13)
    assert scores[0.03].item() == pytest.approx(0.5, abs=1e-4)  # gap 0, shape 1


def test_gap_term_is_zero_outside_the_corridor() -> None:
    sim = CorridorFormationSim(2, 5, "wedge", "narrowing", seed=0)
    sim.step(still(sim))
    assert not sim.in_corridor().any()
    assert sim.reward_terms["gap"].abs().sum().item() == 0.0


# ---------------------------------------------------------------------------------------------
# spring and damper (line of three: d_01 = d_12 = 0.5, d_02 = 1.0)

STRETCH = math.hypot(0.5, 0.3) - 0.5  # robot 1 pushed 0.3 m ahead of the line


def bridge_line3(pairs: str = "all") -> CorridorFormationSim:
    sim = line3("bridge", reward={"pairs": pairs})
    sim.vel = torch.zeros(1, 3, 2)
    return sim


def test_spring_is_zero_in_the_nominal_formation() -> None:
    for pairs in ("all", "edges"):
        sim = bridge_line3(pairs)
        sim.step(still(sim))
        assert sim.reward_terms["spring"].abs().max().item() < 1e-6


@pytest.mark.parametrize(
    ("pairs", "expected"),
    [("all", [-STRETCH / 2, -STRETCH, -STRETCH / 2]), ("edges", [-STRETCH] * 3)],
)
def test_spring_for_a_displaced_robot(pairs: str, expected) -> None:
    sim = bridge_line3(pairs)
    sim.pos = torch.tensor([[[-0.5, -1.9], [0.0, -1.6], [0.5, -1.9]]])
    sim.step(still(sim))
    assert sim.reward_terms["spring"][0].tolist() == pytest.approx(expected, abs=1e-6)
    torch.testing.assert_close(sim.reward, weighted_sum(sim))


def test_damper_is_zero_with_equal_velocities() -> None:
    sim = bridge_line3()
    v = torch.tensor([[[0.1, 0.3]] * 3])
    sim.vel = v
    sim.step(v)
    assert sim.reward_terms["damper"].abs().max().item() < 1e-5


def test_damper_is_minus_the_mean_velocity_difference() -> None:
    sim = bridge_line3()
    v = torch.tensor([[[0.5, 0.0], [0.0, 0.0], [0.0, 0.5]]])
    sim.vel = v
    sim.step(v)
    diag = math.sqrt(0.5)
    expected = [-(0.5 + diag) / 2, -0.5, -(0.5 + diag) / 2]
    assert sim.reward_terms["damper"][0].tolist() == pytest.approx(expected, abs=1e-5)
    edges = bridge_line3("edges")
    edges.vel = v
    edges.step(v)
    assert edges.reward_terms["damper"][0].tolist() == pytest.approx([-0.5, -0.5, -0.5], abs=1e-5)


def test_bl_alpha_one_drops_the_damper_from_the_reward() -> None:
    v = torch.tensor([[[0.5, 0.0], [0.0, 0.0], [0.0, 0.5]]])
    sims = {}
    for name, reward in (("afor", {}), ("bl", {"alpha": 1.0}), ("classic", {"adapt_weight": 0})):
        sim = line3("bridge", reward=reward)
        sim.vel = v
        sim.step(v)
        sims[name] = sim
    afor, bl, classic = sims["afor"], sims["bl"], sims["classic"]
    t = afor.reward_terms
    assert t["damper"].abs().min() > 0.4 and t["spring"].abs().min() > 0.0
    for term in set(REWARD_TERMS) - {"damper"}:  # unweighted terms do not depend on weights
        torch.testing.assert_close(afor.reward_terms[term], bl.reward_terms[term])
        torch.testing.assert_close(afor.reward_terms[term], classic.reward_terms[term])
    torch.testing.assert_close(bl.reward - afor.reward, t["spring"] - t["damper"])
    torch.testing.assert_close(classic.reward, afor.reward - 2 * t["spring"] - t["damper"])


@pytest.mark.parametrize("reward", [{"alpha": 1.0}, {"adapt_weight": 0.0}])
def test_damper_term_is_logged_even_when_its_weight_is_zero(reward: dict) -> None:
    v = torch.tensor([[[0.5, 0.0], [0.0, 0.0], [0.0, 0.5]]])
    sim = line3("bridge", reward=reward)
    sim.vel = v
    sim.step(v)
    diag = math.sqrt(0.5)
    expected = [-(0.5 + diag) / 2, -0.5, -(0.5 + diag) / 2]
    assert sim.reward_terms["damper"][0].tolist() == pytest.approx(expected, abs=1e-5)


@pytest.mark.parametrize(
    ("corridor", "formation", "reward"),
    [
        ("narrowing", "wedge", {}),
        ("curved", "circle", {"pairs": "edges", "alpha": 0.25}),
        ("random", "line", {"progress": 1.0, "gap": 0.0, "adapt_weight": 5.0}),
    ],
)
def test_reward_is_the_weighted_sum_of_terms_along_a_rollout(corridor, formation, reward) -> None:
    sim = CorridorFormationSim(3, 4, formation, corridor, seed=1, reward=reward)
    gen = torch.Generator().manual_seed(0)
    for _ in range(30):
        reward_t, _, _ = sim.step(torch.tensor([0.0, 1.0]) + torch.randn(3, 4, 2, generator=gen))
        assert set(sim.reward_terms) == set(REWARD_TERMS)
        torch.testing.assert_close(reward_t, weighted_sum(sim), atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(sim.reward, reward_t)
        terms = sim.reward_terms
        assert (terms["goal"] >= 0).all() and (terms["gap"] <= 0).all()
        assert (terms["spring"] <= 0).all() and (terms["damper"] <= 0).all()
        torch.testing.assert_close(terms["robot_collision"], -sim.robot_collision.float())
        torch.testing.assert_close(terms["wall_collision"], -sim.wall_collision.float())
        assert (terms["progress"].abs() <= sim.cfg.v_max + 1e-5).all()


def test_reward_terms_come_in_the_order_of_reward_terms() -> None:
    sim = CorridorFormationSim(2, 3, "wedge", "narrowing", seed=0)
    assert list(sim.reward_terms) == list(REWARD_TERMS)  # before any step
    sim.step(torch.zeros(2, 3, 2))
    assert list(sim.reward_terms) == list(REWARD_TERMS)
    sim.reset(torch.tensor([True, False]))
    assert list(sim.reward_terms) == list(REWARD_TERMS)


# ---------------------------------------------------------------------------------------------
# rest lengths that follow the usable width (rest_lengths="width")


def test_rest_lengths_follow_the_usable_width() -> None:
    from envs.rewards import rest_lengths

    wedge = formation_offsets("wedge", 5)  # 1.28 m wide, closest pair 0.45 m
    template = torch.cdist(wedge, wedge)
    usable = torch.tensor([2.0, 1.0, 0.4])  # wider than the template, 78 %, 31 %
    rest = rest_lengths(wedge, usable, spacing=0.31)
    torch.testing.assert_close(rest[..., 0], template)  # open space: the template
    torch.testing.assert_close(rest[..., 1], template * (1.0 / 1.28))  # uniform: same shape
    # Below the closest pair's spacing, only the across axis narrows further; no pair is
    # closer than the spacing.
    s_min = 0.31 / template[0, 1].item()
    dx = (wedge[:, None, 0] - wedge[None, :, 0]) * (0.4 / 1.28)
    dy = (wedge[:, None, 1] - wedge[None, :, 1]) * s_min
    expected = torch.hypot(dx, dy).clamp_min(0.31).fill_diagonal_(0.0)
    torch.testing.assert_close(rest[..., 2], expected)
    assert rest[..., 2][~torch.eye(5, dtype=torch.bool)].min() >= 0.31 - 1e-6


def test_the_spring_pulls_towards_the_width_rest_lengths_in_a_narrow_part() -> None:
    # A wedge of five in narrowing's 1.6 m part (y in [-0.5, 0]; its back pair just behind,
    # in the 2.0 m part): usable 1.6 − 4r = 1.08 m, 84 % of the wedge's 1.28 m, held at that
    # scale.
    wedge = formation_offsets("wedge", 5) * (1.08 / 1.28)
    fixed = wedge_sim(wedge, rest_lengths="template")
    width = wedge_sim(wedge, rest_lengths="width")
    for sim in (fixed, width):
        sim.step(torch.zeros(1, 5, 2))
    assert width.reward_terms["spring"].abs().max().item() < 1e-5  # the scaled wedge is right
    assert fixed.reward_terms["spring"].max().item() < -0.05  # the template's distances


def wedge_sim(offsets, **reward) -> CorridorFormationSim:
    sim = CorridorFormationSim(1, 5, "wedge", "narrowing", seed=0, reward=reward)
    sim.pos = (offsets + torch.tensor([0.0, -0.33]))[None]
    sim.vel = torch.zeros(1, 5, 2)
    return sim


def test_smooth_is_the_velocity_change_as_a_fraction_of_the_drives_limit() -> None:
    reward = {**ONLY, "adapt_weight": 0.0, "smooth": 2.0}
    sim = CorridorFormationSim(1, 3, "line", "bridge", seed=0, reward=reward)
    sim.vel = torch.zeros(1, 3, 2)
    sim.step(torch.tensor([[[0.0, 1.0], [0.0, 0.02], [0.0, 0.0]]]))
    # a_max·dt = 0.05 m/s per step: the first robot changes at the limit, the second at 40 %.
    assert sim.reward_terms["smooth"][0].tolist() == pytest.approx([-1.0, -0.4, 0.0], abs=1e-5)
    assert sim.reward[0].tolist() == pytest.approx([-2.0, -0.8, 0.0], abs=1e-4)
    assert RewardConfig().weights()["smooth"] == 0.0  # not in the paper's reward


def test_team_width_gap_scores_the_teams_width_against_cfis_target() -> None:
    # A row of five 0.2 m apart (0.8 m wide) in narrowing's 2.4 m part: the target is the
    # wedge's 1.28 m (narrower than 2.4 − 4r), missed by 0.48 m, for every robot.
    xs = (-0.4, -0.2, 0.0, 0.2, 0.4)
    sim = row_sim(xs, gap_mode="team_width")
    sim.step(torch.zeros(1, 5, 2))
    assert sim.reward_terms["gap"][0].tolist() == pytest.approx([-0.48] * 5, abs=1e-5)
    with pytest.raises(ValueError, match="gap_mode"):
        RewardConfig(gap_mode="widest")
