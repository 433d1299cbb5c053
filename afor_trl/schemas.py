"""The dataclass schemas of the Hydra configs in ``conf/``: one per group, and :class:`Config`.

``formation/`` → :class:`FormationConfig`, ``corridor/`` → :class:`CorridorConfig`, ``algo/``,
``model/``, ``train/``, ``env/``; the top-level keys are :class:`Config`'s own. Each
``__post_init__`` checks its values, raising ``ValueError``; :func:`afor_trl.config.validate`
reports them naming the key. Every default lives in ``conf/``, once: a field that a YAML file
sets has no default here, so ``Config()`` or ``TrainConfig()`` alone is refused (``TypeError``,
missing keyword arguments); build a config with :func:`afor_trl.config.compose_config` and
:func:`afor_trl.config.validate`. The only defaults here are ``None`` for keys that some options
of a group leave out (``corridor.length`` outside ``corridor=random``) and, in
:class:`EnvConfig` and :class:`envs.RewardConfig`, the simulator's own values of the keys that
``conf/`` leaves alone.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import os
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import torch
from torch import Tensor

from afor_trl.files import FILE, load_corridor_file, load_formation_file
from afor_trl.modules import AGGREGATIONS
from afor_trl.selection import SELECTIONS
from envs import (
    CORRIDORS,
    FORMATIONS,
    Corridor,
    RandomCorridorConfig,
    RewardConfig,
    formation_offsets,
)
from envs.heuristics import SCRIPTED
from envs.scenario import SAFETY_LAYERS, ScenarioConfig

__all__ = [
    "MAX_ROBOTS",
    "MAX_SEED",
    "MAX_TASKS",
    "RESUME_AUTO",
    "AlgoConfig",
    "Config",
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
]


MAX_ROBOTS = 16
MAX_SEED = 1_000_000
MAX_TASKS = 64
RESUME_AUTO = "auto"  # resume=auto: the run directory's own checkpoint, when it has one
CORRIDOR_TASK = "corridor"  # task=corridor: this project's env, which the other groups configure
VMAS_TASK = "vmas/"  # task=vmas/<scenario>: a VMAS scenario through TorchRL's VmasEnv
TASK_MODELS = ("gnn", "mlp")  # task.model: the AFOR / DGNN modules of model/, or MAPPO's MLPs


class LoggerKind(Enum):
    """``csv``: ``metrics.csv`` in the run dir; ``tensorboard``, ``wandb``, ``mlflow``: the
    same, also streamed through TorchRL's logger of that name (``torchrl.record.loggers``),
    with the resolved config as hyperparameters; ``none``: no metrics files (checkpoints and
    the learning curve are still written)."""

    csv = "csv"
    tensorboard = "tensorboard"
    wandb = "wandb"
    mlflow = "mlflow"
    none = "none"


# The package each streaming logger needs.
LOGGER_PACKAGES = {
    LoggerKind.tensorboard: "tensorboard",
    LoggerKind.wandb: "wandb",
    LoggerKind.mlflow: "mlflow",
}


@dataclass(kw_only=True)
class LoggerOptions:
    """``logger_options``: where the streaming loggers send a run."""

    project: str  # wandb: the project
    name: str | None  # the run's (wandb) or experiment's (mlflow) name; null: the run dir's
    offline: bool  # wandb: write to run_dir/wandb only (``wandb sync`` it later)
    tracking_uri: str | None  # mlflow: the server or store; null: run_dir/mlruns


class Curriculum(Enum):
    """``success``: corridor=random's difficulty rises with the training success rate."""

    success = "success"


class Schedule(Enum):
    """Learning-rate schedule over the training iterations."""

    linear = "linear"  # to 0 at the last iteration
    cosine = "cosine"  # cosine annealing to 0
    constant = "constant"


def _positive(value: float, name: str) -> None:
    # `not >` also refuses NaN.
    if not value > 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")


