"""Evaluate trained policies, or a scripted controller, with every metric of docs/definitions.md §6.

    python -m afor_trl.evaluate checkpoint=checkpoints/default/afor_wedge_n3-5-7-9_random_s0.pt
    python -m afor_trl.evaluate checkpoint='[a.pt,b.pt,c.pt]' corridor=narrowing n_robots=5
    python -m afor_trl.evaluate algo=lf formation=line corridor=bridge n_robots=7
    python -m afor_trl.evaluate checkpoint=a.pt corridor=my_corridor.yaml out=eval/mine

``checkpoint`` is a policy file of ``checkpoints/`` or a run's ``best_checkpoint.pt`` (or a
list of them: the training seeds of one method, evaluated on the same episodes); ``algo=lf``
(or ``greedy``, ``reference``) evaluates a scripted controller instead. ``formation``,
``corridor`` and ``n_robots`` default to the checkpoint's (its first formation and team
size; scripted: a wedge of 5 in ``narrowing``). ``corridor`` is a preset, ``random``
(held-out draws of the test split), ``user`` (the README's corridor) or a corridor file
(:func:`load_corridor_file`). The
policies are executed as they were selected (the braking layer of ``env.eval_safety``) unless
``safety``, ``drive``, the noise keys or ``execution`` say otherwise
(:class:`~afor_trl.conditions.Condition`). Every method and training seed sees the same
``episodes`` episodes, fixed by ``seed``, the cell and ``split``; the policies act
deterministically. One cell through :func:`afor_trl.evaluation.evaluate_cell`; writes to
``out``:

- ``metrics.json``: a list of one row of the evaluation's schema
  (:func:`afor_trl.evaluation.summarise`: SR, team SR and CFI in percent, with 95 %
  confidence intervals of a two-stage bootstrap over training seeds and episodes; the
  oscillation figures; each seed's means);
- ``metrics.md``: the same as a table;
- ``trajectories.png``: three episodes in the style of the paper's Fig. 5 (one colour per
  robot, walls in grey, the formation drawn where it changes) and ``episode.gif``.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import hydra
import torch
from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from afor_trl.conditions import Condition
from afor_trl.config import MAX_ROBOTS, MAX_SEED, ConfigError, config_dir
from afor_trl.evaluation import (
    EVAL_SPLITS,
    METHODS,
    SCRIPTED,
    USER,
    Method,
    evaluate_cell,
    formation_arg,
    load_method,
    scripted_method,
)
from afor_trl.files import FILE, is_file_spec, load_corridor_file, load_formation_file
from afor_trl.metrics import CFI_DELTAS, Episodes
from afor_trl.plots import plot_trajectories
from afor_trl.reports import code_version, machine, write_rows
from envs import CORRIDORS, FORMATIONS

__all__ = ["EvaluateConfig", "main", "run", "run_tool"]

log = logging.getLogger(__name__)

EXIT_BAD_CONFIG = 2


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
    # Robustness (afor_trl.conditions.Perturbation): noise on observations and commands, a
    # robot that stops.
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
            raise ValueError(
                "give checkpoint=PATH (or a list of them), or algo=lf / greedy / reference"
            )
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
        if self.split not in EVAL_SPLITS:
            raise ValueError(f"split must be validation or test, got {self.split!r}")
        if not self.deltas or any(not (d > 0 and math.isfinite(d)) for d in self.deltas):
            raise ValueError(f"deltas must be positive distances (m), got {list(self.deltas)}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")
        if self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {self.threads}")
        _ = self.condition  # its own checks: safety, drive, perturbation, execution

    @property
    def condition(self) -> Condition:
        """The condition the policies are executed under (``None`` fields: as trained)."""
        keys = [f.name for f in fields(Condition) if f.name != "name"]
        return Condition(**{key: getattr(self, key) for key in keys})

    @property
    def checkpoints(self) -> list[str]:
        if self.checkpoint is None:
            return []
        if isinstance(self.checkpoint, list | tuple):
            return [str(p) for p in self.checkpoint]
        return [str(self.checkpoint)]


ConfigStore.instance().store(name="evaluate_schema", node=EvaluateConfig)


def _method(cfg: EvaluateConfig) -> tuple[Method, str, str, int]:
    """The method of ``cfg`` and its cell ``(corridor, formation, n_robots)``, defaults filled
    in from the checkpoints (scripted: a wedge of 5 in ``narrowing``)."""
    if cfg.algo in SCRIPTED:
        formation = cfg.formation or "wedge"
        n = len(load_formation_file(formation)) if is_file_spec(formation) else cfg.n_robots or 5
        method = scripted_method(formation, n, cfg.device, cfg.algo)
        return method, cfg.corridor or "narrowing", formation, n
    method = load_method(cfg.checkpoints, cfg.device)
    if cfg.algo is not None and cfg.algo != method.name:
        raise ConfigError(f"algo={cfg.algo} but the checkpoints are {method.name}'s policies")
    config = method.config
    formation = cfg.formation or config.formation.names[0]
    n = cfg.n_robots or config.team_sizes[0]
    if is_file_spec(formation) or formation == FILE:
        count = len(formation_arg(config, formation))
        if cfg.n_robots not in (None, count):
            raise ConfigError(f"the formation {formation!r} has {count} robots, not {cfg.n_robots}")
        n = count
    if formation not in config.formation.names:
        if "slot_offset" not in config.env.features:
            raise ConfigError(
                f"the checkpoints were trained on {list(config.formation.names)} and observe no "
                f"slot_offset: they cannot tell a {formation} from their own formation"
            )
        log.warning("the checkpoints never trained on a %s", formation)
    return method, cfg.corridor or config.corridor.name, formation, n


def _animate(episodes: Episodes, path: Path) -> None:
    from envs.render import animate_positions

    T = int(episodes.steps[0])
    animate_positions(
        episodes.corridor,
        episodes.goal[0],
        episodes.position[0, : T + 1],
        episodes.radius,
        episodes.dt,
        path=path,
        stride=4,
        fps=10,
    )


def run(cfg: EvaluateConfig, out: Path) -> dict[str, Any]:
    """``python -m afor_trl.evaluate`` without Hydra: evaluates, writes ``out/`` and returns
    the row of ``metrics.json``."""
    torch.set_num_threads(cfg.threads)
    method, corridor, formation, n = _method(cfg)
    log.info(
        "%s (%d policies) on %s, %s of %d, %d %s episodes",
        method.name,
        max(len(method.actors), 1),
        corridor,
        formation,
        n,
        cfg.episodes,
        cfg.split,
    )
    row, episodes = evaluate_cell(
        method,
        (corridor, formation, n),
        episodes=cfg.episodes,
        seed=cfg.seed,
        split=cfg.split,
        deltas=cfg.deltas,
        max_steps=cfg.max_steps,
        condition=cfg.condition,
    )
    out.mkdir(parents=True, exist_ok=True)
    title = f"{method.name} — {formation} of {n}, {Path(corridor).name}, {row['condition']}"
    note = (
        f"`python -m afor_trl.evaluate` on {time.strftime('%Y-%m-%d')}, "
        f"{machine(cfg.device, cfg.threads)}, code {code_version()[:12]}: {cfg.episodes} "
        f"{cfg.split}-split episodes (seed {row['episode_seed']}) per training seed "
        f"{method.seeds or '(none: scripted)'}; deterministic policies; executed with "
        f"env.safety={row['safety']}, env.drive={row['drive']}."
    )
    write_rows([row], out / "metrics.json", title, note)
    if cfg.plots:
        plot_trajectories(episodes, out / "trajectories.png", title)
        _animate(episodes, out / "episode.gif")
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
