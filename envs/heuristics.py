"""Scripted controllers, batched over sub-envs: ``policy(sim) -> action [B, n, 2]``.

``LeaderFollower`` is the L&F baseline of docs/definitions.md §5 (Reily et al., RSS 2020): the
leader follows the corridor waypoints and slows down while followers lag; followers hold rigid
template offsets from the leader, with short-range repulsion from walls and teammates. It keeps
the nominal formation, so it solves wide corridors and is expected to jam where the corridor is
narrower than the formation (the paper's L&F: SR 60–80 %).

``Greedy`` is no baseline of the paper but a reference for the braking layer
(``safety="brake"``): every robot heads for its own waypoint at full speed, with no formation
and no regard for its teammates, so what it scores is what the layer alone does.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from envs.scenario import CorridorFormationSim


def _unit(v: Tensor) -> Tensor:
    """``v`` ``[..., 2]`` scaled to unit length (zero stays near zero)."""
    return v / v.norm(dim=-1, keepdim=True).clamp_min(1e-6)


def _clip(v: Tensor, limit: float) -> Tensor:
    """``v`` ``[..., 2]`` clipped to norm ``limit``."""
    return v * (limit / v.norm(dim=-1, keepdim=True).clamp_min(limit))


def repulsion(sim: CorridorFormationSim, reach: float, gain: float) -> Tensor:
    """``[B, n, 2]`` push away from walls and teammates closer than ``reach`` (surface gap),
    growing linearly to ``gain`` at contact."""
    r = sim.cfg.radius
    wall_gap = sim.wall_dist - r
    push = -_unit(sim.wall_vec) * (gain * (1 - wall_gap / reach).clamp_min(0)).unsqueeze(-1)
    diff = sim.pos.unsqueeze(2) - sim.pos.unsqueeze(1)  # [B, n, n, 2], i minus j
    gap = diff.norm(dim=-1) - 2 * r
    weight = (gain * (1 - gap / reach).clamp_min(0)).masked_fill(
        torch.eye(sim.n, dtype=torch.bool, device=sim.device), 0.0
    )
    return push + (weight.unsqueeze(-1) * _unit(diff)).sum(dim=2)


@dataclass
class LeaderFollower:
    """Leader-follower with rigid offsets (docs/definitions.md §5, L&F).

    Args:
        gain: follower position gain (1/s) towards its slot.
        lag_tolerance: follower distance to its slot (m) before the leader slows down.
        lag_range: extra lag (m) over which the leader slows to ``min_speed``.
        min_speed: the leader's slowest fraction of ``v_max``.
        comm_radius: the leader waits for followers farther than this from it (m).
        arrive_gain: speed (1/s) per metre of distance to the final goal.
        repulsion_reach: surface gap (m) below which walls and teammates push.
        repulsion_gain: push speed at contact (m/s).
    """

    gain: float = 2.0
    lag_tolerance: float = 0.1
    lag_range: float = 0.4
    min_speed: float = 0.15
    comm_radius: float = 2.0
    arrive_gain: float = 1.5
    repulsion_reach: float = 0.12
    repulsion_gain: float = 0.6

    def __call__(self, sim: CorridorFormationSim) -> Tensor:
        v_max, L = sim.cfg.v_max, sim.leader
        pos = sim.pos
        to_target = sim.target()[:, L] - pos[:, L]
        dist = to_target.norm(dim=-1, keepdim=True)
        speed = torch.full_like(dist, v_max)
        at_last_leg = (sim.waypoint[:, L] >= sim.corridor.centreline.shape[1]).unsqueeze(-1)
        speed = torch.where(at_last_leg, (self.arrive_gain * dist).clamp(max=v_max), speed)
        slots = pos[:, L : L + 1] + (sim.offsets - sim.offsets[L])  # rigid, world frame
        lag = (slots - pos).norm(dim=-1).amax(dim=-1, keepdim=True)
        spread = (pos - pos[:, L : L + 1]).norm(dim=-1).amax(dim=-1, keepdim=True)
        slow = (1 - (lag - self.lag_tolerance) / self.lag_range).clamp(self.min_speed, 1.0)
        slow = torch.where(spread > self.comm_radius, torch.full_like(slow, self.min_speed), slow)
        v_leader = _unit(to_target) * speed * slow
        action = _clip(self.gain * (slots - pos) + v_leader.unsqueeze(1), v_max)
        action[:, L] = v_leader
        action = action + repulsion(sim, self.repulsion_reach, self.repulsion_gain)
        return _clip(action, v_max)


@dataclass
class Greedy:
    """Each robot straight to its current waypoint (gate) at ``v_max``, slowing as it nears
    its goal: no formation, no teammates, no walls.

    Args:
        arrive_gain: speed (1/s) per metre of distance to the robot's goal, below ``v_max``.
    """

    arrive_gain: float = 1.5

    def __call__(self, sim: CorridorFormationSim) -> Tensor:
        speed = (self.arrive_gain * (sim.goal - sim.pos).norm(dim=-1, keepdim=True)).clamp(
            max=sim.cfg.v_max
        )
        return _unit(sim.target() - sim.pos) * speed
