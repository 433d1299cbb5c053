"""The TorchRL adapter ``CorridorFormationEnv``: specs, observation features, rays, partial
resets, truncation, info keys, rewards, seeding and that a reset never rewrites earlier steps."""

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from afor_trl.env import FLAGS, CorridorFormationEnv
from envs import REWARD_TERMS, Corridor, CorridorFormationSim
from envs.heuristics import SCRIPTED

# A straight corridor 1 m wide from y = -1 to 1 in a 4 m × 6 m world.
STRAIGHT = Corridor.from_centreline(
    torch.tensor([[0.0, -1.0], [0.0, 1.0]]), 1.0, (-2.0, 2.0, -3.0, 3.0)
)


def towards_goal(td: TensorDict) -> TensorDict:
    """A deterministic policy for the default features (``goal_relative`` comes first)."""
    obs = td["agents", "observation"]
    return td.set(("agents", "action"), (4.0 * obs[..., :2]).clamp(-1.0, 1.0))


@pytest.mark.parametrize(
    ("corridor", "formation"),
    [("narrowing", "wedge"), ("bridge", "line"), ("curved", "circle"), ("random", "wedge")],
)
def test_check_env_specs(corridor: str, formation: str) -> None:
    env = CorridorFormationEnv(2, 3, formation, corridor, seed=0, n_rays=4)
    check_env_specs(env, seed=0)
    assert env.observation_spec["agents", "observation"].shape == (2, 3, 11)
    assert env.action_spec["agents", "action"].shape == (2, 3, 2)
    assert env.reward_spec["agents", "reward"].shape == (2, 3, 1)
    assert set(env.done_spec.keys()) == {"done", "terminated", "truncated"}


@pytest.mark.parametrize(
    ("options", "dim"),
    [
        ({"features": "paper"}, 7),
        ({"features": "invariant"}, 11),
        ({}, 11),
        ({"features": ["in_corridor", "goal_relative"]}, 3),
        ({"features": ("position", "rays"), "n_rays": 8}, 10),
        ({"features": ("wall_vector", "slot_offset", "waypoint_direction", "goal")}, 8),
    ],
)
def test_observation_dims(options: dict, dim: int) -> None:
    env = CorridorFormationEnv(2, 4, "wedge", "narrowing", seed=0, **options)
    assert env.sim.obs_dim == dim
    assert env.observation_spec["agents", "observation"].shape == (2, 4, dim)
    assert env.reset()["agents", "observation"].shape == (2, 4, dim)


def test_paper_features_are_position_velocity_goal_wall_distance() -> None:
    env = CorridorFormationEnv(2, 4, "wedge", "narrowing", seed=0, features="paper")
    td = env.rollout(3, towards_goal)
    obs = td["next", "agents", "observation"][:, -1]
    sim = env.sim
    torch.testing.assert_close(obs[..., 0:2], sim.pos)
    torch.testing.assert_close(obs[..., 2:4], sim.vel)
    torch.testing.assert_close(obs[..., 4:6], sim.goal)
    torch.testing.assert_close(obs[..., 6], sim.wall_dist)
    assert sim.vel.abs().sum() > 0


def test_invariant_and_custom_features() -> None:
    sim = CorridorFormationSim(2, 4, "wedge", "narrowing", seed=0)
    sim.step(torch.tensor([0.0, 1.0]).expand(2, 4, 2).contiguous())
    obs = sim.observation()
    to_target = sim.target() - sim.pos
    torch.testing.assert_close(obs[..., 0:2], sim.goal - sim.pos)
    torch.testing.assert_close(obs[..., 2:4], sim.vel)
    torch.testing.assert_close(obs[..., 4], sim.wall_dist)
    torch.testing.assert_close(obs[..., 5:7], sim.wall_vec)
    torch.testing.assert_close(obs[..., 7:9], to_target / to_target.norm(dim=-1, keepdim=True))
    torch.testing.assert_close(obs[..., 9:11], sim.offsets.expand(2, 4, 2))
    planes = torch.cat([compute(sim) for compute in sim._features])  # [F, n, B], in order
    assert obs.is_contiguous() and torch.equal(obs, planes.permute(2, 1, 0))
    # After moving the robots by hand, the features follow the new positions.
    sim.pos = sim.pos.contiguous() + torch.tensor([0.05, 0.0])
    obs = sim.observation()
    to_target = sim.target() - sim.pos
    torch.testing.assert_close(obs[..., 0:2], sim.goal - sim.pos)
    torch.testing.assert_close(obs[..., 7:9], to_target / to_target.norm(dim=-1, keepdim=True))
    custom = CorridorFormationSim(1, 3, "line", "narrowing", seed=0, features=["in_corridor"])
    assert custom.observation().tolist() == [[[0.0]] * 3]
    custom.pos = torch.tensor([[[-0.4, -1.2], [0.0, -1.2], [0.4, -1.2]]])
    custom.step(torch.zeros(1, 3, 2))
    assert custom.observation().tolist() == [[[1.0]] * 3]


