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
    AFORTrunk,
    DeterministicActor,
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


def _deterministic(actor, td):
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    with set_exploration_type(ExplorationType.DETERMINISTIC):
        return actor(td.clone()).get(("agents", "action"))


@pytest.mark.parametrize(("shared_trunk", "mode"), [(False, "direct"), (True, "params")])
def test_deterministic_actor_writes_the_actors_deterministic_action_bit_for_bit(shared_trunk, mode):
    """The default actor's network is called directly, a shared trunk's actor through
    get_dist_params; on every batch after the first (which checks itself against the actor)
    the action is the actor's to the bit, and the actor's parameters may change between calls
    (a training run's validations)."""
    torch.manual_seed(0)
    actor, _ = make_afor_actor_critic(
        make_specs(), comm_radius=1.0, shared_trunk=shared_trunk, **SMALL
    )
    lean = DeterministicActor.wrap(actor)
    assert isinstance(lean, DeterministicActor) and DeterministicActor.wrap(lean) is lean
    with torch.no_grad():
        for _ in range(4):
            td = random_observation((5,))
            td["agents", "observation"] *= 3.0  # some locations saturate the tanh
            action = lean(td.clone()).get(("agents", "action"))
            assert torch.equal(action, _deterministic(actor, td))
            for p in actor.parameters():
                p.add_(0.1 * torch.randn_like(p))
    assert lean._mode == mode


def test_deterministic_actor_runs_the_actor_where_its_distribution_is_not_a_plain_tanh_normal():
    """A TanhNormal with ``tanh_loc`` (its location squashed first): no shortcut, the actor's
    own call every time."""
    torch.manual_seed(1)
    actor, _ = make_afor_actor_critic(make_specs(), comm_radius=1.0, **SMALL)
    actor.module[-1].distribution_kwargs["tanh_loc"] = True
    lean = DeterministicActor(actor)
    with torch.no_grad():
        for _ in range(2):
            td = random_observation((4,))
            action = lean(td.clone()).get(("agents", "action"))
            assert torch.equal(action, _deterministic(actor, td))
    assert lean._mode == "actor"
    assert DeterministicActor.wrap(lambda td: td).__class__.__name__ == "function"
