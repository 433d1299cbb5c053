"""Tests for the training entry point (``afor_trl.train``): runs with tiny budgets."""

from __future__ import annotations

import csv
import dataclasses
import functools
import math
import os
import signal
from pathlib import Path

import pytest
import torch

import afor_trl.ppo
import afor_trl.train
from afor_trl.config import ConfigError, Schedule, TrainConfig, compose_config, validate
from afor_trl.env import CorridorFormationEnv
from afor_trl.modules import make_afor_actor_critic
from afor_trl.run_log import METRICS, RunLog
from afor_trl.selection import selection_score
from afor_trl.train import (
    add_advantages,
    eval_score,
    expand_done_to_agents,
    loss_inputs,
    make_env,
    make_loss_module,
    make_scheduler,
    train,
)

REPO = Path(__file__).resolve().parent.parent
# Two iterations of 400 frames (8 sub-envs × 50 steps), 2 epochs of 4 minibatches of 100.
# The authors' single task (the defaults train over team sizes on random corridors; those runs
# are tested in test_generalisation.py).
SMOKE = ["train=smoke", "env.max_steps=50", "corridor=narrowing", "n_robots=5"]
SMALL_MODEL = ["model.encoder_cells=[32,32,32]", "model.latent_dim=32", "model.head_cells=32"]


@functools.cache
def default_train_config() -> TrainConfig:
    """``conf/train/default.yaml``'s settings, the one place their defaults live."""
    return validate(compose_config([])).train


def train_config(**changes: object) -> TrainConfig:
    """The default PPO settings with ``changes``."""
    return dataclasses.replace(default_train_config(), **changes)


def read_metrics(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "metrics.csv", newline="") as file:
        return list(csv.DictReader(file))


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory) -> tuple[Path, dict[str, float]]:
    run_dir = tmp_path_factory.mktemp("smoke")
    return run_dir, train(compose_config(SMOKE), run_dir)


def test_smoke_run_writes_metrics_with_finite_losses(smoke_run):
    run_dir, last = smoke_run
    rows = read_metrics(run_dir)
    assert [int(r["iteration"]) for r in rows] == [1, 2]
    assert [int(r["frames"]) for r in rows] == [400, 800]
    assert list(rows[0]) == list(METRICS)
    for row in rows:
        for name in ("loss/objective", "loss/critic", "loss/entropy", "optim/grad_norm"):
            assert math.isfinite(float(row[name])), name
        assert 0.0 <= float(row["eval/sr"]) <= 1.0
        assert float(row["eval/formation_error"]) >= 0.0
        assert float(row["eval/episode_steps"]) == 50  # no team arrives in 50 steps
        # Every sub-env ends an episode at step 50, i.e. in each batch.
        assert int(row["train/episodes"]) == 8
    elapsed = [float(r["time/elapsed_s"]) for r in rows]
    assert 0 < elapsed[0] < elapsed[1]
    assert elapsed[1] >= sum(float(r["time/iteration_s"]) for r in rows)  # evaluations too
    # Linear schedule over two iterations: full LR, then half.
    assert [float(r["optim/lr"]) for r in rows] == pytest.approx([5e-4, 2.5e-4])
    assert last["iteration"] == 2 and last["loss/critic"] == pytest.approx(
        float(rows[-1]["loss/critic"])
    )
    assert (run_dir / "learning_curve.png").stat().st_size > 10_000


def test_smoke_run_keeps_the_best_evaluated_state(smoke_run):
    run_dir, _ = smoke_run
    rows = read_metrics(run_dir)
    tc = validate(compose_config(SMOKE)).train
    values = [{k: float(v) for k, v in r.items() if v} for r in rows]
    scores = [selection_score(r, tc.selection, tc.select_min_sr) for r in values]
    best_iteration = 1 + max(range(len(scores)), key=lambda i: (scores[i], -i))
    best = torch.load(run_dir / "best_checkpoint.pt", weights_only=True)
    assert best["iteration"] == best_iteration
    assert eval_score(best["history"][-1], tc) == pytest.approx(scores[best_iteration - 1])
    final = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    if best_iteration == final["iteration"]:
        assert all(torch.equal(best["actor"][k], v) for k, v in final["actor"].items())
    else:
        assert not all(torch.equal(best["actor"][k], v) for k, v in final["actor"].items())


