"""Tests for the paper's metrics (CFI, oscillation), the evaluation command and the experiments
(``afor_trl.metrics``, ``afor_trl.evaluate``, ``afor_trl.experiments``), on constructed
trajectories with hand-computed values and on short real runs."""

from __future__ import annotations

import copy
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded

from afor_trl.conditions import Condition, Perturbation, PerturbedPolicy
from afor_trl.config import ConfigError, compose_config, validate
from afor_trl.evaluate import EvaluateConfig
from afor_trl.evaluate import run as evaluate_run
from afor_trl.evaluation import (
    ScriptedPolicy,
    episode_seed,
    evaluate,
    evaluate_cell,
    load_method,
    make_env,
    policy_method,
    run_test_cells,
    scripted_method,
    split_seed,
    summarise,
)
from afor_trl.experiments import experiments_config, train_overrides
from afor_trl.experiments import run as experiments_run
from afor_trl.files import FileSpecError, load_corridor_file
from afor_trl.metrics import collect_episodes, episode_scores
from afor_trl.modules import make_afor_actor_critic
from afor_trl.reports import claims
from envs.heuristics import LeaderFollower

REPO = Path(__file__).resolve().parent.parent
POLICY = REPO / "checkpoints" / "no_layer" / "afor_wedge_n3-5-7-9_random_s0.pt"
R = 0.13
ROW_KEYS = {
    "method",
    "formation",
    "corridor",
    "n_robots",
    "train_seeds",
    "episodes",
    "sr",
    "sr_ci",
    "team_sr",
    "cfi",
    "cfi_ci",
    "shape",
    "shape_ci",
    "osc_accel",
    "osc_reversals",
    "path_efficiency",
    "formation_error",
    "episode_steps",
    "condition",
    "safety",
    "drive",
    "episode_seed",
}


# ------------------------------------------------------------------------------------------
# whole episodes


def lf_env(formation="wedge", n=5, corridor="narrowing", num_envs=6, seed=11):
    # Without the braking layer, as L&F is evaluated (scripted_method).
    overrides = [f"formation={formation}", f"n_robots={n}", "env.safety=none"]
    return make_env(validate(compose_config(overrides)), num_envs, seed, corridor=corridor)


def test_collected_episodes_agree_with_the_training_metrics():
    env = lf_env()
    policy = ScriptedPolicy(env, LeaderFollower())
    episodes = collect_episodes(env, policy, seed=5)
    scores = episode_scores(episodes)
    # The same episodes through env.rollout and the metrics used in training.
    env.set_seed(5)
    rollout = env.rollout(env.sim.cfg.max_steps, policy, break_when_any_done=False)
    # Each sub-env's first episode read off the rollout by hand.
    done = rollout.get(("next", "done")).squeeze(-1)  # [E, T]
    in_episode = (done.cumsum(-1) - done.long()) == 0
    last = done.long().argmax(-1)
    info = rollout.get(("next", "agents", "info"))
    at_goal = info.get("at_goal").squeeze(-1)[torch.arange(6), last]  # [E, n]
    hits = info.get("robot_collision_event") | info.get("wall_collision_event")
    collided = (hits.squeeze(-1) & in_episode.unsqueeze(-1)).any(1)
    success = at_goal & ~collided
    assert scores["sr"].tolist() == pytest.approx(success.float().mean(-1).tolist())
    assert scores["team_sr"].tolist() == success.all(-1).float().tolist()
    assert episodes.steps.tolist() == in_episode.sum(-1).tolist()
    assert set(scores) >= {"cfi/0.5", "cfi/0.03", "osc_accel", "osc_reversals", "path_efficiency"}
    for value in scores.values():
        assert value.shape == (6,)
    # Arrivals precede the end of each episode; successes arrived.
    assert (episodes.arrived_at < episodes.steps.unsqueeze(-1)).all()
    assert (episodes.arrived_at[episodes.success] >= 0).all()


