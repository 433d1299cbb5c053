"""Evaluate trained policies, or the L&F heuristic, with every metric of SPEC §6.

    python -m afor_trl.evaluate checkpoint=checkpoints/no_layer/afor_wedge_n3-5-7-9_random_s0.pt
    python -m afor_trl.evaluate checkpoint='[a.pt,b.pt,c.pt]' corridor=narrowing n_robots=5
    python -m afor_trl.evaluate algo=lf formation=line corridor=bridge n_robots=7
    python -m afor_trl.evaluate checkpoint=a.pt corridor=my_corridor.yaml out=eval/mine

``checkpoint`` is a policy file of ``checkpoints/`` or a run's ``best_checkpoint.pt`` (or a
list of them: the training seeds of one method, evaluated on the same episodes); ``algo=lf``
evaluates the leader-follower heuristic instead. ``formation``, ``corridor`` and ``n_robots``
default to the checkpoint's (its first formation and team size; L&F: a wedge of 5 in
``narrowing``). ``corridor`` is a preset, ``random`` (held-out draws of the test split),
``user`` (the README's corridor) or a corridor file (:func:`load_corridor_file`). Every method
and training seed sees the same ``episodes`` episodes, fixed by ``seed``, the cell and
``split``; the policies act deterministically. Writes to ``out``:

- ``metrics.json``: one row of the schema of ``afor_trl.experiments`` (SR, team SR and CFI in
  percent, with 95 % confidence intervals of a two-stage bootstrap over training seeds and
  episodes, :func:`afor_trl.metrics.bootstrap_ci`; the oscillation figures; each seed's means);
- ``metrics.md``: the same as a table;
- ``trajectories.png``: three episodes in the style of the paper's Fig. 5 (one colour per
  robot, walls in grey, the formation drawn where it changes) and ``episode.gif``.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import hydra
import torch
from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torch import Tensor, nn

from afor_trl.checkpoint import RESUME_MAY_DIFFER, _flatten, load_policy
from afor_trl.config import (
    MAX_ROBOTS,
    MAX_SEED,
    Config,
    ConfigError,
    compose_config,
    config_dir,
    config_with_overrides,
    validate,
)
from afor_trl.decentralised import Communication, DecentralisedPolicy
from afor_trl.env import CorridorFormationEnv
from afor_trl.evaluation import SPLITS, USER, formation_arg, make_env, split_seed
from afor_trl.files import (
    FILE,
    FileSpecError,
    is_file_spec,
    load_corridor_file,
    load_formation_file,
)
from afor_trl.metrics import (
    CFI_DELTAS,
    Episodes,
    bootstrap_ci,
    collect_episodes,
    episode_scores,
    template_width,
)
from afor_trl.modules import make_afor_actor_critic
from envs import CORRIDORS, FORMATIONS
from envs.heuristics import Greedy, LeaderFollower
from envs.scenario import SAFETY_LAYERS

__all__ = [
    "LEARNED",
    "METHODS",
    "EvaluateConfig",
    "Method",
    "Perturbation",
    "PerturbedPolicy",
    "ScriptedPolicy",
    "episode_seed",
    "evaluate_method",
    "format_ci",
    "load_corridor_file",
    "load_formation_file",
    "load_method",
    "draw_episode",
    "plot_trajectories",
    "summarise",
    "write_table",
]

log = logging.getLogger(__name__)

LEARNED = ("afor", "bl", "dgnn")
# Scripted controllers (envs.heuristics): L&F, the paper's baseline, and greedy, a reference
# for the braking layer (every robot straight to its waypoint, no formation).
SCRIPTED = {"lf": LeaderFollower, "greedy": Greedy}
METHODS = (*LEARNED, *SCRIPTED)
EXIT_BAD_CONFIG = 2
# The episode seeds of a cell depend on its corridor and team size only (not on the method,
# the formation or the training seed), so that every method meets the same corridors.
_CORRIDOR_IDS = {name: k for k, name in enumerate(("narrowing", "bridge", "curved", "random"))}
_CORRIDOR_IDS[USER] = 4
_FILE_ID = 5
# The formation counts as changed while its width is below 80 % of the template's, and back
# above 90 % (hysteresis): the markers of plot_trajectories().
SQUEEZED, RECOVERED = 0.8, 0.9


@dataclass
class EvaluateConfig:
    """``conf/tools/evaluate.yaml``: the keys of ``python -m afor_trl.evaluate``."""

    checkpoint: Any = None  # a policy file or training checkpoint, or a list (training seeds)
    algo: str | None = None  # lf: the leader-follower heuristic; else the checkpoint's method
    formation: str | None = None  # default: the checkpoint's first (L&F: wedge)
    corridor: str | None = None  # preset, random, user or a file; default: the checkpoint's
    n_robots: int | None = None  # default: the checkpoint's first team size (L&F: 5)
    episodes: int = 100
    seed: int = 0  # of the episodes (with the cell and the split)
    split: str = "test"
    deltas: list[float] = field(default_factory=lambda: list(CFI_DELTAS))
    max_steps: int | None = None  # default: the checkpoint's env.max_steps
    drive: str | None = None  # holonomic | differential (envs.drive); default: the checkpoint's
    safety: str | None = None  # none | brake (the braking layer); default: the checkpoint's
    # Robustness (Perturbation): noise on observations and commands, a robot that stops.
    obs_noise: float = 0.0
    action_noise: float = 0.0  # m/s
    stall_robot: int | None = None
    stall_step: int = 40
    # central: one computation for the team (as trained); decentralised: each robot on its
    # own observation and the messages it receives (afor_trl.decentralised).
    execution: str = "central"
    comm_radius: float | None = None  # decentralised: the radio's range (null: the trained one)
    message_drop: float = 0.0  # decentralised: probability that a message is lost
    message_delay: int = 0  # decentralised: steps from sending to receiving
    out: str = "outputs/evaluate"
    plots: bool = True  # trajectories.png and episode.gif
    device: str = "cpu"
    threads: int = 1

    def __post_init__(self) -> None:
        paths = self.checkpoints
        if self.algo is not None and self.algo not in METHODS:
            raise ValueError(f"algo must be one of {list(METHODS)} or null, got {self.algo!r}")
        if self.algo in SCRIPTED and paths:
            raise ValueError(f"algo={self.algo} is a scripted controller: it takes no checkpoint")
        if self.algo not in SCRIPTED and not paths:
            raise ValueError("give checkpoint=PATH (or a list of them), or algo=lf / greedy")
        for p in paths:
            if not Path(p).is_file():
                raise ValueError(f"checkpoint {p!r}: no such file")
        if self.formation is not None:
            if is_file_spec(self.formation):
                load_formation_file(self.formation)  # its own checks, naming the file
            elif self.formation not in FORMATIONS:
                raise ValueError(
                    f"formation must be one of {sorted(FORMATIONS)} or a YAML/JSON formation "
                    f"file, got {self.formation!r}"
                )
        if self.corridor is not None:
            if is_file_spec(self.corridor):
                load_corridor_file(self.corridor)
            elif self.corridor not in (*CORRIDORS, USER):
                raise ValueError(
                    f"corridor must be one of {sorted([*CORRIDORS, USER])} or a YAML/JSON "
                    f"corridor file, got {self.corridor!r}"
                )
        if self.n_robots is not None and not 2 <= self.n_robots <= MAX_ROBOTS:
            raise ValueError(f"n_robots must be in [2, {MAX_ROBOTS}], got {self.n_robots}")
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        if not 0 <= self.seed < MAX_SEED:
            raise ValueError(f"seed must be in [0, {MAX_SEED}), got {self.seed}")
        if self.split not in SPLITS or self.split == "train":
            raise ValueError(f"split must be validation or test, got {self.split!r}")
        if not self.deltas or any(not (d > 0 and math.isfinite(d)) for d in self.deltas):
            raise ValueError(f"deltas must be positive distances (m), got {list(self.deltas)}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")
        if self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {self.threads}")
        if self.drive not in (None, "holonomic", "differential"):
            raise ValueError(f"drive must be holonomic or differential, got {self.drive!r}")
        if self.safety not in (None, *SAFETY_LAYERS):
            raise ValueError(f"safety must be one of {SAFETY_LAYERS}, got {self.safety!r}")
        _ = self.perturbation  # its own checks
        if self.execution not in ("central", "decentralised"):
            raise ValueError(f"execution must be central or decentralised, got {self.execution!r}")
        comm = Communication(self.comm_radius, self.message_drop, self.message_delay)
        if self.execution == "central" and comm != Communication():
            raise ValueError(
                "comm_radius, message_drop and message_delay need execution=decentralised"
            )

    @property
    def communication(self) -> Communication | None:
        if self.execution == "central":
            return None
        return Communication(self.comm_radius, self.message_drop, self.message_delay)

    @property
    def perturbation(self) -> Perturbation:
        return Perturbation(self.obs_noise, self.action_noise, self.stall_robot, self.stall_step)

    @property
    def checkpoints(self) -> list[str]:
        if self.checkpoint is None:
            return []
        if isinstance(self.checkpoint, list | tuple):
            return [str(p) for p in self.checkpoint]
        return [str(self.checkpoint)]


ConfigStore.instance().store(name="evaluate_schema", node=EvaluateConfig)


class ScriptedPolicy:
    """A scripted controller ``controller(sim) -> action [B, n, 2]`` (``envs.heuristics``) as a
    TensorDict policy of ``env``, usable wherever a trained actor is."""

    def __init__(self, env: CorridorFormationEnv, controller: Callable) -> None:
        self.env, self.controller = env, controller

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        td.set(self.env.action_key, self.controller(self.env.sim).to(td.device))
        return td


@dataclass
class Perturbation:
    """What goes wrong on real robots, for robustness evaluation (all off by default).

    Attributes:
        obs_noise: std of Gaussian noise added to every observation feature, in its own units
            (m, m/s, or unit-vector components), independently per robot and step.
        action_noise: std (m/s) of Gaussian noise added to each command component.
        stall_robot: the slot of a robot that stops responding (its commands become zero)
            from ``stall_step`` on; ``None``: none does.
        stall_step: the step at which it stops.
        seed: of the noise (reproducible, and apart from the global torch RNG).
    """

    obs_noise: float = 0.0
    action_noise: float = 0.0
    stall_robot: int | None = None
    stall_step: int = 40
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("obs_noise", "action_noise"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a number >= 0, got {value!r}")
        if self.stall_robot is not None and self.stall_robot < 0:
            raise ValueError(f"stall_robot must be a robot's slot >= 0, got {self.stall_robot}")
        if self.stall_step < 0:
            raise ValueError(f"stall_step must be >= 0, got {self.stall_step}")

    @property
    def active(self) -> bool:
        return bool(self.obs_noise or self.action_noise or self.stall_robot is not None)

    def describe(self) -> str:
        parts = []
        if self.obs_noise:
            parts.append(f"observation noise σ={self.obs_noise:g}")
        if self.action_noise:
            parts.append(f"action noise σ={self.action_noise:g} m/s")
        if self.stall_robot is not None:
            parts.append(f"robot {self.stall_robot} stops at step {self.stall_step}")
        return ", ".join(parts) or "none"


class PerturbedPolicy:
    """``policy`` acting on noisy observations, its commands noisy, one robot stalled
    (:class:`Perturbation`); the env's own TensorDict keeps the true observations."""

    def __init__(self, policy: Callable, env: CorridorFormationEnv, perturbation: Perturbation):
        self.policy, self.env, self.p = policy, env, perturbation
        if perturbation.stall_robot is not None and perturbation.stall_robot >= env.sim.n:
            raise ConfigError(
                f"stall_robot={perturbation.stall_robot} but the team has {env.sim.n} robots"
            )
        self.generator = torch.Generator(device=env.device).manual_seed(perturbation.seed)

    def _noise(self, like: Tensor, std: float) -> Tensor:
        return std * torch.randn(like.shape, generator=self.generator, device=like.device)

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        key, obs_key = self.env.action_key, ("agents", "observation")
        seen = td.clone()
        if self.p.obs_noise:
            obs = seen.get(obs_key)
            seen.set(obs_key, obs + self._noise(obs, self.p.obs_noise))
        action = self.policy(seen).get(key)
        if self.p.action_noise:
            action = action + self._noise(action, self.p.action_noise)
        if self.p.stall_robot is not None:
            stalled = (self.env.sim.steps >= self.p.stall_step).to(action.device)  # [B]
            action = action.clone()
            action[..., self.p.stall_robot, :] *= (~stalled).to(action.dtype).unsqueeze(-1)
        td.set(key, action)
        return td


