"""The conditions a method is evaluated under: the robots that execute it, the braking layer,
noise and a stalled robot, and decentralised execution.

A :class:`Condition` is one column of a study (``conf/experiment/*.yaml``): the same policies on
the same episodes, executed otherwise. Every field is off (``None`` / 0) by default, which
means "as the policy was trained and selected" (:meth:`afor_trl.config.Config.executed`).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torch import Tensor

from afor_trl.config import Config, ConfigError
from afor_trl.decentralised import Communication, DecentralisedPolicy
from afor_trl.env import CorridorFormationEnv
from envs.scenario import SAFETY_LAYERS

__all__ = ["DRIVES", "EXECUTIONS", "Condition", "Perturbation", "PerturbedPolicy"]

DRIVES = ("holonomic", "differential")
EXECUTIONS = ("central", "decentralised")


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

    def __init__(self, policy, env: CorridorFormationEnv, perturbation: Perturbation) -> None:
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
class Condition:
    """How a method is executed in a cell (``None``: as trained and selected).

    Attributes:
        name: the condition's label in reports (``""``: described from the fields).
        safety: the braking layer, ``none`` or ``brake`` (``env.safety``).
        drive: ``holonomic`` or ``differential`` robots (``env.drive``, :mod:`envs.drive`).
        obs_noise, action_noise, stall_robot, stall_step: a :class:`Perturbation`.
        execution: ``central`` (one computation for the team, as trained) or
            ``decentralised`` (each robot on its own observation and the messages it receives,
            :mod:`afor_trl.decentralised`); scripted controllers always run as they are.
        comm_radius, message_drop, message_delay: the radio of decentralised execution
            (:class:`~afor_trl.decentralised.Communication`; ``comm_radius`` ``None``: the
            trained radius).
    """

    name: str = ""
    safety: str | None = None
    drive: str | None = None
    obs_noise: float = 0.0
    action_noise: float = 0.0
    stall_robot: int | None = None
    stall_step: int = 40
    execution: str = "central"
    comm_radius: float | None = None
    message_drop: float = 0.0
    message_delay: int = 0

    def __post_init__(self) -> None:
        if self.safety not in (None, *SAFETY_LAYERS):
            raise ValueError(f"safety must be one of {SAFETY_LAYERS} or null, got {self.safety!r}")
        if self.drive not in (None, *DRIVES):
            raise ValueError(f"drive must be one of {DRIVES} or null, got {self.drive!r}")
        if self.execution not in EXECUTIONS:
            raise ValueError(f"execution must be one of {EXECUTIONS}, got {self.execution!r}")
        _ = self.perturbation  # its own checks
        comm = Communication(self.comm_radius, self.message_drop, self.message_delay)
        if self.execution == "central" and comm != Communication():
            raise ValueError(
                "comm_radius, message_drop and message_delay need execution=decentralised"
            )

    @property
    def perturbation(self) -> Perturbation:
        return Perturbation(self.obs_noise, self.action_noise, self.stall_robot, self.stall_step)

    @property
    def communication(self) -> Communication | None:
        if self.execution == "central":
            return None
        return Communication(self.comm_radius, self.message_drop, self.message_delay)

    def config(self, config: Config) -> Config:
        """A copy of ``config`` with this condition's robots and braking layer."""
        config = copy.deepcopy(config)
        if self.drive is not None:
            config.env.drive = self.drive
        if self.safety is not None:
            config.env.safety = self.safety
        return config

    @property
    def wraps_policy(self) -> bool:
        """Whether :meth:`policy` wraps a learned policy (decentralised or perturbed execution):
        otherwise the policy runs as it is, reading nothing but its TensorDict."""
        return self.communication is not None or self.perturbation.active

    def policy(self, policy, env: CorridorFormationEnv, learned: bool):
        """``policy`` executed under this condition in ``env`` (decentralised execution
        applies to learned policies only: a scripted controller has no messages)."""
        if self.communication is not None and learned:
            policy = DecentralisedPolicy(policy, env, self.communication)
        if self.perturbation.active:
            policy = PerturbedPolicy(policy, env, self.perturbation)
        return policy

    def describe(self, config: Config) -> str:
        """The label of this condition for a method of ``config`` (after :meth:`config`)."""
        if self.name:
            return self.name
        parts = []
        if self.safety is not None:
            parts.append(f"safety={config.env.safety}")
        if self.drive is not None:
            parts.append(f"{config.env.drive} drive")
        if self.perturbation.active:
            parts.append(self.perturbation.describe())
        if self.communication is not None:
            parts.append("decentralised, " + self.communication.describe(config.model.comm_radius))
        return "; ".join(parts) or "as trained"
