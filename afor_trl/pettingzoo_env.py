"""A PettingZoo ``ParallelEnv`` view of one sub-env of the corridor-formation simulator.

``pettingzoo_env(**options)`` wraps a :class:`~envs.scenario.CorridorFormationSim` with
``num_envs=1`` for code that speaks PettingZoo (and, through its converters, the libraries built
on it). Agents are ``robot_0 … robot_{n-1}`` in template-slot order. The team ends together:
every agent is terminated once all robots have reached their goals, or truncated at
``max_steps``; ``agents`` is then empty until the next ``reset``.

Per-agent ``infos`` carry the same names as ``CorridorFormationEnv``'s ``("agents", "info")``:
each unweighted reward term of the last step (a float) and the flags ``robot_collision_event``,
``wall_collision_event`` and ``at_goal`` (bools).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from pettingzoo import ParallelEnv

from envs.corridor import Corridor
from envs.render import draw_frame
from envs.scenario import CorridorFormationSim

RENDER_FIGSIZE = (4, 5)  # inches, the same frame as envs.render's figures
RENDER_DPI = 80


class CorridorFormationParallelEnv(ParallelEnv):
    """One team of ``n_robots`` crossing a corridor in formation, as a PettingZoo ``ParallelEnv``.

    Args:
        n_robots: team size, ``>= 2``.
        formation: ``"circle"``, ``"wedge"``, ``"line"`` or explicit offsets ``[n, 2]``.
        corridor: ``"narrowing"``, ``"bridge"``, ``"curved"``, ``"random"`` or a ``Corridor``.
        device: where the simulator's tensors live; observations come back as numpy on the CPU.
        seed: seed of the simulator's generator; ``reset(seed=...)`` reseeds it.
        render_mode: ``"rgb_array"`` (``render()`` returns an ``[H, W, 3]`` uint8 frame) or
            ``None``.
        **options: simulator options (``max_steps``, ``features``, ``n_rays``, ``reward={...}``,
            ...; see :class:`envs.scenario.ScenarioConfig`). Unknown options raise ``ValueError``.

    Spaces: each agent observes ``Box(-inf, inf, (obs_dim,), float32)`` and acts with a
    commanded velocity in ``Box(-v_max, v_max, (2,), float32)``; the simulator further clips the
    command to norm ``v_max`` and its change to ``a_max·dt``, as in ``CorridorFormationEnv``.

    Example:
        >>> from afor_trl.pettingzoo_env import pettingzoo_env
        >>> env = pettingzoo_env(n_robots=3, formation="line", seed=0)
        >>> obs, infos = env.reset(seed=0)
        >>> actions = {a: env.action_space(a).sample() for a in env.agents}
        >>> obs, rewards, terminations, truncations, infos = env.step(actions)
        >>> sorted(rewards)
        ['robot_0', 'robot_1', 'robot_2']
    """

    metadata = {
        "name": "afor_corridor_v0",
        "render_modes": ["rgb_array"],
        "is_parallelizable": True,
    }

    def __init__(
        self,
        n_robots: int = 5,
        formation: str | torch.Tensor = "wedge",
        corridor: str | Corridor = "narrowing",
        device: torch.device | str = "cpu",
        seed: int | None = None,
        render_mode: str | None = None,
        **options,
    ) -> None:
        if "num_envs" in options:
            raise ValueError("pettingzoo_env views a single sub-env; do not pass num_envs")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        self.sim = CorridorFormationSim(
            1, n_robots, formation, corridor, device=device, seed=seed, **options
        )
        self.render_mode = render_mode
        self.possible_agents = [f"robot_{i}" for i in range(n_robots)]
        # Until the first reset the episode has not started: step() refuses to run.
        self.agents: list[str] = []
        v = self.sim.cfg.v_max
        # PettingZoo requires the very same space object on every call (space seeding relies
        # on it), so the spaces are built once here and looked up.
        self.observation_spaces = {
            a: spaces.Box(-np.inf, np.inf, (self.sim.obs_dim,), np.float32)
            for a in self.possible_agents
        }
        self.action_spaces = {a: spaces.Box(-v, v, (2,), np.float32) for a in self.possible_agents}
        self._trail: list[torch.Tensor] = []
        self._figure: Figure | None = None

    def observation_space(self, agent: str) -> spaces.Box:
        """The observation space of ``agent`` (the same object on every call)."""
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        """The action space of ``agent`` (the same object on every call)."""
        return self.action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Starts a new episode; ``seed`` reseeds the simulator so that episodes repeat.

        ``options`` is accepted for the PettingZoo signature; the scenario is fixed at
        construction, so no option is read.
        """
        if seed is not None:
            self.sim.seed(seed)
        self.sim.reset()
        self.agents = list(self.possible_agents)
        self._trail = [self.sim.pos[0].detach().cpu().clone()]
        return self._observations(), self._infos()

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[
        dict[str, np.ndarray],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        """Moves every robot by its commanded velocity ``actions[agent]`` (shape ``(2,)``).

        Every live agent needs a finite action of shape ``(2,)``; otherwise ``ValueError``.
        Returns per-agent observations, rewards (the weighted sum of the reward terms),
        terminations, truncations and infos.
        """
        if not self.agents:
            raise RuntimeError("the episode is over (or has not started): call reset() first")
        action = torch.as_tensor(self._stack_actions(actions), device=self.sim.device)
        reward, terminated, truncated = self.sim.step(action.unsqueeze(0))
        self._trail.append(self.sim.pos[0].detach().cpu().clone())
        reward = reward[0].tolist()
        term, trunc = bool(terminated[0]), bool(truncated[0])
        agents = self.agents
        out = (
            self._observations(),
            {a: reward[i] for i, a in enumerate(agents)},
            dict.fromkeys(agents, term),
            dict.fromkeys(agents, trunc),
            self._infos(),
        )
        if term or trunc:
            self.agents = []
        return out

    def _stack_actions(self, actions: dict[str, Any]) -> np.ndarray:
        """``[n, 2]`` float32 actions in agent order, after checking keys, shapes and values."""
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for live agent(s) {missing}")
        unknown = sorted(set(actions) - set(self.agents))
        if unknown:
            raise ValueError(f"actions for agent(s) that are not live: {unknown}")
        rows = []
        for a in self.agents:
            try:
                row = np.asarray(actions[a], dtype=np.float32)
            except (TypeError, ValueError) as err:
                raise ValueError(f"action of {a} is not numeric: {actions[a]!r}") from err
            if row.shape != (2,):
                raise ValueError(f"action of {a} must have shape (2,), got {row.shape}")
            if not np.isfinite(row).all():
                raise ValueError(f"action of {a} contains NaN or inf: {row.tolist()}")
            rows.append(row)
        return np.stack(rows)

    def _observations(self) -> dict[str, np.ndarray]:
        obs = self.sim.observation()[0].detach().cpu().numpy().astype(np.float32, copy=False)
        return {a: obs[i] for i, a in enumerate(self.possible_agents)}

    def _infos(self) -> dict[str, dict[str, Any]]:
        sim = self.sim
        per_robot = {k: t[0] for k, t in sim.reward_terms.items()}
        per_robot["robot_collision_event"] = sim.robot_collision[0]
        per_robot["wall_collision_event"] = sim.wall_collision[0]
        per_robot["at_goal"] = sim.reached[0]
        values = {k: t.tolist() for k, t in per_robot.items()}
        return {a: {k: v[i] for k, v in values.items()} for i, a in enumerate(self.possible_agents)}

    def render(self) -> np.ndarray | None:
        """The current frame as ``[H, W, 3]`` uint8 (walls, robots, goals, this episode's
        trails) in ``"rgb_array"`` mode; ``None`` (with a warning) without a render mode."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass render_mode=...")
            return None
        if self._figure is None:
            # A bare Agg figure, not pyplot: rendering works headless and never opens a window
            # or adds to pyplot's figure list in a notebook.
            self._figure = Figure(figsize=RENDER_FIGSIZE, dpi=RENDER_DPI)
            FigureCanvasAgg(self._figure)
            self._figure.add_subplot()
        ax = self._figure.axes[0]
        ax.clear()
        trails = torch.stack(self._trail) if self._trail else None
        draw_frame(self.sim, 0, ax=ax, trails=trails)
        self._figure.canvas.draw()
        return np.asarray(self._figure.canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        """Releases the render figure."""
        self._figure = None


def pettingzoo_env(**options) -> CorridorFormationParallelEnv:
    """A PettingZoo ``ParallelEnv`` of one corridor-formation sub-env.

    Takes the options of ``CorridorFormationEnv`` except ``num_envs`` (``n_robots``,
    ``formation``, ``corridor``, ``device``, ``seed`` and the simulator's options), plus
    ``render_mode``; see :class:`CorridorFormationParallelEnv`.
    """
    return CorridorFormationParallelEnv(**options)
