"""Training with a teacher (``train.teacher``): the env labels each state with a scripted
controller's command, and the PPO steps add an imitation term that pulls the policy's
deterministic action towards it."""

from __future__ import annotations

import csv
import dataclasses

import pytest
import torch
from torchrl.envs.utils import step_mdp

from afor_trl.config import ConfigError, compose_config, validate
from afor_trl.env import TEACHER_KEY, CorridorFormationEnv
from afor_trl.evaluation import make_env, split_seed
from afor_trl.imitation import clone_teacher, imitation_loss, teacher_rollouts, teacher_weight
from afor_trl.modules import make_afor_actor_critic
from afor_trl.train import train
from envs import CorridorFormationSim
from envs.heuristics import Reference

SMOKE = ["train=smoke", "env.max_steps=50", "corridor=narrowing", "n_robots=5"]
SMALL_MODEL = ["model.encoder_cells=[32,32,32]", "model.latent_dim=32", "model.head_cells=32"]


def test_reference_asked_twice_in_a_step_repeats_its_command_and_keeps_its_course():
    """Asking again within a step (a teacher labelling a step, then the partial reset after
    it) changes nothing: the same commands, and the same episode as asking once."""
    runs = []
    for asks in (1, 2):
        sim = CorridorFormationSim(4, 5, "wedge", "random", safety="brake", seed=2)
        ref, actions = Reference(), []
        for _ in range(60):
            action = ref(sim)
            for _ in range(asks - 1):
                torch.testing.assert_close(ref(sim), action, rtol=0, atol=0)
            actions.append(action)
            sim.step(action)
        runs.append((torch.stack(actions), sim.pos.clone()))
    torch.testing.assert_close(runs[0][0], runs[1][0], rtol=0, atol=0)
    torch.testing.assert_close(runs[0][1], runs[1][1], rtol=0, atol=0)


def test_env_labels_each_state_with_the_teachers_command_across_partial_resets():
    """The env's label is what a Reference driving its own copy of the episode commands, step
    by step, through the auto-reset of finished sub-envs (short episodes force several)."""
    env = CorridorFormationEnv(
        num_envs=3,
        n_robots=4,
        formation="wedge",
        corridor="random",
        seed=5,
        max_steps=7,
        teacher="reference",
    )
    assert env.observation_spec[TEACHER_KEY].shape == (3, 4, 2)
    twin = CorridorFormationSim(3, 4, "wedge", "random", seed=5, max_steps=7)
    ref = Reference()
    td = env.reset()
    twin.reset()
    resets = 0
    for _ in range(20):
        torch.testing.assert_close(td[TEACHER_KEY], ref(twin), rtol=0, atol=0)
        action = torch.rand(3, 4, 2) - 0.5
        td["agents", "action"] = action
        _, td = env.step_and_maybe_reset(td)
        _, terminated, truncated = twin.step(action)
        done = terminated | truncated
        if bool(done.any()):
            resets += 1
            twin.reset(done)
        assert torch.equal(td["agents", "position"], twin.pos)
    assert resets >= 2
    # Without a teacher there is no label.
    plain = CorridorFormationEnv(num_envs=2, n_robots=3, seed=0)
    assert TEACHER_KEY not in plain.reset().keys(include_nested=True)


def test_env_refuses_an_unknown_teacher():
    with pytest.raises(ValueError, match="teacher must be one of"):
        CorridorFormationEnv(num_envs=1, n_robots=3, teacher="oracle")


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ("train.teacher=oracle", "teacher must be one of"),
        ("train.teacher_coef=-1", "teacher_coef must be"),
        ("train.teacher_until=0", "teacher_until must be in"),
        ("train.teacher_until=1.5", "teacher_until must be in"),
        ("train.teacher_frames=100", "teacher_frames=100 needs a teacher"),
        ("train.teacher_frames=-1", "teacher_frames must be"),
        ("train.teacher_epochs=0", "teacher_epochs must be > 0"),
    ],
)
def test_config_refuses_bad_teacher_values_naming_the_key(override, match):
    with pytest.raises(ConfigError, match=match):
        validate(compose_config([override]))


def test_teacher_weight_falls_linearly_to_zero_at_teacher_until():
    tc = validate(compose_config(["train.teacher=reference", "train.teacher_coef=2"])).train
    assert tc.iterations == 100
    assert teacher_weight(tc, 0) == teacher_weight(tc, 99) == 2.0  # constant without an end
    tc = dataclasses.replace(tc, teacher_until=0.5)
    assert [teacher_weight(tc, i) for i in (0, 25, 50, 80)] == [2.0, 1.0, 0.0, 0.0]
    assert teacher_weight(dataclasses.replace(tc, teacher=None), 0) == 0.0


