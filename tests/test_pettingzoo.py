"""The PettingZoo view: API compliance, spaces, seeding, episode ends, infos, rendering, errors."""

import warnings

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from afor_trl.pettingzoo_env import pettingzoo_env
from envs import REWARD_TERMS, RewardConfig

FLAGS = ("robot_collision_event", "wall_collision_event", "at_goal")


def goal_seeking(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Full speed at each robot's goal; ``goal_relative`` leads the default feature set."""
    return {a: np.clip(4.0 * o[:2], -1.0, 1.0) for a, o in obs.items()}


@pytest.mark.parametrize(
    ("formation", "corridor"), [("wedge", "narrowing"), ("circle", "bridge"), ("line", "random")]
)
def test_parallel_api(formation: str, corridor: str) -> None:
    # max_steps below num_cycles, so the API test also sees the episode end.
    env = pettingzoo_env(n_robots=4, formation=formation, corridor=corridor, seed=0, max_steps=12)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # PettingZoo reports API slips as warnings
        parallel_api_test(env, num_cycles=20)


def test_agents_and_spaces() -> None:
    env = pettingzoo_env(n_robots=3, formation="line", seed=0, v_max=0.8)
    assert env.possible_agents == ["robot_0", "robot_1", "robot_2"]
    assert env.agents == []  # until reset
    obs, infos = env.reset(seed=0)
    assert env.agents == env.possible_agents
    assert set(obs) == set(infos) == set(env.possible_agents)
    for a in env.agents:
        box = env.observation_space(a)
        assert box is env.observation_space(a)
        assert box.shape == (env.sim.obs_dim,) and box.dtype == np.float32
        assert box.contains(obs[a])
        act = env.action_space(a)
        assert act is env.action_space(a)
        assert act.shape == (2,) and act.dtype == np.float32
        np.testing.assert_allclose(act.low, [-0.8, -0.8])
        np.testing.assert_allclose(act.high, [0.8, 0.8])
    assert env.metadata == {
        "name": "afor_corridor_v0",
        "render_modes": ["rgb_array"],
        "is_parallelizable": True,
    }


def _episode(env, seed: int, n_steps: int = 8) -> list[np.ndarray]:
    """Observations ``[n, F]`` after reset and after each of ``n_steps`` fixed random actions."""
    rng = np.random.default_rng(123)
    obs, _ = env.reset(seed=seed)
    out = [np.stack([obs[a] for a in env.possible_agents])]
    for _ in range(n_steps):
        actions = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
        obs, *_ = env.step(actions)
        out.append(np.stack([obs[a] for a in env.possible_agents]))
    return out


@pytest.mark.parametrize("corridor", ["narrowing", "random"])
def test_reset_seed_repeats_episodes(corridor: str) -> None:
    a = pettingzoo_env(formation="wedge", corridor=corridor, seed=1)
    b = pettingzoo_env(formation="wedge", corridor=corridor, seed=2)
    first = _episode(a, seed=7)
    for x, y in zip(first, _episode(b, seed=7), strict=True):
        np.testing.assert_array_equal(x, y)
    # The same env, reseeded after an episode, repeats it too.
    for x, y in zip(first, _episode(a, seed=7), strict=True):
        np.testing.assert_array_equal(x, y)
    # A different seed draws a different start jitter.
    assert not np.array_equal(first[0], _episode(a, seed=8)[0])


def test_truncation_at_max_steps_ends_every_agent() -> None:
    env = pettingzoo_env(n_robots=3, seed=0, max_steps=5)
    env.reset(seed=0)
    still = {a: np.zeros(2, np.float32) for a in env.possible_agents}
    for _ in range(4):
        _, _, terminations, truncations, _ = env.step(still)
        assert not any(terminations.values()) and not any(truncations.values())
        assert env.agents == env.possible_agents
    _, rewards, terminations, truncations, infos = env.step(still)
    assert set(rewards) == set(terminations) == set(truncations) == set(env.possible_agents)
    assert all(truncations.values()) and not any(terminations.values())
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step(still)
    env.reset()
    assert env.agents == env.possible_agents


def test_termination_when_every_robot_reaches_its_goal() -> None:
    # Two robots side by side (0.5 m apart) fit the narrowest part (1.1 m) driving straight.
    env = pettingzoo_env(n_robots=2, formation="line", corridor="narrowing", seed=0)
    obs, _ = env.reset(seed=0)
    bonuses = dict.fromkeys(env.possible_agents, 0.0)
    for _ in range(env.sim.cfg.max_steps):
        obs, _, terminations, truncations, infos = env.step(goal_seeking(obs))
        for a in bonuses:
            bonuses[a] += infos[a]["goal"]
        if not env.agents:
            break
    assert all(terminations.values()) and not any(truncations.values())
    assert all(infos[a]["at_goal"] for a in env.possible_agents)
    assert bonuses == dict.fromkeys(env.possible_agents, 1.0)  # the goal bonus comes once


def test_rewards_and_infos_match_the_simulator() -> None:
    env = pettingzoo_env(n_robots=4, formation="wedge", seed=0)
    obs, infos = env.reset(seed=0)
    for a in env.agents:
        assert set(infos[a]) == {*REWARD_TERMS, *FLAGS}
        assert all(infos[a][k] == 0.0 for k in REWARD_TERMS)
    weights = RewardConfig().weights()
    for _ in range(5):
        obs, rewards, _, _, infos = env.step(goal_seeking(obs))
    sim_obs = env.sim.observation()[0].numpy()
    for i, a in enumerate(env.possible_agents):
        np.testing.assert_array_equal(obs[a], sim_obs[i])
        assert rewards[a] == pytest.approx(float(env.sim.reward[0, i]))
        assert rewards[a] == pytest.approx(sum(w * infos[a][k] for k, w in weights.items()))
        assert infos[a]["at_goal"] is bool(env.sim.reached[0, i])
        assert isinstance(infos[a]["robot_collision_event"], bool)


def test_rgb_render() -> None:
    env = pettingzoo_env(n_robots=3, seed=0, render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    frame = env.render()
    assert isinstance(frame, np.ndarray)
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[-1] == 3
    assert frame.std() > 0  # something is drawn
    for _ in range(10):
        obs, *_ = env.step(goal_seeking(obs))
    later = env.render()
    assert later.shape == frame.shape and not np.array_equal(later, frame)
    env.close()


def test_render_without_mode_warns_and_returns_none() -> None:
    env = pettingzoo_env(n_robots=2, formation="line", seed=0)
    env.reset()
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"render_mode": "human"}, "render_mode"),
        ({"num_envs": 2}, "single sub-env"),
        ({"max_step": 5}, "unknown scenario option"),
    ],
)
def test_bad_construction_raises(options: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        pettingzoo_env(n_robots=2, formation="line", **options)


@pytest.mark.parametrize(
    ("action", "match"),
    [
        (None, "no action"),
        (np.zeros(3), r"shape \(2,\)"),
        (np.zeros((1, 2)), r"shape \(2,\)"),
        (np.array([np.nan, 0.0]), "NaN"),
        (np.array([np.inf, 0.0]), "NaN or inf"),
        ("fast", "not numeric"),
    ],
)
def test_bad_actions_raise(action, match: str) -> None:
    env = pettingzoo_env(n_robots=2, formation="line", seed=0)
    env.reset(seed=0)
    actions = {"robot_0": np.zeros(2, np.float32)}
    if action is not None:
        actions["robot_1"] = action
    with pytest.raises(ValueError, match=match):
        env.step(actions)


def test_action_for_unknown_agent_raises() -> None:
    env = pettingzoo_env(n_robots=2, formation="line", seed=0)
    env.reset(seed=0)
    actions = {a: np.zeros(2, np.float32) for a in [*env.agents, "robot_9"]}
    with pytest.raises(ValueError, match="robot_9"):
        env.step(actions)


def test_step_before_reset_raises() -> None:
    env = pettingzoo_env(n_robots=2, formation="line", seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({a: np.zeros(2, np.float32) for a in env.possible_agents})