@dataclass(kw_only=True)
class FormationConfig:
    """``formation/``: the team's template (docs/definitions.md §3), or a list of templates that
    one policy trains on together (``formation=all``, or ``formation.name=[circle,line]``), or a
    file of offsets (``formation=file formation.path=PATH``, :mod:`afor_trl.files`)."""

    name: Any  # a name of envs.FORMATIONS, or a list of them, or "file"
    path: str | None = None  # name=file: a YAML/JSON file with `offsets` (afor_trl.files)

    def __post_init__(self) -> None:
        names = list(self.name) if isinstance(self.name, list | tuple) else [self.name]
        if not names or len(set(names)) != len(names):
            raise ValueError(f"name must be a formation or a list of distinct ones, got {names}")
        for name in names:
            if name not in FORMATIONS and name != FILE:
                raise ValueError(
                    f"name must be one of {sorted(FORMATIONS)} or {FILE!r}, got {name!r}"
                )
        if FILE in names:
            if len(names) > 1:
                raise ValueError(f"name={FILE} is one formation; it cannot be in a list")
            if self.path is None:
                raise ValueError(f"name={FILE} needs path=PATH, a YAML or JSON file of offsets")
            load_formation_file(self.path)  # its own checks, naming the file
        elif self.path is not None:
            raise ValueError(f"path is for name={FILE} only, got name={self.name!r}")
        self.name = names[0] if len(names) == 1 else names

    @property
    def names(self) -> tuple[str, ...]:
        """The formations of the run, in order."""
        return tuple(self.name) if isinstance(self.name, list) else (self.name,)

    def template(self, name: str, n_robots: int) -> Tensor:
        """The offsets ``[n, 2]`` of formation ``name`` (``"file"``: this config's file)."""
        if name != FILE:
            return formation_offsets(name, n_robots)
        offsets = load_formation_file(self.path)
        if len(offsets) != n_robots:
            raise ValueError(
                f"the formation file {self.path!r} has {len(offsets)} robots, not {n_robots}"
            )
        return offsets


# The fields of CorridorConfig that are the distribution of `random` (RandomCorridorConfig).
RANDOM_FIELDS = tuple(f.name for f in dataclasses.fields(RandomCorridorConfig))


@dataclass(kw_only=True)
class CorridorConfig:
    """``corridor/``: a corridor preset (docs/definitions.md §2); for ``random``, the
    distribution it draws from (the fields of :class:`envs.RandomCorridorConfig`, set in
    ``corridor/random.yaml``; null for the fixed presets, which ignore them)."""

    name: str
    length: list[float] | None = None
    narrow_parts: list[int] | None = None
    narrow_width: list[float] | None = None
    narrow_length: list[float] | None = None
    open_width: list[float] | None = None
    open_margin: float | None = None
    ramp_length: list[float] | None = None
    step_fraction: float | None = None
    bend: float | None = None
    vertices: int | None = None
    difficulty: float | None = None
    open_curriculum: bool | None = None
    turns: list[int] | None = None
    turn_angle: list[float] | None = None
    turn_radius: list[float] | None = None
    sharp_fraction: float | None = None
    rooms: list[int] | None = None
    room_width: list[float] | None = None
    room_length: list[float] | None = None
    goal_room: list[float] | None = None
    path: str | None = None  # name=file: a YAML/JSON corridor file (afor_trl.files)

    def __post_init__(self) -> None:
        if self.name not in CORRIDORS and self.name != FILE:
            raise ValueError(
                f"name must be one of {sorted(CORRIDORS)} or {FILE!r}, got {self.name!r}"
            )
        if self.name == FILE:
            if self.path is None:
                raise ValueError(f"name={FILE} needs path=PATH, a YAML or JSON corridor file")
            load_corridor_file(self.path)  # its own checks, naming the file
        elif self.path is not None:
            raise ValueError(f"path is for name={FILE} only, got name={self.name!r}")
        # A fixed preset ignores them (a random run's stored config evaluated with
        # corridor.name=curved keeps its distribution's keys).
        if self.name == "random":
            self.params()  # RandomCorridorConfig's own checks

    def build(self) -> str | Corridor:
        """What the simulator takes: the preset's name, or the file's :class:`Corridor`."""
        return load_corridor_file(self.path) if self.name == FILE else self.name

    def params(self) -> RandomCorridorConfig | None:
        """The distribution of ``random`` (unset fields: the simulator's defaults); ``None``
        for a fixed preset."""
        if self.name != "random":
            return None
        given = {k: getattr(self, k) for k in RANDOM_FIELDS if getattr(self, k) is not None}
        return RandomCorridorConfig(**given)