def test_eval_score_follows_the_runs_selection_rule():
    def row(sr, team, error):
        return {"eval/sr": sr, "eval/team_success": team, "eval/formation_error": error}

    older = validate(compose_config([*SMOKE, "train.selection=sr"])).train
    assert eval_score(row(0.9, 0.0, 1.0), older) > eval_score(row(0.8, 1.0, 0.0), older)
    assert eval_score(row(0.9, 0.5, 1.0), older) > eval_score(row(0.9, 0.4, 0.0), older)
    assert eval_score(row(0.9, 0.5, 0.1), older) > eval_score(row(0.9, 0.5, 0.2), older)
    # The default ranks SR below the bar, the formation above it (test_selection.py).
    tc = validate(compose_config(SMOKE)).train
    assert tc.selection == "formation"
    assert eval_score(row(0.9, 0.0, 1.0), tc) > eval_score(row(0.8, 1.0, 0.0), tc)


def test_smoke_run_writes_a_loadable_checkpoint(smoke_run):
    run_dir, _ = smoke_run
    state = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    assert (state["iteration"], state["frames"]) == (2, 800)
    assert state["config"]["n_robots"] == 5 and state["config"]["train"]["schedule"] == "linear"
    assert len(state["history"]) == 2
    config = validate(compose_config(SMOKE))
    env = make_env(config, 2, seed=0)
    actor, critic = make_afor_actor_critic(env, **dataclasses.asdict(config.model))
    actor.load_state_dict(state["actor"])
    critic.load_state_dict(state["critic"])
    assert state["optimizer"]["state"]  # Adam moments after 16 updates
    assert state["scheduler"]["last_epoch"] == 2


@pytest.mark.parametrize(
    ("overrides", "diff"),
    [
        (["n_robots=3"], "n_robots: checkpoint 5, this run 3"),
        (["algo=bl"], "algo.reward.alpha: checkpoint 0.6666666666666666, this run 1.0"),
        (["env.features=paper"], "observation size: checkpoint 19, this run 7"),
    ],
)
def test_resume_from_another_setup_fails_before_training(smoke_run, tmp_path, overrides, diff):
    checkpoint = smoke_run[0] / "checkpoint.pt"
    with pytest.raises(ConfigError, match="cannot resume") as info:
        train(compose_config([*SMOKE, *overrides, f"resume={checkpoint}"]), tmp_path)
    assert diff in str(info.value)
    assert not (tmp_path / "metrics.csv").exists()


def test_resume_continues_exactly_as_if_never_stopped(tmp_path, monkeypatch):
    overrides = [*SMOKE, *SMALL_MODEL, "env.max_steps=30", "train.total_frames=1600"]
    overrides += ["train.eval_every=2", "train.checkpoint_every=10"]
    train(compose_config(overrides), tmp_path / "straight")
    handler = signal.getsignal(signal.SIGINT)  # SIG_IGN in a pytest-xdist worker

    # Ctrl-C during iteration 3: the run ends that iteration, saves it and stops.
    log = RunLog.log

    def interrupt_third(self, row):
        if row["iteration"] == 3:
            os.kill(os.getpid(), signal.SIGINT)
        log(self, row)

    monkeypatch.setattr(RunLog, "log", interrupt_third)
    with pytest.raises(KeyboardInterrupt):
        train(compose_config(overrides), tmp_path / "interrupted")
    monkeypatch.undo()
    interrupted = torch.load(tmp_path / "interrupted" / "checkpoint.pt", weights_only=True)
    assert interrupted["iteration"] == 3
    assert signal.getsignal(signal.SIGINT) is handler  # the run restored it

    checkpoint = tmp_path / "interrupted" / "checkpoint.pt"
    train(compose_config([*overrides, f"resume={checkpoint}"]), tmp_path / "resumed")

    straight = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=True)
    resumed = torch.load(tmp_path / "resumed" / "checkpoint.pt", weights_only=True)
    assert (resumed["iteration"], resumed["frames"]) == (4, 1600)
    for part in ("actor", "critic"):
        for name, value in straight[part].items():
            assert torch.equal(value, resumed[part][name]), f"{part}.{name}"

    def untimed(rows):
        return [{k: v for k, v in r.items() if not k.startswith("time/")} for r in rows]

    rows = untimed(read_metrics(tmp_path / "resumed"))
    assert rows == untimed(read_metrics(tmp_path / "straight"))
    assert rows[1]["eval/sr"] != "" and rows[2]["eval/sr"] == ""