@dataclass
class Method:
    """The policies of one method: one actor per training seed (none for L&F), with the
    config they were trained with (L&F: the default config's simulator options)."""

    name: str
    config: Config
    actors: list[nn.Module]
    seeds: list[int]
    paths: list[str]


def _actor(config: Config, state: dict) -> nn.Module:
    actor, _ = make_afor_actor_critic(make_env(config, 1, 0), **dataclasses.asdict(config.model))
    actor.load_state_dict(state["actor"])
    return actor.eval()


_SEED_KEYS = ("seed", *RESUME_MAY_DIFFER)


def load_method(paths: Sequence[str | Path], device: str = "cpu") -> Method:
    """The policies of ``paths`` (the training seeds of one setting).

    Raises:
        ConfigError: a file that holds no policy, or policies trained with different setups
            (other than the seed), or the same seed twice.
    """
    configs, actors, seeds = [], [], []
    reference = None
    for path in paths:
        state = load_policy(path, device)
        config = validate(config_with_overrides(state["config"], [f"device={device}"]))
        flat = {k: v for k, v in _flatten(state["config"]).items() if k not in _SEED_KEYS}
        if reference is None:
            reference = (path, flat)
        elif flat != reference[1]:
            keys = sorted(
                k for k in flat.keys() | reference[1].keys() if flat.get(k) != reference[1].get(k)
            )
            raise ConfigError(
                f"checkpoints {reference[0]} and {path} were trained with different setups "
                f"({', '.join(keys)}): a list of checkpoints is the training seeds of one method"
            )
        configs.append(config.executed())  # with the braking layer it was selected with
        actors.append(_actor(config, state))
        seeds.append(config.seed)
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"the checkpoints repeat a training seed: seeds {seeds}")
    return Method(configs[0].algo.name, configs[0], actors, seeds, [str(p) for p in paths])