@dataclass(kw_only=True)
class AlgoConfig:
    """``algo/``: a method of docs/definitions.md §5, i.e. its reward weights and its message
    passing. The weights an ``algo/`` file leaves out are the simulator's
    (:class:`envs.RewardConfig`)."""

    name: str
    aggregation: str
    reward: RewardConfig

    def __post_init__(self) -> None:
        if self.aggregation not in AGGREGATIONS:
            raise ValueError(
                f"aggregation must be one of {list(AGGREGATIONS)}, got {self.aggregation!r}"
            )


@dataclass(kw_only=True)
class ModelConfig:
    """``model/``: the keyword arguments of :func:`afor_trl.modules.make_afor_actor_critic`."""

    comm_radius: float
    aggregation: str
    normalize_by_degree: bool
    shared_trunk: bool
    encoder_cells: list[int]
    latent_dim: int
    head_cells: int
    message_cells: int
    # The critic's own widths; None: the actor's (shared_trunk: only the head may differ).
    critic_encoder_cells: list[int] | None
    critic_latent_dim: int | None
    critic_head_cells: int | None

    def __post_init__(self) -> None:
        _positive(self.comm_radius, "comm_radius")
        if self.aggregation not in AGGREGATIONS:
            raise ValueError(
                f"aggregation must be one of {list(AGGREGATIONS)}, got {self.aggregation!r}"
            )
        for name in ("latent_dim", "head_cells", "message_cells"):
            _positive(getattr(self, name), name)
        for name in ("critic_latent_dim", "critic_head_cells"):
            if getattr(self, name) is not None:
                _positive(getattr(self, name), name)
        for name in ("encoder_cells", "critic_encoder_cells"):
            cells = getattr(self, name)
            if cells is not None and (not cells or min(cells) < 1):
                raise ValueError(f"{name} must be positive widths, got {cells}")
        if self.shared_trunk and (
            self.critic_encoder_cells is not None or self.critic_latent_dim is not None
        ):
            raise ValueError(
                "shared_trunk=true: the critic uses the actor's trunk, so critic_encoder_cells "
                "and critic_latent_dim must be null (only critic_head_cells may differ)"
            )


@dataclass(kw_only=True)
class EnvConfig:
    """``env/``: simulator options (:class:`envs.scenario.ScenarioConfig`, less the reward,
    which comes from ``algo.reward``). The keys ``env/default.yaml`` sets have no default here;
    the others are the simulator's own."""

    max_steps: int
    features: Any  # a feature-set name or a list of features
    n_rays: int
    ray_range: float = ScenarioConfig.ray_range
    start_jitter: float = ScenarioConfig.start_jitter
    radius: float = ScenarioConfig.radius
    v_max: float = ScenarioConfig.v_max
    a_max: float = ScenarioConfig.a_max
    dt: float = ScenarioConfig.dt
    waypoints: str
    gate_margin: float = ScenarioConfig.gate_margin
    drive: str = ScenarioConfig.drive  # holonomic | differential (envs.drive)
    # differential drive options (envs.drive.DifferentialDrive): track, wheel_radius,
    # wheel_speed_max, heading_gain, reverse; unset ones Husky-like
    differential: dict[str, Any] = field(default_factory=dict)
    safety: str  # none | brake: the low-level braking layer
    safety_margin: float = ScenarioConfig.safety_margin
    # The layer the policy is evaluated and executed with: validation (best_checkpoint.pt),
    # the end-of-run test, afor_trl.evaluate's and the export's default; null: safety's.
    # E.g. safety=none eval_safety=brake trains without the layer and selects with it.
    eval_safety: str | None

    def __post_init__(self) -> None:
        if self.eval_safety not in (None, *SAFETY_LAYERS):
            raise ValueError(
                f"eval_safety must be null or one of {SAFETY_LAYERS}, got {self.eval_safety!r}"
            )
        # The simulator's own checks, without building a simulator.
        ScenarioConfig(**self.options())

    def options(self) -> dict[str, Any]:
        """The keyword options of ``CorridorFormationEnv``."""
        options = dataclasses.asdict(self)
        del options["eval_safety"]
        if not isinstance(options["features"], str):
            options["features"] = tuple(options["features"])
        return options