@pytest.mark.parametrize(
    "overrides",
    [
        ["algo=dgnn", "model.shared_trunk=true", "logger=none"],
        ["algo=bl", "formation=line", "n_robots=3", "train.schedule=cosine"],
    ],
)
def test_one_iteration_of_other_setups(tmp_path, overrides):
    overrides = [*SMOKE, *SMALL_MODEL, "train.total_frames=400", *overrides]
    last = train(compose_config(overrides), tmp_path)
    assert last["iteration"] == 1 and math.isfinite(last["loss/objective"])
    assert (tmp_path / "checkpoint.pt").exists()
    assert (tmp_path / "metrics.csv").exists() == ("logger=none" not in overrides)


def tiny_setup(shared_trunk: bool, max_steps: int, tc: TrainConfig):
    """Two sub-envs of 3 robots, 16-wide AFOR modules and their loss."""
    torch.manual_seed(0)
    env = CorridorFormationEnv(num_envs=2, n_robots=3, seed=0, max_steps=max_steps)
    actor, critic = make_afor_actor_critic(
        env, comm_radius=2.0, latent_dim=16, head_cells=16, shared_trunk=shared_trunk
    )
    return env, actor, critic, make_loss_module(actor, critic, tc)


@pytest.mark.parametrize("shared_trunk", [False, True])
def test_gae_bootstraps_on_truncation_and_not_on_termination(shared_trunk):
    gamma = 0.5
    env, actor, critic, loss_module = tiny_setup(
        shared_trunk, 3, train_config(gamma=gamma, lmbda=0.9)
    )
    assert loss_module.value_estimator.value_network is critic  # the full critic, trunk included
    with torch.no_grad():
        data = env.rollout(3, actor)
    # Both sub-envs are truncated at their 3rd step; call sub-env 0's a termination instead.
    assert data["next", "truncated"][:, 2].all() and not data["next", "terminated"].any()
    data["next", "terminated"][0, 2] = True
    data["next", "truncated"][0, 2] = False
    expand_done_to_agents(data, 3)
    assert data["next", "agents", "terminated"].shape == (2, 3, 3, 1)
    with torch.no_grad():
        loss_module.value_estimator(data)
        last_next_value = critic(data["next"][:, 2].clone())["agents", "state_value"]
    reward = data["next", "agents", "reward"][:, 2]
    target = data["value_target"][:, 2]
    torch.testing.assert_close(target[0], reward[0])  # terminated: no future
    torch.testing.assert_close(target[1], reward[1] + gamma * last_next_value[1])


@pytest.mark.parametrize("shared_trunk", [False, True])
def test_the_minibatch_entries_give_the_losses_of_the_whole_batch(shared_trunk):
    env, actor, _, loss_module = tiny_setup(shared_trunk, 4, train_config())
    with torch.no_grad():
        data = env.rollout(4, actor)
    add_advantages(data, loss_module, 3)
    inputs = loss_inputs(data, loss_module)
    assert set(inputs.keys(include_nested=True, leaves_only=True)) == {
        ("agents", "observation"),
        ("agents", "position"),
        ("agents", "action"),
        ("agents", "action_log_prob"),
        "advantage",
        "value_target",
    }
    losses = []
    for batch in (data, inputs):
        torch.manual_seed(1)  # the entropy is estimated from a sample
        losses.append(loss_module(batch.reshape(-1).clone()))
    for key in ("loss_objective", "loss_critic", "loss_entropy"):
        torch.testing.assert_close(losses[0][key], losses[1][key], rtol=0, atol=0)


@pytest.mark.parametrize(
    ("shared_trunk", "separate_losses"), [(False, False), (True, False), (True, True)]
)
def test_loss_module_gives_the_functional_losses_gradients_and_parameter_order(
    shared_trunk, separate_losses, monkeypatch
):
    """make_loss_module runs the networks' own parameters (functional=False): the same as
    TorchRL's functional default, down to the parameter order that optimiser states follow."""

    class FunctionalClipPPOLoss(afor_trl.ppo.ClipPPOLoss):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **{**kwargs, "functional": True})

    tc = train_config(separate_losses=separate_losses)
    env, actor, critic, loss_module = tiny_setup(shared_trunk, 4, tc)
    with torch.no_grad():
        data = env.rollout(4, actor)
    add_advantages(data, loss_module, 3)
    # The same loss, built by make_loss_module itself in TorchRL's functional mode.
    monkeypatch.setattr(afor_trl.ppo, "ClipPPOLoss", FunctionalClipPPOLoss)
    functional = make_loss_module(actor, critic, tc)
    assert not loss_module.functional and functional.functional
    params = list(loss_module.parameters())
    assert [id(p) for p in functional.parameters()] == [id(p) for p in params]
    results = []
    for module in (loss_module, functional):
        torch.manual_seed(1)  # the entropy is estimated from a sample
        losses = module(data.reshape(-1).clone())
        total = sum(losses[key] for key in ("loss_objective", "loss_critic", "loss_entropy"))
        results.append((losses, torch.autograd.grad(total, params)))
    (losses, grads), (expected_losses, expected_grads) = results
    for key in ("loss_objective", "loss_critic", "loss_entropy"):
        torch.testing.assert_close(losses[key], expected_losses[key], rtol=0, atol=0)
    for grad, expected in zip(grads, expected_grads, strict=True):
        torch.testing.assert_close(grad, expected, rtol=0, atol=0)