def lf_method(formation: str, n_robots: int, device: str = "cpu", name: str = "lf") -> Method:
    """L&F (or ``name``, another scripted controller of :data:`SCRIPTED`) with the default
    config's simulator options (those the policies train with), without the braking layer
    (``env.safety="none"``, as in the paper; set ``config.env.safety`` for it)."""
    base = "wedge" if is_file_spec(formation) else formation  # a file: passed to the env
    config = validate(
        compose_config([f"formation={base}", f"n_robots={n_robots}", f"device={device}"])
    )
    config.env.safety, config.env.eval_safety = "none", None
    return Method(name, config, [], [], [])


def episode_seed(split: str, seed: int, corridor: str, n_robots: int) -> int:
    """The seed of the episodes of a cell: the same for every method, formation and training
    seed, different between corridors and team sizes."""
    task = _CORRIDOR_IDS.get(corridor, _FILE_ID) * 8 + (n_robots - 2) % 8
    return split_seed(split, seed, task)


def _env(method: Method, formation: str, corridor: str, n: int, episodes: int, seed: int):
    try:
        return make_env(
            method.config, episodes, seed, formation=formation, n_robots=n, corridor=corridor
        )
    except FileSpecError as err:
        raise ConfigError(str(err)) from None
    except ValueError as err:
        raise ConfigError(
            f"cannot set up {n} robots in formation {formation!r} on corridor {corridor!r}: {err}"
        ) from None


