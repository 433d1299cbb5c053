"""The drives that turn a step's velocity command into the robots' velocity.

Holonomic robots (docs/definitions.md §1) reach the command within the acceleration limit
(:func:`holonomic_velocity`). Differential-drive robots are unicycles executing the holonomic
command (docs/definitions.md §7: the paper fed its policy's velocity actions to
differential-drive Husky robots), in :class:`DifferentialDrive`.

A command ``u = [u_x, u_y]`` (world frame, m/s) for a robot with heading ``θ`` (from +x,
counter-clockwise) becomes, with ``h = [cos θ, sin θ]`` and ``e`` the signed angle from ``h``
to ``u``:

- forward speed ``v = h·u`` (the command's projection on the heading: full speed when aligned,
  zero when the command is sideways, so the robot turns in place first), and
- yaw rate ``ω = k·e`` (``heading_gain`` k, 1/s).

With ``reverse=True`` a command more than 90° behind the robot is driven backwards
(``v = h·u < 0``, ``e`` measured from ``−h``), the shorter turn. The unicycle ``(v, ω)`` gives
wheel speeds ``ω_L = (v − ω·b/2)/r``, ``ω_R = (v + ω·b/2)/r`` (rad/s) for a track ``b`` and
wheel radius ``r``; where one exceeds ``wheel_speed_max`` both are scaled by the same factor,
which keeps the path's curvature. :data:`HUSKY` holds Clearpath Husky-like values.

The conversions of :class:`DifferentialDrive` are elementwise over any shape;
:func:`holonomic_velocity` and :meth:`DifferentialDrive.step` take the simulator's ``[2, n, B]``
layout (:mod:`envs.batched`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from envs.batched import clip_scale

__all__ = ["HUSKY", "DifferentialDrive", "holonomic_velocity"]


def holonomic_velocity(velocity: Tensor, command: Tensor, max_dv: float) -> Tensor:
    """The velocity ``[2, n, B]`` of holonomic robots at ``velocity`` ``[2, n, B]`` commanded
    ``command`` ``[2, n, B]``: the change of velocity clipped to norm ``max_dv`` (a fresh
    tensor)."""
    dv = command - velocity
    return torch.addcmul(velocity, dv, clip_scale(dv, max_dv))


@dataclass(frozen=True)
class DifferentialDrive:
    """A differential-drive base (module docstring).

    Args:
        track: distance between the left and right wheels ``b`` (m).
        wheel_radius: ``r`` (m).
        wheel_speed_max: the largest wheel speed (rad/s).
        heading_gain: ``k`` of ``ω = k·e`` (1/s).
        reverse: drive backwards towards commands behind the robot.
    """

    track: float = 0.555
    wheel_radius: float = 0.165
    wheel_speed_max: float = 1.0 / 0.165
    heading_gain: float = 4.0
    reverse: bool = True

    def __post_init__(self) -> None:
        for name in ("track", "wheel_radius", "wheel_speed_max", "heading_gain"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
                raise ValueError(
                    f"differential drive {name} must be a positive number, got {value!r}"
                )
        if not isinstance(self.reverse, bool):
            raise ValueError(
                f"differential drive reverse must be true or false, got {self.reverse!r}"
            )

    @property
    def speed_max(self) -> float:
        """The straight-line top speed ``r · wheel_speed_max`` (m/s)."""
        return self.wheel_radius * self.wheel_speed_max

    def to_unicycle(self, command: Tensor, heading: Tensor) -> tuple[Tensor, Tensor]:
        """``(v, ω)`` for world-frame commands ``[..., 2]`` and headings ``[...]`` (rad)."""
        c, s = torch.cos(heading), torch.sin(heading)
        along = c * command[..., 0] + s * command[..., 1]  # h·u
        across = c * command[..., 1] - s * command[..., 0]  # h×u
        error = torch.atan2(across, along)
        if self.reverse:
            behind = error.abs() > math.pi / 2
            error = torch.where(behind, error - math.pi * torch.sign(error), error)
            v = along
        else:
            v = along.clamp_min(0.0)
        return v, self.heading_gain * error

    def to_wheels(self, v: Tensor, omega: Tensor) -> tuple[Tensor, Tensor]:
        """Left and right wheel speeds (rad/s) of ``(v, ω)``, scaled together into
        ``wheel_speed_max``."""
        half = 0.5 * self.track * omega
        left, right = (v - half) / self.wheel_radius, (v + half) / self.wheel_radius
        peak = torch.maximum(left.abs(), right.abs())
        scale = (self.wheel_speed_max / peak.clamp_min(1e-12)).clamp(max=1.0)
        return left * scale, right * scale

    def from_wheels(self, left: Tensor, right: Tensor) -> tuple[Tensor, Tensor]:
        """``(v, ω)`` of wheel speeds (rad/s)."""
        r = self.wheel_radius
        return 0.5 * r * (left + right), r * (right - left) / self.track

    def execute(self, command: Tensor, heading: Tensor) -> tuple[Tensor, Tensor]:
        """The ``(v, ω)`` a base executes for ``command``: through its wheels' limits."""
        return self.from_wheels(*self.to_wheels(*self.to_unicycle(command, heading)))

    def step(
        self,
        command: Tensor,
        heading: Tensor,
        velocity: Tensor,
        dt: float,
        max_dv: float,
        v_max: float,
        limit: Callable[[Tensor, Tensor], Tensor] | None = None,
    ) -> tuple[Tensor, Tensor]:
        """One step of unicycle robots executing ``command`` ``[2, n, B]`` through their wheels.

        Args:
            command: world-frame velocity commands ``[2, n, B]``.
            heading: headings ``[n, B]`` (rad from +x).
            velocity: the current velocities ``[2, n, B]``.
            dt: step length (s).
            max_dv: the largest change of forward speed in a step (m/s).
            v_max: the largest forward speed (m/s).
            limit: ``limit(v [n, B], h [2, n, B]) -> v``: caps the commanded forward speed ``v``
                along the step's mean heading ``h`` before the acceleration limit (the braking
                layer's :meth:`~envs.braking.BrakingLayer.limit_speed`); ``None``: none.

        Returns:
            ``(velocity [2, n, B], heading [n, B])``: the move follows the step's mean heading;
            the new headings are wrapped to ``[−π, π)``.
        """
        v, omega = self.execute(command.permute(1, 2, 0), heading)  # [n, B] each
        mid = heading + 0.5 * dt * omega
        along_mid = torch.stack([torch.cos(mid), torch.sin(mid)])  # [2, n, B]
        if limit is not None:
            v = limit(v, along_mid)
        along = torch.cos(heading) * velocity[0] + torch.sin(heading) * velocity[1]
        v = along + (v - along).clamp(-max_dv, max_dv)
        v = v.clamp(-v_max, v_max)
        heading = torch.remainder(heading + dt * omega + math.pi, 2 * math.pi) - math.pi
        return v * along_mid, heading


# Clearpath Husky-like: 0.555 m track, 0.165 m wheels, 1 m/s top speed (the simulator's v_max).
HUSKY = DifferentialDrive()