@dataclass(kw_only=True)
class TrainConfig:
    """``train/``: PPO, collection, evaluation and checkpoint settings.

    Frames are team-steps (one step of one sub-env, all robots together), as TorchRL's collector
    counts them; a minibatch holds whole teams, because message passing needs every robot.
    """

    total_frames: int
    frames_per_batch: int
    num_envs: int
    epochs: int
    minibatch_size: int
    lr: float
    schedule: Schedule
    clip_epsilon: float
    gamma: float
    lmbda: float
    entropy_coef: float
    critic_coef: float
    separate_losses: bool  # a shared trunk trained by the policy loss only
    normalize_advantage: bool
    max_grad_norm: float
    # Ends an iteration's epochs early once a minibatch's approximate KL to the rollout
    # policy (afor_trl.ppo.approx_kl) exceeds 1.5 × target_kl, as Stable-Baselines3 does;
    # None: all epochs.
    target_kl: float | None
    eval_every: int  # iterations; 0: only after the last one
    eval_episodes: int
    # Which validation best_checkpoint.pt keeps (afor_trl.selection): "formation", a validation
    # SR of at least select_min_sr first, then the formation score (CFI, acceleration,
    # reversals); "sr", SR, team success, formation error (policies trained before).
    selection: str
    select_min_sr: float
    checkpoint_every: int  # iterations; a checkpoint is always written at the end
    stagger_episodes: bool  # first episodes truncated at random times (see the sim)
    # The end-of-run test of best_checkpoint.pt on the test split (afor_trl.evaluation):
    # episodes per cell (0: no test), and team sizes besides the run's own (null: the run's).
    test_episodes: int
    test_team_sizes: list[int] | None
    # Curriculum over corridor=random's `difficulty` (the narrow parts' depth): it starts at
    # curriculum_start and rises by curriculum_step (up to corridor.difficulty) after an
    # iteration whose training episodes reach a robot SR >= curriculum_threshold, once the
    # level has lasted an episode's worth of iterations (max_steps · num_envs / frames_per_batch,
    # rounded up). Off: null; a fixed preset has no difficulty, so it trains without one.
    curriculum: Curriculum | None
    curriculum_start: float
    curriculum_step: float
    curriculum_threshold: float
    # Imitation of a scripted controller (envs.heuristics.SCRIPTED, "reference"): each training
    # state is labelled with its command, and every PPO step adds teacher_coef times the mean
    # squared difference of the policy's deterministic action from it, in units of v_max
    # (afor_trl.ppo.imitation_loss); the weight falls linearly to 0 over the first
    # teacher_until of the run (a fraction in (0, 1]; null: constant). null: PPO alone.
    # teacher_frames > 0: before PPO, the actor is fitted to the teacher's commands over that
    # many team-steps the teacher drives (executed as the policy is), for teacher_epochs epochs.
    teacher: str | None
    teacher_coef: float
    teacher_until: float | None
    teacher_frames: int
    teacher_epochs: int

    def __post_init__(self) -> None:
        if self.teacher is not None and self.teacher not in SCRIPTED:
            raise ValueError(
                f"teacher must be one of {sorted(SCRIPTED)} or null, got {self.teacher!r}"
            )
        if not (math.isfinite(self.teacher_coef) and self.teacher_coef >= 0):
            raise ValueError(
                f"teacher_coef must be a finite number >= 0, got {self.teacher_coef!r}"
            )
        if self.teacher_until is not None and not 0 < self.teacher_until <= 1:
            raise ValueError(f"teacher_until must be in (0, 1] or null, got {self.teacher_until!r}")
        if not (isinstance(self.teacher_frames, int) and self.teacher_frames >= 0):
            raise ValueError(f"teacher_frames must be an integer >= 0, got {self.teacher_frames!r}")
        if self.teacher_frames and self.teacher is None:
            raise ValueError(
                f"teacher_frames={self.teacher_frames} needs a teacher to drive them "
                f"(train.teacher, one of {sorted(SCRIPTED)})"
            )
        _positive(self.teacher_epochs, "teacher_epochs")
        for name in (
            "total_frames",
            "frames_per_batch",
            "num_envs",
            "epochs",
            "minibatch_size",
            "lr",
            "clip_epsilon",
            "max_grad_norm",
            "eval_episodes",
            "checkpoint_every",
        ):
            _positive(getattr(self, name), name)
        if self.target_kl is not None:
            _positive(self.target_kl, "target_kl")
        if self.test_team_sizes is not None and (
            not self.test_team_sizes or min(self.test_team_sizes) < 2
        ):
            raise ValueError(f"test_team_sizes must be team sizes >= 2, got {self.test_team_sizes}")
        if self.selection not in SELECTIONS:
            raise ValueError(f"selection must be one of {list(SELECTIONS)}, got {self.selection!r}")
        for name in (
            "curriculum_start",
            "curriculum_step",
            "curriculum_threshold",
            "select_min_sr",
        ):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)!r}")
        for name in ("entropy_coef", "critic_coef", "eval_every", "test_episodes"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma!r}")
        if not 0 <= self.lmbda <= 1:
            raise ValueError(f"lmbda must be in [0, 1], got {self.lmbda!r}")
        if self.frames_per_batch % self.num_envs:
            raise ValueError(
                f"frames_per_batch={self.frames_per_batch} must be a multiple of "
                f"num_envs={self.num_envs} (each sub-env steps frames_per_batch / num_envs times)"
            )
        if self.minibatch_size > self.frames_per_batch:
            raise ValueError(
                f"minibatch_size={self.minibatch_size} exceeds frames_per_batch="
                f"{self.frames_per_batch} (both count team-steps)"
            )
        if self.frames_per_batch % self.minibatch_size:
            raise ValueError(
                f"frames_per_batch={self.frames_per_batch} must be a multiple of minibatch_size="
                f"{self.minibatch_size}, so that each epoch visits every frame once"
            )
        if self.total_frames < self.frames_per_batch:
            raise ValueError(
                f"total_frames={self.total_frames} is less than one batch "
                f"(frames_per_batch={self.frames_per_batch})"
            )

    @property
    def iterations(self) -> int:
        """Number of collect-and-update iterations (the collector rounds up to whole batches)."""
        return math.ceil(self.total_frames / self.frames_per_batch)


