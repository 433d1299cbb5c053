"""Tests for the AFOR policy modules (`afor_trl.modules`), independent of the corridor env."""

from __future__ import annotations

import doctest

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.utils import check_env_specs
from torchrl.modules import MLP
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

import afor_trl.modules
from afor_trl.modules import (
    AGGREGATIONS,
    AFORMessagePassing,
    AFORTrunk,
    make_afor_actor_critic,
    radius_graph,
    single_pass_loss_networks,
)

N_AGENTS = 3
OBS_DIM = 6
ACTION_DIM = 2
# Small widths keep the file fast; the architecture is the same as with the defaults.
SMALL_TRUNK = {"encoder_cells": (16, 16, 16), "latent_dim": 16, "message_cells": 16}
SMALL = {**SMALL_TRUNK, "head_cells": 16}


class StubSwarmEnv(EnvBase):
    """A minimal multi-agent env, unrelated to the corridor one: robots drift toward goals.

    Observation per robot: ``[p, v, g − p]`` (6 features, positions in ``[..., :2]``), also
    exposed as ``("agents", "position")``; action: a velocity in ``[-1, 1]²``.
    """

    dt = 0.1

    def __init__(self, num_envs: int = 4, n_agents: int = N_AGENTS, seed: int = 0) -> None:
        super().__init__(batch_size=torch.Size([num_envs]))
        self.n_agents = n_agents
        group = (num_envs, n_agents)
        self.full_observation_spec = Composite(
            agents=Composite(
                observation=Unbounded((*group, OBS_DIM)),
                position=Unbounded((*group, 2)),
                shape=group,
            ),
            shape=(num_envs,),
        )
        self.full_action_spec = Composite(
            agents=Composite(action=Bounded(-1.0, 1.0, (*group, ACTION_DIM)), shape=group),
            shape=(num_envs,),
        )
        self.full_reward_spec = Composite(
            agents=Composite(reward=Unbounded((*group, 1)), shape=group), shape=(num_envs,)
        )
        flag = Categorical(2, (num_envs, 1), dtype=torch.bool)
        self.full_done_spec = Composite(
            done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=(num_envs,)
        )
        self._set_seed(seed)

    def _set_seed(self, seed: int | None) -> None:
        self.rng = torch.Generator().manual_seed(0 if seed is None else seed)

    def _output(self, velocity: torch.Tensor, reward: torch.Tensor | None) -> TensorDict:
        agents = {
            "observation": torch.cat([self.position, velocity, self.goal - self.position], -1),
            "position": self.position.clone(),
        }
        if reward is not None:
            agents["reward"] = reward
        not_done = torch.zeros((*self.batch_size, 1), dtype=torch.bool)
        return TensorDict(
            {
                # TorchRL 0.14 needs the group's batch size, agents dim included, spelled out.
                "agents": TensorDict(agents, batch_size=(*self.batch_size, self.n_agents)),
                "done": not_done,
                "terminated": not_done.clone(),
                "truncated": not_done.clone(),
            },
            batch_size=self.batch_size,
        )

    def _reset(self, tensordict: TensorDict | None = None) -> TensorDict:
        shape = (*self.batch_size, self.n_agents, 2)
        self.position = 2 * torch.rand(shape, generator=self.rng) - 1
        self.goal = 2 * torch.rand(shape, generator=self.rng) - 1
        return self._output(torch.zeros(shape), reward=None)

    def _step(self, tensordict: TensorDict) -> TensorDict:
        velocity = tensordict["agents", "action"]
        self.position = self.position + self.dt * velocity
        reward = -(self.goal - self.position).norm(dim=-1, keepdim=True)
        return self._output(velocity, reward)


def make_specs(n_agents: int = N_AGENTS, position: bool = True) -> Composite:
    agents = {
        "observation": Unbounded((n_agents, OBS_DIM)),
        "action": Bounded(-1.0, 1.0, (n_agents, ACTION_DIM)),
    }
    if position:
        agents["position"] = Unbounded((n_agents, 2))
    return Composite(agents=Composite(agents, shape=(n_agents,)))


