"""Tests for what generalisation needs (docs/definitions.md §8): the random-corridor
distribution, disjoint training / validation / test splits, runs over several team sizes and
formations, the curriculum, the end-of-run test and the thread count."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path

import pytest
import torch

import afor_trl.train
from afor_trl import evaluation
from afor_trl.config import MAX_SEED, MAX_TASKS, ConfigError, compose_config, validate
from afor_trl.evaluation import SPLITS, TASK_STRIDE, make_env, split_seed, user_corridor
from afor_trl.train import make_tasks, train
from envs import CorridorFormationSim, RandomCorridorConfig
from envs.presets import TeamExtent, _cap_to_curvature, random_corridor

SMOKE = ["train=smoke", "env.max_steps=30"]
SMALL_MODEL = ["model.encoder_cells=[16,16,16]", "model.latent_dim=16", "model.head_cells=16"]


def draw(n: int = 256, seed: int = 0, **fields) -> tuple[torch.Tensor, torch.Tensor]:
    params = RandomCorridorConfig(**fields)
    g = torch.Generator().manual_seed(seed)
    centreline, widths, _ = random_corridor(n, g, "cpu", params=params)
    return centreline, widths


# --- the distribution -------------------------------------------------------------------------


def test_narrow_parts_lie_in_their_range_and_the_rest_is_open():
    _, w = draw(narrow_width=(0.8, 1.0), open_width=(2.0, 2.0), bend=0.0, step_fraction=1.0)
    # Steps only: every width is the open one or a narrow part's.
    narrow = (w >= 0.8 - 1e-6) & (w <= 1.0 + 1e-6)
    assert (narrow | (w - 2.0).abs().lt(1e-5)).all()
    assert narrow.any(-1).all()  # at least one narrow part in every corridor
    assert (w.min(-1).values <= 1.0 + 1e-6).all()


def test_ramps_make_smooth_narrowings_and_steps_abrupt_ones():
    _, smooth = draw(
        narrow_width=(0.8, 1.0),
        open_width=(2.0, 2.0),
        bend=0.0,
        step_fraction=0.0,
        ramp_length=(1.0, 1.0),
    )
    between = (smooth > 1.0 + 1e-3) & (smooth < 2.0 - 1e-3)
    assert between.any(-1).float().mean() > 0.9  # widths on the ramps


def test_part_counts_follow_narrow_parts():
    def parts(w: torch.Tensor) -> torch.Tensor:
        narrow = w < 1.5
        starts = narrow[:, 1:] & ~narrow[:, :-1]
        return starts.sum(-1) + narrow[:, 0].long()

    one = dict(narrow_width=(0.8, 1.0), open_width=(2.0, 2.0), bend=0.0, step_fraction=1.0)
    assert (parts(draw(narrow_parts=(1, 1), **one)[1]) == 1).all()
    counts = parts(draw(narrow_parts=(3, 3), narrow_length=(0.3, 0.3), **one)[1])
    assert counts.max() == 3 and counts.min() >= 1  # parts may overlap and merge


def test_difficulty_moves_narrow_parts_from_open_to_drawn():
    common = dict(narrow_width=(0.8, 1.0), open_width=(2.0, 2.0), bend=0.0, step_fraction=1.0)
    _, easy = draw(difficulty=0.0, **common)
    _, half = draw(difficulty=0.5, **common)
    _, hard = draw(difficulty=1.0, **common)
    torch.testing.assert_close(easy, torch.full_like(easy, 2.0))
    torch.testing.assert_close(half, 0.5 * (easy + hard))


def test_the_open_curriculum_fits_the_team_at_difficulty_0_and_changes_nothing_at_1():
    team = TeamExtent(front=0.2, back=0.2, half_width=2.13)  # a line of 9
    fit = 2 * team.half_width + 0.3

    def widths(**fields):
        params = RandomCorridorConfig(bend=0.0, open_margin=0.3, **fields)
        return random_corridor(
            256, torch.Generator().manual_seed(0), "cpu", params=params, team=team
        )[1]

    assert widths(difficulty=0.0).min() < 1.3  # without it, open parts as narrow as 1.2 m
    torch.testing.assert_close(
        widths(difficulty=0.0, open_curriculum=True), torch.full((256, 25), fit)
    )
    half = widths(difficulty=0.5, open_curriculum=True)
    assert half.min() >= 0.5 * (0.7 + 1.2) - 1e-5 and half.max() <= fit + 1e-5
    assert (half > widths(difficulty=0.5) - 1e-6).all()  # only ever wider
    assert torch.equal(widths(difficulty=1.0, open_curriculum=True), widths(difficulty=1.0))


def test_open_width_reaches_past_a_wide_team_and_bends_cap_widths():
    sim = CorridorFormationSim(64, 9, "line", "random", seed=0)  # 4.26 m wide
    assert sim.corridor.widths.max() > 2.6 + 0.1
    # A circle arc of radius 1 m: widths capped at 1.8 m; a straight line: untouched.
    angle = torch.linspace(0, 1.0, 20)
    arc = torch.stack([angle.cos(), angle.sin()], -1)[None]
    capped = _cap_to_curvature(arc, torch.full((1, 20), 3.0))
    assert capped[0, 2:-2].max() <= 1.8 + 1e-3 and capped[0, 2:-2].min() > 1.7
    line = torch.stack([torch.zeros(20), torch.linspace(0, 2, 20)], -1)[None]
    assert torch.equal(_cap_to_curvature(line, torch.full((1, 20), 3.0)), torch.full((1, 20), 3.0))


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"narrow_width": (1.2, 0.8)}, "0 < low <= high"),
        ({"narrow_width": (0.8, 3.0)}, "open_width"),
        ({"narrow_parts": (1.5, 2)}, "integers"),
        ({"length": (0.6, 2.0)}, "length must start above"),
        ({"step_fraction": 1.5}, "step_fraction"),
        ({"difficulty": -0.1}, "difficulty"),
        ({"bend": 0.3}, "bend"),
        ({"vertices": 4}, "vertices"),
        ({"open_width": (float("nan"), 2.0)}, "open_width"),
        ({"open_curriculum": "yes"}, "open_curriculum must be true or false"),
    ],
)
def test_bad_distributions_are_refused_naming_the_field(fields, message):
    with pytest.raises(ValueError, match=message):
        RandomCorridorConfig(**fields)


def test_corridor_params_only_for_random():
    with pytest.raises(ValueError, match="corridor_params"):
        CorridorFormationSim(2, 3, "wedge", "narrowing", corridor_params={"bend": 0.0})
    sim = CorridorFormationSim(2, 3, "wedge", "random", corridor_params={"bend": 0.0}, seed=0)
    assert torch.equal(sim.corridor.centreline[..., 0], torch.zeros_like(sim.corridor.widths))


# --- splits -----------------------------------------------------------------------------------


def test_split_seeds_never_overlap():
    seeds = {split: set() for split in SPLITS}
    for seed in (0, 1, 2, 999, MAX_SEED - 1):
        for task in (0, 1, 11, MAX_TASKS - 1):
            for split in SPLITS:
                seeds[split].add(split_seed(split, seed, task))
    assert not seeds["train"] & seeds["validation"]
    assert not seeds["train"] & seeds["test"]
    assert not seeds["validation"] & seeds["test"]
    assert not seeds["teacher"] & (seeds["train"] | seeds["validation"] | seeds["test"])
    # The blocks: [offset, offset + MAX_SEED) per task, TASK_STRIDE apart.
    assert max(SPLITS.values()) + MAX_SEED <= TASK_STRIDE
    assert split_seed("train", 7) == 7 and split_seed("validation", 7) == 1_000_010
    with pytest.raises(ValueError, match="seed"):
        split_seed("test", MAX_SEED)
    with pytest.raises(ValueError, match="split"):
        split_seed("holdout", 0)


def test_training_validation_and_test_corridors_differ():
    config = validate(compose_config(["corridor=random", "n_robots=[3,5]", *SMOKE]))
    tasks = make_tasks(config)
    test = make_env(config, 4, split_seed("test", config.seed, 0), n_robots=3)
    train_walls = tasks[0].env.sim.corridor.walls
    validation_walls = tasks[0].eval_env.sim.corridor.walls
    for other in (validation_walls, test.sim.corridor.walls):
        for a in train_walls:
            for b in other:
                assert not torch.allclose(a, b)
    # The two tasks draw their own training corridors, at their own team sizes.
    assert (tasks[0].n_robots, tasks[1].n_robots) == (3, 5)
    assert not torch.allclose(tasks[0].env.sim.corridor.walls, tasks[1].env.sim.corridor.walls)


def test_test_cells_hold_out_every_preset_not_trained_on():
    config = validate(compose_config(["n_robots=[3,9]", "corridor=narrowing"]))
    cells = evaluation.test_cells(config)
    corridors = [c for c, _, _ in cells]
    assert list(dict.fromkeys(corridors)) == ["random", "bridge", "curved", "user", "zigzag"]
    assert {n for _, _, n in cells} == {3, 9}
    config = validate(compose_config(["corridor=random", "formation=all"]))
    cells = evaluation.test_cells(config, [3, 5, 7, 9])
    # The held-out shapes come last, so that the other cells keep their index (test seeds).
    assert list(dict.fromkeys(c for c, _, _ in cells)) == [
        "random",
        "narrowing",
        "bridge",
        "curved",
        "user",
        "zigzag",
    ]
    assert len(cells) == 6 * 3 * 4


@pytest.mark.parametrize(("formation", "n"), [("line", 9), ("circle", 9), ("wedge", 3)])
def test_the_user_corridor_fits_every_team(formation, n):
    sim = CorridorFormationSim(2, n, formation, user_corridor(), seed=0)
    assert sim.corridor.min_width().min() == pytest.approx(0.9)


# --- runs over several tasks --------------------------------------------------------------


@pytest.fixture(scope="module")
def multi_run(tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("multi")
    overrides = [*SMOKE, *SMALL_MODEL, "n_robots=[3,5]", "formation.name=[wedge,line]"]
    overrides += ["corridor=random", "train.total_frames=1200", "train.curriculum=success"]
    overrides += ["train.curriculum_threshold=0", "train.curriculum_step=0.25", "threads=1"]
    overrides += ["train.eval_every=2", "train.test_team_sizes=[7]"]
    train(compose_config(overrides), run_dir)
    return run_dir


def test_a_run_over_sizes_and_formations_logs_every_task(multi_run):
    with open(multi_run / "metrics.csv", newline="") as file:
        rows = list(csv.DictReader(file))
    assert [int(r["frames"]) for r in rows] == [400, 800, 1200]
    for task in ("wedge_n3", "wedge_n5", "line_n3", "line_n5"):
        assert rows[1][f"eval/sr/{task}"] != "", task
    for key in ("loss/objective", "loss/critic", "value/explained_variance", "train/reward"):
        assert all(math.isfinite(float(r[key])) for r in rows), key
    # The curriculum rose by a step after each iteration at a level that lasted an episode's
    # worth of iterations (here one: 30 steps × 8 sub-envs / 400 frames), threshold 0.
    assert [float(r["train/difficulty"]) for r in rows] == [0.0, 0.0, 0.25]


def test_a_run_over_tasks_checkpoints_each_and_tests_at_the_end(multi_run):
    state = torch.load(multi_run / "checkpoint.pt", weights_only=True)
    assert state["format_version"] == 3
    assert len(state["simulator"]) == len(state["carrier"]) == 4
    assert [s["robots"]["_p"].shape[1] for s in state["simulator"]] == [3, 5, 3, 5]
    rows = json.loads((multi_run / "test_metrics.json").read_text())
    cells = {(r["corridor"], r["formation"], r["n_robots"]) for r in rows}
    assert ("narrowing", "line", 7) in cells and ("user", "wedge", 3) in cells
    assert all(min(r["episode_seed"]) >= SPLITS["test"] for r in rows)
    assert all(0 <= r["sr"] <= 100 for r in rows)
    assert (multi_run / "test_metrics.md").read_text().startswith("# Test split")


def test_the_run_sets_torchs_thread_count_and_restores_it(tmp_path, monkeypatch):
    before, seen = torch.get_num_threads(), []

    def spy(*args, **kwargs):
        seen.append(torch.get_num_threads())
        raise RuntimeError("stop")

    monkeypatch.setattr(afor_trl.train, "_train", spy)
    with pytest.raises(RuntimeError, match="stop"):
        train(compose_config([*SMOKE, "threads=3"]), tmp_path)
    assert seen == [3] and torch.get_num_threads() == before


def test_resume_of_a_run_over_tasks_continues_it_exactly(tmp_path, monkeypatch):
    overrides = [*SMOKE, *SMALL_MODEL, "n_robots=[3,5]", "corridor=random"]
    overrides += ["train.total_frames=1200", "train.eval_every=0", "train.test_episodes=0"]
    overrides += ["train.curriculum=success", "train.curriculum_threshold=0"]
    overrides += ["train.checkpoint_every=2"]
    # Keep a copy of the iteration-2 checkpoint, which the run overwrites at its end.
    saved = tmp_path / "second.pt"
    original = afor_trl.train.save_checkpoint

    def keep_second(state, path):
        original(state, path)
        if state["iteration"] == 2 and Path(path).name == "checkpoint.pt":
            original(state, saved)

    monkeypatch.setattr(afor_trl.train, "save_checkpoint", keep_second)
    train(compose_config(overrides), tmp_path / "straight")
    monkeypatch.undo()
    train(compose_config([*overrides, f"resume={saved}"]), tmp_path / "resumed")
    straight = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=True)
    resumed = torch.load(tmp_path / "resumed" / "checkpoint.pt", weights_only=True)
    assert resumed["iteration"] == straight["iteration"] == 3
    for name, value in straight["actor"].items():
        assert torch.equal(value, resumed["actor"][name]), name
    for a, b in zip(straight["simulator"], resumed["simulator"], strict=True):
        assert torch.equal(a["corridor"]["walls"], b["corridor"]["walls"])
    assert [r["train/difficulty"] for r in resumed["history"]] == [0.0, 0.0, 0.1]


# --- gate waypoints ---------------------------------------------------------------------------


def test_gate_targets_spread_a_team_across_the_corridor():
    point = CorridorFormationSim(2, 5, "line", "narrowing", seed=0)
    gate = CorridorFormationSim(2, 5, "line", "narrowing", seed=0, waypoints="gate")
    # Points: every robot heads for the entry's centre; gates: each for the nearest point of
    # the entry's cross-section (2.4 m wide, kept radius + 0.1 m inside each wall).
    torch.testing.assert_close(point.target()[0], torch.tensor([[0.0, -1.5]]).expand(5, 2))
    target = gate.target()[0]
    assert torch.allclose(target[:, 1], torch.full((5,), -1.5))
    half = 1.2 - 0.13 - 0.1
    expected_x = gate.pos[0, :, 0].clamp(-half, half)
    torch.testing.assert_close(target[:, 0], expected_x)
    # Inside the span a robot heads straight along the corridor.
    direction = gate.observation()[0, 2, 7:9]  # waypoint_direction of the middle robot
    torch.testing.assert_close(direction, torch.tensor([0.0, 1.0]), atol=1e-3, rtol=0)


def test_gates_follow_redrawn_corridors_and_checkpoints():
    sim = CorridorFormationSim(3, 4, "wedge", "random", seed=1, waypoints="gate")
    sim.reset(torch.tensor([True, False, True]))
    w = sim.corridor.widths
    w = torch.minimum(w, torch.cat([w[:, 1:], w[:, -1:]], 1))
    torch.testing.assert_close(sim._wh, (0.5 * w - 0.23).clamp_min(0).t())
    other = CorridorFormationSim(3, 4, "wedge", "random", seed=9, waypoints="gate")
    other.load_state_dict(sim.state_dict())
    torch.testing.assert_close(other._wh, sim._wh)
    torch.testing.assert_close(other.target(), sim.target())
    with pytest.raises(ValueError, match="waypoints"):
        CorridorFormationSim(2, 3, waypoints="centre")


def test_a_policy_file_holds_the_policy_and_the_runs_history(multi_run, tmp_path):
    from afor_trl.checkpoint import load_checkpoint, load_policy, policy_of, save_checkpoint

    best = load_checkpoint(multi_run / "best_checkpoint.pt", "cpu")
    last = load_checkpoint(multi_run / "checkpoint.pt", "cpu")
    save_checkpoint(policy_of(best, last), tmp_path / "policy.pt")
    policy = load_policy(tmp_path / "policy.pt")
    assert "optimizer" not in policy and "simulator" not in policy
    assert policy["run_frames"] == 1200 and len(policy["run_history"]) == 3
    for name, value in best["actor"].items():
        assert torch.equal(policy["actor"][name], value)
    assert (tmp_path / "policy.pt").stat().st_size < (multi_run / "checkpoint.pt").stat().st_size
    save_checkpoint({"format_version": 3, "config": {}}, tmp_path / "empty.pt")
    with pytest.raises(ConfigError, match="holds no policy"):
        load_policy(tmp_path / "empty.pt")


# --- one policy over team sizes: modules and loss ----------------------------------------------


@pytest.mark.parametrize("aggregation", ["afor", "afor_mean", "dgnn"])
def test_one_policy_serves_any_team_size_without_leakage_between_sub_envs(aggregation):
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from afor_trl.env import CorridorFormationEnv
    from afor_trl.modules import make_afor_actor_critic

    torch.manual_seed(0)
    env3 = CorridorFormationEnv(num_envs=2, n_robots=3, seed=0)
    actor, critic = make_afor_actor_critic(
        env3,
        comm_radius=2.0,
        latent_dim=8,
        head_cells=8,
        encoder_cells=[8],
        aggregation=aggregation,
    )
    for n in (3, 9):
        obs = torch.randn(2, n, env3.sim.obs_dim)
        pos = torch.randn(2, n, 2)
        td = TensorDict({"agents": {"observation": obs, "position": pos}}, batch_size=[2])
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            out = critic(actor(td.clone()))
        assert out["agents", "action"].shape == (2, n, 2)
        # Changing sub-env 1 leaves sub-env 0's actions and values as they were.
        other = td.clone()
        other["agents", "observation"][1] += 5.0
        other["agents", "position"][1] *= -1
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            changed = critic(actor(other))
        torch.testing.assert_close(changed["agents", "action"][0], out["agents", "action"][0])
        torch.testing.assert_close(
            changed["agents", "state_value"][0], out["agents", "state_value"][0]
        )


def test_a_ppo_step_over_tasks_follows_the_mean_of_their_losses():
    from afor_trl.env import CorridorFormationEnv
    from afor_trl.modules import make_afor_actor_critic
    from afor_trl.train import add_advantages, make_loss_module, optimizer_step

    torch.manual_seed(0)
    envs = {n: CorridorFormationEnv(num_envs=2, n_robots=n, seed=n, max_steps=20) for n in (3, 5)}
    actor, critic = make_afor_actor_critic(
        envs[3],
        comm_radius=2.0,
        latent_dim=8,
        head_cells=8,
        encoder_cells=[8],
        aggregation="afor_mean",
    )
    loss_module = make_loss_module(actor, critic, validate(compose_config()).train)
    batches = {}
    for n, env in envs.items():
        with torch.no_grad():
            batch = env.rollout(6, actor, break_when_any_done=False)
        add_advantages(batch, loss_module, n)
        batches[n] = batch.reshape(-1)

    class Recorder:  # an optimiser that keeps the gradient it is asked to apply
        def step(self):
            self.grads = [p.grad.clone() for p in loss_module.parameters()]

        def zero_grad(self):
            loss_module.zero_grad()

    def grads(loss_tds):
        rec = Recorder()
        optimizer_step(loss_tds, loss_module, rec, max_grad_norm=1e9)
        return rec.grads

    torch.manual_seed(1)
    both = grads([loss_module(batches[3]), loss_module(batches[5])])
    torch.manual_seed(1)
    g3 = grads(loss_module(batches[3]))
    g5 = grads(loss_module(batches[5]))
    for b, a, c in zip(both, g3, g5, strict=True):
        torch.testing.assert_close(b, 0.5 * (a + c), atol=1e-6, rtol=1e-5)


# --- the report and the shipped policies ------------------------------------------------------

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize(
    ("folder", "safety", "executed", "formations"),
    [
        ("no_layer", "none", "none", {"circle", "wedge", "line"}),
        ("default", "none", "brake", {"circle", "wedge", "line"}),
        ("paper", "none", "none", {"circle", "wedge", "line"}),
        ("teacher", "none", "brake", {"wedge", "circle"}),  # train=teacher
    ],
)
def test_the_shipped_policies_load_and_act(folder, safety, executed, formations):
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from afor_trl.checkpoint import load_policy
    from afor_trl.config import config_with_overrides
    from afor_trl.modules import make_afor_actor_critic

    manifest = json.loads((REPO / "checkpoints" / "manifest.json").read_text())
    manifest = [e for e in manifest if e["file"].startswith(f"{folder}/")]
    assert {m["formation"][0] for m in manifest} == formations
    assert {
        p.relative_to(REPO / "checkpoints").as_posix()
        for p in (REPO / "checkpoints" / folder).glob("*.pt")
    } == {e["file"] for e in manifest}
    for entry in manifest:
        policy = load_policy(REPO / "checkpoints" / entry["file"])
        config = validate(config_with_overrides(policy["config"]))
        assert config.seed == entry["seed"] and policy["run_frames"] == entry["frames"]
        assert (config.env.safety, config.executed().env.safety) == (safety, executed)
        env = make_env(config, 2, split_seed("test", 0), n_robots=7)
        actor, _ = make_afor_actor_critic(env, **dataclasses.asdict(config.model))
        actor.load_state_dict(policy["actor"])
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            action = actor(env.reset())["agents", "action"]
        assert action.shape == (2, 7, 2) and torch.isfinite(action).all()


# --- env.eval_safety: train without the braking layer, select, test and execute with it --------


def test_eval_safety_selects_and_tests_with_a_layer_that_training_does_not_use():
    config = validate(
        compose_config(["env.safety=none", "env.eval_safety=brake", "n_robots=[3,5]"])
    )
    assert "eval_safety" not in config.env.options()  # not a simulator option
    executed = config.executed()
    assert (executed.env.safety, executed.env.eval_safety) == ("brake", None)
    assert (config.env.safety, config.env.eval_safety) == ("none", "brake")  # a copy
    tasks = make_tasks(config)
    assert [t.env.sim.cfg.safety for t in tasks] == ["none", "none"]  # training
    assert [t.eval_env.sim.cfg.safety for t in tasks] == ["brake", "brake"]  # validation
    # null: evaluation uses training's own layer.
    plain = validate(compose_config(["env.safety=none", "env.eval_safety=null"]))
    assert plain.executed().env.safety == "none"
    with pytest.raises(ConfigError, match="eval_safety must be null or one of"):
        validate(compose_config(["env.eval_safety=airbag"]))


def test_a_policy_selected_with_the_layer_is_evaluated_and_reported_with_it(tmp_path):
    from afor_trl.checkpoint import load_policy, save_checkpoint
    from afor_trl.evaluation import evaluate_cell, load_method

    policy = load_policy(REPO / "checkpoints" / "no_layer" / "afor_wedge_n3-5-7-9_random_s0.pt")
    policy["config"]["env"]["eval_safety"] = "brake"  # trained without the layer (before it)
    policy["config"]["env"]["max_steps"] = 20  # short episodes: only the layer is checked
    save_checkpoint(policy, tmp_path / "policy.pt")
    method = load_method([tmp_path / "policy.pt"])
    assert (method.config.env.safety, method.config.env.eval_safety) == ("brake", None)
    row, _ = evaluate_cell(method, ("narrowing", "wedge", 3), episodes=1)
    assert (row["safety"], row["condition"]) == ("brake", "as trained")