@dataclass(kw_only=True)
class TaskConfig:
    """``task/``: what a run trains on. ``corridor`` (the default) is this project's
    corridor-formation env, which ``formation/``, ``corridor/``, ``env/`` and ``n_robots``
    configure. ``vmas/<scenario>`` (``conf/task/vmas/``) is a VMAS scenario through TorchRL's
    ``VmasEnv`` (``pip install vmas``), trained by the same PPO loop with the ``model/`` modules
    (``model=gnn``) or MAPPO's multi-agent MLPs (``model=mlp``); the scenario's own reward, and
    ``formation``, ``corridor``, ``env`` and ``n_robots`` unused (docs/vmas.md)."""

    name: str  # corridor | vmas/<scenario>
    scenario: str | None = None  # vmas: the scenario's name (vmas.scenarios)
    scenario_kwargs: dict[str, Any] = field(default_factory=dict)  # vmas: the scenario's kwargs
    max_steps: int | None = None  # vmas: steps per episode
    model: str | None = None  # vmas: gnn | mlp
    # vmas, model=gnn: the observation features [start, stop) that hold each agent's position,
    # from which the message-passing graph is built (radius model.comm_radius, scenario units)
    position_slice: list[int] | None = None
    mlp_cells: int | None = None  # vmas, model=mlp: width of the two hidden layers (Tanh)
    centralised_critic: bool | None = None  # vmas, model=mlp: MAPPO (true) or IPPO (false)

    def __post_init__(self) -> None:
        vmas_keys = ("scenario", "max_steps", "model", "position_slice", "mlp_cells")
        if self.name == CORRIDOR_TASK:
            given = [k for k in vmas_keys if getattr(self, k) is not None]
            if given or self.scenario_kwargs or self.centralised_critic is not None:
                raise ValueError(
                    f"{', '.join(given) or 'scenario_kwargs'} is for task=vmas/<scenario> only"
                )
            return
        if not self.name.startswith(VMAS_TASK):
            raise ValueError(
                f"name must be {CORRIDOR_TASK!r} or '{VMAS_TASK}<scenario>', got {self.name!r}"
            )
        if importlib.util.find_spec("vmas") is None:
            raise ValueError(f"task={self.name} needs the vmas package: pip install vmas")
        import vmas

        known = [*vmas.scenarios, *vmas.mpe_scenarios, *vmas.debug_scenarios]
        if self.scenario not in known:
            raise ValueError(
                f"scenario must be one of VMAS's scenarios ({', '.join(vmas.scenarios)}; or "
                f"its MPE and debug ones), got {self.scenario!r}"
            )
        if self.model not in TASK_MODELS:
            raise ValueError(f"model must be one of {list(TASK_MODELS)}, got {self.model!r}")
        if not (isinstance(self.max_steps, int) and self.max_steps > 0):
            raise ValueError(f"max_steps must be an integer > 0, got {self.max_steps!r}")
        if self.model == "gnn":
            ps = self.position_slice
            if ps is None or len(ps) != 2 or not 0 <= ps[0] < ps[1] or ps[1] - ps[0] != 2:
                raise ValueError(
                    f"position_slice must be [start, start + 2], the observation features "
                    f"holding each agent's 2-D position, got {ps}"
                )
        else:
            if not (isinstance(self.mlp_cells, int) and self.mlp_cells > 0):
                raise ValueError(f"mlp_cells must be an integer > 0, got {self.mlp_cells!r}")
            if self.centralised_critic is None:
                raise ValueError("centralised_critic must be true (MAPPO) or false (IPPO)")

    @property
    def is_vmas(self) -> bool:
        return self.name.startswith(VMAS_TASK)