def test_teammate_vector_points_at_the_nearest_teammate() -> None:
    sim = CorridorFormationSim(1, 3, "line", "narrowing", seed=0, features=["teammate_vector"])
    sim.pos = torch.tensor([[[-0.5, -2.0], [0.0, -2.0], [0.8, -2.1]]])
    expected = [[0.5, 0.0], [-0.5, 0.0], [-0.8, 0.1]]  # robot 1's nearest is robot 0
    torch.testing.assert_close(sim.observation()[0], torch.tensor(expected))
    sim = CorridorFormationSim(4, 5, "wedge", "narrowing", seed=1, features=["teammate_vector"])
    offsets = sim.pos.unsqueeze(1) - sim.pos.unsqueeze(2)  # [B, i, j, 2] = p_j − p_i
    d = offsets.norm(dim=-1) + torch.eye(5) * 1e6
    nearest = offsets.gather(2, d.argmin(-1)[..., None, None].expand(-1, -1, 1, 2)).squeeze(2)
    torch.testing.assert_close(sim.observation(), nearest)


def test_teammate_sectors_by_hand() -> None:
    # Four sectors centred on +y, +x, −y, −x (the rays' order), each 90° wide.
    sim = CorridorFormationSim(
        1, 4, "line", "narrowing", seed=0, n_rays=4, ray_range=2.0, features=["teammate_sectors"]
    )
    sim.pos = torch.tensor([[[0.0, -2.0], [0.5, -2.0], [0.0, -1.4], [0.3, -1.2]]])
    obs = sim.observation()[0]
    # Robot 0: robot 2 ahead (+y, 0.6 m; robot 3 at 20.6° from +y is in that sector but
    # farther), robot 1 to the right (+x, 0.5 m), nothing behind or to the left.
    torch.testing.assert_close(obs[0], torch.tensor([0.6, 0.5, 2.0, 2.0]))
    # Robot 1: robots 2 (40° from +y towards −x, 0.78 m) and 3 (14°, 0.82 m) both in the +y
    # sector, the nearer one counts; robot 0 to the left.
    torch.testing.assert_close(obs[1], torch.tensor([math.hypot(0.5, 0.6), 2.0, 2.0, 0.5]))
    capped = CorridorFormationSim(
        1, 2, "line", "narrowing", seed=0, n_rays=4, ray_range=1.0, features=["teammate_sectors"]
    )
    capped.pos = torch.tensor([[[0.0, -2.0], [0.0, -0.5]]])  # 1.5 m apart: beyond the range
    assert capped.observation().tolist() == [[[1.0] * 4] * 2]


def test_teammate_sectors_match_a_brute_force_reference() -> None:
    sim = CorridorFormationSim(
        3,
        6,
        "wedge",
        "random",
        seed=4,
        n_rays=8,
        ray_range=1.5,
        features=["velocity", "teammate_sectors"],
    )
    for _ in range(5):
        sim.step(torch.rand(3, 6, 2, generator=torch.Generator().manual_seed(1)) - 0.5)
    obs = sim.observation()[..., 2:]
    assert obs.shape == (3, 6, 8)
    expected = torch.full((3, 6, 8), 1.5)
    for b in range(3):
        for i in range(6):
            for j in range(6):
                if i == j:
                    continue
                dx, dy = (sim.pos[b, j] - sim.pos[b, i]).tolist()
                angle = math.atan2(dx, dy) % (2 * math.pi)  # clockwise from +y
                k = round(angle / (2 * math.pi / 8)) % 8
                expected[b, i, k] = min(expected[b, i, k], math.hypot(dx, dy))
    torch.testing.assert_close(obs, expected, atol=1e-5, rtol=0)
    assert sim.obs_dim == 10