def random_observation(batch: tuple[int, ...], n_agents: int = N_AGENTS) -> TensorDict:
    """Observations whose first two features are the positions, as in the stub env."""
    observation = torch.randn(*batch, n_agents, OBS_DIM)
    agents = TensorDict(
        {"observation": observation, "position": observation[..., :2].clone()},
        batch_size=(*batch, n_agents),
    )
    return TensorDict({"agents": agents}, batch_size=batch)


def fake_rollout(actor, batch: int = 2, steps: int = 4) -> TensorDict:
    """A [batch, steps] multi-agent rollout with group-level reward/done, as MAPPO stores it."""
    data = random_observation((batch, steps))
    with torch.no_grad():
        actor(data)
    group = (batch, steps, N_AGENTS, 1)
    terminated = torch.zeros(group, dtype=torch.bool)
    terminated[:, -1] = True
    nxt = random_observation((batch, steps))
    nxt["agents", "reward"] = torch.randn(group)
    nxt["agents", "done"] = terminated.clone()
    nxt["agents", "terminated"] = terminated
    data["next"] = nxt
    return data


def group_keys(module) -> None:
    """Point a GAE or PPO loss at the per-agent reward, done and value entries."""
    module.set_keys(
        reward=("agents", "reward"),
        done=("agents", "done"),
        terminated=("agents", "terminated"),
        value=("agents", "state_value"),
    )


def trunk_of(network) -> AFORTrunk:
    """The AFORTrunk of an actor or a critic of make_afor_actor_critic."""
    return next(m for m in network.modules() if isinstance(m, AFORTrunk))


def head_of(network) -> torch.nn.Module:
    """The MLP head (φ or the value head) of an actor or a critic of make_afor_actor_critic."""
    mlps = [m for m in network.modules() if isinstance(m, MLP)]
    return mlps[-1]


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
        assert trunk(observation).shape == (*batch, n_agents, SMALL["latent_dim"])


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


def test_layers_follow_the_paper():
    actor, critic = make_afor_actor_critic(make_specs(), comm_radius=1.0, **SMALL)
    trunk = trunk_of(actor)
    # z_i = MLP(s_i): four linear layers, each followed by ReLU.
    assert [type(layer) for layer in trunk.encoder] == [torch.nn.Linear, torch.nn.ReLU] * 4
    assert trunk.encoder[0].in_features == OBS_DIM
    # W^h is a weight matrix, without bias.
    assert trunk.message_passing.weight.bias is None
    # φ and the value head: two linear layers with a ReLU between them.
    policy_mlp, value_mlp = head_of(actor), head_of(critic)
    for head, out_features in ((policy_mlp, 2 * ACTION_DIM), (value_mlp, 1)):
        assert [type(layer) for layer in head] == [torch.nn.Linear, torch.nn.ReLU, torch.nn.Linear]
        assert head[-1].out_features == out_features


