"""Hydra's side of the configs in ``conf/``: composing, validating, and reading stored ones.

Every default lives in ``conf/``, once; the schemas (:mod:`afor_trl.schemas`, re-exported here)
give none that a YAML file sets, so ``Config()`` alone is refused and Python trains what
``python -m afor_trl.train`` trains::

    config = validate(compose_config(["formation=circle", "n_robots=7"]))
    tc = dataclasses.replace(config.train, lr=1e-3)  # checked again

:class:`Config` is registered in Hydra's ``ConfigStore`` as ``config_schema``, the first entry of
``config.yaml``'s defaults list, so Hydra refuses a key that is not in a schema (``train.lrr=1``)
or a value of the wrong type (``train.lr=abc``) while it composes. :func:`validate` then checks
values (``n_robots=1``, ``train.lr=-1``) and cross-field constraints, naming the offending key,
before anything is built.

A method of docs/definitions.md §5 is data, not code: ``algo/afor.yaml``, ``algo/bl.yaml`` and
``algo/dgnn.yaml`` differ only in their reward weights (:class:`envs.RewardConfig`) and their
default aggregation.
"""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path
from typing import Any

from hydra import compose, initialize_config_dir
from hydra.core.config_store import ConfigStore
from hydra.core.global_hydra import GlobalHydra
from omegaconf import DictConfig, ListConfig, OmegaConf
from omegaconf.errors import MissingMandatoryValue, OmegaConfBaseException

from afor_trl.schemas import (
    CORRIDOR_TASK,
    MAX_ROBOTS,
    MAX_SEED,
    MAX_TASKS,
    RESUME_AUTO,
    AlgoConfig,
    Config,
    CorridorConfig,
    Curriculum,
    EnvConfig,
    FormationConfig,
    LoggerKind,
    LoggerOptions,
    ModelConfig,
    Schedule,
    TaskConfig,
    TrainConfig,
)
from envs.scenario import ScenarioConfig

__all__ = [
    "MAX_ROBOTS",
    "MAX_SEED",
    "MAX_TASKS",
    "OLDER_CONFIG_VALUES",
    "RESUME_AUTO",
    "AlgoConfig",
    "Config",
    "ConfigError",
    "CorridorConfig",
    "Curriculum",
    "EnvConfig",
    "FormationConfig",
    "LoggerKind",
    "LoggerOptions",
    "ModelConfig",
    "Schedule",
    "TaskConfig",
    "TrainConfig",
    "compose_config",
    "config_dir",
    "config_with_overrides",
    "stored_config_defaults",
    "validate",
]


class ConfigError(ValueError):
    """A config value that is out of range, inconsistent or missing; the message names the
    key."""


ConfigStore.instance().store(name="config_schema", node=Config)


def _join(value: Any) -> str:
    """``a-b-c`` for a list, the value itself otherwise: run-directory names of list keys."""
    # OmegaConf passes a list key as a ListConfig
    listlike = isinstance(value, list | tuple | ListConfig)
    return "-".join(map(str, value)) if listlike else str(value)


if not OmegaConf.has_resolver("afor_join"):
    OmegaConf.register_new_resolver("afor_join", _join)


def _run_name(task: str, formation: Any, corridor: str, n_robots: Any) -> str:
    """The task part of a run directory's name: ``wedge_random_n3-5-7-9`` on the corridor env,
    ``vmas-navigation`` on a VMAS scenario."""
    if task != CORRIDOR_TASK:
        return task.replace("/", "-")
    return f"{_join(formation)}_{corridor}_n{_join(n_robots)}"


if not OmegaConf.has_resolver("afor_run_name"):
    OmegaConf.register_new_resolver("afor_run_name", _run_name)


def _check(node: DictConfig, path: str) -> None:
    """Instantiates ``node`` and its sub-configs deepest first (running each ``__post_init__``),
    so that an error is reported at the node that holds the bad value."""
    for key in node:
        child = node._get_node(key)
        if isinstance(child, DictConfig) and OmegaConf.get_type(child) is not dict:
            _check(child, f"{path}.{key}" if path else str(key))
    try:
        OmegaConf.to_object(node)
    except ValueError as err:
        where = f" {path}" if path else ""
        raise ConfigError(f"invalid config{where}: {err}") from None