def test_blocked_flags_are_the_last_moves_collisions() -> None:
    # Robot 0 drives up into robot 1, which drives left into the wall at x = -0.5.
    sim = CorridorFormationSim(2, 2, "line", STRAIGHT, seed=0, features=["blocked"])
    assert sim.obs_dim == 2 and sim.observation().abs().sum() == 0
    sim.pos = torch.tensor([[[-0.2, -0.9], [-0.2, -0.3]]] * 2)
    action = torch.tensor([[[0.0, 1.0], [-1.0, 0.0]]] * 2)
    for _ in range(40):
        sim.step(action)
        obs = sim.observation()  # [B, n, 2]: blocked by a teammate, by a wall
        expected = torch.stack([sim.robot_collision, sim.wall_collision], -1).float()
        torch.testing.assert_close(obs, expected)
    # By now both push on: robot 0 against robot 1, robot 1 against the wall.
    assert obs.tolist() == [[[1.0, 0.0], [0.0, 1.0]]] * 2
    sim.reset(torch.tensor([True, False]))
    assert sim.observation().tolist() == [[[0.0, 0.0], [0.0, 0.0]], [[1.0, 0.0], [0.0, 1.0]]]


def test_ray_distances_in_a_straight_corridor() -> None:
    sim = CorridorFormationSim(
        1, 2, "line", STRAIGHT, seed=0, n_rays=4, ray_range=5.0, features=("position", "rays")
    )
    sim.pos = torch.tensor([[[-0.2, 0.0], [0.25, 0.5]]])
    rays = sim.ray_distances()  # rays along +y, +x, -y, -x
    expected = [[3.0, 0.7, 3.0, 0.3], [2.5, 0.25, 3.5, 0.75]]
    torch.testing.assert_close(rays[0], torch.tensor(expected), atol=1e-5, rtol=0)
    torch.testing.assert_close(sim.observation()[..., 2:], rays)
    capped = CorridorFormationSim(1, 2, "line", STRAIGHT, seed=0, n_rays=8, ray_range=3.0)
    capped.pos = torch.tensor([[[-0.2, 0.0], [0.25, 0.5]]])
    rays = capped.ray_distances()
    assert rays.shape == (1, 2, 8)
    assert rays[0, 1, 4].item() == pytest.approx(3.0)  # 3.5 m, capped
    # Up and to the right (45°): the right wall, 0.7 m away across.
    assert rays[0, 0, 1].item() == pytest.approx(0.7 * math.sqrt(2.0), abs=1e-5)
    assert rays[0, 0, 7].item() == pytest.approx(0.3 * math.sqrt(2.0), abs=1e-5)


def reference_ray_distances(sim: CorridorFormationSim) -> torch.Tensor:
    """The ray cast written out on ``[B, n, R, S]`` broadcasts, from the walls alone."""
    u = sim._ray_dirs[None, None, :, None]  # [1, 1, R, 1, 2]
    a = sim.corridor.walls[:, None, None, :, 0]  # [B, 1, 1, S, 2]
    e = sim.corridor.walls[:, None, None, :, 1] - a
    rel = a - sim.pos[:, :, None, None]
    denom = u[..., 0] * e[..., 1] - u[..., 1] * e[..., 0]
    safe = torch.where(denom.abs() > 1e-9, denom, torch.full_like(denom, 1e-9))
    t = (rel[..., 0] * e[..., 1] - rel[..., 1] * e[..., 0]) / safe
    s = (rel[..., 0] * u[..., 1] - rel[..., 1] * u[..., 0]) / safe
    hit = (denom.abs() > 1e-9) & (t >= 0) & (s >= 0) & (s <= 1)
    t = torch.where(hit, t, torch.full_like(t, sim.cfg.ray_range))
    return t.min(dim=-1).values.clamp(max=sim.cfg.ray_range)