def test_critic_widths_are_its_own_and_default_to_the_actors():
    widths = {"critic_encoder_cells": (8, 12), "critic_latent_dim": 10, "critic_head_cells": 6}
    actor, critic = make_afor_actor_critic(make_specs(), comm_radius=1.0, **SMALL, **widths)
    actor_trunk, critic_trunk = trunk_of(actor), trunk_of(critic)
    linears = [m for m in critic_trunk.encoder if isinstance(m, torch.nn.Linear)]
    assert [m.out_features for m in linears] == [8, 12, 10]
    assert critic_trunk.message_passing.weight.weight.shape == (10, 10)
    assert [m.out_features for m in head_of(critic) if isinstance(m, torch.nn.Linear)] == [6, 1]
    # The actor keeps its widths.
    assert [m.out_features for m in actor_trunk.encoder if isinstance(m, torch.nn.Linear)] == [
        16,
        16,
        16,
        16,
    ]
    td = critic(actor(random_observation((4,))))
    assert td["agents", "state_value"].shape == (4, N_AGENTS, 1)
    # None: the actor's widths.
    _, same = make_afor_actor_critic(make_specs(), comm_radius=1.0, **SMALL)
    assert [p.shape for p in same.parameters()] == [p.shape for p in actor_trunk.parameters()] + [
        torch.Size([16, 16]),
        torch.Size([16]),
        torch.Size([1, 16]),
        torch.Size([1]),
    ]
    # A shared trunk: only the value head may have its own width.
    actor, critic = make_afor_actor_critic(
        make_specs(), comm_radius=1.0, shared_trunk=True, critic_head_cells=6, **SMALL
    )
    assert trunk_of(critic) is trunk_of(actor)
    assert head_of(critic)[0].out_features == 6


@pytest.mark.parametrize("aggregation", AGGREGATIONS)
def test_state_dicts_of_the_earlier_sequence_layout_load(aggregation):
    """Checkpoints of format 1 hold the separate-trunk networks as TensorDictSequential(trunk,
    head); their keys load into the one-module networks, parameters in the same order."""
    torch.manual_seed(0)
    actor, critic = make_afor_actor_critic(
        make_specs(), comm_radius=1.0, aggregation=aggregation, **SMALL
    )
    # The keys afor_trl wrote before AFORNetwork, for the actor and for the critic.
    layouts = {
        "actor": (
            actor,
            {
                "module.0.module.trunk.": "module.0.module.0.module.",
                "module.0.module.head.": "module.0.module.1.module.",
            },
        ),
        "critic": (
            critic,
            {"module.trunk.": "module.0.module.", "module.head.": "module.1.module."},
        ),
    }
    old_states = {}
    for name, (network, renames) in layouts.items():
        state = network.state_dict()
        old = {}
        for key, value in state.items():
            prefix = next(p for p in renames if key.startswith(p))
            old[renames[prefix] + key[len(prefix) :]] = value
        assert len(old) == len(state)
        old_states[name] = old
    assert "module.0.module.0.module.encoder.0.weight" in old_states["actor"]
    assert "module.0.module.1.module.0.2.bias" in old_states["actor"]
    assert "module.0.module.message_passing.weight.weight" in old_states["critic"]
    assert "module.1.module.2.bias" in old_states["critic"]

    torch.manual_seed(1)
    fresh_actor, fresh_critic = make_afor_actor_critic(
        make_specs(), comm_radius=1.0, aggregation=aggregation, **SMALL
    )
    fresh_actor.load_state_dict(old_states["actor"])  # strict: every key placed
    fresh_critic.load_state_dict(old_states["critic"])
    for fresh, network in ((fresh_actor, actor), (fresh_critic, critic)):
        for loaded, saved in zip(fresh.parameters(), network.parameters(), strict=True):
            torch.testing.assert_close(loaded, saved, rtol=0, atol=0)
    td = random_observation((4,))
    torch.testing.assert_close(
        fresh_critic(td.clone())["agents", "state_value"],
        critic(td.clone())["agents", "state_value"],
    )


# --- builder on a stub env -------------------------------------------------------------------


