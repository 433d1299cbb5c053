"""Tests for the Hydra configs in ``conf/`` and their schemas (``afor_trl.config``)."""

from __future__ import annotations

import dataclasses
import os
import re
import subprocess
import sys
import typing

import pytest
import torch
import yaml
from hydra.errors import ConfigCompositionException, MissingConfigException
from omegaconf import OmegaConf

import afor_trl.schemas
import afor_trl.train
from afor_trl.config import (
    OLDER_CONFIG_VALUES,
    Config,
    ConfigError,
    LoggerKind,
    Schedule,
    compose_config,
    config_dir,
    config_with_overrides,
    stored_config_defaults,
    validate,
)
from afor_trl.env import CorridorFormationEnv
from afor_trl.modules import AGGREGATIONS
from envs import CORRIDORS, FORMATIONS, RandomCorridorConfig, RewardConfig
from envs.scenario import FEATURE_SETS, ScenarioConfig

# The groups of conf/config.yaml's defaults list (conf/tools/ and conf/hydra/ are not the
# training config's).
GROUPS = ("formation", "corridor", "algo", "model", "train", "env")


def group_options(group: str) -> set[str]:
    return {p.stem for p in (config_dir() / group).glob("*.yaml")}


def schemas() -> list[type]:
    """The dataclasses of afor_trl.schemas (envs' own types, e.g. RewardConfig, excluded)."""
    return [
        cls
        for cls in vars(afor_trl.schemas).values()
        if dataclasses.is_dataclass(cls) and cls.__module__ == afor_trl.schemas.__name__
    ]


def stated_keys(tree: dict, schema: type, prefix: str = ""):
    """``(dotted key, schema, field)`` of every key a YAML file states, down to the schemas
    of afor_trl.schemas."""
    fields = {f.name: f for f in dataclasses.fields(schema)}
    hints = typing.get_type_hints(schema)
    for key, value in tree.items():
        yield f"{prefix}{key}", schema, fields[key]
        sub = hints[key]
        if isinstance(value, dict) and sub in schemas():
            yield from stated_keys(value, sub, f"{prefix}{key}.")


def yaml_files() -> dict[str, tuple[type, dict]]:
    """Each YAML file of the training config, with the schema of the node it fills, less its
    defaults list and Hydra's own settings."""
    hints = typing.get_type_hints(Config)
    paths = {"config.yaml": Config}
    for group in GROUPS:
        for path in sorted((config_dir() / group).glob("*.yaml")):
            paths[f"{group}/{path.name}"] = hints[group]
    files = {}
    for name, schema in paths.items():
        tree = OmegaConf.to_container(OmegaConf.load(config_dir() / name))
        files[name] = (schema, {k: v for k, v in tree.items() if k not in ("defaults", "hydra")})
    return files


def states(tree: dict, key: str) -> bool:
    for part in key.split("."):
        if not isinstance(tree, dict) or part not in tree:
            return False
        tree = tree[part]
    return True


def test_default_config_is_afor_wedge_over_team_sizes_on_random_corridors():
    config = validate(compose_config())
    assert isinstance(config, Config)
    assert (config.formation.name, config.corridor.name, config.n_robots) == (
        "wedge",
        "random",
        [3, 5, 7, 9],
    )
    assert config.algo.name == "afor" and config.model.aggregation == "afor_mean"
    assert config.env.waypoints == "gate" and config.train.curriculum is not None
    assert config.algo.reward == RewardConfig()  # AFOR's weights are the simulator's defaults
    assert config.train.schedule is Schedule.linear
    assert config.logger is LoggerKind.csv
    assert config.resume == "auto"


@pytest.mark.parametrize("schema", schemas(), ids=lambda schema: schema.__name__)
def test_a_schema_alone_is_not_a_config(schema):
    # Its defaults are in conf/ only: built without values it is refused, not a second recipe.
    with pytest.raises(TypeError, match="missing .*required keyword-only argument"):
        schema()


def test_every_default_lives_in_one_place():
    """A key that a YAML file states has no default in its schema, unless the default is None
    and some option of the group leaves the key out (None is what that option means), so a
    schema default and a YAML default never compete."""
    files = yaml_files()
    for name, (schema, tree) in files.items():
        group = name.partition("/")[0]
        options = [other for other in files if other.startswith(f"{group}/")]
        for key, _, f in stated_keys(tree, schema):
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                continue
            assert f.default is None, f"{name}: {key} also has the schema default {f.default!r}"
            assert any(not states(files[other][1], key.partition(".")[2]) for other in options), (
                f"{name}: every {group} option states {key}, so it needs no schema default"
            )