@pytest.mark.parametrize("corridor", ["narrowing", "random"])
def test_ray_distances_are_the_broadcast_cast_bit_for_bit(corridor) -> None:
    """The cached wall terms follow the walls through partial resets (random corridors are
    redrawn there), and the buffered cast gives the very floats of the plain one."""
    sim = CorridorFormationSim(6, 4, "wedge", corridor, seed=3, n_rays=8, features=("rays",))
    gen = torch.Generator().manual_seed(0)
    for k in range(30):
        sim.step(2 * torch.rand(6, 4, 2, generator=gen) - 1)
        if k % 7 == 3:
            sim.reset(torch.rand(6, generator=gen) < 0.5)
        expected = reference_ray_distances(sim)
        assert torch.equal(sim.ray_distances(), expected), k
        assert torch.equal(sim.observation(), expected)


def test_partial_reset_through_the_reset_key() -> None:
    env = CorridorFormationEnv(3, 4, "wedge", "narrowing", seed=0)
    state = env.rollout(4, towards_goal)[:, -1]["next"].clone()  # as a collector holds it
    before = env.sim.pos.clone()
    assert env.sim.steps.tolist() == [4, 4, 4]
    torch.testing.assert_close(state["agents", "position"], before)
    state["_reset"] = torch.tensor([[True], [False], [True]])
    out = env.reset(state)
    assert env.sim.steps.tolist() == [0, 4, 0]
    torch.testing.assert_close(env.sim.pos[1], before[1])
    pos = out["agents", "position"]
    torch.testing.assert_close(pos[1], before[1])
    for i in (0, 2):
        assert not torch.allclose(pos[i], before[i])
        torch.testing.assert_close(pos[i] - pos[i].mean(0), env.sim.offsets, atol=1e-5, rtol=0)
        assert env.sim.vel[i].abs().sum().item() == 0.0


def test_rollout_truncates_every_max_steps_and_never_terminates() -> None:
    env = CorridorFormationEnv(2, 3, "line", "bridge", seed=0, max_steps=5)
    td = env.rollout(12, break_when_any_done=False)
    truncated = td["next", "truncated"].squeeze(-1)
    expected = [t in (4, 9) for t in range(12)]
    assert truncated.tolist() == [expected, expected]
    assert not td["next", "terminated"].any()
    assert torch.equal(td["next", "done"], td["next", "truncated"])
    assert env.sim.steps.tolist() == [2, 2]


def test_rollout_terminates_when_every_robot_is_at_its_goal() -> None:
    env = CorridorFormationEnv(2, 3, "line", "bridge", seed=0)
    td = env.reset()
    env.sim.pos = env.sim.goal.contiguous()
    td["agents", "action"] = torch.zeros(2, 3, 2)
    out = env.step(td)
    assert out["next", "terminated"].tolist() == [[True], [True]]
    assert out["next", "truncated"].tolist() == [[False], [False]]
    assert out["next", "agents", "info", "at_goal"].all()
    assert out["next", "agents", "info", "goal"].squeeze(-1).tolist() == [[1.0] * 3] * 2


