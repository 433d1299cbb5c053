"""``python -m afor_trl.train task=vmas/<scenario>``: this project's PPO loop on VMAS scenarios
(afor_trl.vmas_task): the config's checks, the returns, and tiny runs of both models, resumed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from test_train import read_metrics

from afor_trl import vmas_task
from afor_trl.config import ConfigError, compose_config, validate
from afor_trl.ppo import ppo_update
from afor_trl.train import train
from afor_trl.vmas_task import episode_returns

pytest.importorskip("vmas")  # pip install vmas (or the dev / vmas extras)

# Tiny: 2 iterations of 400 frames (8 sub-envs × 50 steps), episodes of 25 steps.
TINY = [
    "task=vmas/navigation",
    "train=smoke",
    "task.max_steps=25",
    "task.scenario_kwargs.n_agents=3",
    "model.encoder_cells=[16,16]",
    "model.latent_dim=16",
    "model.head_cells=16",
    "task.mlp_cells=16",
]


def test_vmas_task_config() -> None:
    task = validate(compose_config(["task=vmas/navigation"])).task
    assert (task.scenario, task.model, task.position_slice) == ("navigation", "gnn", [0, 2])
    assert task.scenario_kwargs == {"n_agents": 5}
    assert validate(compose_config([])).task.name == "corridor"  # the default task


@pytest.mark.parametrize(
    ("override", "named"),
    [
        ("task.scenario=no_such_scenario", "scenario must be one of VMAS's scenarios"),
        ("task.model=cnn", "model must be one of ['gnn', 'mlp']"),
        ("task.max_steps=0", "max_steps must be an integer > 0"),
        ("task.position_slice=[0,3]", "position_slice must be [start, start + 2]"),
        ("task.name=gym/cartpole", "name must be 'corridor' or 'vmas/<scenario>'"),
    ],
)
def test_vmas_task_refuses_bad_values(override: str, named: str) -> None:
    with pytest.raises(ConfigError, match=r"invalid config task: ") as err:
        validate(compose_config(["task=vmas/navigation", override]))
    assert named in str(err.value)


def test_vmas_task_refuses_a_teacher() -> None:
    with pytest.raises(ConfigError, match="task=vmas/navigation has no teacher"):
        validate(compose_config(["task=vmas/navigation", "train=teacher"]))


def test_corridor_task_refuses_vmas_keys() -> None:
    with pytest.raises(ConfigError, match="model is for task=vmas/<scenario> only"):
        validate(compose_config(["task.model=mlp"]))


def test_unknown_scenario_kwarg_is_named(tmp_path: Path) -> None:
    cfg = compose_config([*TINY, "+task.scenario_kwargs.no_such_kwarg=1"])
    with pytest.raises(ConfigError, match="task.scenario_kwargs for navigation"):
        train(cfg, tmp_path)
    assert not (tmp_path / "checkpoint.pt").exists()


def test_episode_returns_stop_at_the_first_done() -> None:
    # 2 sub-envs × 4 steps × 2 agents: the first ends at step 1 (then a new episode begins),
    # the second never ends.
    reward = torch.tensor([[1.0, 2.0, 4.0, 8.0], [1.0, 1.0, 1.0, 1.0]])
    reward = reward[..., None, None].expand(2, 4, 2, 1).clone()
    reward[0, :, 1] += 1.0  # in the first, agent 1 gets one more per step: the mean is +0.5
    done = torch.tensor([[False, True, False, True], [False, False, False, False]])[..., None]
    rollout = TensorDict({"next": {"agents": {"reward": reward}, "done": done}}, batch_size=[2, 4])
    assert episode_returns(rollout).tolist() == [1.5 + 2.5, 4 * 1.0]


@pytest.mark.parametrize("model", ["gnn", "mlp"])
def test_vmas_run_trains_tests_and_resumes(
    tmp_path: Path, model: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    overrides = [*TINY, f"task.model={model}", "train.total_frames=1200"]  # 3 iterations
    # The first attempt stops in the third iteration's update, after the second's checkpoint.
    updates = []

    def stopped_in_third(*args, **kwargs):
        updates.append(1)
        if len(updates) == 3:
            raise KeyboardInterrupt
        return ppo_update(*args, **kwargs)

    monkeypatch.setattr(vmas_task, "ppo_update", stopped_in_third)
    with pytest.raises(KeyboardInterrupt):
        train(compose_config(overrides), tmp_path)
    assert [int(r["iteration"]) for r in read_metrics(tmp_path)] == [1, 2]
    assert not (tmp_path / "test_metrics.json").exists()
    monkeypatch.undo()

    # The same command continues the run directory's checkpoint (resume=auto).
    train(compose_config(overrides), tmp_path)
    rows = read_metrics(tmp_path)
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3]
    assert int(rows[-1]["frames"]) == 1200
    assert all(r["eval/episode_return"] not in ("", "nan") for r in rows)  # eval_every=1
    assert all(r["eval/sr"] == "" for r in rows)  # the corridor's columns stay empty
    for name in ("checkpoint.pt", "best_checkpoint.pt", "learning_curve.png"):
        assert (tmp_path / name).is_file()
    test = json.loads((tmp_path / "test_metrics.json").read_text())
    assert (test["task"], test["model"], test["episodes"]) == ("vmas/navigation", model, 4)
    assert len(test["returns"]) == 4
    low, high = test["return_ci95"]
    assert low <= test["return"] <= high


def test_vmas_resume_refuses_another_model(tmp_path: Path) -> None:
    train(compose_config([*TINY, "train.test_episodes=0"]), tmp_path)
    with pytest.raises(ConfigError, match="task.model: checkpoint 'gnn', this run 'mlp'"):
        train(compose_config([*TINY, "task.model=mlp"]), tmp_path)


def test_corridor_tools_refuse_a_vmas_policy(tmp_path: Path) -> None:
    from afor_trl.evaluation import load_method
    from afor_trl.export import export_policy

    train(compose_config([*TINY, "train.test_episodes=0"]), tmp_path)
    policy = tmp_path / "best_checkpoint.pt"
    with pytest.raises(ConfigError, match="trained on task=vmas/navigation"):
        load_method([policy])
    with pytest.raises(ConfigError, match="trained on task=vmas/navigation"):
        export_policy(policy, tmp_path / "exported")
    assert not (tmp_path / "exported").exists()
