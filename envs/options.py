"""The options of the corridor-formation task: :class:`ScenarioConfig`, every field a keyword
option of :class:`~envs.scenario.CorridorFormationSim`, each checked with a message naming it."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from envs.drive import DifferentialDrive
from envs.features import FEATURE_SETS, FEATURES, RAY_FEATURES
from envs.rewards import RewardConfig

__all__ = ["SAFETY_LAYERS", "ScenarioConfig", "check_keys"]

SAFETY_LAYERS = ("none", "brake")  # ScenarioConfig.safety


@dataclass
class ScenarioConfig:
    """Physical and episode settings (docs/definitions.md §1); every field is a keyword option
    of the sim."""

    radius: float = 0.13
    v_max: float = 1.0
    a_max: float = 1.0
    dt: float = 0.05
    max_steps: int = 750
    start_jitter: float = 0.05  # uniform jitter of the team centre at reset (m)
    features: tuple[str, ...] | str = "invariant"
    n_rays: int = 0
    ray_range: float = 2.0
    # What a robot heads for (progress reward, waypoint_direction): "point", the waypoint on
    # the centreline (docs/definitions.md §4), or "gate", the nearest point of the waypoint's
    # cross-section, kept radius + gate_margin inside the free width, so that a team can cross
    # side by side instead of converging on the centreline (README: "What this implementation
    # fixes"; envs.waypoints).
    waypoints: str = "point"
    gate_margin: float = 0.1
    # "holonomic" (docs/definitions.md §1), or "differential": each robot is a unicycle with a
    # heading that executes the velocity command through envs.drive.DifferentialDrive (options in
    # `differential`, e.g. {"track": 0.555, "wheel_radius": 0.165}; Husky-like by default).
    drive: str = "holonomic"
    differential: dict | None = None
    # "none", or "brake": each robot's low-level controller caps the command's speed towards
    # each teammate and each wall segment so that it can still stop short of them (a braking
    # curve at a_max / 2, teammates sharing a gap equally, one step's move at most the gap),
    # keeping the rest of the command, so robots slide along each other instead of pressing
    # on (envs.braking.BrakingLayer; README: "The braking layer").
    safety: str = "none"
    safety_margin: float = 0.02  # gap (m) the braking curve keeps to teammates and walls
    reward: RewardConfig = field(default_factory=RewardConfig)

    def __post_init__(self) -> None:
        if isinstance(self.reward, dict):
            self.reward = RewardConfig(**check_keys(self.reward, RewardConfig, "reward"))
        for f in ("radius", "v_max", "a_max", "dt", "ray_range"):
            v = getattr(self, f)
            if not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{f} must be a positive number, got {v!r}")
        if not isinstance(self.max_steps, int) or self.max_steps < 1:
            raise ValueError(f"max_steps must be a positive integer, got {self.max_steps!r}")
        if self.start_jitter < 0:
            raise ValueError(f"start_jitter must be >= 0, got {self.start_jitter!r}")
        if self.waypoints not in ("point", "gate"):
            raise ValueError(f"waypoints must be 'point' or 'gate', got {self.waypoints!r}")
        if not (isinstance(self.gate_margin, int | float) and self.gate_margin >= 0):
            raise ValueError(f"gate_margin must be a number >= 0, got {self.gate_margin!r}")
        if self.drive not in ("holonomic", "differential"):
            raise ValueError(f"drive must be 'holonomic' or 'differential', got {self.drive!r}")
        if self.safety not in SAFETY_LAYERS:
            raise ValueError(f"safety must be one of {SAFETY_LAYERS}, got {self.safety!r}")
        if not (isinstance(self.safety_margin, int | float) and self.safety_margin >= 0):
            raise ValueError(f"safety_margin must be a number >= 0, got {self.safety_margin!r}")
        if self.differential is not None:
            options = check_keys(dict(self.differential), DifferentialDrive, "differential")
            DifferentialDrive(**options)  # its own checks
        if not isinstance(self.n_rays, int) or self.n_rays < 0:
            raise ValueError(f"n_rays must be an integer >= 0, got {self.n_rays!r}")
        if isinstance(self.features, str):
            if self.features not in FEATURE_SETS:
                raise ValueError(
                    f"unknown feature set {self.features!r}; choose one of {sorted(FEATURE_SETS)} "
                    f"or a list of features from {sorted(FEATURES)}"
                )
            self.features = FEATURE_SETS[self.features]
        self.features = tuple(self.features)
        bad = [f for f in self.features if f not in FEATURES]
        if bad or not self.features:
            raise ValueError(f"unknown features {bad}; allowed: {sorted(FEATURES)}")
        for f in RAY_FEATURES:
            if f in self.features and self.n_rays == 0:
                raise ValueError(f"feature {f!r} needs n_rays > 0")


def check_keys(options: dict, cls: type, what: str) -> dict:
    """``options`` if every key is a field of dataclass ``cls``; else a ``ValueError`` naming
    the unknown keys (``what``: whose options, for the message)."""
    allowed = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(options) - allowed)
    if unknown:
        raise ValueError(f"unknown {what} option(s) {unknown}; allowed: {sorted(allowed)}")
    return options