def test_info_keys_and_shapes() -> None:
    env = CorridorFormationEnv(2, 4, "wedge", "narrowing", seed=0)
    td = env.rollout(6, towards_goal)
    info = td["next", "agents", "info"]
    assert set(info.keys()) == set(REWARD_TERMS) | set(FLAGS)
    for key in info.keys():
        assert info[key].shape == (2, 6, 4, 1), key
    for flag in FLAGS:
        assert info[flag].dtype == torch.bool
    weights = env.sim.cfg.reward.weights()
    weighted = sum(weights[k] * info[k] for k in REWARD_TERMS)
    torch.testing.assert_close(td["next", "agents", "reward"], weighted, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(info["wall_collision"], -info["wall_collision_event"].float())


def test_step_matches_the_simulator() -> None:
    env = CorridorFormationEnv(2, 4, "circle", "curved", seed=0)
    td = env.rand_action(env.reset())
    out = env.step(td)["next"]
    sim = env.sim
    torch.testing.assert_close(out["agents", "reward"].squeeze(-1), sim.reward)
    for k, term in sim.reward_terms.items():
        torch.testing.assert_close(out["agents", "info", k].squeeze(-1), term)
    assert torch.equal(
        out["agents", "info", "robot_collision_event"].squeeze(-1), sim.robot_collision
    )
    assert torch.equal(
        out["agents", "info", "wall_collision_event"].squeeze(-1), sim.wall_collision
    )
    assert torch.equal(out["agents", "info", "at_goal"].squeeze(-1), sim.reached)
    torch.testing.assert_close(out["agents", "position"], sim.pos)
    torch.testing.assert_close(out["agents", "observation"], sim.observation())


def test_set_seed_is_repeatable() -> None:
    def run(construct_seed: int, seed: int) -> TensorDict:
        env = CorridorFormationEnv(2, 3, "wedge", "random", seed=construct_seed)
        env.set_seed(seed)
        return env.rollout(5, towards_goal)

    a, b, c = run(0, 11), run(99, 11), run(0, 12)
    for key in (
        ("agents", "position"),
        ("next", "agents", "position"),
        ("next", "agents", "reward"),
    ):
        assert torch.equal(a[key], b[key])
    assert not torch.allclose(a["agents", "position"][:, 0], c["agents", "position"][:, 0])


def test_rand_action_shape_and_bounds() -> None:
    env = CorridorFormationEnv(3, 4, "line", "narrowing", seed=0, v_max=0.7)
    action = env.rand_action()["agents", "action"]
    assert action.shape == (3, 4, 2)
    assert action.abs().max() <= 0.7
    assert env.action_spec["agents", "action"].space.high.max().item() == pytest.approx(0.7)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"foo": 1}, "foo"),
        ({"formation": "hexagon"}, "hexagon"),
        ({"corridor": "maze"}, "maze"),
        ({"features": "bogus"}, "bogus"),
        ({"reward": {"alpha": 2.0}}, "alpha"),
        ({"max_steps": 0}, "max_steps"),
    ],
)
def test_bad_options_raise(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        CorridorFormationEnv(1, 3, **kwargs)


def test_reset_does_not_rewrite_earlier_steps() -> None:
    env = CorridorFormationEnv(2, 3, "wedge", "narrowing", seed=0)
    td = env.reset()
    first_obs = td["agents", "observation"]
    td["agents", "action"] = torch.tensor([0.0, 1.0]).expand(2, 3, 2).contiguous()
    out = env.step(td)
    kept = {
        key: out[key]
        for key in (
            ("next", "agents", "position"),
            ("next", "agents", "observation"),
            ("next", "agents", "reward"),
            ("next", "agents", "info", "progress"),
            ("next", "agents", "info", "at_goal"),
        )
    }
    saved = {key: t.clone() for key, t in kept.items()}
    saved_first = first_obs.clone()
    env.reset()
    env.reset(TensorDict({"_reset": torch.tensor([[True], [False]])}, [2]))
    td = env.reset()
    td["agents", "action"] = -torch.ones(2, 3, 2)
    env.step(td)
    for key, t in kept.items():
        assert torch.equal(t, saved[key]), key
    assert torch.equal(first_obs, saved_first)


def test_rollout_records_the_actions_a_position_based_policy_chose() -> None:
    env = CorridorFormationEnv(2, 3, "line", "narrowing", seed=0)
    entry = torch.tensor([0.0, -1.5])

    def to_entry(td: TensorDict) -> TensorDict:
        return td.set(("agents", "action"), (entry - td["agents", "position"]).clamp(-1.0, 1.0))

    td = env.rollout(3, to_entry)
    chosen = (entry - td["agents", "position"]).clamp(-1.0, 1.0)
    torch.testing.assert_close(td["agents", "action"], chosen)


# ------------------------------------------------------------------------------------------
# several sims as one (CorridorFormationSim.concatenate)


def _state(sim) -> dict:
    return {
        "pos": sim.pos,
        "vel": sim.vel,
        "obs": sim.observation(),
        "reward": sim.reward,
        **{f"term/{k}": t for k, t in sim.reward_terms.items()},
        "reached": sim.reached,
        "hits": torch.stack([sim.robot_collision, sim.wall_collision], -1),
        "waypoint_in": sim.in_corridor(),
        "heading": sim.heading,
    }


@pytest.mark.parametrize("features", [None, ["velocity", "rays", "in_corridor", "blocked"]])
def test_concatenated_sims_step_like_their_parts_bit_for_bit(features) -> None:
    """A random, a curved, a bridge and a zigzag corridor (different vertex and wall counts:
    56, 60, 10 and 168 segments, wall-key widths 6, 6, 4 and 8), with the braking layer: every
    step of the concatenation is each part's, exactly, also after part of it is selected
    mid-episode; each sub-env keeps its own key width."""
    options = {"safety": "brake", "max_steps": 400}
    if features:
        options.update(features=features, n_rays=8)
    parts = [
        CorridorFormationSim(7, 4, "wedge", "random", seed=1, **options),
        CorridorFormationSim(5, 4, "wedge", "curved", seed=2, **options),
        CorridorFormationSim(3, 4, "wedge", "bridge", seed=3, **options),
        CorridorFormationSim(3, 4, "wedge", "zigzag", seed=4, **options),
    ]
    assert [int(s._walls.key_bits[0]) for s in parts] == [6, 6, 4, 8]
    both = CorridorFormationSim.concatenate(parts)
    assert both.num_envs == 18 and both.batch_exact
    assert both._walls.key_bits.tolist() == [6] * 12 + [4] * 3 + [8] * 3
    generator = torch.Generator().manual_seed(0)
    greedy = SCRIPTED["greedy"]()
    for step in range(220):
        actions = [
            greedy(s) + 0.1 * (2 * torch.rand(s.num_envs, 4, 2, generator=generator) - 1)
            for s in parts
        ]
        done = [s.step(a) for s, a in zip(parts, actions, strict=True)]
        got = both.step(torch.cat(actions))
        for k in range(3):
            assert torch.equal(torch.cat([d[k] for d in done]), got[k]), (step, k)
        mine = _state(both)
        for key, value in mine.items():
            assert torch.equal(torch.cat([_state(s)[key] for s in parts]), value), (step, key)
        if step == 80:  # the last three sub-envs of the random part and all the others
            keep = torch.arange(4, 18)
            both = both.select(keep)
            parts = [parts[0].select(torch.tensor([4, 5, 6])), *parts[1:]]
            assert both._walls.key_bits.tolist() == [6] * 8 + [4] * 3 + [8] * 3
    assert both.reached.any(), "the test meets goals, not only walls"
    both.reset()  # a reset keeps the corridors
    assert torch.equal(
        both.corridor.walls[:3, : parts[0].corridor.walls.shape[1]], parts[0].corridor.walls
    )


def test_concatenate_refuses_sims_that_differ() -> None:
    random = CorridorFormationSim(2, 3, "wedge", "random", seed=0)
    with pytest.raises(ValueError, match="team size"):
        CorridorFormationSim.concatenate(
            [random, CorridorFormationSim(2, 4, "wedge", "random", seed=0)]
        )
    with pytest.raises(ValueError, match="options"):
        CorridorFormationSim.concatenate(
            [random, CorridorFormationSim(2, 3, "wedge", "random", seed=0, safety="brake")]
        )
    with pytest.raises(ValueError, match="formation"):
        CorridorFormationSim.concatenate(
            [random, CorridorFormationSim(2, 3, "line", "random", seed=0)]
        )
    with pytest.raises(ValueError, match="index"):
        random.select(torch.tensor([2]))
    with pytest.raises(ValueError, match="at least one"):
        CorridorFormationSim.concatenate([])
    # differential drive turns with atan2, teammate sectors take bearings with it: their
    # vectorised and scalar lanes may round apart, so a batch is not bit-exact
    assert not CorridorFormationSim(
        1, 3, "wedge", "random", seed=0, drive="differential"
    ).batch_exact
    assert not CorridorFormationSim(
        1, 3, "wedge", "random", seed=0, features=["velocity", "teammate_sectors"], n_rays=8
    ).batch_exact
    env = CorridorFormationEnv.from_sim(random.select(torch.tensor([1])))
    assert env.batch_size == torch.Size([1]) and env.observe()["agents", "position"].shape == (
        1,
        3,
        2,
    )
    with pytest.raises(ValueError, match="CorridorFormationSim"):
        CorridorFormationEnv.from_sim(env)
