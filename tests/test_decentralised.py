"""Decentralised execution (``afor_trl.decentralised``): each robot on its own observation and
the messages it receives, for AFOR and DGNN alike."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from afor_trl.config import compose_config, validate
from afor_trl.decentralised import Communication, DecentralisedPolicy
from afor_trl.evaluate import EvaluateConfig
from afor_trl.evaluate import run as evaluate_run
from afor_trl.evaluation import load_method, make_env
from afor_trl.modules import AGGREGATIONS, AFORMessagePassing, make_afor_actor_critic, radius_graph

REPO = Path(__file__).resolve().parent.parent
POLICY = REPO / "checkpoints" / "no_layer" / "afor_wedge_n3-5-7-9_random_s0.pt"


@pytest.mark.parametrize("aggregation", AGGREGATIONS)
@pytest.mark.parametrize("normalize", [False, True])
def test_aggregating_what_was_received_is_the_message_passing(aggregation, normalize):
    torch.manual_seed(0)
    mp = AFORMessagePassing(
        8, comm_radius=1.0, aggregation=aggregation, normalize_by_degree=normalize, message_cells=16
    )
    z, p = torch.randn(4, 6, 8), 2 * torch.rand(4, 6, 2)
    torch.testing.assert_close(
        mp.aggregate(z, z, radius_graph(p, 1.0)), mp(z, p), atol=1e-5, rtol=1e-5
    )
    # What a robot received from j (z') enters as z'_j − z_i; an empty graph leaves W z_i alone.
    lonely = mp.aggregate(z, torch.randn(4, 6, 8), torch.zeros(4, 6, 6, dtype=torch.bool))
    isolated = mp(z, 100 * torch.arange(6.0).view(1, 6, 1).expand(4, 6, 2))
    torch.testing.assert_close(lonely, isolated, atol=1e-5, rtol=1e-5)


def rollout_actions(policy, env, steps=25):
    env.set_seed(3)
    td = env.reset()
    actions = []
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        for _ in range(steps):
            td = policy(td)
            actions.append(td["agents", "action"].clone())
            td, next_td = env.step_and_maybe_reset(td)
            td = next_td
    return torch.stack(actions)


@pytest.mark.parametrize("algo", ["afor", "dgnn"])
def test_a_perfect_radio_acts_as_the_centralised_actor(algo):
    config = validate(compose_config([f"algo={algo}", "n_robots=5", "corridor=narrowing"]))
    torch.manual_seed(1)
    env = make_env(config, 3, 0)
    actor, _ = make_afor_actor_critic(env, **dataclasses.asdict(config.model))
    central = rollout_actions(actor, env)
    local = rollout_actions(DecentralisedPolicy(actor, env), make_env(config, 3, 0))
    torch.testing.assert_close(local, central, atol=1e-5, rtol=1e-5)
    # A radio that loses everything: every robot alone, as if out of range of all.
    silent = rollout_actions(
        DecentralisedPolicy(actor, make_env(config, 3, 0), Communication(drop=1.0)),
        make_env(config, 3, 0),
        1,
    )
    alone = rollout_actions(
        DecentralisedPolicy(actor, make_env(config, 3, 0), Communication(comm_radius=1e-6)),
        make_env(config, 3, 0),
        1,
    )
    torch.testing.assert_close(silent, alone)
    assert not torch.allclose(silent, central[:1])


def test_late_messages_are_what_teammates_sent_earlier():
    method = load_method([POLICY])
    actor = method.actors[0]
    network = actor.module[0].module
    trunk, head = network.trunk, network.head

    def by_hand(now, sent, graph):
        h = trunk.message_passing.aggregate(
            trunk.encoder(now["observation"]), trunk.encoder(sent["observation"]), graph
        )
        return torch.tanh(head(h)[0])  # the action bounds are ±1

    env = make_env(method.config, 2, 0, n_robots=5, corridor="narrowing")
    late = DecentralisedPolicy(actor, env, Communication(delay=2))
    td = env.reset()
    seen, actions = [], []
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        for _ in range(5):
            seen.append(td["agents"].clone())
            actions.append(late(td)["agents", "action"].clone())
            td, next_td = env.step_and_maybe_reset(td)
            td = next_td
        # Steps 0 and 1: nothing sent in this episode has arrived yet, every robot is alone.
        nobody = torch.zeros(2, 5, 5, dtype=torch.bool)
        torch.testing.assert_close(
            actions[1], by_hand(seen[1], seen[1], nobody), atol=1e-5, rtol=1e-5
        )
        # Step 4: its own embedding now, the others' as sent at step 2, in range then.
        graph = radius_graph(seen[2]["position"], 2.0)
        torch.testing.assert_close(
            actions[4], by_hand(seen[4], seen[2], graph), atol=1e-5, rtol=1e-5
        )
        assert not torch.allclose(
            actions[4], by_hand(seen[4], seen[4], radius_graph(seen[4]["position"], 2.0))
        )


def test_communication_is_validated_and_reaches_the_evaluation(tmp_path):
    with pytest.raises(ValueError, match="drop must be a probability"):
        Communication(drop=1.5)
    with pytest.raises(ValueError, match="delay must be"):
        Communication(delay=-1)
    with pytest.raises(ValueError, match="need execution=decentralised"):
        EvaluateConfig(checkpoint=str(POLICY), message_drop=0.3)
    cfg = EvaluateConfig(
        checkpoint=str(POLICY),
        corridor="narrowing",
        n_robots=5,
        episodes=3,
        plots=False,
        execution="decentralised",
        comm_radius=1.0,
        message_drop=0.3,
        message_delay=1,
    )
    row = evaluate_run(cfg, tmp_path)
    assert row["condition"] == "decentralised, R=1 m, drop 0.3, delay 1 steps"
