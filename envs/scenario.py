"""The batched corridor-formation simulator (pure torch, no RL framework).

``CorridorFormationSim`` holds the state of ``num_envs`` sub-envs, each a team of ``n_robots``
holonomic disc robots that must cross a corridor in a formation (SPEC §1–4). Every tensor has the
sub-env dimension first. ``reset(mask)`` and ``step(action)`` are vectorised over sub-envs; the
reward terms of the last step are in ``reward_terms`` (unweighted, one ``[B, n]`` tensor each).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import torch
from torch import Tensor

from envs import presets
from envs.corridor import Corridor, segment_distance
from envs.formations import formation_offsets, leader_slot, template_edges

FEATURES = {
    # name: size. "paper" = position, velocity, goal, wall_distance (the paper's s_i).
    "position": 2,
    "velocity": 2,
    "goal": 2,
    "goal_relative": 2,
    "wall_distance": 1,
    "wall_vector": 2,
    "waypoint_direction": 2,
    "slot_offset": 2,
    "in_corridor": 1,
    "rays": None,  # n_rays
}
FEATURE_SETS = {
    "paper": ("position", "velocity", "goal", "wall_distance"),
    "invariant": (
        "goal_relative",
        "velocity",
        "wall_distance",
        "wall_vector",
        "waypoint_direction",
        "slot_offset",
    ),
}
REWARD_TERMS = (
    "progress",
    "goal",
    "robot_collision",
    "wall_collision",
    "gap",
    "spring",
    "damper",
)


@dataclass
class RewardConfig:
    """Weights of the reward terms (SPEC §4). Terms are computed with their natural sign
    (penalties negative) and multiplied by these non-negative weights.

    ``spring`` and ``damper`` weigh ``adapt_weight·alpha`` and ``adapt_weight·(1 − alpha)``:
    the default (3, 2/3) is the authors' spring 2, damper 1. ``alpha = 1`` is BL (spring only),
    ``adapt_weight = 0`` drops R_adapt (DGNN's classic rewards, with ``gap = 0``).
    """

    progress: float = 4.0
    goal: float = 10.0
    robot_collision: float = 1.5
    wall_collision: float = 0.5
    gap: float = 2.0
    adapt_weight: float = 3.0
    alpha: float = 2.0 / 3.0
    pairs: str = "all"  # "all" robot pairs (paper) or template neighbour "edges" (authors' code)
    gap_target: float = 0.1  # outermost robots aim for this clearance from the wall (surface)
    goal_radius: float = 0.2

    def __post_init__(self) -> None:
        for f in ("progress", "goal", "robot_collision", "wall_collision", "gap", "adapt_weight"):
            v = getattr(self, f)
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"reward weight {f} must be finite and >= 0, got {v!r}")
        if not 0.0 <= self.alpha <= 1.0:
            raise ValueError(f"alpha must be in [0, 1], got {self.alpha!r}")
        if self.pairs not in ("all", "edges"):
            raise ValueError(f"pairs must be 'all' or 'edges', got {self.pairs!r}")
        if self.goal_radius <= 0:
            raise ValueError(f"goal_radius must be > 0, got {self.goal_radius!r}")

    def weights(self) -> dict[str, float]:
        return {
            "progress": self.progress,
            "goal": self.goal,
            "robot_collision": self.robot_collision,
            "wall_collision": self.wall_collision,
            "gap": self.gap,
            "spring": self.adapt_weight * self.alpha,
            "damper": self.adapt_weight * (1.0 - self.alpha),
        }


@dataclass
class ScenarioConfig:
    """Physical and episode settings (SPEC §1); every field is a keyword option of the sim."""

    radius: float = 0.13
    v_max: float = 1.0
    a_max: float = 1.0
    dt: float = 0.05
    max_steps: int = 750
    start_jitter: float = 0.05  # uniform jitter of the team centre at reset (m)
    features: tuple[str, ...] | str = "invariant"
    n_rays: int = 0
    ray_range: float = 2.0
    reward: RewardConfig = field(default_factory=RewardConfig)

    def __post_init__(self) -> None:
        if isinstance(self.reward, dict):
            self.reward = RewardConfig(**_check_keys(self.reward, RewardConfig, "reward"))
        for f in ("radius", "v_max", "a_max", "dt", "ray_range"):
            v = getattr(self, f)
            if not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{f} must be a positive number, got {v!r}")
        if not isinstance(self.max_steps, int) or self.max_steps < 1:
            raise ValueError(f"max_steps must be a positive integer, got {self.max_steps!r}")
        if self.start_jitter < 0:
            raise ValueError(f"start_jitter must be >= 0, got {self.start_jitter!r}")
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
        if "rays" in self.features and self.n_rays == 0:
            raise ValueError("feature 'rays' needs n_rays > 0")


def _check_keys(options: dict, cls, what: str) -> dict:
    allowed = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(options) - allowed)
    if unknown:
        raise ValueError(f"unknown {what} option(s) {unknown}; allowed: {sorted(allowed)}")
    return options


class CorridorFormationSim:
    """``num_envs`` teams of ``n_robots`` crossing a corridor in formation.

    Args:
        num_envs: number of sub-envs ``B``.
        n_robots: team size ``n >= 2``.
        formation: ``"circle"``, ``"wedge"``, ``"line"`` or explicit offsets ``[n, 2]``.
        corridor: a preset name (``"narrowing"``, ``"bridge"``, ``"curved"``, ``"random"``) or a
            :class:`~envs.corridor.Corridor` with batch 1 or ``num_envs``.
        device: torch device of every tensor.
        seed: seed of the sim's generator (start jitter, random corridors).
        **options: fields of :class:`ScenarioConfig`; ``reward`` takes a dict of
            :class:`RewardConfig` fields. Unknown options raise ``ValueError``.

    State (all batched, sub-env first): ``pos``, ``vel`` ``[B, n, 2]``; ``goal`` ``[B, n, 2]``;
    ``reached`` ``[B, n]`` (latched once within the goal radius); ``steps`` ``[B]``.
    """

    def __init__(
        self,
        num_envs: int,
        n_robots: int,
        formation: str | Tensor = "wedge",
        corridor: str | Corridor = "narrowing",
        device: torch.device | str = "cpu",
        seed: int | None = None,
        **options,
    ) -> None:
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.cfg = ScenarioConfig(**_check_keys(options, ScenarioConfig, "scenario"))
        self.num_envs, self.n = num_envs, n_robots
        self.device = torch.device(device)
        self.generator = torch.Generator(device=self.device)
        self.seed(seed)
        self.formation_name = formation if isinstance(formation, str) else None
        self.offsets = formation_offsets(formation, n_robots).to(self.device)
        self.leader = leader_slot(formation, self.offsets.cpu())
        self.edges = template_edges(self.offsets.cpu()).to(self.device)
        self.desired = torch.cdist(self.offsets, self.offsets)  # d_ij [n, n]
        self.team = presets.TeamExtent.of(self.offsets.cpu(), self.cfg.radius)
        self.corridor_name = corridor if isinstance(corridor, str) else None
        self._init_corridors(corridor)
        self._alloc()
        self.reset()

    # ---------------------------------------------------------------------------------------
    # construction

    def seed(self, seed: int | None) -> int:
        """Seeds the sim's generator; returns the seed used."""
        seed = int(torch.seed() % (2**31)) if seed is None else int(seed)
        self.generator.manual_seed(seed)
        return seed

    def _init_corridors(self, corridor: str | Corridor) -> None:
        B, r = self.num_envs, self.cfg.radius
        if isinstance(corridor, str):
            self.corridor, start, goal = presets.build(
                corridor, B, self.team, self.generator, self.device, self.formation_name
            )
        elif isinstance(corridor, Corridor):
            if corridor.batch_size not in (1, B):
                raise ValueError(
                    f"a Corridor passed to the sim needs batch size 1 or num_envs={B}, "
                    f"got {corridor.batch_size}"
                )
            c = corridor.to(self.device)
            idx = torch.zeros(B, dtype=torch.long, device=self.device)
            self.corridor = c.index(idx) if c.batch_size == 1 else c
            start, goal = self._user_layout(self.corridor)
        else:
            raise ValueError(
                f"corridor must be a preset name from {sorted(presets.CORRIDORS)} or a Corridor, "
                f"got {type(corridor).__name__}"
            )
        narrowest = float(self.corridor.min_width().min())
        if narrowest < 2 * r:
            raise ValueError(
                f"corridor narrower than one robot: free width {narrowest:.3f} m < robot "
                f"diameter {2 * r:.3f} m"
            )
        self.start_centre, self.goal_centre = start, goal
        tangents = self.corridor.segment_tangents()
        self.start_heading, self.goal_heading = tangents[:, 0], tangents[:, -1]
        self._set_waypoints(torch.arange(B, device=self.device))
        self._check_layout()

    def _user_layout(self, corridor: Corridor) -> tuple[Tensor, Tensor]:
        """Start before the entry and goal after the exit, along the corridor's own axis."""
        d = corridor.segment_tangents()
        entry, exit_ = corridor.centreline[:, 0], corridor.centreline[:, -1]
        start = entry - d[:, 0] * max(presets.REF_GAP, self.team.front)
        goal = exit_ + d[:, -1] * max(1.0, self.team.back + 0.3)
        return start, goal

    def _check_layout(self) -> None:
        """The nominal start and goal formations must fit the world, clear of every wall."""
        r = self.cfg.radius
        for what, centre in (("start", self.start_centre), ("goal", self.goal_centre)):
            heading = self.start_heading if what == "start" else self.goal_heading
            pts = centre[:, None] + self._slots(heading)
            dist, _ = self.corridor.wall_distance(pts)
            if (dist < r).any():
                raise ValueError(
                    f"the {what} formation touches a wall (clearance {float(dist.min()):.3f} m "
                    f"< radius {r} m): enlarge the world box or move the corridor"
                )
        pair = torch.cdist(self.offsets, self.offsets) + 1e9 * torch.eye(self.n, device=self.device)
        if float(pair.min()) < 2 * r:
            raise ValueError(
                f"formation slots overlap: nearest pair {float(pair.min()):.3f} m < 2·radius"
            )

    def _slots(self, heading: Tensor) -> Tensor:
        """Template offsets ``[B, n, 2]`` in the world frame, the team's +y turned to ``heading``
        ``[B, 2]`` (a unit vector; +y for the presets)."""
        ox, oy = self.offsets[:, 0], self.offsets[:, 1]
        hx, hy = heading[:, :1], heading[:, 1:]
        return torch.stack([ox * hy + oy * hx, -ox * hx + oy * hy], -1)

    def _set_waypoints(self, idx: Tensor) -> None:
        """Waypoints of sub-envs ``idx``: entry, each bend of the centreline, exit (SPEC §4).
        Collinear or repeated vertices are skipped through ``next_waypoint``."""
        pts, tang = self.corridor.index(idx).waypoints()
        K = pts.shape[1]
        if not hasattr(self, "waypoint_pos"):
            B = self.num_envs
            self.waypoint_pos = torch.zeros(B, K, 2, device=self.device)
            self.waypoint_dir = torch.zeros(B, K, 2, device=self.device)
            self.next_waypoint = torch.zeros(B, K, dtype=torch.long, device=self.device)
        turn = (tang[:, 1:] - tang[:, :-1]).norm(dim=-1) > 1e-4
        keep = torch.ones(pts.shape[:2], dtype=torch.bool, device=self.device)
        keep[:, 1:-1] = turn[:, :-1] | turn[:, 1:]
        keep[:, 1:-1] &= (pts[:, 1:-1] - pts[:, :-2]).norm(dim=-1) > 1e-6
        # next_waypoint[k]: the first kept index after k (K, i.e. the goal, past the exit).
        k = torch.arange(K, device=self.device).expand_as(keep)
        marked = torch.where(keep, k, torch.full_like(k, K))
        after = torch.cat([marked[:, 1:], torch.full_like(marked[:, :1], K)], 1)
        nxt = after.flip(1).cummin(1).values.flip(1)
        self.waypoint_pos[idx], self.waypoint_dir[idx], self.next_waypoint[idx] = pts, tang, nxt

    def _alloc(self) -> None:
        B, n, dev = self.num_envs, self.n, self.device
        self.pos = torch.zeros(B, n, 2, device=dev)
        self.vel = torch.zeros(B, n, 2, device=dev)
        self.goal = torch.zeros(B, n, 2, device=dev)
        self.reached = torch.zeros(B, n, dtype=torch.bool, device=dev)
        self.waypoint = torch.zeros(B, n, dtype=torch.long, device=dev)
        self.steps = torch.zeros(B, dtype=torch.long, device=dev)
        self.wall_dist = torch.zeros(B, n, device=dev)
        self.wall_vec = torch.zeros(B, n, 2, device=dev)
        self.robot_collision = torch.zeros(B, n, dtype=torch.bool, device=dev)
        self.wall_collision = torch.zeros(B, n, dtype=torch.bool, device=dev)
        self.reward_terms = {k: torch.zeros(B, n, device=dev) for k in REWARD_TERMS}
        self.reward = torch.zeros(B, n, device=dev)
        self._eye = torch.eye(n, dtype=torch.bool, device=dev)
        pair_mask = self.edges if self.cfg.reward.pairs == "edges" else ~self._eye
        self._pair_w = pair_mask.float() / pair_mask.sum(-1, keepdim=True).clamp_min(1)
        self._weights = self.cfg.reward.weights()
        self.obs_dim = sum(
            self.cfg.n_rays if f == "rays" else FEATURES[f] for f in self.cfg.features
        )
        if self.cfg.n_rays:
            ang = 2 * math.pi * torch.arange(self.cfg.n_rays, device=dev) / self.cfg.n_rays
            self._ray_dirs = torch.stack([ang.sin(), ang.cos()], -1)  # first ray points along +y

    # ---------------------------------------------------------------------------------------
    # reset and step

    def reset(self, mask: Tensor | None = None) -> None:
        """Resets the sub-envs where ``mask`` ``[B]`` is true (all when ``None``)."""
        B = self.num_envs
        if mask is None:
            idx = torch.arange(B, device=self.device)
        else:
            mask = torch.as_tensor(mask, device=self.device).reshape(-1)
            if mask.shape[0] != B or mask.dtype != torch.bool:
                raise ValueError(
                    f"reset mask must be bool [{B}], got {mask.dtype} {tuple(mask.shape)}"
                )
            idx = mask.nonzero().squeeze(-1)
            if idx.numel() == 0:
                return
        m = idx.numel()
        if self.corridor_name in presets.REDRAWN_AT_RESET:
            fresh, start, goal = presets.build(
                self.corridor_name, m, self.team, self.generator, self.device, self.formation_name
            )
            for name in ("centreline", "widths", "world", "walls"):
                getattr(self.corridor, name)[idx] = getattr(fresh, name)
            self.start_centre[idx], self.goal_centre[idx] = start, goal
            tangents = fresh.segment_tangents()
            self.start_heading[idx], self.goal_heading[idx] = tangents[:, 0], tangents[:, -1]
            self._set_waypoints(idx)
        j = self.cfg.start_jitter
        jitter = (2 * torch.rand(m, 1, 2, generator=self.generator, device=self.device) - 1) * j
        start = self.start_centre[idx, None] + self._slots(self.start_heading[idx]) + jitter
        goal = self.goal_centre[idx, None] + self._slots(self.goal_heading[idx])
        wall_dist, wall_vec = segment_distance(start, self.corridor.walls[idx])
        # Out of place: tensors handed out by earlier steps (to a rollout) must keep their values.
        self._assign(
            idx,
            pos=start,
            goal=goal,
            vel=0.0,
            reached=False,
            waypoint=0,
            steps=0,
            robot_collision=False,
            wall_collision=False,
            reward=0.0,
            wall_dist=wall_dist,
            wall_vec=wall_vec,
        )
        self.reward_terms = {k: t.index_fill(0, idx, 0.0) for k, t in self.reward_terms.items()}

    def _assign(self, idx: Tensor, **values) -> None:
        for name, value in values.items():
            t = getattr(self, name).clone()
            t[idx] = value
            setattr(self, name, t)

    def step(self, action: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Advances every sub-env by ``dt`` with commanded velocities ``action`` ``[B, n, 2]``.

        Returns ``(reward [B, n], terminated [B], truncated [B])``. Commands are clipped to
        ``v_max`` (norm) and the change of velocity to ``a_max·dt``. A move that would bring a
        robot within ``radius`` of a wall or ``2·radius`` of a teammate is blocked (the robot
        stays, its velocity becomes zero) and counts as a collision.
        """
        cfg, B, n = self.cfg, self.num_envs, self.n
        if action.shape != (B, n, 2):
            raise ValueError(f"action must have shape [{B}, {n}, 2], got {tuple(action.shape)}")
        if not torch.isfinite(action).all():
            raise ValueError("action contains NaN or inf")
        action = action.to(self.device, torch.float32)
        v_cmd = action * (cfg.v_max / action.norm(dim=-1, keepdim=True).clamp_min(cfg.v_max))
        dv = v_cmd - self.vel
        max_dv = cfg.a_max * cfg.dt
        vel = self.vel + dv * (max_dv / dv.norm(dim=-1, keepdim=True).clamp_min(max_dv))
        proposed = torch.addcmul(self.pos, vel, torch.full((), cfg.dt, device=self.device))

        dist, vec = segment_distance(proposed, self.corridor.walls)
        wall_hit = dist < cfg.radius
        moved, robot_hit, pair_d2 = self._resolve_robot_collisions(proposed, ~wall_hit)

        m = moved.unsqueeze(-1)
        self.pos = torch.where(m, proposed, self.pos)
        self.vel = vel * m
        self.wall_dist = torch.where(moved, dist, self.wall_dist)
        self.wall_vec = torch.where(m, vec, self.wall_vec)
        self.wall_collision, self.robot_collision = wall_hit, robot_hit
        self._advance_waypoints()
        self._compute_rewards(pair_d2)
        self.steps += 1
        terminated = self.reached.all(dim=-1)
        truncated = (self.steps >= cfg.max_steps) & ~terminated
        return self.reward, terminated, truncated

    def _resolve_robot_collisions(
        self, proposed: Tensor, moving: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Blocks moves that overlap a teammate until no pair overlaps.

        A pair closer than ``2·radius`` after the moves blocks whichever of the two moved (both
        if both did); since the old positions were overlap-free, each round blocks at least one
        robot, so at most ``n`` rounds end with no overlap. Returns ``(moved [B, n], blocked by
        a robot [B, n], squared pair distances of the final positions [B, n, n])``.
        """
        limit = (2 * self.cfg.radius) ** 2
        blocked = torch.zeros_like(moving)
        for _ in range(self.n):
            pos = torch.where(moving.unsqueeze(-1), proposed, self.pos)
            diff = pos.unsqueeze(2) - pos.unsqueeze(1)
            d2 = (diff * diff).sum(-1)
            clash = (d2 < limit) & ~self._eye
            hit = clash.any(-1) & moving
            if not hit.any():
                break
            moving = moving & ~hit
            blocked |= hit
        return moving, blocked, d2

    def _advance_waypoints(self) -> None:
        """A robot moves on to its next waypoint once it has crossed the current one's lateral
        line; past the exit its waypoint is its own goal (index ``K``)."""
        K = self.waypoint_pos.shape[1]
        at_goal = self.waypoint >= K
        k = self.waypoint.clamp(max=K - 1)
        wp = self.waypoint_pos.gather(1, k.unsqueeze(-1).expand(-1, -1, 2))
        wd = self.waypoint_dir.gather(1, k.unsqueeze(-1).expand(-1, -1, 2))
        crossed = ((self.pos - wp) * wd).sum(-1) >= 0
        nxt = self.next_waypoint.gather(1, k)
        self.waypoint = torch.where(crossed & ~at_goal, nxt, self.waypoint)

    def target(self) -> Tensor:
        """``[B, n, 2]`` each robot's current waypoint (its goal past the exit)."""
        K = self.waypoint_pos.shape[1]
        k = self.waypoint.clamp(max=K - 1).unsqueeze(-1).expand(-1, -1, 2)
        wp = self.waypoint_pos.gather(1, k)
        return torch.where((self.waypoint >= K).unsqueeze(-1), self.goal, wp)

    def in_corridor(self) -> Tensor:
        """``[B, n]`` robots that have passed the entry and not yet the exit."""
        return (self.waypoint > 0) & (self.waypoint < self.waypoint_pos.shape[1])

    def _compute_rewards(self, pair_d2: Tensor) -> None:
        rc, terms = self.cfg.reward, self.reward_terms
        to_target = self.target() - self.pos
        unit = to_target / to_target.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        terms["progress"] = (self.vel * unit).sum(-1)
        near = (self.goal - self.pos).norm(dim=-1) <= rc.goal_radius
        first = near & ~self.reached
        self.reached = self.reached | near
        terms["goal"] = first.float()
        terms["robot_collision"] = -self.robot_collision.float()
        terms["wall_collision"] = -self.wall_collision.float()
        terms["gap"] = self._gap_term()
        pair_dist = pair_d2.clamp_min(0).sqrt()
        terms["spring"] = -((self.desired - pair_dist).abs() * self._pair_w).sum(-1)
        dq = self.vel.unsqueeze(2) - self.vel.unsqueeze(1)
        terms["damper"] = -((dq * dq).sum(-1).clamp_min(1e-12).sqrt() * self._pair_w).sum(-1)
        reward = torch.zeros_like(self.reward)
        for name, w in self._weights.items():
            if w:
                reward.add_(terms[name], alpha=w)
        self.reward = reward

    def _gap_term(self) -> Tensor:
        """``−|d_i − (r + gap_target)|`` for the two outermost robots (along the lateral axis
        of the corridor at the team centroid) while they are in the corridor."""
        centroid = self.pos.mean(dim=1, keepdim=True)
        _, _, lateral, _ = self.corridor.project(centroid)
        lat = (self.pos * lateral).sum(-1)
        outer = torch.zeros_like(self.reached)
        outer.scatter_(1, lat.argmax(-1, keepdim=True), True)
        outer.scatter_(1, lat.argmin(-1, keepdim=True), True)
        target = self.cfg.radius + self.cfg.reward.gap_target
        return -(self.wall_dist - target).abs() * (outer & self.in_corridor())

    # ---------------------------------------------------------------------------------------
    # observations

    def observation(self) -> Tensor:
        """``[B, n, obs_dim]`` the configured features, concatenated in ``cfg.features`` order."""
        parts = [self._feature(f) for f in self.cfg.features]
        return torch.cat(parts, dim=-1)

    def _feature(self, name: str) -> Tensor:
        if name == "position":
            return self.pos
        if name == "velocity":
            return self.vel
        if name == "goal":
            return self.goal
        if name == "goal_relative":
            return self.goal - self.pos
        if name == "wall_distance":
            return self.wall_dist.unsqueeze(-1)
        if name == "wall_vector":
            return self.wall_vec
        if name == "waypoint_direction":
            d = self.target() - self.pos
            return d / d.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        if name == "slot_offset":
            return self.offsets.expand(self.num_envs, -1, -1)
        if name == "in_corridor":
            return self.in_corridor().float().unsqueeze(-1)
        return self.ray_distances()

    def ray_distances(self) -> Tensor:
        """``[B, n, n_rays]`` range to the nearest wall along evenly spaced world-frame rays,
        capped at ``ray_range``."""
        u = self._ray_dirs  # [R, 2]
        a = self.corridor.walls[:, None, None, :, 0]  # [B, 1, 1, S, 2]
        e = self.corridor.walls[:, None, None, :, 1] - a
        rel = a - self.pos[:, :, None, None]  # [B, n, 1, S, 2]
        uu = u[None, None, :, None]  # [1, 1, R, 1, 2]
        denom = uu[..., 0] * e[..., 1] - uu[..., 1] * e[..., 0]
        safe = torch.where(denom.abs() > 1e-9, denom, torch.full_like(denom, 1e-9))
        t = (rel[..., 0] * e[..., 1] - rel[..., 1] * e[..., 0]) / safe
        s = (rel[..., 0] * uu[..., 1] - rel[..., 1] * uu[..., 0]) / safe
        hit = (denom.abs() > 1e-9) & (t >= 0) & (s >= 0) & (s <= 1)
        t = torch.where(hit, t, torch.full_like(t, self.cfg.ray_range))
        return t.min(dim=-1).values.clamp(max=self.cfg.ray_range)