def test_separate_losses_keep_the_value_loss_off_the_shared_trunk():
    """With a shared trunk the loss critic is the value head on the actor's embedding, which
    separate_losses detaches: the value loss trains the head only (functional=False leaves
    shared parameters undetached, so this rests on the single-pass networks)."""
    env, actor, critic, loss_module = tiny_setup(True, 4, train_config(separate_losses=True))
    with torch.no_grad():
        data = env.rollout(4, actor)
    add_advantages(data, loss_module, 3)
    losses = loss_module(data.reshape(-1).clone())
    trunk = list(actor.module[0][0].parameters())
    head = list(critic[1].parameters())
    value_grads = torch.autograd.grad(losses["loss_critic"], trunk + head, allow_unused=True)
    assert all(g is None or not g.any() for g in value_grads[: len(trunk)])
    assert all(g is not None and g.any() for g in value_grads[len(trunk) :])
    # Without separate_losses the value loss reaches the trunk.
    joint = make_loss_module(actor, critic, train_config())
    grads = torch.autograd.grad(joint(data.reshape(-1).clone())["loss_critic"], trunk)
    assert all(g.any() for g in grads)


@pytest.mark.parametrize(
    ("schedule", "factors"),
    [
        (Schedule.linear, [1.0, 0.75, 0.5, 0.25]),
        (Schedule.cosine, [1.0, 0.8535534, 0.5, 0.1464466]),
        (Schedule.constant, [1.0, 1.0, 1.0, 1.0]),
    ],
)
def test_lr_schedules_over_the_iterations(schedule, factors):
    optimizer = torch.optim.Adam([torch.zeros(1, requires_grad=True)], lr=2.0)
    scheduler = make_scheduler(optimizer, schedule, iterations=4)
    lrs = []
    for _ in range(4):
        lrs.append(scheduler.get_last_lr()[0])
        optimizer.step()
        scheduler.step()
    assert lrs == pytest.approx([2.0 * f for f in factors])


def test_a_run_directory_with_a_checkpoint_is_never_overwritten(smoke_run, tmp_path):
    run_dir = tmp_path / "copy"
    run_dir.mkdir()
    (run_dir / "checkpoint.pt").write_bytes((smoke_run[0] / "checkpoint.pt").read_bytes())
    before = (run_dir / "checkpoint.pt").read_bytes()
    with pytest.raises(ConfigError, match="already holds the checkpoint of a run; resume=auto"):
        train(compose_config([*SMOKE, "resume=null"]), run_dir)
    # resume=auto (the default) on a finished run: nothing to train, the checkpoint untouched.
    train(compose_config(SMOKE), run_dir)
    assert (run_dir / "checkpoint.pt").read_bytes() == before


def test_a_non_finite_loss_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch):
    real, calls = afor_trl.ppo.optimizer_step, []

    def poisoned(loss_td, *args):
        calls.append(1)
        if len(calls) == 11:  # in iteration 2 (8 steps per iteration)
            loss_td.set("loss_objective", loss_td["loss_objective"] * float("nan"))
        return real(loss_td, *args)

    monkeypatch.setattr(afor_trl.ppo, "optimizer_step", poisoned)
    with pytest.raises(
        afor_trl.train.TrainingDiverged, match="iteration 2: the gradient norm is nan"
    ) as info:
        train(
            compose_config([*SMOKE, "train.total_frames=1600", "train.test_episodes=0"]), tmp_path
        )
    assert "non-finite loss_objective" in str(info.value) and "keeps the last saved" in str(
        info.value
    )
    state = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert state["iteration"] == 1
    assert all(torch.isfinite(v).all() for v in state["actor"].values())