def test_collected_episodes_keep_each_robots_collision_events():
    # A circle of 7 that runs to its centre, then sideways: robots bump into each other, and
    # then into the walls.
    overrides = ["formation=circle", "n_robots=7", "env.max_steps=120", "env.safety=none"]
    config = validate(compose_config(overrides))
    env = make_env(config, 4, 11, corridor="narrowing")

    def policy(td):
        p = td.get(("agents", "position"))
        inward = p.mean(-2, keepdim=True) - p
        sideways = torch.tensor([1.0, 0.0]).expand_as(p)
        late = (env.sim.steps > 20).view(-1, 1, 1)
        return td.set(env.action_key, torch.where(late, sideways, inward.clamp(-1, 1) * 5))

    episodes = collect_episodes(env, policy, seed=3)
    env.set_seed(3)
    rollout = env.rollout(120, policy, break_when_any_done=False)
    done = rollout.get(("next", "done")).reshape(4, -1)
    first_episode = (done.long().cumsum(-1) - done.long()) == 0  # [E, T]
    for key, hit in (("robot", episodes.robot_hit), ("wall", episodes.wall_hit)):
        flags = rollout.get(("next", "agents", "info", f"{key}_collision_event")).squeeze(-1)
        assert hit.any(), key
        assert torch.equal(hit, (flags & first_episode.unsqueeze(-1)).any(1)), key
    # Success is an arrival without a collision event of either kind.
    clean = (episodes.arrived_at >= 0) & ~(episodes.robot_hit | episodes.wall_hit)
    assert torch.equal(episodes.success, clean)


def test_every_method_meets_the_same_episodes():
    assert episode_seed("test", 0, "random", 5) == episode_seed("test", 0, "random", 5)
    assert episode_seed("test", 0, "random", 5) != episode_seed("test", 0, "random", 7)
    assert episode_seed("test", 0, "random", 5) != episode_seed("test", 0, "narrowing", 5)
    assert episode_seed("test", 0, "random", 5) != episode_seed("validation", 0, "random", 5)
    afor = load_method([POLICY])
    lf = scripted_method("wedge", 5)
    _, a = evaluate_cell(afor, ("random", "wedge", 5), episodes=3)
    _, b = evaluate_cell(lf, ("random", "wedge", 5), episodes=3)
    assert torch.equal(a.corridor.walls, b.corridor.walls) and torch.equal(
        a.position[:, 0], b.position[:, 0]
    )


# ------------------------------------------------------------------------------------------
# DGNN's decentralisation


@pytest.mark.parametrize("aggregation", ["dgnn", "afor_mean", "afor"])
def test_a_robots_action_depends_only_on_teammates_within_the_radius(aggregation):
    n, obs = 4, 6
    specs = Composite(
        agents=Composite(
            observation=Unbounded((n, obs)),
            position=Unbounded((n, 2)),
            action=Bounded(-1.0, 1.0, (n, 2)),
            shape=(n,),
        )
    )
    torch.manual_seed(0)
    actor, _ = make_afor_actor_critic(
        specs,
        comm_radius=1.0,
        aggregation=aggregation,
        encoder_cells=(16, 16),
        latent_dim=8,
        head_cells=8,
    )
    position = torch.tensor([[0.0, 0.0], [0.6, 0.0], [5.0, 0.0], [5.5, 0.0]])
    observation = torch.randn(n, obs)

    def loc(position, observation):
        td = TensorDict(
            {
                "agents": TensorDict(
                    {"observation": observation, "position": position}, batch_size=(n,)
                )
            }
        )
        return actor.module[0](td)["agents", "loc"]

    base = loc(position, observation)
    # Robot 2 is 4.4 m from robots 0 and 1: its state and motion (staying out of range) do not
    # change theirs; robot 3, its neighbour, does react.
    moved_obs, moved_pos = observation.clone(), position.clone()
    moved_obs[2] += 5.0
    moved_pos[2] = torch.tensor([6.0, 0.3])
    changed = loc(moved_pos, moved_obs)
    assert torch.allclose(changed[:2], base[:2], atol=1e-6)
    assert not torch.allclose(changed[3], base[3])
    # A neighbour within the radius does matter.
    near = observation.clone()
    near[1] += 5.0
    assert not torch.allclose(loc(position, near)[0], base[0])


# ------------------------------------------------------------------------------------------
# python -m afor_trl.evaluate