@dataclass(kw_only=True)
class Config:
    """The whole training config: ``conf/config.yaml`` with its groups."""

    task: TaskConfig
    formation: FormationConfig
    corridor: CorridorConfig
    algo: AlgoConfig
    model: ModelConfig
    train: TrainConfig
    env: EnvConfig
    n_robots: Any  # a team size >= 2, or a list of them that one policy trains on
    seed: int
    device: str
    threads: int  # torch's intra-op CPU threads for the run
    # auto: continue the run directory's checkpoint.pt when there is one (a requeued job goes
    # on by itself); a path: continue that checkpoint; null: start afresh in an empty directory
    resume: str | None
    logger: LoggerKind
    logger_options: LoggerOptions

    def __post_init__(self) -> None:
        sizes = list(self.n_robots) if isinstance(self.n_robots, list | tuple) else [self.n_robots]
        if not sizes or len(set(sizes)) != len(sizes):
            raise ValueError(
                f"n_robots must be a team size or a list of distinct ones, got {sizes}"
            )
        for n in sizes:
            if isinstance(n, bool) or not isinstance(n, int) or not 2 <= n <= MAX_ROBOTS:
                raise ValueError(
                    f"n_robots must be integers in [2, {MAX_ROBOTS}], got {n!r} in {sizes}"
                )
        self.n_robots = sizes[0] if len(sizes) == 1 else sizes
        if self.formation.name == FILE:
            count = len(load_formation_file(self.formation.path))
            if sizes != [count]:
                raise ValueError(
                    f"the formation file {self.formation.path!r} has {count} robots: "
                    f"n_robots must be {count}, got {self.n_robots}"
                )
        if not 0 <= self.seed < MAX_SEED:
            raise ValueError(
                f"seed must be in [0, {MAX_SEED}) (the validation and test splits' seeds lie "
                f"above it, see afor_trl.evaluation.split_seed), got {self.seed}"
            )
        if self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {self.threads}")
        if self.task.is_vmas and self.train.teacher is not None:
            raise ValueError(
                f"train.teacher={self.train.teacher} drives the corridor env's robots; "
                f"task={self.task.name} has no teacher (train.teacher=null)"
            )
        tasks = len(self.tasks) if not self.task.is_vmas else 1
        if tasks > MAX_TASKS:
            raise ValueError(
                f"{tasks} formation × team-size tasks; at most {MAX_TASKS} train together"
            )
        tc = self.train
        for name in ("num_envs", "frames_per_batch"):
            if getattr(tc, name) % tasks:
                raise ValueError(
                    f"train.{name}={getattr(tc, name)} must be a multiple of the number of "
                    f"formation × team-size tasks ({tasks}): each task gets an equal share"
                )
        if tc.frames_per_batch // tasks < tc.frames_per_batch // tc.minibatch_size:
            raise ValueError(
                f"train.frames_per_batch={tc.frames_per_batch} gives each of the {tasks} tasks "
                f"fewer frames than the {tc.frames_per_batch // tc.minibatch_size} minibatches "
                "of an epoch"
            )
        if (tc.frames_per_batch // tasks) % (tc.num_envs // tasks):
            raise ValueError(
                f"train.frames_per_batch / tasks = {tc.frames_per_batch // tasks} must be a "
                f"multiple of train.num_envs / tasks = {tc.num_envs // tasks}"
            )
        try:
            device = torch.device(self.device)
        except RuntimeError as err:
            raise ValueError(f"device={self.device!r} is not a torch device: {err}") from None
        if device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError(
                f"device={self.device!r} but CUDA is not available (torch {torch.__version__}, "
                f"{'no CUDA build' if torch.version.cuda is None else 'no GPU visible'}); "
                "use device=cpu"
            )
        if self.resume not in (None, RESUME_AUTO) and not os.path.isfile(self.resume):
            raise ValueError(f"resume={self.resume!r}: no such checkpoint file")
        package = LOGGER_PACKAGES.get(self.logger)
        if package is not None and importlib.util.find_spec(package) is None:
            raise ValueError(
                f"logger={self.logger.value} needs the {package} package: pip install {package}"
            )

    @property
    def team_sizes(self) -> tuple[int, ...]:
        """The team sizes of the run, in order."""
        return tuple(self.n_robots) if isinstance(self.n_robots, list) else (self.n_robots,)

    @property
    def tasks(self) -> tuple[tuple[str, int], ...]:
        """``(formation, n_robots)`` of every task the run trains on together: each formation
        at each team size."""
        return tuple((f, n) for f in self.formation.names for n in self.team_sizes)

    def executed(self) -> Config:
        """A copy of this config as its policy is evaluated and executed: ``env.safety`` is
        ``env.eval_safety`` where that is set (validation and test of a run, the default of
        ``afor_trl.evaluate`` and of the export), training's own where it is null."""
        safety = self.env.safety if self.env.eval_safety is None else self.env.eval_safety
        env = dataclasses.replace(self.env, safety=safety, eval_safety=None)
        return dataclasses.replace(self, env=env)