def test_target_kl_ends_the_epochs_early_and_none_runs_them_all(smoke_run, tmp_path):
    full = read_metrics(smoke_run[0])
    assert [int(r["optim/updates"]) for r in full] == [8, 8]  # 2 epochs × 4 minibatches
    # A threshold no policy change stays under: one step, then the KL of the next minibatch
    # exceeds it (the first step is always taken).
    train(compose_config([*SMOKE, "train.target_kl=1e-9"]), tmp_path)
    stopped = [int(r["optim/updates"]) for r in read_metrics(tmp_path)]
    assert all(1 <= u < 8 for u in stopped)
    with pytest.raises(ConfigError, match="target_kl must be > 0"):
        validate(compose_config(["train.target_kl=0"]))


def test_loss_module_takes_networks_that_are_not_afor_ones():
    from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
    from torchrl.modules import MLP, ProbabilisticActor, TanhNormal

    env = CorridorFormationEnv(num_envs=2, n_robots=3, seed=0, max_steps=5)
    obs = env.observation_spec["agents", "observation"].shape[-1]
    spec = env.full_action_spec_unbatched[env.action_key]
    actor = ProbabilisticActor(
        TensorDictModule(
            torch.nn.Sequential(
                MLP(in_features=obs, out_features=4, num_cells=[8]), NormalParamExtractor()
            ),
            in_keys=[("agents", "observation")],
            out_keys=[("agents", "loc"), ("agents", "scale")],
        ),
        spec=spec,
        in_keys=[("agents", "loc"), ("agents", "scale")],
        out_keys=[env.action_key],
        distribution_class=TanhNormal,
        return_log_prob=True,
    )
    critic = TensorDictSequential(
        TensorDictModule(
            MLP(in_features=obs, out_features=1, num_cells=[8]),
            in_keys=[("agents", "observation")],
            out_keys=[("agents", "state_value")],
        )
    )
    loss_module = make_loss_module(actor, critic, train_config())
    assert loss_module.critic_network is critic  # no single-pass split
    with torch.no_grad():
        data = env.rollout(5, actor)
    add_advantages(data, loss_module, 3)
    losses = loss_module(data.reshape(-1))
    assert torch.isfinite(losses["loss_objective"] + losses["loss_critic"])


@pytest.mark.parametrize("kind", ["wandb", "mlflow"])
def test_runs_stream_to_torchrl_loggers_and_keep_metrics_csv(tmp_path, kind, monkeypatch):
    monkeypatch.setenv("WANDB_SILENT", "true")
    overrides = [*SMOKE, f"logger={kind}", "logger_options.offline=true", "train.test_episodes=0"]
    train(compose_config(overrides), tmp_path)
    assert [int(r["iteration"]) for r in read_metrics(tmp_path)] == [1, 2]
    assert (tmp_path / "learning_curve.png").exists()
    if kind == "wandb":
        runs = list((tmp_path / "wandb").glob("offline-run-*"))
        assert len(runs) == 1 and list(runs[0].glob("run-*.wandb"))
    else:
        from mlflow.tracking import MlflowClient

        client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
        (run,) = client.search_runs([client.get_experiment_by_name(tmp_path.name).experiment_id])
        history = client.get_metric_history(run.info.run_id, "train/sr")
        assert [m.step for m in history] == [400, 800]
        assert run.data.params["algo.name"] == "afor"


def test_a_streaming_logger_without_its_package_is_refused(monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "wandb" else real(name, *a)
    )
    with pytest.raises(ConfigError, match="logger=wandb needs the wandb package"):
        validate(compose_config(["logger=wandb"]))


def test_a_resumed_history_keeps_the_columns_an_older_version_logged(tmp_path):
    from afor_trl.config import LoggerKind, LoggerOptions

    older = [{"iteration": 1, "frames": 10, "eval/sr": 0.5, "eval/return": 3.0}]
    options = LoggerOptions(project="p", name=None, offline=False, tracking_uri=None)
    log = RunLog(tmp_path, LoggerKind.csv, older, options)
    log.log({"iteration": 2, "frames": 20, "eval/sr": 0.6, "eval/cfi/0.5": 0.8})
    log.close()
    rows = read_metrics(tmp_path)
    assert [r["eval/return"] for r in rows] == ["3.0", ""]
    assert [r["eval/cfi/0.5"] for r in rows] == ["", "0.8"]