def test_evaluate_writes_a_row_of_the_schema_and_its_figures(tmp_path):
    cfg = EvaluateConfig(checkpoint=str(POLICY), corridor="narrowing", n_robots=5, episodes=4)
    row = evaluate_run(cfg, tmp_path)
    assert ROW_KEYS <= row.keys()
    assert (row["method"], row["formation"], row["corridor"], row["n_robots"]) == (
        "afor",
        "wedge",
        "narrowing",
        5,
    )
    assert row["train_seeds"] == [0] and row["episodes"] == 4
    assert set(row["cfi"]) == {"0.5", "0.3", "0.1", "0.03"} and 0 <= row["cfi"]["0.5"] <= 100
    assert row["sr_ci"][0] <= row["sr"] <= row["sr_ci"][1]
    assert json.loads((tmp_path / "metrics.json").read_text()) == [row]
    for name in ("metrics.md", "trajectories.png", "episode.gif"):
        assert (tmp_path / name).stat().st_size > 0


def test_evaluate_lf_on_a_corridor_file(tmp_path):
    corridor = tmp_path / "mine.yaml"
    corridor.write_text(
        "centreline: [[0, -2], [0, -0.5], [0.3, 0.5], [0, 2]]\nwidths: [2.0, 1.1, 1.1, 2.0]\n"
    )
    assert load_corridor_file(corridor).centreline.shape == (1, 4, 2)
    cfg = EvaluateConfig(
        algo="lf", formation="line", corridor=str(corridor), n_robots=3, episodes=3, plots=False
    )
    row = evaluate_run(cfg, tmp_path / "out")
    assert row["method"] == "lf" and row["train_seeds"] == [] and row["formation"] == "line"


def test_evaluate_greedy_with_and_without_the_braking_layer(tmp_path):
    """The greedy reference (every robot straight to its waypoint) collides on the bridge
    without the layer and much less with it; the row says which."""
    rows = {}
    for safety in ("none", "brake"):
        cfg = EvaluateConfig(
            algo="greedy", corridor="bridge", n_robots=5, episodes=4, safety=safety, plots=False
        )
        rows[safety] = evaluate_run(cfg, tmp_path / safety)
        assert rows[safety]["method"] == "greedy" and rows[safety]["safety"] == safety
    assert rows["none"]["sr"] < 50 < rows["brake"]["sr"]
    with pytest.raises(ValueError, match="safety must be"):
        EvaluateConfig(algo="greedy", safety="airbag")


def test_evaluate_refuses_bad_requests_before_any_rollout(tmp_path):
    with pytest.raises(ValueError, match="takes no checkpoint"):
        EvaluateConfig(algo="lf", checkpoint=str(POLICY))
    with pytest.raises(ValueError, match="takes no checkpoint"):
        EvaluateConfig(algo="greedy", checkpoint=str(POLICY))
    with pytest.raises(ValueError, match="give checkpoint"):
        EvaluateConfig()
    with pytest.raises(ValueError, match="no such file"):
        EvaluateConfig(checkpoint=str(tmp_path / "absent.pt"))
    with pytest.raises(ValueError, match="corridor must be"):
        EvaluateConfig(algo="lf", corridor="nowhere")
    with pytest.raises(ValueError, match="deltas"):
        EvaluateConfig(algo="lf", deltas=[0.5, -0.1])
    with pytest.raises(ValueError, match="episodes"):
        EvaluateConfig(algo="lf", episodes=0)
    # Not a policy; two files of one seed; files of different setups.
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(ConfigError, match="not a torch checkpoint file"):
        load_method([junk])
    with pytest.raises(ConfigError, match="repeat a training seed"):
        load_method([POLICY, POLICY])
    with pytest.raises(ConfigError, match="different setups"):
        load_method([POLICY, REPO / "checkpoints" / "no_layer" / "afor_line_n3-5-7-9_random_s1.pt"])
    with pytest.raises(ConfigError, match="are afor.s policies"):
        evaluate_run(EvaluateConfig(checkpoint=str(POLICY), algo="bl"), tmp_path)
    # A corridor the team cannot be set up in, and corridor files that are not corridors.
    thin = tmp_path / "thin.yaml"
    thin.write_text("centreline: [[0, -2], [0, 2]]\nwidths: 0.2\n")
    with pytest.raises(ConfigError, match="cannot set up"):
        evaluate_run(
            EvaluateConfig(algo="lf", corridor=str(thin), episodes=2, plots=False), tmp_path
        )
    bad = tmp_path / "bad.yaml"
    bad.write_text("centreline: [[0, -2], [0, 2]]\n")
    with pytest.raises(FileSpecError, match="needs the keys"):
        load_corridor_file(bad)
    bad.write_text("centreline: [[0, -2], [0, 2]]\nwidths: [1, 2, 3]\n")
    with pytest.raises(FileSpecError, match="widths"):
        load_corridor_file(bad)