@pytest.mark.parametrize("group", GROUPS)
def test_every_option_gives_every_key_a_value(group):
    for option in sorted(group_options(group) - {"file"}):  # file: test_files.py
        config = validate(compose_config([f"{group}={option}"]))  # a missing value would raise
        assert isinstance(getattr(config, group), typing.get_type_hints(Config)[group])


def test_python_trains_what_the_command_line_trains():
    overrides = ["formation=circle", "n_robots=7"]
    printed = subprocess.run(
        [sys.executable, "-m", "afor_trl.train", "--cfg", "job", *overrides],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    ).stdout
    composed = compose_config(overrides)
    assert yaml.safe_load(printed) == OmegaConf.to_container(composed, enum_to_str=True)
    # What a run stores and evaluation reads back is that config too.
    stored = OmegaConf.to_container(composed, resolve=True, enum_to_str=True)
    assert validate(config_with_overrides(stored)) == validate(composed)


def test_env_is_a_config_group():
    assert group_options("env") == {"default"}
    assert "env" not in OmegaConf.load(config_dir() / "config.yaml")
    config = validate(compose_config(["env=default", "env.max_steps=60"]))
    assert config.env.max_steps == 60 and config.env.waypoints == "gate"
    with pytest.raises(MissingConfigException, match="env/fast"):
        compose_config(["env=fast"])


def test_a_stored_config_without_later_keys_reads_them_as_older_runs_ran():
    stored = OmegaConf.to_container(
        compose_config(["corridor=narrowing", "n_robots=5"]), resolve=True, enum_to_str=True
    )
    for key, value in OLDER_CONFIG_VALUES.items():
        for sub in value if isinstance(value, dict) else []:
            del stored[key][sub]
        if not isinstance(value, dict):
            del stored[key]
    del stored["formation"]["path"], stored["env"]["drive"]
    config = validate(config_with_overrides(stored))
    # The simulator's point waypoints, no curriculum, and evaluated with the training layer.
    assert config.env.waypoints == "point" and config.train.curriculum is None
    assert config.env.eval_safety is None and config.executed().env.safety == "none"
    assert config.formation.path is None and config.env.drive == "holonomic"
    assert config.threads == 1 and config.logger_options.project == "afor_trl"
    defaults = stored_config_defaults()
    assert defaults["env"]["eval_safety"] is None and defaults["formation"]["path"] is None
    assert "lr" not in defaults["train"]  # every stored config has it


def test_a_key_without_a_value_fails_naming_it():
    stored = OmegaConf.to_container(compose_config(), resolve=True, enum_to_str=True)
    del stored["train"]["lr"]
    with pytest.raises(ConfigError, match=r"train\.lr has no value"):
        validate(config_with_overrides(stored))


def test_env_options_are_the_simulators():
    options = validate(compose_config()).env.options()
    assert set(options) == {f.name for f in dataclasses.fields(ScenarioConfig)} - {"reward"}
    # Training episodes of 400 steps (the simulator's own default is the authors' 750).
    assert options["max_steps"] == 400 and ScenarioConfig.max_steps == 750
    # The invariant features plus range rays.
    assert options["features"] == (*FEATURE_SETS["invariant"], "rays")
    assert options["n_rays"] == 8
    defaults = ScenarioConfig()
    for name in ("radius", "v_max", "a_max", "dt", "start_jitter", "ray_range"):
        assert options[name] == getattr(defaults, name), name


@pytest.mark.parametrize(
    ("algo", "aggregation", "gap", "spring", "damper"),
    [
        ("afor", "afor_mean", 2.0, 2.0, 1.0),  # the authors' spring 2, damper 1
        ("bl", "afor_mean", 2.0, 3.0, 0.0),  # alpha = 1: spring only
        ("dgnn", "dgnn", 0.0, 0.0, 0.0),  # classic rewards only
    ],
)
def test_methods_differ_only_in_reward_weights_and_aggregation(
    algo, aggregation, gap, spring, damper
):
    config = validate(compose_config([f"algo={algo}"]))
    weights = config.algo.reward.weights()
    assert weights["gap"] == gap
    assert weights["spring"] == pytest.approx(spring)
    assert weights["damper"] == pytest.approx(damper)
    classic = ("progress", "goal", "robot_collision", "wall_collision")
    assert {k: weights[k] for k in classic} == {k: RewardConfig().weights()[k] for k in classic}
    assert config.model.aggregation == aggregation
    reference = validate(compose_config())
    assert config.model.comm_radius == reference.model.comm_radius
    assert config.train == reference.train


def test_model_aggregation_can_be_overridden_apart_from_the_algo():
    config = validate(compose_config(["algo=afor", "model.aggregation=dgnn"]))
    assert (config.algo.aggregation, config.model.aggregation) == ("afor_mean", "dgnn")