def test_imitation_loss_is_zero_at_the_teacher_and_descends_towards_it():
    torch.manual_seed(0)
    env = CorridorFormationEnv(num_envs=4, n_robots=3, seed=0, teacher="reference")
    actor, _ = make_afor_actor_critic(env, comm_radius=2.0, latent_dim=16, head_cells=16)
    v_max = env.sim.cfg.v_max
    with torch.no_grad():
        batch = env.rollout(5, actor).reshape(-1)
    # At the policy's own deterministic action the loss is 0 ...
    own = batch.copy()
    with torch.no_grad():
        own[TEACHER_KEY] = actor.get_dist(own.copy()).deterministic_sample
    assert imitation_loss(actor, own, v_max).item() == pytest.approx(0.0, abs=1e-12)
    # ... elsewhere it is the mean squared gap in units of v_max, and gradient steps on it
    # bring the policy towards the teacher.
    first = imitation_loss(actor, batch, v_max)
    gap = own[TEACHER_KEY] - batch[TEACHER_KEY]
    torch.testing.assert_close(first, (gap / v_max).pow(2).sum(-1).mean())
    optimizer = torch.optim.Adam(actor.parameters(), lr=1e-2)
    for _ in range(30):
        loss = imitation_loss(actor, batch, v_max)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert imitation_loss(actor, batch, v_max).item() < 0.5 * first.item()
    with pytest.raises(KeyError, match="train.teacher"):
        imitation_loss(actor, batch.exclude(TEACHER_KEY), v_max)


def read_column(run_dir, name):
    with open(run_dir / "metrics.csv", newline="") as file:
        return [float(row[name]) for row in csv.DictReader(file)]


def test_a_run_with_a_teacher_logs_its_weighted_imitation_term(tmp_path):
    taught = tmp_path / "taught"
    train(compose_config([*SMOKE, "train.teacher=reference", "train.teacher_coef=3"]), taught)
    plain = tmp_path / "plain"
    train(compose_config([*SMOKE, "train.test_episodes=0"]), plain)
    assert all(v > 0 for v in read_column(taught, "loss/imitation"))
    assert read_column(plain, "loss/imitation") == [0.0, 0.0]


def test_step_mdp_carries_the_label_to_the_next_state():
    """The collector moves ``next`` to the root with step_mdp: the label of the state the next
    action is taken in is the one the step wrote."""
    env = CorridorFormationEnv(num_envs=2, n_robots=3, seed=1, teacher="reference")
    td = env.reset()
    td["agents", "action"] = torch.zeros(2, 3, 2)
    stepped = env.step(td)
    nxt = step_mdp(stepped)
    assert torch.equal(nxt[TEACHER_KEY], stepped[("next", *TEACHER_KEY)])


def test_teacher_rollouts_are_the_teachers_own_episodes_on_their_own_seeds():
    config = validate(
        compose_config(
            [
                "train.teacher=reference",
                "train.teacher_frames=100",
                "train.num_envs=8",
                "train.frames_per_batch=400",
                "train.minibatch_size=100",
                "n_robots=[3,5]",
            ]
        )
    )
    data = teacher_rollouts(config)
    # 100 team-steps over 2 tasks of 4 sub-envs: 13 steps each, 52 team-steps per task.
    assert [d.batch_size for d in data] == [torch.Size([52]), torch.Size([52])]
    assert [d["agents", "observation"].shape[1] for d in data] == [3, 5]
    # Driven by the reference with the layer (the executed config), from the teacher split.
    sim = make_env(config.executed(), 4, split_seed("teacher", config.seed, 0), n_robots=3).sim
    assert sim.cfg.safety == "brake"
    sim.reset()  # as env.reset() does
    ref = Reference()
    labels = []
    for _ in range(13):
        labels.append(ref(sim))
        sim.step(labels[-1])
    torch.testing.assert_close(data[0][TEACHER_KEY], torch.stack(labels).reshape(-1, 3, 2))


def test_cloning_fits_the_actor_to_the_teacher():
    config = validate(
        compose_config(
            [
                "train.teacher=reference",
                "train.teacher_frames=600",
                "train.teacher_epochs=8",
                "train.num_envs=12",
                "train.frames_per_batch=600",
                "train.minibatch_size=100",
                "n_robots=5",
                *SMALL_MODEL,
            ]
        )
    )
    torch.manual_seed(0)
    env = make_env(config, 2, 0, n_robots=5)  # the config's observation
    actor, _ = make_afor_actor_critic(env, **dataclasses.asdict(config.model))
    data = teacher_rollouts(config)
    losses = clone_teacher(actor, data, config.train, env.sim.cfg.v_max)
    assert len(losses) == 8
    assert losses[-1] < 0.5 * losses[0]