def evaluate_method(
    method: Method,
    formation: str,
    corridor: str,
    n_robots: int,
    *,
    episodes: int = 100,
    seed: int = 0,
    split: str = "test",
    deltas: Sequence[float] = CFI_DELTAS,
    max_steps: int | None = None,
    perturbation: Perturbation | None = None,
    communication: Communication | None = None,
) -> tuple[list[dict[str, Tensor]], Episodes]:
    """Every policy of ``method`` on the same ``episodes`` episodes of one cell.

    Returns:
        ``(scores, episodes)``: per training seed (L&F: one), the ``[E]`` per-episode figures
        of :func:`afor_trl.metrics.episode_scores`; the first policy's :class:`Episodes`.

    Raises:
        ConfigError: the cell cannot be set up (e.g. a world too small for the team).
    """
    seed_ = episode_seed(split, seed, corridor, n_robots)
    env = _env(method, formation, corridor, n_robots, episodes, seed_)
    steps = method.config.env.max_steps if max_steps is None else max_steps
    policies = method.actors or [ScriptedPolicy(env, SCRIPTED[method.name]())]
    scores, first = [], None
    for policy in policies:
        if communication is not None and method.actors:  # each robot on its own (L&F: none)
            policy = DecentralisedPolicy(policy, env, communication)
        if perturbation is not None and perturbation.active:
            policy = PerturbedPolicy(policy, env, perturbation)
        episodes_ = collect_episodes(env, policy, seed_, steps)
        scores.append(episode_scores(episodes_, deltas))
        first = episodes_ if first is None else first
    return scores, first