@pytest.mark.parametrize("shared_trunk", [False, True])
@pytest.mark.parametrize("aggregation", AGGREGATIONS)
def test_builder_on_a_stub_multi_agent_env(shared_trunk, aggregation):
    env = StubSwarmEnv(num_envs=4)
    check_env_specs(env)
    actor, critic = make_afor_actor_critic(
        env,
        comm_radius=1.0,
        position_slice=slice(0, 2),
        aggregation=aggregation,
        shared_trunk=shared_trunk,
        **SMALL,
    )
    td = actor(env.reset())
    action = td["agents", "action"]
    assert action.shape == (4, N_AGENTS, ACTION_DIM)
    assert action.abs().max() <= 1.0
    assert td["agents", "action_log_prob"].shape == (4, N_AGENTS)
    assert torch.isfinite(td["agents", "action_log_prob"]).all()
    assert critic(td)["agents", "state_value"].shape == (4, N_AGENTS, 1)

    rollout = env.rollout(5, actor)
    assert rollout.batch_size == (4, 5)
    # The embeddings are internal: a rollout stores only what PPO needs.
    assert set(rollout["agents"].keys()) == {
        "observation",
        "position",
        "action",
        "action_log_prob",
        "loc",
        "scale",
    }
    assert rollout["next", "agents", "reward"].shape == (4, 5, N_AGENTS, 1)
    # The env moved each robot by dt × the sampled action.
    displacement = rollout["next", "agents", "position"] - rollout["agents", "position"]
    torch.testing.assert_close(displacement, env.dt * rollout["agents", "action"])


def test_position_key_and_position_slice_give_the_same_policy():
    env = StubSwarmEnv(num_envs=3)
    torch.manual_seed(3)
    from_key, _ = make_afor_actor_critic(env, comm_radius=1.0, **SMALL)
    torch.manual_seed(3)
    from_slice, _ = make_afor_actor_critic(
        env, comm_radius=1.0, position_slice=slice(0, 2), **SMALL
    )
    assert from_key.in_keys == [("agents", "observation"), ("agents", "position")]
    assert from_slice.in_keys == [("agents", "observation")]
    td = env.reset()
    torch.testing.assert_close(
        from_key(td.clone())["agents", "loc"], from_slice(td)["agents", "loc"]
    )


@pytest.mark.parametrize("shared_trunk", [False, True])
def test_clip_ppo_loss_holds_each_parameter_once(shared_trunk):
    actor, critic = make_afor_actor_critic(
        make_specs(), comm_radius=1.0, shared_trunk=shared_trunk, **SMALL
    )
    trunk = {id(p) for p in trunk_of(actor).parameters()}
    common = {id(p) for p in actor.parameters()} & {id(p) for p in critic.parameters()}
    assert common == (trunk if shared_trunk else set())
    unique = {id(p): p for p in [*actor.parameters(), *critic.parameters()]}
    loss_params = list(ClipPPOLoss(actor, critic).parameters())
    assert len(loss_params) == len(unique)
    assert {id(p) for p in loss_params} == set(unique)


# --- vmap, GAE and the PPO loss --------------------------------------------------------------