def test_every_preset_has_a_group_option_and_back():
    # all: one policy for all; file: a formation or corridor of the user's (test_files.py)
    assert group_options("formation") == set(FORMATIONS) | {"all", "file"}
    # varied: a distribution of random (wider shapes), not a preset
    assert group_options("corridor") == set(CORRIDORS) | {"file", "varied"}
    methods = {validate(compose_config([f"algo={a}"])).algo.aggregation for a in ["afor", "dgnn"]}
    assert methods == {"afor_mean", "dgnn"} and methods <= set(AGGREGATIONS)
    for aggregation in AGGREGATIONS:  # the variants of eq. (1) are model options
        config = validate(compose_config([f"model.aggregation={aggregation}"]))
        assert config.model.aggregation == aggregation
    for formation in FORMATIONS:
        assert validate(compose_config([f"formation={formation}"])).formation.name == formation
    for corridor in CORRIDORS:
        assert validate(compose_config([f"corridor={corridor}"])).corridor.name == corridor


def test_smoke_budget_is_two_iterations():
    train = validate(compose_config(["train=smoke"])).train
    assert train.iterations == 2
    assert train.frames_per_batch // train.num_envs == 50


@pytest.mark.parametrize(
    ("overrides", "names"),
    [
        (["n_robots=1"], ["n_robots", "got 1"]),
        (["train.lr=-1"], ["train", "lr", "-1"]),
        (["train.lr=nan"], ["train", "lr"]),
        (["train.gamma=0"], ["train", "gamma"]),
        (["train=smoke", "train.minibatch_size=1000"], ["minibatch_size=1000", "400"]),
        (["train=smoke", "train.minibatch_size=300"], ["multiple of minibatch_size=300"]),
        (["train=smoke", "train.frames_per_batch=404"], ["frames_per_batch=404", "num_envs=8"]),
        (["train=smoke", "train.total_frames=100"], ["total_frames=100"]),
        (["algo.reward.alpha=2"], ["algo.reward", "alpha", "2.0"]),
        (["algo.reward.progress=-4"], ["algo.reward", "progress"]),
        (["algo.aggregation=mean"], ["algo", "aggregation", "mean"]),
        (["model.comm_radius=0"], ["model", "comm_radius"]),
        (["model.encoder_cells=[]"], ["model", "encoder_cells"]),
        (["model.critic_encoder_cells=[32,0]"], ["model", "critic_encoder_cells", "[32, 0]"]),
        (["model.critic_latent_dim=-3"], ["model", "critic_latent_dim", "-3"]),
        (
            ["model.shared_trunk=true", "model.critic_latent_dim=32"],
            ["model", "shared_trunk=true", "critic_latent_dim"],
        ),
        (["formation.name=hexagon"], ["formation", "hexagon"]),
        (["corridor.name=maze"], ["corridor", "maze"]),
        (["env.features=foo"], ["env", "foo"]),
        (["env.max_steps=0"], ["env", "max_steps"]),
        (["resume=/no/such/checkpoint.pt"], ["resume", "/no/such/checkpoint.pt"]),
        (["device=tpu9"], ["device", "tpu9"]),
    ],
)
def test_bad_values_fail_naming_the_key(overrides, names):
    with pytest.raises(ConfigError) as info:
        validate(compose_config(overrides))
    for name in names:
        assert name in str(info.value)


@pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA is available here")
def test_cuda_without_cuda_fails_with_a_clear_message():
    with pytest.raises(ConfigError, match="device='cuda' but CUDA is not available"):
        validate(compose_config(["device=cuda"]))


@pytest.mark.parametrize(
    ("overrides", "exception", "names"),
    [
        (["formation=hexagon"], MissingConfigException, ["formation/hexagon"]),
        (["corridor=maze"], MissingConfigException, ["corridor/maze"]),
        (["train.lrr=1"], ConfigCompositionException, ["train.lrr"]),
        (["train.lr=abc"], ConfigCompositionException, ["train.lr=abc"]),
        (["logger=foo"], ConfigCompositionException, ["logger=foo"]),
        (["train.schedule=step"], ConfigCompositionException, ["train.schedule=step"]),
        (["seed=five"], ConfigCompositionException, ["seed=five"]),
    ],
)
def test_unknown_keys_and_wrong_types_fail_while_composing(overrides, exception, names):
    with pytest.raises(exception) as info:
        compose_config(overrides)
    for name in names:
        assert name in str(info.value)