def summarise(
    method: Method,
    formation: str,
    corridor: str,
    n_robots: int,
    scores: list[dict[str, Tensor]],
    deltas: Sequence[float] = CFI_DELTAS,
    episode_seed_: int | None = None,
) -> dict[str, Any]:
    """One row of the experiments' schema from :func:`evaluate_method`'s ``scores``: means
    and 95 % intervals; SR, team SR and CFI in percent."""

    def stat(key: str, scale: float = 1.0) -> tuple[float, list[float]]:
        mean, (lo, hi) = bootstrap_ci([s[key] for s in scores])
        return mean * scale, [lo * scale, hi * scale]

    row: dict[str, Any] = {
        "method": method.name,
        "formation": formation,
        "corridor": corridor if corridor in CORRIDORS or corridor == USER else str(corridor),
        "n_robots": n_robots,
        "train_seeds": list(method.seeds),
        "episodes": int(scores[0]["sr"].numel()),
    }
    row["sr"], row["sr_ci"] = stat("sr", 100)
    row["team_sr"], row["team_sr_ci"] = stat("team_sr", 100)
    row["cfi"], row["cfi_ci"] = {}, {}
    for d in deltas:
        row["cfi"][f"{d:g}"], row["cfi_ci"][f"{d:g}"] = stat(f"cfi/{d:g}", 100)
    for key in ("osc_accel", "osc_reversals", "path_efficiency", "formation_error"):
        row[key], row[f"{key}_ci"] = stat(key)
    row["per_seed"] = {
        key: [s[key].nanmean().item() for s in scores]
        for key in ("sr", "team_sr", f"cfi/{deltas[0]:g}", "osc_accel")
    }
    row["checkpoints"] = list(method.paths)
    if episode_seed_ is not None:
        row["episode_seed"] = episode_seed_
    return row


def format_ci(value: float, ci: Sequence[float], digits: int = 1) -> str:
    """``mean [low, high]`` for a table; ``–`` for an undefined (NaN) mean."""
    if math.isnan(value):
        return "–"
    return f"{value:.{digits}f} [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"


