"""The batched corridor-formation simulator (pure torch, no RL framework).

``CorridorFormationSim`` holds the state of ``num_envs`` sub-envs, each a team of ``n_robots``
holonomic disc robots that must cross a corridor in a formation (SPEC §1–4). Every tensor has the
sub-env dimension first. ``reset(mask)`` and ``step(action)`` are vectorised over sub-envs; the
reward terms of the last step are in ``reward_terms`` (unweighted, one ``[B, n]`` tensor each).
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field

import torch
from torch import Tensor

from envs import presets
from envs.corridor import Corridor, segment_distance
from envs.drive import DifferentialDrive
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
    "teammate_vector": 2,  # to the nearest teammate's centre (zero for a team of one)
    "in_corridor": 1,
    "blocked": 2,  # whether the last move was blocked by a teammate / by a wall (1 or 0)
    "rays": None,  # n_rays
    "teammate_sectors": None,  # n_rays: nearest teammate per sector around the rays
}
# Features whose size is cfg.n_rays.
RAY_FEATURES = ("rays", "teammate_sectors")


def feature_size(name: str, n_rays: int) -> int:
    """The number of observation entries of feature ``name`` (see :data:`FEATURES`)."""
    return n_rays if name in RAY_FEATURES else FEATURES[name]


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


SAFETY_LAYERS = ("none", "brake")  # ScenarioConfig.safety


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
    # What a robot heads for (progress reward, waypoint_direction): "point", the waypoint on
    # the centreline (SPEC §4), or "gate", the nearest point of the waypoint's cross-section,
    # kept radius + gate_margin inside the free width, so that a team can cross side by side
    # instead of converging on the centreline (README: "What this implementation fixes").
    waypoints: str = "point"
    gate_margin: float = 0.1
    # "holonomic" (SPEC §1), or "differential": each robot is a unicycle with a heading that
    # executes the velocity command through envs.drive.DifferentialDrive (options in
    # `differential`, e.g. {"track": 0.555, "wheel_radius": 0.165}; Husky-like by default).
    drive: str = "holonomic"
    differential: dict | None = None
    # "none", or "brake": each robot's low-level controller caps the command's speed towards
    # each teammate and each wall segment so that it can still stop short of them (a braking
    # curve at a_max / 2, teammates sharing a gap equally, one step's move at most the gap),
    # keeping the rest of the command, so robots slide along each other instead of pressing
    # on (CorridorFormationSim._safe_command; README: "The braking layer").
    safety: str = "none"
    safety_margin: float = 0.02  # gap (m) the braking curve keeps to teammates and walls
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
        if self.waypoints not in ("point", "gate"):
            raise ValueError(f"waypoints must be 'point' or 'gate', got {self.waypoints!r}")
        if not (isinstance(self.gate_margin, int | float) and self.gate_margin >= 0):
            raise ValueError(f"gate_margin must be a number >= 0, got {self.gate_margin!r}")
        if self.drive not in ("holonomic", "differential"):
            raise ValueError(f"drive must be 'holonomic' or 'differential', got {self.drive!r}")
        if self.safety not in SAFETY_LAYERS:
            raise ValueError(f"safety must be one of {SAFETY_LAYERS}, got {self.safety!r}")
        if not (isinstance(self.safety_margin, int | float) and self.safety_margin >= 0):
            raise ValueError(f"safety_margin must be a number >= 0, got {self.safety_margin!r}")
        if self.differential is not None:
            options = _check_keys(dict(self.differential), DifferentialDrive, "differential")
            DifferentialDrive(**options)  # its own checks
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
        for f in RAY_FEATURES:
            if f in self.features and self.n_rays == 0:
                raise ValueError(f"feature {f!r} needs n_rays > 0")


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
        corridor_params: the distribution of ``corridor="random"``: a
            :class:`~envs.presets.RandomCorridorConfig` or a dict of its fields (default: its
            defaults). Its ``difficulty`` may be changed between resets (a curriculum).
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
        corridor_params: presets.RandomCorridorConfig | dict | None = None,
        **options,
    ) -> None:
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.cfg = ScenarioConfig(**_check_keys(options, ScenarioConfig, "scenario"))
        self._drive = (
            DifferentialDrive(**(self.cfg.differential or {}))
            if self.cfg.drive == "differential"
            else None
        )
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
        if isinstance(corridor_params, dict):
            corridor_params = presets.RandomCorridorConfig(**corridor_params)
        if corridor_params is not None and self.corridor_name != "random":
            raise ValueError(
                f"corridor_params is the distribution of corridor='random'; got corridor "
                f"{self.corridor_name or 'a Corridor'!r}"
            )
        if corridor_params is None and self.corridor_name == "random":
            corridor_params = presets.RandomCorridorConfig()
        self.corridor_params = corridor_params
        self._init_corridors(corridor)
        self._alloc()
        self.reset()

    # ---------------------------------------------------------------------------------------
    # construction

    def seed(self, seed: int | None) -> int:
        """Seeds the sim's generator; returns the seed used."""
        seed = int.from_bytes(os.urandom(4), "little") >> 1 if seed is None else int(seed)
        self.generator.manual_seed(seed)
        return seed

    def _init_corridors(self, corridor: str | Corridor) -> None:
        B, r = self.num_envs, self.cfg.radius
        if isinstance(corridor, str):
            self.corridor, start, goal = presets.build(
                corridor,
                B,
                self.team,
                self.generator,
                self.device,
                self.formation_name,
                self.corridor_params,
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
            world = self.corridor.world[:, None]
            outside = (pts[..., 0] - r < world[..., 0]) | (pts[..., 0] + r > world[..., 1])
            outside |= (pts[..., 1] - r < world[..., 2]) | (pts[..., 1] + r > world[..., 3])
            if outside.any():
                raise ValueError(
                    f"the {what} formation does not fit inside the world box "
                    f"{self.corridor.world[0].tolist()}: enlarge the world or shorten the corridor"
                )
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
        if not hasattr(self, "_wp"):
            B = self.num_envs
            self._wp = torch.zeros(2, K, B, device=self.device)
            self._wd = torch.zeros(2, K, B, device=self.device)
            self._wnext = torch.zeros(K, B, dtype=torch.long, device=self.device)
        turn = (tang[:, 1:] - tang[:, :-1]).norm(dim=-1) > 1e-4
        keep = torch.ones(pts.shape[:2], dtype=torch.bool, device=self.device)
        keep[:, 1:-1] = turn[:, :-1] | turn[:, 1:]
        keep[:, 1:-1] &= (pts[:, 1:-1] - pts[:, :-2]).norm(dim=-1) > 1e-6
        # next_waypoint[k]: the first kept index after k (K, i.e. the goal, past the exit).
        k = torch.arange(K, device=self.device).expand_as(keep)
        marked = torch.where(keep, k, torch.full_like(k, K))
        after = torch.cat([marked[:, 1:], torch.full_like(marked[:, :1], K)], 1)
        nxt = after.flip(1).cummin(1).values.flip(1)
        self._wp[:, :, idx] = pts.permute(2, 1, 0)
        self._wd[:, :, idx] = tang.permute(2, 1, 0)
        self._wnext[:, idx] = nxt.t()
        self._set_gates(idx)

    def _set_gates(self, idx: Tensor) -> None:
        """Half-spans ``[K, B]`` of the waypoint gates of sub-envs ``idx``: half the free width
        at the waypoint (the narrower side of a step) less radius and ``gate_margin``."""
        w = self.corridor.widths[idx]
        w = torch.minimum(w, torch.cat([w[:, 1:], w[:, -1:]], 1))
        half = (0.5 * w - self.cfg.radius - self.cfg.gate_margin).clamp_min(0.0)
        if not hasattr(self, "_wh"):
            self._wh = torch.zeros(w.shape[1], self.num_envs, device=self.device)
        self._wh[:, idx] = half.t()

    def _alloc(self) -> None:
        # Internal layout: sub-envs innermost ([2, n, B] for vectors, [n, B] for scalars), so
        # that every batched op is a contiguous, vectorisable loop over B; the public [B, n, 2]
        # attributes are views of these.
        B, n, dev = self.num_envs, self.n, self.device
        self._p = torch.zeros(2, n, B, device=dev)
        self._v = torch.zeros(2, n, B, device=dev)
        self._theta = torch.zeros(n, B, device=dev)  # headings (rad from +x), differential drive
        self._g = torch.zeros(2, n, B, device=dev)
        self._wall_vec = torch.zeros(2, n, B, device=dev)
        self._wall_dist = torch.zeros(n, B, device=dev)
        self._reached = torch.zeros(n, B, dtype=torch.bool, device=dev)
        self._robot_hit = torch.zeros(n, B, dtype=torch.bool, device=dev)
        self._wall_hit = torch.zeros(n, B, dtype=torch.bool, device=dev)
        self._waypoint = torch.zeros(n, B, dtype=torch.long, device=dev)
        self._reward = torch.zeros(n, B, device=dev)
        self._terms = {k: torch.zeros(n, B, device=dev) for k in REWARD_TERMS}
        self.steps = torch.zeros(B, dtype=torch.long, device=dev)
        self._ray_dirs = None
        if self.cfg.n_rays:
            ang = 2 * math.pi * torch.arange(self.cfg.n_rays, device=dev) / self.cfg.n_rays
            self._ray_dirs = torch.stack([ang.sin(), ang.cos()], -1)  # first ray points along +y
        self._walls = WallTable(self.corridor.walls, n, self._ray_dirs)
        self._d = self.desired[:, :, None].expand(n, n, B).contiguous()
        self._off = self.offsets.t()[:, :, None].expand(2, n, B).contiguous()
        # Squared-distance offset that keeps a robot from clashing with itself.
        self._self_pair = (torch.eye(n, device=dev) * 1e6)[:, :, None].expand(n, n, B).contiguous()
        self._clash2 = (2 * self.cfg.radius) ** 2
        self._cache: dict[str, Tensor] = {}
        pair_mask = self.edges if self.cfg.reward.pairs == "edges" else ~torch.eye(n, dtype=bool)
        pair_w = pair_mask.float() / pair_mask.sum(-1, keepdim=True).clamp_min(1)
        self._pair_w = pair_w.to(dev)[:, :, None].expand(n, n, B).contiguous()
        self._weights = {k: w for k, w in self.cfg.reward.weights().items() if w}
        self.obs_dim = sum(feature_size(f, self.cfg.n_rays) for f in self.cfg.features)

    # ---------------------------------------------------------------------------------------
    # public views, batch first

    @property
    def pos(self) -> Tensor:
        """``[B, n, 2]`` robot positions."""
        return self._p.permute(2, 1, 0)

    @pos.setter
    def pos(self, value: Tensor) -> None:
        self._p = (
            value.to(self.device, torch.float32)
            .permute(2, 1, 0)
            .clone(memory_format=torch.contiguous_format)
        )
        self._wall_dist, self._wall_vec = self._walls.distance(self._p)
        self._cache = {}

    @property
    def vel(self) -> Tensor:
        """``[B, n, 2]`` robot velocities (zero after a blocked move)."""
        return self._v.permute(2, 1, 0)

    @vel.setter
    def vel(self, value: Tensor) -> None:
        self._v = (
            value.to(self.device, torch.float32)
            .permute(2, 1, 0)
            .clone(memory_format=torch.contiguous_format)
        )

    @property
    def goal(self) -> Tensor:
        """``[B, n, 2]`` each robot's goal (its template slot at the goal centre)."""
        return self._g.permute(2, 1, 0)

    @property
    def wall_dist(self) -> Tensor:
        """``[B, n]`` distance from each robot's centre to the nearest wall point."""
        return self._wall_dist.t()

    @property
    def wall_vec(self) -> Tensor:
        """``[B, n, 2]`` vector from each robot's centre to its nearest wall point."""
        return self._wall_vec.permute(2, 1, 0)

    @property
    def reached(self) -> Tensor:
        """``[B, n]`` robots that have come within the goal radius this episode."""
        return self._reached.t()

    @property
    def robot_collision(self) -> Tensor:
        """``[B, n]`` robots whose last move was blocked by a teammate."""
        return self._robot_hit.t()

    @property
    def wall_collision(self) -> Tensor:
        """``[B, n]`` robots whose last move was blocked by a wall."""
        return self._wall_hit.t()

    @property
    def waypoint(self) -> Tensor:
        """``[B, n]`` index of each robot's current waypoint (``K``: its goal)."""
        return self._waypoint.t()

    @property
    def reward(self) -> Tensor:
        """``[B, n]`` weighted reward of the last step."""
        return self._reward.t()

    @property
    def reward_terms(self) -> dict[str, Tensor]:
        """Unweighted reward terms of the last step, ``[B, n]`` each (SPEC §4)."""
        return {k: t.t() for k, t in self._terms.items()}

    # ---------------------------------------------------------------------------------------
    # state (for checkpoints)

    _STATE = (
        "_p",
        "_v",
        "_g",
        "_wall_vec",
        "_wall_dist",
        "_reached",
        "_robot_hit",
        "_wall_hit",
        "_waypoint",
        "_reward",
        "steps",
        "start_centre",
        "goal_centre",
        "start_heading",
        "goal_heading",
        "_wp",
        "_wd",
        "_wnext",
    )
    _CORRIDOR_STATE = ("centreline", "widths", "world", "walls")

    @property
    def _state_keys(self) -> tuple[str, ...]:
        # Headings only where they matter: holonomic sims' states stay as they were.
        return (*self._STATE, "_theta") if self._drive is not None else self._STATE

    def state_dict(self) -> dict:
        """A copy of everything that evolves: robots, episode counters, the corridors (redrawn
        at reset for ``random``) and the generator. Load it into a sim built with the same
        arguments to continue exactly where this one is."""
        return {
            "generator": self.generator.get_state(),
            "robots": {k: getattr(self, k).clone() for k in self._state_keys},
            "terms": {k: t.clone() for k, t in self._terms.items()},
            "corridor": {k: getattr(self.corridor, k).clone() for k in self._CORRIDOR_STATE},
        }

    def load_state_dict(self, state: dict) -> None:
        """Restores a :meth:`state_dict` of a sim built with the same arguments."""
        mine = self.state_dict()
        for part in ("robots", "terms", "corridor"):
            for k, t in mine[part].items():
                saved = state[part].get(k)
                if saved is None or saved.shape != t.shape or saved.dtype != t.dtype:
                    got = None if saved is None else (tuple(saved.shape), saved.dtype)
                    raise ValueError(
                        f"simulator state {part}.{k} does not fit this sim: expected "
                        f"{(tuple(t.shape), t.dtype)}, got {got} (built with other arguments?)"
                    )
        self.generator.set_state(state["generator"].cpu())
        for k in self._state_keys:
            setattr(self, k, state["robots"][k].to(self.device).clone())
        self._terms = {k: t.to(self.device).clone() for k, t in state["terms"].items()}
        for k in self._CORRIDOR_STATE:
            setattr(self.corridor, k, state["corridor"][k].to(self.device).clone())
        self._walls = WallTable(self.corridor.walls, self.n, self._ray_dirs)
        self._set_gates(torch.arange(self.num_envs, device=self.device))
        self._cache = {}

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
                self.corridor_name,
                m,
                self.team,
                self.generator,
                self.device,
                self.formation_name,
                self.corridor_params,
            )
            for name in ("centreline", "widths", "world", "walls"):
                getattr(self.corridor, name)[idx] = getattr(fresh, name)
            self.start_centre[idx], self.goal_centre[idx] = start, goal
            tangents = fresh.segment_tangents()
            self.start_heading[idx], self.goal_heading[idx] = tangents[:, 0], tangents[:, -1]
            self._set_waypoints(idx)
            self._walls.update(idx, fresh.walls)
        j = self.cfg.start_jitter
        jitter = (2 * torch.rand(m, 1, 2, generator=self.generator, device=self.device) - 1) * j
        start = self.start_centre[idx, None] + self._slots(self.start_heading[idx]) + jitter
        goal = self.goal_centre[idx, None] + self._slots(self.goal_heading[idx])
        wall_dist, wall_vec = segment_distance(start, self.corridor.walls[idx])
        # Out of place: tensors handed out by earlier steps (to a rollout) keep their values.
        self._assign(
            idx,
            _p=start.permute(2, 1, 0),
            _g=goal.permute(2, 1, 0),
            _v=0.0,
            _wall_vec=wall_vec.permute(2, 1, 0),
            _wall_dist=wall_dist.t(),
            _reached=False,
            _waypoint=0,
            _robot_hit=False,
            _wall_hit=False,
            _reward=0.0,
            steps=0,
        )
        if self._drive is not None:  # headings along the corridor's entry
            heading = self.start_heading[idx]
            self._assign(idx, _theta=torch.atan2(heading[:, 1], heading[:, 0])[None, :])
        self._terms = {k: t.index_fill(-1, idx, 0.0) for k, t in self._terms.items()}
        self._cache = {}

    def stagger_episodes(self) -> None:
        """Spreads the sub-envs over the phases of an episode: each step counter is set to a
        random offset in ``[0, max_steps)`` (from the sim's generator), so that the current
        episodes end by truncation at different times. Sub-envs reset together otherwise stay
        in lockstep, and every training batch would hold the same phase of every episode."""
        self.steps = torch.randint(
            0, self.cfg.max_steps, (self.num_envs,), generator=self.generator, device=self.device
        )

    def _assign(self, idx: Tensor, **values) -> None:
        for name, value in values.items():
            t = getattr(self, name).clone()
            t[..., idx] = value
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
        # One reduction instead of an elementwise check; the exact check only when it fails.
        if not math.isfinite(float(action.sum())) and not bool(torch.isfinite(action).all()):
            raise ValueError("action contains NaN or inf")
        # The physics is not differentiable: a policy's output may carry a graph, drop it.
        a = action.detach().to(self.device, torch.float32).permute(2, 1, 0)
        # Out of place: `a` may share the caller's storage (an action built from sim state).
        max_dv = cfg.a_max * cfg.dt
        command = a * _clip_scale(a, cfg.v_max)
        if cfg.safety == "brake":
            command = self._safe_command(command)
        if self._drive is None:
            dv = command - self._v
            vel = torch.addcmul(self._v, dv, _clip_scale(dv, max_dv))
        else:
            vel = self._differential_velocity(command, max_dv)
        proposed = torch.add(self._p, vel, alpha=cfg.dt)

        dist, vec = self._walls.distance(proposed)
        wall_hit = dist < cfg.radius
        # A robot at rest makes no move: it can be run into, but is not blocked or flagged.
        moving = _dot(vel, vel).gt(0).logical_and_(~wall_hit)
        moved, robot_hit, pair_d2 = self._resolve_robot_collisions(proposed, moving)

        self._p = torch.where(moved, proposed, self._p)
        self._v = vel.mul_(moved)
        self._wall_dist = torch.where(moved, dist, self._wall_dist)
        self._wall_vec = torch.where(moved, vec, self._wall_vec)
        self._wall_hit, self._robot_hit = wall_hit, robot_hit
        self._cache = {}
        wp_dir = self._advance_waypoints()
        self._compute_rewards(pair_d2, wp_dir)
        self.steps = self.steps + 1
        terminated = self._reached.all(dim=0)
        truncated = (self.steps >= cfg.max_steps) & ~terminated
        return self.reward, terminated, truncated

    def _safe_command(self, command: Tensor) -> Tensor:
        """``command`` ``[2, n, B]`` with its speed towards each teammate and each wall
        segment capped (``safety="brake"``), the rest of it kept.

        Towards a wall segment at gap ``s`` (centre distance less radius and margin) the cap is
        ``min(√(2·a·s), s / dt)`` with ``a = a_max / 2``: a robot within it can still stop
        before the wall. Towards a teammate the two share the gap: each gets
        ``min(√(a·s / 2), s / (2·dt))``, plus the teammate's speed away from it less what
        that can drop in a step. A few rounds each remove the most exceeded cap's excess along
        its direction, so what the command does across the constraints stays.
        """
        cfg = self.cfg
        a, dt, max_dv = 0.5 * cfg.a_max, cfg.dt, cfg.a_max * cfg.dt
        # Constraints first, robots second: [.., j, i, B] is teammate j of robot i.
        rel = self._p.unsqueeze(2) - self._p.unsqueeze(1)  # [2, j, i, B]: p_j − p_i
        d = _dot(rel, rel).add_(self._self_pair).sqrt_()  # [j, i, B]
        gap = (d - (2 * cfg.radius + cfg.safety_margin)).clamp_(min=0)
        u = rel.div_(d)  # from i towards j
        away = _dot(self._v.unsqueeze(2), u).sub_(max_dv).clamp_(min=0)  # j's, along u
        cap = torch.minimum(gap.mul(0.5 * a).sqrt_(), gap / (2 * dt)).add_(away)
        wall = self._walls.vectors(self._p)  # [2, S, n, B]: i to each segment's nearest point
        wall_d = _dot(wall, wall).sqrt_().clamp_(min=1e-9)
        wall_gap = (wall_d - (cfg.radius + cfg.safety_margin)).clamp_(min=0)
        wall_cap = torch.minimum(wall_gap.mul(2 * a).sqrt_(), wall_gap / dt)
        dirs = torch.cat([u, wall.div_(wall_d)], dim=1)  # [2, n + S, n, B]
        caps = torch.cat([cap, wall_cap])  # [n + S, n, B]
        for _ in range(4):
            excess = (_dot(command.unsqueeze(1), dirs) - caps).clamp_(min=0)  # [n + S, n, B]
            worst, k = excess.max(dim=0)
            if not bool(worst.gt(0).any()):
                break
            along = dirs.gather(1, k[None, None].expand(2, 1, -1, -1)).squeeze(1)
            command = command - along * worst
        return command

    def _differential_velocity(self, command: Tensor, max_dv: float) -> Tensor:
        """The velocity ``[2, n, B]`` of unicycle robots executing ``command`` through their
        wheels (:class:`envs.drive.DifferentialDrive`), its forward speed's change limited to
        ``max_dv``; turns the headings. The move follows the step's mean heading."""
        theta = self._theta
        v, omega = self._drive.execute(command.permute(1, 2, 0), theta)  # [n, B] each
        along = torch.cos(theta) * self._v[0] + torch.sin(theta) * self._v[1]  # current speed
        v = along + (v - along).clamp(-max_dv, max_dv)
        v = v.clamp(-self.cfg.v_max, self.cfg.v_max)
        mid = theta + 0.5 * self.cfg.dt * omega
        self._theta = torch.remainder(theta + self.cfg.dt * omega + math.pi, 2 * math.pi) - math.pi
        return torch.stack([v * torch.cos(mid), v * torch.sin(mid)])

    @property
    def heading(self) -> Tensor:
        """``[B, n]`` headings (rad from +x) of differential-drive robots (zeros otherwise)."""
        return self._theta.t()

    @staticmethod
    def _pair_d2(p: Tensor) -> Tensor:
        """``[n, n, B]`` squared distances between the robots at ``p`` ``[2, n, B]``."""
        diff = p.unsqueeze(2) - p.unsqueeze(1)
        diff.mul_(diff)
        return diff[0] + diff[1]

    def _resolve_robot_collisions(
        self, proposed: Tensor, moving: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Blocks moves that overlap a teammate until no pair overlaps.

        A pair closer than ``2·radius`` after the moves blocks whichever of the two moved (both
        if both did); since the old positions were overlap-free, each round blocks at least one
        robot, so at most ``n`` rounds end with no overlap. Returns ``(moved [n, B], blocked by
        a robot [n, B], squared pair distances of the final positions [n, n, B])``.
        """
        moved, blocked = moving, torch.zeros_like(moving)
        for _ in range(self.n):
            d2 = self._pair_d2(torch.where(moved, proposed, self._p))
            hit = (d2 + self._self_pair).amin(dim=1).lt(self._clash2).logical_and_(moved)
            if not bool(hit.any()):
                break
            moved = moved & ~hit
            blocked = blocked | hit
        return moved, blocked, d2

    def _advance_waypoints(self) -> Tensor:
        """A robot moves on to its next waypoint once it has crossed the current one's lateral
        line; past the exit its waypoint is its own goal (index ``K``). Returns the travel
        direction at each robot's (previous) waypoint ``[2, n, B]``."""
        K = self._wp.shape[1]
        k = self._waypoint.clamp(max=K - 1)
        kk = k.expand(2, -1, -1)
        wp, wd = self._wp.gather(1, kk), self._wd.gather(1, kk)
        crossed = _dot(self._p - wp, wd) >= 0
        nxt = self._wnext.gather(0, k)
        self._waypoint = torch.where(crossed & (self._waypoint < K), nxt, self._waypoint)
        return wd

    def _target(self) -> Tensor:
        """``[2, n, B]`` the point each robot heads for: its current waypoint, or with
        ``waypoints="gate"`` the nearest point of that waypoint's gate; its goal past the
        exit."""
        K = self._wp.shape[1]
        k = self._waypoint.clamp(max=K - 1)
        kk = k.expand(2, -1, -1)
        target = self._wp.gather(1, kk)
        if self.cfg.waypoints == "gate":
            tangent = self._wd.gather(1, kk)
            normal = torch.stack([tangent[1], tangent[0].neg()])  # to the right of travel
            half = self._wh.gather(0, k)
            lateral = _dot(self._p - target, normal)
            lateral = torch.maximum(torch.minimum(lateral, half), half.neg())
            target = target + lateral * normal
        return torch.where(self._waypoint >= K, self._g, target)

    def target(self) -> Tensor:
        """``[B, n, 2]`` each robot's current waypoint (its goal past the exit)."""
        return self._target().permute(2, 1, 0)

    def _in_corridor(self) -> Tensor:
        return (self._waypoint > 0) & (self._waypoint < self._wp.shape[1])

    def in_corridor(self) -> Tensor:
        """``[B, n]`` robots that have passed the entry and not yet the exit."""
        return self._in_corridor().t()

    def _to_target_unit(self) -> Tensor:
        """``[2, n, B]`` unit vector from each robot to its current waypoint (cached per step:
        the progress reward and the ``waypoint_direction`` feature share it)."""
        if "to_target" not in self._cache:
            d = self._target() - self._p
            self._cache["to_target"] = d.mul_(_dot(d, d).clamp_min_(1e-12).rsqrt_())
        return self._cache["to_target"]

    def _compute_rewards(self, pair_d2: Tensor, wp_dir: Tensor) -> None:
        rc, w = self.cfg.reward, self._weights
        terms = dict.fromkeys(REWARD_TERMS)
        terms["progress"] = _dot(self._v, self._to_target_unit())
        to_goal = self._g - self._p
        near = _dot(to_goal, to_goal) <= rc.goal_radius**2
        first = near & ~self._reached
        self._reached = self._reached | near
        terms["goal"] = first.float()
        terms["robot_collision"] = self._robot_hit.float().neg_()
        terms["wall_collision"] = self._wall_hit.float().neg_()
        terms["gap"] = self._gap_term(wp_dir)
        spring = (pair_d2.sqrt() - self._d).abs_().mul_(self._pair_w)
        terms["spring"] = spring.sum(dim=1).neg_()
        dq = self._pair_d2(self._v).add_(1e-12).sqrt_().mul_(self._pair_w)
        terms["damper"] = dq.sum(dim=1).neg_()
        reward = torch.zeros_like(self._reward)
        for name, weight in w.items():
            reward.add_(terms[name], alpha=weight)
        self._terms, self._reward = terms, reward

    def _gap_term(self, wp_dir: Tensor) -> Tensor:
        """``−|d_i − (r + gap_target)|`` for the two outermost robots while they are in the
        corridor. Outermost is along the lateral axis, the normal of the team's mean travel
        direction at its waypoints (the x axis in a straight corridor)."""
        heading = wp_dir.sum(dim=1)  # [2, B]; only its direction matters
        lat = heading[1] * self._p[0] - heading[0] * self._p[1]  # right-hand lateral coordinate
        outer = (lat == lat.amax(0)) | (lat == lat.amin(0))
        target = self.cfg.radius + self.cfg.reward.gap_target
        return (self._wall_dist - target).abs_().neg_().mul_(outer & self._in_corridor())

    # ---------------------------------------------------------------------------------------
    # observations

    def observation(self) -> Tensor:
        """``[B, n, obs_dim]`` the configured features, concatenated in ``cfg.features`` order."""
        blocks = [self._feature(f) for f in self.cfg.features]
        return torch.cat(blocks, dim=0).permute(2, 1, 0).contiguous()

    def _feature(self, name: str) -> Tensor:
        """Feature ``name`` as a ``[size, n, B]`` block."""
        if name == "position":
            return self._p
        if name == "velocity":
            return self._v
        if name == "goal":
            return self._g
        if name == "goal_relative":
            return self._g - self._p
        if name == "wall_distance":
            return self._wall_dist.unsqueeze(0)
        if name == "wall_vector":
            return self._wall_vec
        if name == "waypoint_direction":
            return self._to_target_unit()
        if name == "slot_offset":
            return self._off
        if name == "teammate_vector":
            return self._teammate_vector()
        if name == "in_corridor":
            return self._in_corridor().float().unsqueeze(0)
        if name == "teammate_sectors":
            return self._teammate_sectors()
        if name == "blocked":
            return torch.stack([self._robot_hit, self._wall_hit]).float()
        return self._walls.ray_ranges(self._p, self.cfg.ray_range)

    def _teammate_vector(self) -> Tensor:
        """``[2, n, B]`` from each robot to its nearest teammate's centre."""
        if self.n == 1:
            return torch.zeros_like(self._p)
        nearest = (self._pair_d2(self._p) + self._self_pair).argmin(dim=1)  # [n, B]
        return self._p.gather(1, nearest.expand(2, -1, -1)) - self._p

    def _teammate_sectors(self) -> Tensor:
        """``[R, n, B]`` centre distance from each robot to its nearest teammate in each of
        ``R = n_rays`` equal world-frame sectors, sector ``r`` centred on ray ``r`` (the first
        along +y, clockwise like the rays); ``ray_range`` where a sector holds no teammate
        that near. Unlike rays, a sector sees every teammate in range, however small it
        looks from the robot."""
        R, cap = self.cfg.n_rays, self.cfg.ray_range
        rel = self._p.unsqueeze(1) - self._p.unsqueeze(2)  # [2, i, j, B]: p_j − p_i
        d = (rel[0] * rel[0] + rel[1] * rel[1]).sqrt_()
        # Bearing clockwise from +y (ray r at 2πr/R), shifted by half a sector so that
        # sector r is [2π(r − ½)/R, 2π(r + ½)/R).
        bearing = torch.atan2(rel[0], rel[1]).add_(math.pi / R).remainder_(2 * math.pi)
        sector = bearing.mul_(R / (2 * math.pi)).long().clamp_(max=R - 1)  # [i, j, B]
        d = d.add_(self._self_pair).clamp_(max=cap)  # a robot is no teammate of its own
        out = torch.full((R, *d.shape), cap, device=d.device)
        out.scatter_(0, sector.unsqueeze(0), d.unsqueeze(0))
        return out.amin(dim=2)

    def ray_distances(self) -> Tensor:
        """``[B, n, n_rays]`` range to the nearest wall along evenly spaced world-frame rays,
        capped at ``ray_range``."""
        return self._walls.ray_ranges(self._p, self.cfg.ray_range).permute(2, 1, 0)


def _clip_scale(v: Tensor, limit: float) -> Tensor:
    """``min(1, limit / |v|)`` over the leading component axis of ``[2, ...]``: the factor that
    clips ``v`` to norm ``limit``."""
    return _dot(v, v).clamp_min_(limit * limit).rsqrt_().mul_(limit)


def _dot(a: Tensor, b: Tensor) -> Tensor:
    """Dot product over the leading component axis of ``[2, ...]``."""
    return (a * b).sum(dim=0)


class WallTable:
    """Wall segments laid out for the hot path (SPEC §1 distances, exactly).

    Per sub-env, each segment ``a + t·e`` (``t`` in [0, 1]) is stored as ``[S, 1, B]`` tables,
    sub-envs innermost, so that the distance from ``[2, n, B]`` points to every segment is a
    dozen contiguous elementwise passes over reused ``[S, n, B]`` buffers. The nearest segment
    is found with a single integer ``amin``: the squared distance's bit pattern (order
    preserving for floats >= 0) with its lowest bits replaced by the segment index; the vector
    to the nearest point is then gathered for that segment and the distance is its norm.

    With ``ray_dirs`` ``[R, 2]`` it also casts those rays from the points
    (:meth:`ray_ranges`), on ``[R, S, n, B]`` buffers, the terms that depend on the walls and
    rays alone kept from one :meth:`update` to the next.
    """

    def __init__(self, walls: Tensor, n: int, ray_dirs: Tensor | None = None) -> None:
        B, S = walls.shape[:2]
        dev = walls.device
        self._ray_dirs = ray_dirs
        if ray_dirs is not None:
            R = ray_dirs.shape[0]
            self._ux, self._uy = ray_dirs.t()[:, :, None, None, None]  # [R, 1, 1, 1] each
            self._safe = torch.empty(R, S, 1, B, device=dev)  # cross(u, e), kept off 0
            self._parallel = torch.empty(R, S, 1, B, dtype=torch.bool, device=dev)
        self._ray_buffers: tuple[Tensor, ...] | None = None  # made by the first ray cast
        self._bits = max(1, (S - 1).bit_length())
        self._a = torch.empty(2, S, 1, B, device=dev)
        self._e = torch.empty(2, S, 1, B, device=dev)
        self._proj = torch.empty(3, S, 1, B, device=dev)  # ex/|e|^2, ey/|e|^2, -(a.e)/|e|^2
        self._index = torch.arange(S, dtype=torch.int32, device=dev)[:, None, None]
        self._t = torch.empty(S, n, B, device=dev)
        self._d = torch.empty(2, S, n, B, device=dev)  # point -> nearest point of each segment
        self._key = self._t.view(torch.int32)
        self.update(torch.arange(B, device=dev), walls)

    def update(self, idx: Tensor, walls: Tensor) -> None:
        """Replaces the walls of sub-envs ``idx`` with ``walls`` ``[len(idx), S, 2, 2]``."""
        a = walls[:, :, 0].permute(2, 1, 0).unsqueeze(2)  # [2, S, 1, m]
        e = (walls[:, :, 1] - walls[:, :, 0]).permute(2, 1, 0).unsqueeze(2)
        inv = 1.0 / (e[0] * e[0] + e[1] * e[1]).clamp_min(1e-12)
        self._a[..., idx] = a
        self._e[..., idx] = e
        self._proj[..., idx] = torch.stack(
            [e[0] * inv, e[1] * inv, -(a[0] * e[0] + a[1] * e[1]) * inv]
        )
        # Python-level views, made once: the hot path then issues no indexing calls.
        self._ax, self._ay = self._a.unbind(0)
        self._ex, self._ey = self._e.unbind(0)
        self._fx, self._fy, self._c = self._proj.unbind(0)
        self._dx, self._dy = self._d.unbind(0)
        if self._ray_dirs is not None:
            ex, ey = self._ex[..., idx], self._ey[..., idx]  # [S, 1, m]
            denom = self._ux * ey - self._uy * ex  # [R, S, 1, m]
            parallel = denom.abs() <= 1e-9
            self._safe[..., idx] = torch.where(parallel, torch.full_like(denom, 1e-9), denom)
            self._parallel[..., idx] = parallel

    def ray_ranges(self, p: Tensor, ray_range: float) -> Tensor:
        """``[R, n, B]`` distance from points ``p`` ``[2, n, B]`` to the nearest wall along each
        ray, capped at ``ray_range``: the ray ``p + t·u`` meets segment ``a + s·e`` where
        ``t = cross(a − p, e) / cross(u, e)`` and ``s = cross(a − p, u) / cross(u, e)``, a hit
        when ``t ≥ 0`` and ``0 ≤ s ≤ 1`` (parallel ones never hit)."""
        if self._ray_dirs is None:
            raise ValueError("this WallTable casts no rays: build it with ray_dirs")
        if self._ray_buffers is None:  # kept only by sims that cast rays
            R, S, _, B = self._safe.shape
            cast = (R, S, p.shape[1], B)
            self._ray_buffers = (
                *torch.empty(4, S, p.shape[1], B, device=p.device),  # a − p (x, y), cross, tmp
                *torch.empty(3, *cast, device=p.device),  # t, s, tmp
                *torch.empty(2, *cast, dtype=torch.bool, device=p.device),  # hit, condition
            )
        rel_x, rel_y, num, num_tmp, t, s, tmp, hit, cond = self._ray_buffers
        torch.sub(self._ax, p[0], out=rel_x)
        torch.sub(self._ay, p[1], out=rel_y)
        torch.mul(rel_x, self._ey, out=num)
        torch.mul(rel_y, self._ex, out=num_tmp)
        torch.div(num.sub_(num_tmp), self._safe, out=t)
        torch.mul(rel_x, self._uy, out=s)
        torch.mul(rel_y, self._ux, out=tmp)
        s.sub_(tmp).div_(self._safe)
        torch.ge(t, 0.0, out=hit)
        hit.logical_and_(torch.ge(s, 0.0, out=cond)).logical_and_(torch.le(s, 1.0, out=cond))
        t.masked_fill_(hit.logical_not_(), ray_range).masked_fill_(self._parallel, ray_range)
        return t.amin(dim=1).clamp_(max=ray_range)

    def vectors(self, p: Tensor) -> Tensor:
        """``[2, S, n, B]`` vector from points ``p`` ``[2, n, B]`` to the nearest point of
        each segment (fresh tensors, the buffers of :meth:`distance` untouched)."""
        px, py = p.unbind(0)
        t = torch.addcmul(self._c, self._fx, px).addcmul_(self._fy, py).clamp_(0.0, 1.0)
        return torch.stack(
            [torch.addcmul(self._ax - px, t, self._ex), torch.addcmul(self._ay - py, t, self._ey)]
        )

    def distance(self, p: Tensor) -> tuple[Tensor, Tensor]:
        """Nearest-wall distance ``[n, B]`` and vector to the nearest wall point ``[2, n, B]``
        for points ``p`` ``[2, n, B]``."""
        px, py = p.unbind(0)
        t, dx, dy = self._t, self._dx, self._dy
        torch.addcmul(self._c, self._fx, px, out=t).addcmul_(self._fy, py).clamp_(0.0, 1.0)
        torch.sub(self._ax, px, out=dx).addcmul_(t, self._ex)
        torch.sub(self._ay, py, out=dy).addcmul_(t, self._ey)
        torch.mul(dx, dx, out=t).addcmul_(dy, dy)
        bits = self._bits
        key = self._key.bitwise_and_(~((1 << bits) - 1)).bitwise_or_(self._index)
        k = key.amin(dim=0).bitwise_and_((1 << bits) - 1).long()
        vec = self._d.gather(1, k.expand(2, 1, *k.shape)).squeeze(1)
        return _dot(vec, vec).sqrt_(), vec