@pytest.mark.parametrize("aggregation", AGGREGATIONS)
def test_critic_under_vmap_matches_the_plain_call(aggregation):
    _, critic = make_afor_actor_critic(make_specs(), comm_radius=1.0, aggregation=aggregation)
    td = random_observation((2, 5))
    plain = critic(td.clone())["agents", "state_value"]
    vmapped = torch.vmap(critic, (0,))(td.clone())["agents", "state_value"]
    torch.testing.assert_close(vmapped, plain, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("shared_trunk", [False, True])
def test_gae_on_a_multi_agent_rollout_is_the_td_error_when_lambda_is_zero(shared_trunk):
    actor, critic = make_afor_actor_critic(
        make_specs(), comm_radius=1.0, shared_trunk=shared_trunk, **SMALL
    )
    data = fake_rollout(actor)
    gamma = 0.9
    gae = GAE(gamma=gamma, lmbda=0.0, value_network=critic)  # runs the critic under vmap
    group_keys(gae)
    gae(data)
    with torch.no_grad():
        value = critic(data.clone())["agents", "state_value"]
        next_value = critic(data["next"].clone())["agents", "state_value"]
    nxt = data["next", "agents"]
    td_error = nxt["reward"] + gamma * next_value * (~nxt["terminated"]) - value
    assert data["advantage"].shape == (2, 4, N_AGENTS, 1)
    torch.testing.assert_close(data["advantage"], td_error, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(data["value_target"], td_error + value, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("shared_trunk", [False, True])
@pytest.mark.parametrize("aggregation", AGGREGATIONS)
def test_clip_ppo_loss_backward_reaches_every_trunk_parameter(shared_trunk, aggregation):
    torch.manual_seed(4)
    actor, critic = make_afor_actor_critic(
        make_specs(),
        comm_radius=2.0,
        aggregation=aggregation,
        shared_trunk=shared_trunk,
        **SMALL,
    )
    loss_module = ClipPPOLoss(actor, critic, entropy_coeff=0.01)
    group_keys(loss_module)
    data = fake_rollout(actor)
    with torch.no_grad():
        loss_module.value_estimator(data)
    losses = loss_module(data)
    total = losses["loss_objective"] + losses["loss_critic"] + losses["loss_entropy"]
    assert torch.isfinite(total)
    total.backward()
    trunks = [trunk_of(actor), trunk_of(critic)]
    for trunk in trunks:
        for name, param in trunk.named_parameters():
            assert param.grad is not None, name
            assert torch.isfinite(param.grad).all(), name
            assert param.grad.abs().sum() > 0, name


def test_separate_losses_keeps_the_value_loss_off_a_shared_trunk():
    torch.manual_seed(5)
    actor, critic = make_afor_actor_critic(
        make_specs(), comm_radius=2.0, shared_trunk=True, **SMALL
    )
    loss_module = ClipPPOLoss(actor, critic, separate_losses=True)
    group_keys(loss_module)
    data = fake_rollout(actor)
    with torch.no_grad():
        loss_module.value_estimator(data)
    loss_module(data)["loss_critic"].backward()
    trunk = trunk_of(actor)
    assert all(p.grad is None or not p.grad.any() for p in trunk.parameters())
    assert all(p.grad is not None and p.grad.any() for p in head_of(critic).parameters())


@pytest.mark.parametrize("aggregation", AGGREGATIONS)
def test_single_pass_loss_networks_give_the_two_pass_losses_and_gradients(aggregation):
    torch.manual_seed(6)
    actor, critic = make_afor_actor_critic(
        make_specs(), comm_radius=2.0, aggregation=aggregation, shared_trunk=True, **SMALL
    )
    data = fake_rollout(actor)
    gae = GAE(gamma=0.9, lmbda=0.95, value_network=critic)
    group_keys(gae)
    with torch.no_grad():
        gae(data)
    two_pass = ClipPPOLoss(actor, critic, entropy_coeff=0.01)
    single_pass = ClipPPOLoss(*single_pass_loss_networks(actor, critic), entropy_coeff=0.01)
    results = []
    for loss_module in (two_pass, single_pass):
        group_keys(loss_module)
        params = list(loss_module.parameters())
        torch.manual_seed(7)  # the same Monte-Carlo entropy sample
        losses = loss_module(data.clone())
        total = losses["loss_objective"] + losses["loss_critic"] + losses["loss_entropy"]
        grads = torch.autograd.grad(total, params, allow_unused=True)
        results.append((losses, {id(p): g for p, g in zip(params, grads, strict=True)}))
    (losses_2, grads_2), (losses_1, grads_1) = results
    for key in ("loss_objective", "loss_critic", "loss_entropy"):
        torch.testing.assert_close(losses_1[key], losses_2[key])
    assert set(grads_1) == set(grads_2)  # the same parameters, none copied
    for pid, grad in grads_2.items():
        torch.testing.assert_close(grads_1[pid], grad)
    # The value loss alone reaches the trunk through the single pass.
    trunk = trunk_of(actor)
    value_grads = torch.autograd.grad(
        single_pass(data.clone())["loss_critic"], list(trunk.parameters())
    )
    assert all(g.abs().sum() > 0 for g in value_grads)


def test_single_pass_loss_networks_need_a_shared_trunk():
    actor, critic = make_afor_actor_critic(make_specs(), comm_radius=1.0, **SMALL)
    with pytest.raises(ValueError, match="do not share their trunk"):
        single_pass_loss_networks(actor, critic)


# --- errors and documentation ----------------------------------------------------------------


@pytest.mark.parametrize("radius", [0.0, -1.0, float("nan")])
def test_non_positive_radius_is_refused(radius):
    with pytest.raises(ValueError, match=f"comm_radius must be > 0.*got {radius}"):
        make_afor_actor_critic(make_specs(), comm_radius=radius)
    with pytest.raises(ValueError, match="comm_radius"):
        radius_graph(torch.zeros(3, 2), radius)


@pytest.mark.parametrize(
    ("specs", "kwargs", "message"),
    [
        (make_specs(), {"aggregation": "mean"}, "aggregation must be one of .*'mean'"),
        (make_specs(), {"observation_key": ("agents", "obs")}, r"'agents', 'obs'.*not in"),
        (make_specs(position=False), {}, r"position key \('agents', 'position'\) is not in"),
        (make_specs(), {"action_key": "action"}, "action key 'action' is not in"),
        (make_specs(), {"position_slice": slice(5, 7)}, r"slice\(5, 7, None\) selects 1 of"),
        (make_specs(), {"position_slice": slice(0, 3)}, r"slice\(0, 3, None\) selects 3 of"),
        (make_specs(), {"critic_latent_dim": 0}, r"critic_latent_dim must be positive.*\[0\]"),
        (make_specs(), {"critic_encoder_cells": ()}, r"critic_encoder_cells must be positive"),
        (make_specs(), {"head_cells": -2}, r"head_cells must be positive.*\[-2\]"),
        (
            make_specs(),
            {"shared_trunk": True, "critic_latent_dim": 8},
            "shared_trunk=True.*critic_latent_dim must be None",
        ),
    ],
)
def test_bad_arguments_are_refused_with_the_bad_value(specs, kwargs, message):
    with pytest.raises(ValueError, match=message):
        make_afor_actor_critic(specs, comm_radius=1.0, **kwargs)


def test_bad_specs_are_refused_with_the_bad_value():
    specs = make_specs()
    specs["agents", "position"] = Unbounded((N_AGENTS, 3))
    with pytest.raises(ValueError, match="has 3 features per robot; expected 2"):
        make_afor_actor_critic(specs, comm_radius=1.0)
    specs = make_specs(position=False)
    specs["agents", "action"] = Unbounded((N_AGENTS, ACTION_DIM))
    with pytest.raises(ValueError, match="is UnboundedContinuous; TanhNormal needs a Bounded"):
        make_afor_actor_critic(specs, comm_radius=1.0, position_slice=slice(0, 2))
    specs = Composite(
        observation=Unbounded((N_AGENTS, OBS_DIM)), action=Bounded(-1.0, 1.0, (4, ACTION_DIM))
    )
    with pytest.raises(ValueError, match="action spec 'action' is for 4 agents, .* for 3"):
        make_afor_actor_critic(
            specs,
            comm_radius=1.0,
            observation_key="observation",
            action_key="action",
            position_slice=slice(0, 2),
        )
    specs = Composite(observation=Unbounded((OBS_DIM,)), action=Bounded(-1.0, 1.0, (2,)))
    with pytest.raises(ValueError, match=r"shape \(6,\); expected \[..., n_agents, F\]"):
        make_afor_actor_critic(specs, comm_radius=1.0, observation_key="observation")
    with pytest.raises(TypeError, match="got dict"):
        make_afor_actor_critic({}, comm_radius=1.0)


def test_docstring_examples_run():
    result = doctest.testmod(afor_trl.modules)
    assert result.attempted > 0
    assert result.failed == 0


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