def test_a_bad_value_fails_before_any_env_is_built(monkeypatch, tmp_path):
    def refuse(*args, **kwargs):
        raise AssertionError("an env was built before the config was checked")

    monkeypatch.setattr(CorridorFormationEnv, "__init__", refuse)
    with pytest.raises(ConfigError, match="n_robots"):
        afor_trl.train.train(compose_config(["n_robots=1"]), tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_slurm_launcher_is_documented_and_extends_submitit():
    path = config_dir() / "hydra" / "launcher" / "slurm.yaml"
    text = path.read_text()
    assert text.startswith("# @package hydra.launcher")
    assert "pip install hydra-submitit-launcher" in text
    launcher = OmegaConf.load(path)
    assert list(launcher.defaults) == ["submitit_slurm"]
    assert launcher.gpus_per_node == 1


def test_a_stored_config_takes_overrides_and_is_validated_again():
    stored = OmegaConf.to_container(
        compose_config(["formation=circle", "n_robots=7"]), resolve=True, enum_to_str=True
    )
    config = validate(config_with_overrides(stored, ["env.max_steps=750", "corridor.name=curved"]))
    assert (config.formation.name, config.n_robots) == ("circle", 7)
    assert config.env.max_steps == 750 and config.corridor.name == "curved"
    with pytest.raises(ConfigError, match="lr must be > 0"):
        validate(config_with_overrides(stored, ["train.lr=-1"]))
    with pytest.raises(ConfigError, match="no_such_key"):
        config_with_overrides(stored, ["train.no_such_key=1"])


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["n_robots=five"], "n_robots must be integers"),
        (["n_robots=[3,1]"], "n_robots must be integers"),
        (["n_robots=[3,3]"], "distinct"),
        (["formation.name=[wedge,hexagon]"], "hexagon"),
        (["threads=0"], "threads must be >= 1"),
        (["seed=1000000"], "seed must be in"),
        (["corridor=random", "corridor.narrow_width=[1.0,0.5]"], "narrow_width"),
        (["corridor=random", "corridor.narrow_width=[0.7,3.0]"], "open_width"),
        (["corridor=random", "corridor.difficulty=1.5"], "difficulty"),
        (["corridor=random", "corridor.narrow_parts=[0,2]"], "narrow_parts"),
        (["corridor=random", "corridor.bend=0.5"], "bend"),
        (
            ["n_robots=[3,5,7,9]", "train.num_envs=30"],
            "multiple of the number of formation × team-size tasks (4)",
        ),
        (["train.test_team_sizes=[1]"], "test_team_sizes"),
        (["train.test_episodes=-1"], "test_episodes"),
    ],
)
def test_distribution_sizes_and_threads_are_validated_naming_the_key(overrides, message):
    with pytest.raises(ConfigError, match=re.escape(message)):
        validate(compose_config(overrides))


def test_team_sizes_and_formations_make_the_tasks_of_a_run():
    config = validate(compose_config())
    assert config.team_sizes == (3, 5, 7, 9)
    assert config.tasks == (("wedge", 3), ("wedge", 5), ("wedge", 7), ("wedge", 9))
    config = validate(compose_config(["formation=all", "n_robots=[3,9]"]))
    assert config.formation.names == ("circle", "wedge", "line")
    assert len(config.tasks) == 6 and ("line", 9) in config.tasks
    single = validate(compose_config(["n_robots=5"]))
    assert single.tasks == (("wedge", 5),) and single.threads == 1
    # The distribution comes from conf/corridor/random.yaml and reaches the simulator's type.
    params = validate(compose_config(["corridor=random", "corridor.bend=0.05"])).corridor.params()
    assert isinstance(params, RandomCorridorConfig) and params.bend == 0.05
    assert params.narrow_parts == (1, 3)
    assert validate(compose_config(["corridor=narrowing"])).corridor.params() is None


def test_list_keys_make_readable_run_directory_names():
    from afor_trl.config import _join

    assert _join([3, 5, 7]) == "3-5-7" and _join("wedge") == "wedge"
    # as Hydra resolves the run directory: the resolver gets a ListConfig
    names = OmegaConf.create({"n_robots": [3, 5, 7], "dir": "n${afor_join:${n_robots}}"})
    assert names.dir == "n3-5-7"
    # The run directory's task part, as conf/config.yaml names it.
    run_dir = "${afor_run_name:${task.name},${formation.name},${corridor.name},${n_robots}}"
    assert run_dir in (config_dir() / "config.yaml").read_text()
    base = {"formation": {"name": ["circle", "line"]}, "corridor": {"name": "random"}}
    corridor = OmegaConf.create({**base, "task": {"name": "corridor"}, "n_robots": [3, 5]})
    vmas = OmegaConf.create({**base, "task": {"name": "vmas/navigation"}, "n_robots": 5})
    assert OmegaConf.create({**corridor, "dir": run_dir}).dir == "circle-line_random_n3-5"
    assert OmegaConf.create({**vmas, "dir": run_dir}).dir == "vmas-navigation"