def cli(module: str, cwd: Path, *overrides: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-m", module, *overrides],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_evaluate_cli(tmp_path):
    done = cli(
        "afor_trl.evaluate",
        tmp_path,
        "algo=lf",
        "episodes=3",
        "plots=false",
        f"out={tmp_path / 'e'}",
    )
    assert done.returncode == 0, done.stderr[-3000:]
    (row,) = json.loads((tmp_path / "e" / "metrics.json").read_text())
    assert row["corridor"] == "narrowing" and row["n_robots"] == 5 and row["episodes"] == 3
    bad = cli(
        "afor_trl.evaluate",
        tmp_path,
        f"checkpoint={tmp_path / 'nothing.pt'}",
        f"out={tmp_path / 'f'}",
    )
    assert bad.returncode == 2 and "no such file" in bad.stdout + bad.stderr
    assert "Traceback" not in bad.stderr


# ------------------------------------------------------------------------------------------
# python -m afor_trl.experiments


def test_experiments_from_checkpoints_report_what_is_missing(tmp_path):
    folder = tmp_path / "ck"
    folder.mkdir()
    shutil.copy(REPO / "checkpoints" / "default" / POLICY.name, folder)  # the recipe's
    shutil.copy(POLICY, folder / "no_layer.pt")  # not the default recipe's: left out
    cfg = experiments_config(
        [
            "experiment=table1",
            "recipe=default",
            f"recipes.default.checkpoints={folder}",
            "train_seeds=[0,1]",
            "methods=[afor,bl,lf]",
            "formations=[wedge]",
            "recipes.default.corridors=[narrowing]",
            "episodes=3",
        ]
    )
    rows = experiments_run(cfg, tmp_path / "out")
    assert [(r["method"], r["train_seeds"]) for r in rows] == [("afor", [0]), ("lf", [])]
    assert {r["recipe"] for r in rows} == {"default"}
    assert all(ROW_KEYS <= r.keys() for r in rows)
    assert json.loads((tmp_path / "out" / "table1.json").read_text()) == rows
    text = (tmp_path / "out" / "table1.md").read_text()
    assert (
        "**Missing policies** (not evaluated): default: afor wedge seed 1; "
        "default: bl wedge seed 0; default: bl wedge seed 1" in text
    )
    assert "91.4/91.8/90.4/88.0" in text  # the paper's numbers beside ours
    assert "Does AFOR keep its formation better" in text  # the question, from the config
    assert (tmp_path / "out" / "table1_default_trajectories_wedge.png").is_file()


def test_table1_scores_each_recipe_and_tags_its_rows(tmp_path):
    cfg = experiments_config(
        [
            "experiment=table1",
            "methods=[lf,greedy]",
            "formations=[wedge]",
            "recipes.default.corridors=[bridge]",
            "episodes=2",
            "plots=false",
        ]
    )
    rows = experiments_run(cfg, tmp_path)
    got = [(r["recipe"], r["method"], r["corridor"], r["safety"]) for r in rows]
    assert got == [
        ("paper", "lf", "narrowing", "none"),  # the paper's L&F, without the layer
        ("paper", "greedy", "narrowing", "brake"),  # a reference point, with it
        ("default", "lf", "bridge", "brake"),
        ("default", "greedy", "bridge", "brake"),
    ]
    text = (tmp_path / "table1.md").read_text()
    assert "## Recipe `paper`" in text and "## Recipe `default`" in text
    one = experiments_config(["experiment=table1", "recipe=paper", "methods=[lf]"])
    assert [name for name, _ in one.recipe_configs()] == ["paper"]
    with pytest.raises(ConfigError, match="recipe must be one of .*got 'papr'"):
        experiments_config(["experiment=table1", "recipe=papr"])
    with pytest.raises(ConfigError, match="recipe='paper': experiment team_sizes has no recipes"):
        experiments_config(["experiment=team_sizes", "recipe=paper"])


def test_every_study_is_a_config_that_composes_and_validates():
    studies = sorted(p.stem for p in (REPO / "conf" / "tools" / "experiment").glob("*.yaml"))
    assert studies == [
        "braking_layer",
        "decentralised",
        "differential_drive",
        "generalisation",
        "robustness",
        "table1",
        "team_sizes",
    ]
    for name in studies:
        cfg = experiments_config([f"experiment={name}"])
        assert cfg.name == name and cfg.title and cfg.description and cfg.conditions
        assert Path(REPO / cfg.checkpoints).is_dir(), name
    braking = experiments_config(["experiment=braking_layer"])
    assert [c.safety for c in braking.conditions] == ["none", "brake"]
    with pytest.raises(Exception, match="table2"):
        experiments_config(["experiment=table2"])
    with pytest.raises(ConfigError, match="seeding=run evaluates training runs"):
        experiments_config(["experiment=generalisation", "methods=[afor,lf]"])
    with pytest.raises(ConfigError, match="methods"):
        experiments_config(["experiment=table1", "methods=[afor,ppo]"])
    # A method's own condition, added from the command line, to a study and to a recipe.
    added = experiments_config(["experiment=braking_layer", "+method_conditions.dgnn.safety=brake"])
    assert added.condition_of("dgnn") == [Condition(safety="brake")]
    assert added.condition_of("afor") == added.conditions
    table = experiments_config(
        ["experiment=table1", "recipe=paper", "+recipes.paper.method_conditions.lf.safety=brake"]
    )
    assert table.for_recipe("paper").condition_of("lf") == [Condition(safety="brake")]
    assert table.for_recipe("paper").condition_of("greedy") == [Condition(safety="brake")]
    with pytest.raises(ConfigError, match="method_conditions.dgnn: .*fields"):
        experiments_config(["experiment=braking_layer", "+method_conditions.dgnn.safty=brake"])
    # The paper recipe trains the line on its longer schedule, the other formations on the
    # default one; a formation key that is no formation is refused, naming it.
    paper = table.for_recipe("paper")
    line = train_overrides("afor", "line", 1, paper)
    assert line[:3] == ["algo=afor", "formation=line", "seed=1"]
    assert line[3:] == [*paper.train_overrides, "train.total_frames=2100000"]
    assert train_overrides("bl", "wedge", 0, paper)[3:] == paper.train_overrides
    assert "corridor=narrowing" in paper.train_overrides
    with pytest.raises(ConfigError, match="formation_overrides: \\['square'\\]"):
        experiments_config(["experiment=table1", "+recipes.paper.formation_overrides.square=[]"])


def test_a_study_runs_every_method_under_every_condition(tmp_path):
    cfg = experiments_config(
        [
            "experiment=braking_layer",
            "methods=[afor,greedy]",
            "formations=[wedge]",
            "corridors=[bridge]",
            "episodes=3",
            "train_seeds=[0]",
        ]
    )
    rows = experiments_run(cfg, tmp_path)
    got = {(r["method"], r["condition"]): r for r in rows}
    assert set(got) == {(m, f"safety={s}") for m in ("afor", "greedy") for s in ("none", "brake")}
    assert [got["greedy", f"safety={s}"]["safety"] for s in ("none", "brake")] == ["none", "brake"]
    assert got["greedy", "safety=none"]["sr"] < got["greedy", "safety=brake"]["sr"]
    text = (tmp_path / "braking_layer.md").read_text()
    assert "| wedge | bridge | 5 | greedy | – | safety=brake |" in text
    assert "python -m afor_trl.experiments experiment=braking_layer" in text


def test_the_generalisation_study_reproduces_each_runs_own_test(tmp_path):
    """seeding=run: each training seed meets its own run's test episodes, so the study's row
    is the run's end-of-run test (the same cells through the same function)."""
    folder = REPO / "checkpoints" / "default"
    paths = [folder / f"afor_wedge_n3-5-7-9_random_s{s}.pt" for s in (0, 1)]
    method = load_method(paths)
    cell = ("narrowing", "wedge", 3)
    row, _ = evaluate_cell(method, cell, episodes=2, seeding="run")
    index = run_test_cells(method.config).index(cell)
    assert row["episode_seed"] == [split_seed("test", s, index) for s in (0, 1)]
    for k, actor in enumerate(method.actors):
        config = copy.deepcopy(method.config)
        config.seed = method.seeds[k]
        (alone,) = evaluate(policy_method(actor, config), [cell], episodes=2, seeding="run")
        assert alone["per_seed"]["sr"] == [row["per_seed"]["sr"][k]]
        assert alone["episode_seed"] == [row["episode_seed"][k]]
    with pytest.raises(ConfigError, match="not among the runs' test cells"):
        evaluate_cell(method, ("narrowing", "wedge", 12), episodes=2, seeding="run")
    with pytest.raises(ConfigError, match="needs trained policies"):
        evaluate_cell(scripted_method("wedge", 3), cell, episodes=2, seeding="run")


def test_experiments_train_what_is_missing(tmp_path):
    cfg = experiments_config(
        [
            "experiment=team_sizes",
            "methods=[afor]",
            "source=train",
            f"checkpoints={tmp_path / 'none'}",
            "train_seeds=[3]",
            "sizes=[3,4]",
            "corridors=[narrowing]",
            "episodes=2",
            "train_overrides=['env.safety=none','env.eval_safety=null','train=smoke',"
            "'env.max_steps=30','n_robots=[3,4]','train.test_episodes=2']",
        ]
    )
    rows = experiments_run(cfg, tmp_path / "out")
    assert [(r["method"], r["n_robots"], r["train_seeds"]) for r in rows] == [
        ("afor", 3, [3]),
        ("afor", 4, [3]),
    ]
    assert (tmp_path / "out" / "checkpoints" / "afor_wedge_n3-4_random_s3.pt").is_file()
    manifest = json.loads((tmp_path / "out" / "checkpoints" / "manifest.json").read_text())
    assert [(e["file"], e["method"], e["seed"], e["frames"]) for e in manifest] == [
        ("afor_wedge_n3-4_random_s3.pt", "afor", 3, 800)
    ]
    assert manifest[0]["command"].startswith(
        "python -m afor_trl.train algo=afor formation=wedge seed=3"
    )
    assert manifest[0]["code_version"] and manifest[0]["config"]["seed"] == 3
    assert manifest[0]["config"]["env"]["safety"] == "none"  # the paper's setting, as for L&F
    assert manifest[0]["config"]["env"]["eval_safety"] is None  # selected and tested so too
    assert (tmp_path / "out" / "team_sizes.png").is_file()
    assert "CFI δ=0.5" in (tmp_path / "out" / "team_sizes.md").read_text()


def test_claims_need_intervals_that_do_not_overlap():
    def row(method, cfi, accel):
        return {
            "method": method,
            "formation": "wedge",
            "corridor": "narrowing",
            "n_robots": 5,
            "sr": 100.0,
            "cfi_ci": {"0.5": cfi},
            "osc_accel_ci": accel,
        }

    text = " ".join(
        claims([row("afor", [90, 92], [0.1, 0.2]), row("bl", [80, 85], [0.3, 0.4])], [0.5])
    )
    assert (
        "CFI above bl at every δ: **holds**" in text
        and "less acceleration than BL: **holds**" in text
    )
    text = " ".join(
        claims([row("afor", [84, 92], [0.1, 0.35]), row("bl", [80, 85], [0.3, 0.4])], [0.5])
    )
    assert "**does not hold**" in text and "**not shown** (intervals overlap)" in text


def test_summarise_reports_percent_and_each_seed():
    scores = [
        {
            k: torch.full((4,), v)
            for k, v in {
                "sr": 0.5,
                "team_sr": 0.0,
                "cfi/0.5": 0.8,
                "shape": 0.7,
                "osc_accel": 0.2,
                "osc_reversals": 0.1,
                "path_efficiency": 0.9,
                "formation_error": 0.05,
            }.items()
        }
        for _ in range(2)
    ]
    scores[1]["formation_error"] = torch.full((4,), 0.2)
    for s, steps in zip(scores, (10.0, 30.0), strict=True):
        s["steps"] = torch.full((4,), steps)
    method = scripted_method("wedge", 5)
    method.seeds = [0, 1]
    row = summarise(method, ("narrowing", "wedge", 5), scores, [0.5])
    assert row["sr"] == pytest.approx(50.0) and row["cfi"]["0.5"] == pytest.approx(80.0)
    assert row["shape"] == pytest.approx(70.0)
    assert row["per_seed"]["sr"] == [50.0, 50.0] and row["train_seeds"] == [0, 1]
    # The formation error is a mean over every episode step (longer episodes weigh more).
    assert row["formation_error"] == pytest.approx((0.05 * 10 + 0.2 * 30) / 40)
    assert row["episode_steps"] == pytest.approx(20.0)


# ------------------------------------------------------------------------------------------
# robustness perturbations


def test_perturbations_act_on_what_the_policy_sees_and_does():
    method = load_method([POLICY])
    env = make_env(method.config, 3, 7, n_robots=5, corridor="narrowing")
    actor = method.actors[0]
    td = env.reset()
    true_obs = td["agents", "observation"].clone()
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        clean = actor(td.clone())["agents", "action"]
        noisy = PerturbedPolicy(actor, env, Perturbation(obs_noise=0.1, seed=3))(td.clone())
        again = PerturbedPolicy(actor, env, Perturbation(obs_noise=0.1, seed=3))(td.clone())
        shaken = PerturbedPolicy(actor, env, Perturbation(action_noise=0.2))(td.clone())
        assert torch.equal(td["agents", "observation"], true_obs)  # the env's data untouched
        assert not torch.allclose(noisy["agents", "action"], clean)
        assert torch.equal(noisy["agents", "action"], again["agents", "action"])  # seeded
        assert (shaken["agents", "action"] - clean).std().item() == pytest.approx(0.2, rel=0.5)
        stall = PerturbedPolicy(actor, env, Perturbation(stall_robot=2, stall_step=0))(td.clone())
        assert (stall["agents", "action"][:, 2] == 0).all()
        assert torch.equal(stall["agents", "action"][:, [0, 1, 3, 4]], clean[:, [0, 1, 3, 4]])
    with pytest.raises(ConfigError, match="team has 5 robots"):
        PerturbedPolicy(actor, env, Perturbation(stall_robot=5))
    with pytest.raises(ValueError, match="obs_noise must be"):
        Perturbation(obs_noise=-1.0)
    with pytest.raises(ValueError, match="action_noise must be"):
        EvaluateConfig(algo="lf", action_noise=float("nan"))


def test_a_stalled_robot_fails_and_the_row_says_what_was_perturbed(tmp_path):
    cfg = EvaluateConfig(
        algo="lf", corridor="bridge", episodes=3, stall_robot=1, stall_step=0, plots=False
    )
    row = evaluate_run(cfg, tmp_path)
    assert row["condition"] == "robot 1 stops at step 0"
    assert row["sr"] <= 100 * 4 / 5 + 1e-6 and row["team_sr"] == 0.0


def test_the_batched_evaluation_gives_the_cell_by_cell_rows_to_the_bit(monkeypatch):
    """evaluate() steps the cells of one team size as one env (four corridors of 56, 60, 26
    and 18 wall segments: wall-key widths 6 and 5, one env; zigzag's 168 in another) and drops
    ended episodes from it; each row is still evaluate_cell's on that cell alone, for each
    seeding, over two training seeds."""
    from envs.scenario import CorridorFormationSim

    folder = REPO / "checkpoints" / "default"
    method = load_method([folder / f"afor_wedge_n3-5-7-9_random_s{s}.pt" for s in (0, 1)])
    cells = [
        c
        for c in run_test_cells(method.config)
        if c[2] == 3 and c[0] in ("random", "curved", "narrowing", "user", "zigzag")
    ]
    calls = {"concatenate": [], "select": 0}
    concatenate, select = CorridorFormationSim.concatenate, CorridorFormationSim.select

    def counting_concatenate(sims, index=None):
        calls["concatenate"].append(len(sims))
        return concatenate(sims, index)

    def counting_select(self, index):
        calls["select"] += 1
        return select(self, index)

    monkeypatch.setattr(CorridorFormationSim, "concatenate", staticmethod(counting_concatenate))
    monkeypatch.setattr(CorridorFormationSim, "select", counting_select)
    for seeding in ("run", "shared"):
        batched = evaluate(method, cells, episodes=11, seeding=seeding)  # ≥ MIN_ROWS robots
        assert max(calls["concatenate"]) == 4 and calls["select"] > 0  # it did batch
        calls["concatenate"].clear()
        one_by_one = [evaluate_cell(method, c, episodes=11, seeding=seeding)[0] for c in cells]
        assert not calls["concatenate"]
        assert batched == one_by_one
    # a perturbed execution reads its env's simulator: cell by cell, the same rows
    perturbed = Condition(action_noise=0.05)
    cell = [("narrowing", "wedge", 3)]
    assert evaluate(method, cell, episodes=3, condition=perturbed) == [
        evaluate_cell(method, cell[0], episodes=3, condition=perturbed)[0]
    ]
