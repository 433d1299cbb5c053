"""Decentralised execution of a trained AFOR or DGNN actor.

In training (and in the exported policy) one computation sees the whole team and builds the
radius graph from every position. Here each robot computes its own action from what it has:

1. its own observation, through the trained encoder: ``z_i = MLP(s_i)``;
2. the messages of its teammates: at every step each robot broadcasts ``(z_j, p_j)``; robot
   ``i`` receives ``j``'s message if they were within ``comm_radius`` when it was sent, unless
   it is lost (probability ``drop``, independently per message), and only ``delay`` steps after
   it was sent (a message sent before the episode began does not exist);
3. the trained aggregation over what it received (``AFORMessagePassing.aggregate``: the
   relative terms ``z'_j − z_i`` pair the received embeddings with its own current one), then
   its own policy head, and the deterministic action.

With ``drop=0``, ``delay=0`` and the trained radius it acts exactly as the centralised actor
(tested). The policy is a callable on the env's TensorDicts, usable wherever an actor is
(``afor_trl.evaluate`` with ``execution=decentralised``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torch import Tensor, nn

from afor_trl.env import CorridorFormationEnv
from afor_trl.modules import AFORNetwork, AFORTrunk, deterministic_action

__all__ = ["Communication", "DecentralisedPolicy"]


@dataclass
class Communication:
    """The team's radio: range, message loss and latency.

    Attributes:
        comm_radius: range (m); ``None``: the radius the policy was trained with.
        drop: probability that a message is lost, in [0, 1].
        delay: steps between sending and receiving a message (one step is the control period).
        seed: of the losses.
    """

    comm_radius: float | None = None
    drop: float = 0.0
    delay: int = 0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.comm_radius is not None and not self.comm_radius > 0:
            raise ValueError(f"comm_radius must be > 0, got {self.comm_radius}")
        if not 0.0 <= self.drop <= 1.0:
            raise ValueError(f"drop must be a probability in [0, 1], got {self.drop}")
        if not (isinstance(self.delay, int) and self.delay >= 0):
            raise ValueError(f"delay must be a whole number of steps >= 0, got {self.delay!r}")

    def describe(self, trained_radius: float) -> str:
        radius = trained_radius if self.comm_radius is None else self.comm_radius
        return f"R={radius:g} m, drop {self.drop:g}, delay {self.delay} steps"


class DecentralisedPolicy:
    """Per-robot execution of ``actor`` (a :func:`afor_trl.modules.make_afor_actor_critic`
    actor with its own trunk) in ``env``, under ``communication`` (module docstring).

    Raises:
        ValueError: an actor whose trunk is shared with the critic or reads positions from
            its observation (the position of a robot is what it broadcasts here).
    """

    def __init__(
        self,
        actor: nn.Module,
        env: CorridorFormationEnv,
        communication: Communication | None = None,
    ) -> None:
        network = actor.module[0].module
        if not isinstance(network, AFORNetwork) or not isinstance(network.trunk, AFORTrunk):
            raise ValueError("decentralised execution needs an actor with its own AFOR trunk")
        if network.trunk.position_slice is not None:
            raise ValueError("decentralised execution needs positions apart from observations")
        self.trunk, self.head, self.env = network.trunk, network.head, env
        self.comm = communication or Communication()
        mp = self.trunk.message_passing
        self.radius = mp.comm_radius if self.comm.comm_radius is None else self.comm.comm_radius
        bounds = env.full_action_spec[env.action_key].space
        self.low, self.high = bounds.low, bounds.high
        self.generator = torch.Generator(device=env.device).manual_seed(self.comm.seed)
        self._sent: list[tuple[Tensor, Tensor]] = []  # the last delay + 1 steps' broadcasts
        self._age: Tensor | None = None  # steps since each sub-env's episode began

    def _graph(self, sent_position: Tensor) -> Tensor:
        """``[B, n, n]`` whether robot i receives robot j's message: in range when sent, not
        lost, sent within the episode."""
        diff = sent_position.unsqueeze(-2) - sent_position.unsqueeze(-3)
        within = (diff * diff).sum(-1) <= self.radius**2
        n = sent_position.shape[-2]
        within &= ~torch.eye(n, dtype=torch.bool, device=within.device)
        if self.comm.drop > 0:
            u = torch.rand(within.shape, generator=self.generator, device=within.device)
            within &= u >= self.comm.drop
        existed = self._age >= self.comm.delay  # the message was sent in this episode
        return within & existed.view(-1, 1, 1)

    @torch.no_grad()
    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        observation = td.get(("agents", "observation"))
        position = td.get(("agents", "position"))
        z = self.trunk.encoder(observation)  # each robot's own embedding
        fresh = self.env.sim.steps.to(z.device) == 0  # [B]: episodes that begin now
        if self._age is None:
            self._age = torch.zeros_like(fresh, dtype=torch.long)
        self._age = torch.where(fresh, torch.zeros_like(self._age), self._age + 1)
        self._sent.append((z, position))
        del self._sent[: -(self.comm.delay + 1)]
        sent_z, sent_position = self._sent[0]  # sent `delay` steps ago (or the oldest kept)
        adjacency = self._graph(sent_position)
        h = self.trunk.message_passing.aggregate(z, sent_z, adjacency)
        loc, _ = self.head(h)
        td.set(self.env.action_key, deterministic_action(loc, self.low, self.high))
        return td
