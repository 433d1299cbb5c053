"""``CorridorFormationEnv``: the TorchRL ``EnvBase`` over the pure-torch simulator in ``envs``.

Keys (TorchRL's multi-agent convention, group ``"agents"``, ``B = num_envs``, ``n = n_robots``):

- ``("agents", "observation")`` ``[B, n, F]``: the configured features (docs/definitions.md §1);
- ``("agents", "position")`` ``[B, n, 2]``: world positions, for the team's radius graph;
- ``("agents", "action")`` ``[B, n, 2]``: commanded velocity, bounded by ``v_max`` per axis;
- ``("next", "agents", "reward")`` ``[B, n, 1]``: the weighted sum of the reward terms;
- ``("agents", "info", term)`` ``[B, n, 1]``: each unweighted reward term of the last step
  (``progress``, ``goal``, ``robot_collision``, ``wall_collision``, ``gap``, ``spring``,
  ``damper``) and the bool flags ``robot_collision_event``, ``wall_collision_event``, ``at_goal``;
- root ``done`` / ``terminated`` / ``truncated`` ``[B, 1]``: terminated when every robot has
  reached its goal, truncated at ``max_steps`` (kept apart so GAE bootstraps on truncation);
- with ``teacher``, ``("agents", "teacher_action")`` ``[B, n, 2]``: what that scripted
  controller would command in the current state (a training label; no policy reads it).
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from envs.corridor import Corridor
from envs.heuristics import SCRIPTED
from envs.scenario import REWARD_TERMS, CorridorFormationSim

FLAGS = ("robot_collision_event", "wall_collision_event", "at_goal")
TEACHER_KEY = ("agents", "teacher_action")


class CorridorFormationEnv(EnvBase):
    """Batched TorchRL env of ``num_envs`` robot teams crossing corridors in formation.

    Args:
        num_envs: number of sub-envs (the env's batch size).
        n_robots: team size, ``>= 2``.
        formation: ``"circle"``, ``"wedge"``, ``"line"`` or explicit offsets ``[n, 2]``.
        corridor: ``"narrowing"``, ``"bridge"``, ``"curved"``, ``"random"`` or a ``Corridor``.
        device: where every tensor lives.
        seed: seed of the simulator's generator; the same seed gives the same episodes.
        teacher: a scripted controller of :data:`envs.heuristics.SCRIPTED` (``"reference"``)
            whose command in each state the env writes at :data:`TEACHER_KEY`, for training
            with an imitation term (``train.teacher``); its own state is not checkpointed, so a
            resumed run's teacher starts its sub-envs' current episodes over. ``None``: no label.
        **options: simulator options (``max_steps``, ``features``, ``n_rays``, ``reward={...}``,
            ...; see :class:`envs.scenario.ScenarioConfig`). Unknown options raise ``ValueError``.

    Example:
        >>> from afor_trl import CorridorFormationEnv
        >>> env = CorridorFormationEnv(num_envs=4, n_robots=5, formation="wedge", seed=0)
        >>> td = env.rollout(3)
        >>> td["next", "agents", "reward"].shape
        torch.Size([4, 3, 5, 1])
    """

    def __init__(
        self,
        num_envs: int = 1,
        n_robots: int = 5,
        formation: str | torch.Tensor = "wedge",
        corridor: str | Corridor = "narrowing",
        device: torch.device | str = "cpu",
        seed: int | None = None,
        teacher: str | None = None,
        **options,
    ) -> None:
        if teacher is not None and teacher not in SCRIPTED:
            raise ValueError(f"teacher must be one of {sorted(SCRIPTED)} or None, got {teacher!r}")
        sim = options.pop("_sim", None)
        if sim is None:
            sim = CorridorFormationSim(
                num_envs, n_robots, formation, corridor, device=device, seed=seed, **options
            )
        self.sim = sim
        super().__init__(batch_size=torch.Size([sim.num_envs]), device=sim.device)
        self.n_robots = sim.n
        self.teacher = None if teacher is None else SCRIPTED[teacher]()
        self._make_specs()

    @classmethod
    def from_sim(
        cls, sim: CorridorFormationSim, teacher: str | None = None
    ) -> CorridorFormationEnv:
        """The env over an existing simulator ``sim`` in its current state (e.g. one made by
        :meth:`~envs.scenario.CorridorFormationSim.concatenate`); :meth:`observe` gives its
        current TensorDict without a reset."""
        if not isinstance(sim, CorridorFormationSim):
            raise ValueError(f"sim must be a CorridorFormationSim, got {type(sim).__name__}")
        return cls(teacher=teacher, _sim=sim)

    def _make_specs(self) -> None:
        B, n, dev = self.batch_size, self.n_robots, self.device
        agent_shape = (*B, n)
        flag = {k: Categorical(2, (*agent_shape, 1), dtype=torch.bool, device=dev) for k in FLAGS}
        info = Composite(
            {k: Unbounded((*agent_shape, 1), device=dev) for k in REWARD_TERMS},
            **flag,
            shape=agent_shape,
            device=dev,
        )
        labels = {}
        if self.teacher is not None:
            labels[TEACHER_KEY[-1]] = Unbounded((*agent_shape, 2), device=dev)
        self.observation_spec = Composite(
            agents=Composite(
                observation=Unbounded((*agent_shape, self.sim.obs_dim), device=dev),
                position=Unbounded((*agent_shape, 2), device=dev),
                info=info,
                **labels,
                shape=agent_shape,
                device=dev,
            ),
            shape=B,
            device=dev,
        )
        v = self.sim.cfg.v_max
        self.action_spec = Composite(
            agents=Composite(
                action=Bounded(-v, v, (*agent_shape, 2), device=dev), shape=agent_shape, device=dev
            ),
            shape=B,
            device=dev,
        )
        self.reward_spec = Composite(
            agents=Composite(
                reward=Unbounded((*agent_shape, 1), device=dev), shape=agent_shape, device=dev
            ),
            shape=B,
            device=dev,
        )
        flag = Categorical(2, (*B, 1), dtype=torch.bool, device=dev)
        self.done_spec = Composite(
            done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=B, device=dev
        )

    def _td(self, source: dict, batch_size: torch.Size) -> TensorDict:
        # Every entry comes from the simulator with its shape and device known by construction,
        # so the per-entry validation of the public constructor is skipped on this hot path.
        return TensorDict._new_unsafe(source, batch_size=batch_size, device=self.device)

    def _agents_td(self, reward: torch.Tensor | None = None) -> TensorDict:
        sim = self.sim
        info = {k: t.unsqueeze(-1) for k, t in sim.reward_terms.items()}
        info["robot_collision_event"] = sim.robot_collision.unsqueeze(-1)
        info["wall_collision_event"] = sim.wall_collision.unsqueeze(-1)
        info["at_goal"] = sim.reached.unsqueeze(-1)
        agent_batch = torch.Size((*self.batch_size, self.n_robots))
        out = {
            "observation": sim.observation(),
            "position": sim.pos,
            "info": self._td(info, agent_batch),
        }
        if reward is not None:
            out["reward"] = reward.unsqueeze(-1)
        if self.teacher is not None:
            out[TEACHER_KEY[-1]] = self.teacher(sim)
        return self._td(out, agent_batch)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(self.batch_size)
        self.sim.reset(mask)
        return self.observe()

    def observe(self) -> TensorDictBase:
        """The TensorDict of the current state, as a reset gives it (not done), without
        resetting anything."""
        false = torch.zeros((*self.batch_size, 1), dtype=torch.bool, device=self.device)
        return self._td(
            {
                "agents": self._agents_td(),
                "done": false,
                "terminated": false.clone(),
                "truncated": false.clone(),
            },
            self.batch_size,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        reward, terminated, truncated = self.sim.step(tensordict.get(("agents", "action")))
        terminated, truncated = terminated.unsqueeze(-1), truncated.unsqueeze(-1)
        return self._td(
            {
                "agents": self._agents_td(reward),
                "done": terminated | truncated,
                "terminated": terminated,
                "truncated": truncated,
            },
            self.batch_size,
        )

    def _set_seed(self, seed: int | None) -> None:
        self.sim.seed(seed)