def validate(cfg: DictConfig) -> Config:
    """Checks every value of a composed config and returns it as a typed :class:`Config`.

    Raises:
        ConfigError: a value out of range, inconsistent or missing; the message names the key,
            e.g. ``invalid config train: lr must be > 0, got -1.0``.
    """
    try:
        _check(cfg, "")
    except MissingMandatoryValue as err:
        raise ConfigError(
            f"invalid config: {err.full_key} has no value; every key takes one from its "
            "conf/ file (an option file of your own must set it) or from an override"
        ) from None
    return OmegaConf.to_object(cfg)


def config_dir() -> Path:
    """The Hydra config directory: ``afor_trl/conf`` in an installed wheel (``pyproject.toml``
    installs ``conf/`` there), ``conf/`` at the top of a source checkout."""
    installed = Path(__file__).resolve().parent / "conf"
    return installed if installed.is_dir() else Path(__file__).resolve().parent.parent / "conf"


def compose_config(overrides: list[str] | None = None, tool: str | None = None) -> DictConfig:
    """The config ``python -m afor_trl.train *overrides`` would run with, outside Hydra's app
    (tests, notebooks); with ``tool`` (``evaluate``, ``experiments``), that command's config of
    ``conf/tools/``. Hydra's own settings (``hydra.*``) are not included."""
    # Inside another Hydra app (afor_trl.evaluate), set its global state aside meanwhile.
    outer = GlobalHydra.instance()
    saved = outer.hydra if outer.is_initialized() else None
    outer.clear()
    try:
        folder = config_dir() if tool is None else config_dir() / "tools"
        with initialize_config_dir(config_dir=str(folder), version_base=None):
            return compose(config_name=tool or "config", overrides=list(overrides or []))
    finally:
        if saved is not None:
            GlobalHydra.instance().initialize(saved)


# Keys that a config stored by an earlier version of this code (a checkpoint's) may lack and that
# have no default in the schemas, with the value such a config is read with; a key that
# changes what a run does takes the value that keeps the stored run's behaviour (e.g.
# env.waypoints: point, the simulator's; env.eval_safety: null, the training layer).
OLDER_CONFIG_VALUES: dict[str, Any] = {
    "task": {"name": "corridor"},
    "threads": 1,
    "logger_options": {"project": "afor_trl", "name": None, "offline": False, "tracking_uri": None},
    "model": {"critic_encoder_cells": None, "critic_latent_dim": None, "critic_head_cells": None},
    "train": {
        "separate_losses": False,
        "target_kl": None,
        "stagger_episodes": True,
        "test_episodes": 100,
        "test_team_sizes": None,
        "curriculum": None,
        "curriculum_start": 0.0,
        "curriculum_step": 0.1,
        "curriculum_threshold": 0.7,
        "selection": "sr",
        "select_min_sr": 0.98,
        "teacher": None,
        "teacher_coef": 1.0,
        "teacher_until": None,
        "teacher_frames": 0,
        "teacher_epochs": 10,
    },
    "env": {
        "waypoints": ScenarioConfig.waypoints,
        "safety": ScenarioConfig.safety,
        "eval_safety": None,
    },
}


def _schema_defaults(schema: type) -> dict[str, Any]:
    """The defaults ``schema`` and its sub-schemas give themselves, as a nested dict."""
    hints = typing.get_type_hints(schema)
    defaults: dict[str, Any] = {}
    for f in dataclasses.fields(schema):
        if dataclasses.is_dataclass(hints[f.name]):
            defaults[f.name] = _schema_defaults(hints[f.name])
        elif f.default is not dataclasses.MISSING:
            defaults[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            defaults[f.name] = f.default_factory()
    return defaults


def stored_config_defaults() -> dict[str, Any]:
    """The value of every key that a stored config may lack, as a nested dict: the schemas' own
    defaults and :data:`OLDER_CONFIG_VALUES` (what :func:`config_with_overrides` fills in)."""
    defaults = OmegaConf.merge(_schema_defaults(Config), OLDER_CONFIG_VALUES)
    return OmegaConf.to_container(defaults)


def config_with_overrides(
    resolved: dict[str, Any], overrides: list[str] | None = None
) -> DictConfig:
    """A run's resolved config (as a checkpoint stores it) with ``key=value`` overrides on top,
    checked against the schema like a composed one (pass it to :func:`validate`). Keys it lacks
    take :func:`stored_config_defaults`."""
    try:
        return OmegaConf.merge(
            OmegaConf.structured(Config),
            OLDER_CONFIG_VALUES,
            resolved,
            OmegaConf.from_dotlist(list(overrides or [])),
        )
    except (OmegaConfBaseException, ValueError) as err:
        raise ConfigError(f"invalid config: {err}") from None