def write_table(rows: list[dict[str, Any]], path: str | Path, title: str, note: str = "") -> str:
    """``rows`` as a markdown table (means with 95 % intervals) at ``path``; returns it."""
    deltas = list(rows[0]["cfi"]) if rows else []
    head = (
        "| method | formation | corridor | n | seeds | SR % | team SR % | "
        + " | ".join(f"CFI δ={d}" for d in deltas)
        + " | accel (m/s²) | reversals (1/s) | path eff. |"
    )
    lines = [f"# {title}", "", note, "", head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        seeds = len(r["train_seeds"]) or "–"
        lines.append(
            f"| {r['method']} | {r['formation']} | {r['corridor']} | {r['n_robots']} | {seeds} | "
            f"{format_ci(r['sr'], r['sr_ci'])} | {format_ci(r['team_sr'], r['team_sr_ci'])} | "
            + " | ".join(format_ci(r["cfi"][d], r["cfi_ci"][d]) for d in deltas)
            + f" | {format_ci(r['osc_accel'], r['osc_accel_ci'], 3)}"
            f" | {format_ci(r['osc_reversals'], r['osc_reversals_ci'], 3)}"
            f" | {format_ci(r['path_efficiency'], r['path_efficiency_ci'], 3)} |"
        )
    text = "\n".join(lines) + "\n"
    Path(path).write_text(text)
    return text


def formation_changes(episodes: Episodes, index: int) -> list[int]:
    """The steps of episode ``index`` at which the team squeezes (its width on the corridor's
    lateral axis falls below 80 % of the template's) or recovers (back above 90 %)."""
    from afor_trl.metrics import free_width

    T = int(episodes.steps[index])
    pos = episodes.position[index : index + 1, : T + 1]
    corridor = episodes.corridor.index(index)
    _, lateral = free_width(corridor, pos)
    lat = (pos * lateral.unsqueeze(-2)).sum(-1)[0]  # [T + 1, n]
    ratio = (lat.amax(-1) - lat.amin(-1)) / max(template_width(episodes.template), 1e-6)
    changes, squeezed = [], bool(ratio[0] < SQUEEZED)
    for t in range(1, T + 1):
        if not squeezed and ratio[t] < SQUEEZED or squeezed and ratio[t] > RECOVERED:
            squeezed = not squeezed
            changes.append(t)
    return changes


def draw_episode(episodes: Episodes, k: int, ax, title: str = "") -> None:
    """Episode ``k`` on ``ax`` in the style of the paper's Fig. 5: one colour per robot, walls
    in grey, goals as crosses, and the formation (template neighbours joined) at the start, at
    each :func:`formation_changes` step (◆ squeezing, ■ recovering) and at the end."""
    from matplotlib.collections import LineCollection

    from envs.formations import template_edges
    from envs.render import setup_axes

    ei, ej = template_edges(episodes.template.cpu()).triu(1).nonzero(as_tuple=True)
    T = int(episodes.steps[k])
    pos = episodes.position[k, : T + 1].cpu()
    colours = setup_axes(ax, episodes.corridor, episodes.goal[k], k)
    for i, c in enumerate(colours):
        ax.plot(pos[:, i, 0], pos[:, i, 1], color=c, lw=1.2)
    marks, squeezing = [(0, "o")], True
    for t in formation_changes(episodes, k):
        marks.append((t, "D" if squeezing else "s"))
        squeezing = not squeezing
    marks.append((T, "o"))
    for t, marker in marks:
        p = pos[t]
        segments = torch.stack([p[ei], p[ej]], 1).numpy()
        ax.add_collection(LineCollection(segments, colors="0.4", linewidths=0.6, ls="--"))
        ax.scatter(p[:, 0], p[:, 1], c=colours, marker=marker, s=22, edgecolors="k", lw=0.4)
    # Zoom on where the team went (and the corridor between).
    seen = torch.cat([pos.reshape(-1, 2), episodes.corridor.centreline[k].cpu()])
    lo, hi = seen.min(0).values, seen.max(0).values
    margin = 0.6
    ax.set_xlim(lo[0].item() - margin, hi[0].item() + margin)
    ax.set_ylim(lo[1].item() - margin, hi[1].item() + margin)
    reached = int((episodes.arrived_at[k] >= 0).sum())
    ok = int(episodes.success[k].sum())
    head = f"{title}\n" if title else ""
    ax.set_title(
        f"{head}{reached}/{len(colours)} at goal, {ok} without collision, {T * episodes.dt:.1f} s",
        fontsize=8,
    )


def plot_trajectories(episodes: Episodes, path: str | Path, title: str, count: int = 3) -> None:
    """The first ``count`` episodes side by side (:func:`draw_episode`), saved at ``path``."""
    from matplotlib.figure import Figure

    count = min(count, episodes.position.shape[0])
    fig = Figure(figsize=(3.4 * count, 5.2))
    for k, ax in enumerate(fig.subplots(1, count, squeeze=False)[0]):
        draw_episode(episodes, k, ax)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def run(cfg: EvaluateConfig, out: Path) -> dict[str, Any]:
    """``python -m afor_trl.evaluate`` without Hydra: evaluates, writes ``out/`` and returns
    the row of ``metrics.json``."""
    torch.set_num_threads(cfg.threads)
    if cfg.algo in SCRIPTED:
        formation = cfg.formation or "wedge"
        n = len(load_formation_file(formation)) if is_file_spec(formation) else cfg.n_robots or 5
        method = lf_method(formation, n, cfg.device, cfg.algo)
        corridor = cfg.corridor or "narrowing"
    else:
        method = load_method(cfg.checkpoints, cfg.device)
        if cfg.algo is not None and cfg.algo != method.name:
            raise ConfigError(f"algo={cfg.algo} but the checkpoints are {method.name}'s policies")
        corridor = cfg.corridor or method.config.corridor.name
    config = method.config
    if cfg.drive is not None:  # the same policies, executed by other robots
        config.env.drive = cfg.drive
    if cfg.safety is not None:  # the same policies, with or without the braking layer
        config.env.safety = cfg.safety
    formation = cfg.formation or config.formation.names[0]
    n = cfg.n_robots or config.team_sizes[0]
    if is_file_spec(formation) or formation == FILE:
        count = len(formation_arg(config, formation))
        if cfg.n_robots not in (None, count):
            raise ConfigError(f"the formation {formation!r} has {count} robots, not {cfg.n_robots}")
        n = count
    if (
        method.actors
        and formation not in config.formation.names
        and "slot_offset" not in config.env.features
    ):
        raise ConfigError(
            f"the checkpoints were trained on {list(config.formation.names)} and observe no "
            f"slot_offset: they cannot tell a {formation} from their own formation"
        )
    if method.actors and formation not in config.formation.names:
        log.warning("the checkpoints never trained on a %s", formation)
    seed = episode_seed(cfg.split, cfg.seed, corridor, n)
    log.info(
        "%s (%d policies) on %s, %s of %d, %d %s episodes (seed %d)",
        method.name,
        max(len(method.actors), 1),
        corridor,
        formation,
        n,
        cfg.episodes,
        cfg.split,
        seed,
    )
    scores, episodes = evaluate_method(
        method,
        formation,
        corridor,
        n,
        episodes=cfg.episodes,
        seed=cfg.seed,
        split=cfg.split,
        deltas=cfg.deltas,
        max_steps=cfg.max_steps,
        perturbation=cfg.perturbation,
        communication=cfg.communication,
    )
    row = summarise(method, formation, corridor, n, scores, cfg.deltas, seed)
    row["drive"] = config.env.drive
    row["safety"] = config.env.safety
    row["perturbation"] = cfg.perturbation.describe()
    row["execution"] = cfg.execution
    if cfg.communication is not None:
        row["communication"] = cfg.communication.describe(config.model.comm_radius)
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(row, indent=1))
    title = f"{method.name} — {formation} of {n}, {Path(corridor).name}"
    if config.env.drive != "holonomic":
        title += f", {config.env.drive} drive"
    if config.env.safety != "none":
        title += f", safety={config.env.safety}"
    note = (
        f"{cfg.episodes} {cfg.split}-split episodes (seed {seed}) per training seed "
        f"{method.seeds or '(none: heuristic)'}; deterministic policies. Means with 95 % "
        "intervals (two-stage bootstrap over training seeds and episodes). CFI as in "
        "SPEC §6; it is read beside SR, since a team that never moves keeps its shape."
    )
    write_table([row], out / "metrics.md", title, note)
    if cfg.plots:
        from envs.render import animate_positions

        plot_trajectories(episodes, out / "trajectories.png", title)
        T = int(episodes.steps[0])
        animate_positions(
            episodes.corridor,
            episodes.goal[0],
            episodes.position[0, : T + 1],
            episodes.radius,
            episodes.dt,
            path=out / "episode.gif",
            stride=4,
            fps=10,
        )
    log.info(
        "SR %.1f %% %s, CFI(δ=%s) %.1f, accel %.3f m/s², reversals %.3f /s; wrote %s",
        row["sr"],
        [round(v, 1) for v in row["sr_ci"]],
        f"{cfg.deltas[0]:g}",
        row["cfi"][f"{cfg.deltas[0]:g}"],
        row["osc_accel"],
        row["osc_reversals"],
        out,
    )
    return row


def run_tool(cfg: DictConfig, run: Callable[[Any, Path], Any], name: str) -> None:
    """The body of a ``conf/tools`` command's Hydra main: validates ``cfg`` against its schema
    and calls ``run(config, output_dir)``; a bad value is logged and exits with status 2."""
    try:
        try:
            config = OmegaConf.to_object(cfg)
        except ValueError as err:
            raise ConfigError(f"invalid {name} config: {err}") from None
        run(config, Path(HydraConfig.get().runtime.output_dir))
    except ConfigError as err:
        log.error("%s", err)
        sys.exit(EXIT_BAD_CONFIG)


@hydra.main(config_path=str(config_dir() / "tools"), config_name="evaluate", version_base=None)
def main(cfg: DictConfig) -> None:
    """``python -m afor_trl.evaluate [key=value ...]``; a bad value exits with status 2."""
    run_tool(cfg, run, "evaluate")


if __name__ == "__main__":
    main()
