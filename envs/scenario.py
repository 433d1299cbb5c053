"""The corridor-formation task: teams of disc robots crossing a corridor in formation.

:class:`CorridorFormationSim` holds the state of ``num_envs`` sub-envs, each a team of
``n_robots`` disc robots that must cross a corridor in a formation (docs/definitions.md §1–4).
Every public tensor has the sub-env dimension first. ``reset(mask)`` and ``step(action)`` are
vectorised over sub-envs; the reward terms of the last step are in ``reward_terms``
(unweighted, one ``[B, n]`` tensor each).

The task composes the engine's parts, one module each: the walls (:mod:`envs.walls`), the
action layers between a command and the robots' velocity (:mod:`envs.braking`,
:mod:`envs.drive`), the blocked-move dynamics (:mod:`envs.dynamics`), the waypoints
(:mod:`envs.waypoints`), the reward terms (:mod:`envs.rewards`) and the observation features
(:mod:`envs.features`). A step reads: command → braking layer → drive → dynamics →
waypoints → rewards → done.
"""

from __future__ import annotations

import functools
import math
import os

import torch
from torch import Tensor

from envs import presets, rewards, waypoints
from envs.batched import clip_scale, dot, self_pair_offset
from envs.braking import BrakingLayer
from envs.corridor import Corridor, segment_distance
from envs.drive import DifferentialDrive, holonomic_velocity
from envs.dynamics import BlockedMoveDynamics
from envs.features import FEATURE_REGISTRY, FEATURE_SETS, FEATURES, RAY_FEATURES, feature_size
from envs.formations import (
    check_slots_apart,
    formation_offsets,
    leader_slot,
    slots_at,
    template_edges,
)
from envs.options import SAFETY_LAYERS, ScenarioConfig, check_keys
from envs.rewards import REWARD_TERMS, RewardConfig
from envs.walls import WallTable

# observation() interleaves its feature planes by one permuting copy below this many values
# and by one stack from it: about where a permuting copy of [F, n, B] leaves the cache (on a
# 2-core AMD EPYC VM: the copy is faster at 800 sub-envs of 5 robots, 11 features, the stack
# 1.6x faster at 1,024 and 2.5x at 4,096).
_STACK_FROM = 3 << 14

__all__ = [
    "FEATURES",
    "FEATURE_SETS",
    "RAY_FEATURES",
    "REWARD_TERMS",
    "SAFETY_LAYERS",
    "CorridorFormationSim",
    "RewardConfig",
    "ScenarioConfig",
    "WallTable",
    "feature_size",
]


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
        self.cfg = ScenarioConfig(**check_keys(options, ScenarioConfig, "scenario"))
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
        self.corridor_params = presets.random_params(self.corridor_name, corridor_params)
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
        """The corridors, start and goal centres and headings, and waypoints of every sub-env."""
        self.corridor, start, goal = presets.corridors_for(
            corridor,
            self.num_envs,
            self.team,
            self.generator,
            self.device,
            self.formation_name,
            self.corridor_params,
            self.cfg.radius,
        )
        self.start_centre, self.goal_centre = start, goal
        tangents = self.corridor.segment_tangents()
        self.start_heading, self.goal_heading = tangents[:, 0], tangents[:, -1]
        self._set_waypoints(torch.arange(self.num_envs, device=self.device))
        self._check_layout()

    def _check_layout(self) -> None:
        """The nominal start and goal formations must fit the world, clear of every wall, and
        the template's slots must be at least a robot diameter apart."""
        for what, centre, heading in (
            ("start", self.start_centre, self.start_heading),
            ("goal", self.goal_centre, self.goal_heading),
        ):
            points = centre[:, None] + slots_at(self.offsets, heading)
            presets.check_fits(self.corridor, points, self.cfg.radius, what)
        check_slots_apart(self.offsets, self.cfg.radius)

    def _set_waypoints(self, idx: Tensor) -> None:
        """Waypoints of sub-envs ``idx``: entry, each bend of the centreline, exit
        (docs/definitions.md §4), with their gates. Collinear or repeated vertices are skipped
        through ``next_waypoints``."""
        pts, tang = self.corridor.index(idx).waypoints()
        if not hasattr(self, "_wp"):  # the first call covers every sub-env
            K, B = pts.shape[1], self.num_envs
            self._wp = torch.zeros(2, K, B, device=self.device)  # points
            self._wd = torch.zeros(2, K, B, device=self.device)  # travel directions
            self._wnext = torch.zeros(K, B, dtype=torch.long, device=self.device)
        self._wp[:, :, idx] = pts.permute(2, 1, 0)
        self._wd[:, :, idx] = tang.permute(2, 1, 0)
        self._wnext[:, idx] = waypoints.next_waypoints(pts, tang).t()
        self._set_gates(idx)

    def _set_gates(self, idx: Tensor) -> None:
        """Half-spans ``_wh`` ``[K, B]`` of the waypoint gates of sub-envs ``idx``."""
        cfg = self.cfg
        half = waypoints.gate_half_spans(self.corridor.widths[idx], cfg.radius, cfg.gate_margin)
        if not hasattr(self, "_wh"):
            self._wh = torch.zeros(half.shape[1], self.num_envs, device=self.device)
        self._wh[:, idx] = half.t()

    def _alloc(self, key_bits: Tensor | None = None) -> None:
        """The state tensors and the engine's parts (``key_bits``: each sub-env's wall-key
        width, :attr:`envs.walls.WallTable.key_bits`; by default its segment count's). Internal
        layout: sub-envs innermost (:mod:`envs.batched`); the public ``[B, n, ...]`` attributes
        are views of these."""
        cfg, B, n, dev = self.cfg, self.num_envs, self.n, self.device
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
        if cfg.n_rays:
            ang = 2 * math.pi * torch.arange(cfg.n_rays, device=dev) / cfg.n_rays
            self._ray_dirs = torch.stack([ang.sin(), ang.cos()], -1)  # first ray points along +y
        self._walls = WallTable(self.corridor.walls, n, self._ray_dirs, key_bits)
        self._d = self.desired[:, :, None].expand(n, n, B).contiguous()
        self._template_width = rewards.template_width(self.offsets)  # W*, once
        self._off = self.offsets.t()[:, :, None].expand(2, n, B).contiguous()
        self._self_pair = self_pair_offset(n, B, dev)
        self._cache: dict[str, Tensor] = {}
        self._brake = (
            BrakingLayer(cfg.radius, cfg.safety_margin, cfg.a_max, cfg.dt, self._self_pair)
            if cfg.safety == "brake"
            else None
        )
        self._dynamics = BlockedMoveDynamics(n, cfg.radius, cfg.dt, self._self_pair)
        pair_mask = self.edges if cfg.reward.pairs == "edges" else ~torch.eye(n, dtype=bool)
        self._pair_w = rewards.pair_weights(pair_mask, B, dev)
        self._weights = {k: w for k, w in cfg.reward.weights().items() if w}
        self._features = tuple(FEATURE_REGISTRY[f].compute for f in cfg.features)
        self.obs_dim = sum(feature_size(f, cfg.n_rays) for f in cfg.features)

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
        """Unweighted reward terms of the last step, ``[B, n]`` each (docs/definitions.md §4)."""
        return {k: t.t() for k, t in self._terms.items()}

    @property
    def heading(self) -> Tensor:
        """``[B, n]`` headings (rad from +x) of differential-drive robots (zeros otherwise)."""
        return self._theta.t()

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
        """The attributes in ``state_dict()["robots"]``: the headings only with differential
        drive, where they evolve (a holonomic sim's state holds none)."""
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
        self._walls = WallTable(self.corridor.walls, self.n, self._ray_dirs, self._walls.key_bits)
        self._set_gates(torch.arange(self.num_envs, device=self.device))
        self._cache = {}

    # ---------------------------------------------------------------------------------------
    # several sims as one

    # State of sub-env dimension first (the rest of _state_keys and the terms: last).
    _BATCH_FIRST = ("steps", "start_centre", "goal_centre", "start_heading", "goal_heading")

    @classmethod
    def concatenate(
        cls, sims: list[CorridorFormationSim], index: list[Tensor] | None = None
    ) -> CorridorFormationSim:
        """One sim whose sub-envs are those of ``sims`` (sub-envs ``index[k]`` of ``sims[k]``;
        all of them by default), in order, each in its current state: every later step gives
        each sub-env the same values as its own sim would, to the bit where the sims are
        :attr:`batch_exact` (tested), to float rounding otherwise.

        The sims must share their team, formation and options (the same ``cfg``). Corridors
        of different vertex counts are padded: a repeated exit vertex, waypoints that lead
        straight to the goal, and wall segments far outside the world that no distance, ray,
        braking check or move can reach. The nearest-wall search breaks exact ties on the
        segment's index within a key of ``(S − 1).bit_length()`` low bits of the sub-env's own
        segment count (:attr:`envs.walls.WallTable.key_bits`, kept through padding), so that
        sims of any segment counts concatenate to the bit. A reset of the result keeps each
        sub-env's corridor (none is redrawn) and draws its start jitter from the result's own
        generator (seeded with 0).

        Raises:
            ValueError: no sims, sims of different teams, formations, options or devices, or
                an index out of range.
        """
        if not sims:
            raise ValueError("concatenate needs at least one sim")
        index = (
            [torch.arange(s.num_envs, device=s.device) for s in sims] if index is None else index
        )
        if len(index) != len(sims):
            raise ValueError(f"{len(sims)} sims but {len(index)} indices")
        first = sims[0]
        for s, idx in zip(sims, index, strict=True):
            for what, mine, theirs in (
                ("team size", s.n, first.n),
                ("options", s.cfg, first.cfg),
                ("device", s.device, first.device),
                ("formation", s.formation_name, first.formation_name),
            ):
                if mine != theirs:
                    raise ValueError(
                        f"cannot concatenate sims of different {what}: {mine} vs {theirs}"
                    )
            if not torch.equal(s.offsets, first.offsets):
                raise ValueError("cannot concatenate sims of different formation templates")
            idx = torch.as_tensor(idx)
            if idx.dim() != 1 or (
                idx.numel() and not 0 <= int(idx.min()) <= int(idx.max()) < s.num_envs
            ):
                raise ValueError(f"index must be 1-D sub-env indices in [0, {s.num_envs})")
        index = [torch.as_tensor(i, device=first.device) for i in index]
        corridors = [
            _full(s.corridor, s.num_envs).index(i) for s, i in zip(sims, index, strict=True)
        ]
        K = max(c.centreline.shape[1] for c in corridors)
        S = max(c.walls.shape[1] for c in corridors)
        out = object.__new__(cls)
        for name in (
            "cfg",
            "_drive",
            "n",
            "device",
            "formation_name",
            "offsets",
            "leader",
            "edges",
            "desired",
            "team",
            "corridor_params",
        ):
            setattr(out, name, getattr(first, name))
        out.num_envs = sum(int(i.numel()) for i in index)
        out.corridor_name = None  # resets keep every sub-env's corridor
        out.generator = torch.Generator(device=first.device)
        out.seed(0)
        out.corridor = Corridor(
            torch.cat([_pad(c.centreline, 1, K) for c in corridors]),
            torch.cat([_pad(c.widths, 1, K) for c in corridors]),
            torch.cat([c.world for c in corridors]),
            torch.cat([_far_walls(c, S, 1000.0 + first.cfg.ray_range) for c in corridors]),
        )
        bits = [s._walls.key_bits.index_select(0, i) for s, i in zip(sims, index, strict=True)]
        out._alloc(torch.cat(bits))
        state = {}
        for k in (*first._state_keys, *(f"terms/{t}" for t in REWARD_TERMS)):
            parts = []
            for s, i in zip(sims, index, strict=True):
                t = s._terms[k[6:]] if k.startswith("terms/") else getattr(s, k)
                dim = 0 if k in cls._BATCH_FIRST else -1
                t = t.index_select(dim, i)
                K_s = s._wp.shape[1]
                if k in ("_wp", "_wd"):
                    t = _pad(t, 1, K)
                elif k == "_wnext":  # the goal, K_s, becomes K
                    t = torch.where(t >= K_s, K, t)
                    t = torch.cat([t, t.new_full((K - K_s, t.shape[1]), K)])
                elif k == "_waypoint":
                    t = torch.where(t >= K_s, K, t)
                parts.append(t)
            state[k] = torch.cat(parts, dim=0 if k in cls._BATCH_FIRST else -1)
        for k in first._state_keys:
            setattr(out, k, state[k].clone())
        out._terms = {t: state[f"terms/{t}"].clone() for t in REWARD_TERMS}
        out._wh = torch.cat(
            [_pad(s._wh.index_select(1, i), 0, K) for s, i in zip(sims, index, strict=True)], 1
        )
        return out

    @property
    def batch_exact(self) -> bool:
        """Whether each sub-env's step is the same to the bit wherever it lies in the batch, so
        that :meth:`concatenate` and :meth:`select` change no value: holonomic robots and
        lanewise features only (:class:`~envs.features.Feature`; differential drive steers
        with ``atan2``, which may round apart between vectorised and scalar lanes)."""
        return self._drive is None and all(FEATURE_REGISTRY[f].lanewise for f in self.cfg.features)

    def select(self, index: Tensor) -> CorridorFormationSim:
        """A sim of this one's sub-envs ``index`` only, in their current state
        (:meth:`concatenate` of one sim)."""
        return type(self).concatenate([self], [index])

    # ---------------------------------------------------------------------------------------
    # reset

    def reset(self, mask: Tensor | None = None) -> None:
        """Resets the sub-envs where ``mask`` ``[B]`` is true (all when ``None``): a fresh
        corridor where they are drawn at reset, the team at its start slots (jittered), at
        rest, with cleared episode counters."""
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
            self._redraw_corridors(idx)
        j = self.cfg.start_jitter
        jitter = (2 * torch.rand(m, 1, 2, generator=self.generator, device=self.device) - 1) * j
        start_slots = slots_at(self.offsets, self.start_heading[idx])
        start = self.start_centre[idx, None] + start_slots + jitter
        goal = self.goal_centre[idx, None] + slots_at(self.offsets, self.goal_heading[idx])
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

    def _redraw_corridors(self, idx: Tensor) -> None:
        """New corridors (and their start, goal, waypoints and walls) for sub-envs ``idx``."""
        fresh, start, goal = presets.build(
            self.corridor_name,
            idx.numel(),
            self.team,
            self.generator,
            self.device,
            self.formation_name,
            self.corridor_params,
        )
        for name in self._CORRIDOR_STATE:
            getattr(self.corridor, name)[idx] = getattr(fresh, name)
        self.start_centre[idx], self.goal_centre[idx] = start, goal
        tangents = fresh.segment_tangents()
        self.start_heading[idx], self.goal_heading[idx] = tangents[:, 0], tangents[:, -1]
        self._set_waypoints(idx)
        self._walls.update(idx, fresh.walls)

    def stagger_episodes(self) -> None:
        """Spreads the sub-envs over the phases of an episode: each step counter is set to a
        random offset in ``[0, max_steps)`` (from the sim's generator), so that the current
        episodes end by truncation at different times. Sub-envs reset together otherwise stay
        in lockstep, and every training batch would hold the same phase of every episode."""
        self.steps = torch.randint(
            0, self.cfg.max_steps, (self.num_envs,), generator=self.generator, device=self.device
        )

    def _assign(self, idx: Tensor, **values: Tensor | float) -> None:
        """Sets attribute ``name`` to ``value`` on sub-envs ``idx`` (last dimension), out of
        place, for each ``name=value``."""
        for name, value in values.items():
            t = getattr(self, name).clone()
            t[..., idx] = value
            setattr(self, name, t)

    # ---------------------------------------------------------------------------------------
    # step

    def step(self, action: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Advances every sub-env by ``dt`` with commanded velocities ``action`` ``[B, n, 2]``.

        Returns ``(reward [B, n], terminated [B], truncated [B])``. Commands are clipped to
        ``v_max`` (norm), capped by the braking layer with ``safety="brake"``, and executed by
        the drive: holonomic robots change velocity by at most ``a_max·dt``. A move that would
        bring a robot within ``radius`` of a wall or ``2·radius`` of a teammate is blocked (the
        robot stays, its velocity becomes zero) and counts as a collision.
        """
        command = self._command(action)
        if self._brake is not None:
            command = self._brake(command, self._p, self._v, self._walls)
        previous = self._v
        move = self._dynamics(
            self._p, self._drive_velocity(command), self._wall_dist, self._wall_vec, self._walls
        )
        self._p, self._v = move.position, move.velocity
        self._wall_dist, self._wall_vec = move.wall_dist, move.wall_vec
        self._wall_hit, self._robot_hit = move.wall_hit, move.robot_hit
        self._cache = {}
        self._waypoint, travel_dir = waypoints.advance(
            self._p, self._waypoint, self._wp, self._wd, self._wnext
        )
        self._compute_rewards(move.pair_d2, travel_dir, previous)
        self.steps = self.steps + 1
        terminated, truncated = self._done()
        return self.reward, terminated, truncated

    def _command(self, action: Tensor) -> Tensor:
        """``action`` ``[B, n, 2]`` checked, detached and clipped to ``v_max``: ``[2, n, B]``."""
        B, n = self.num_envs, self.n
        if action.shape != (B, n, 2):
            raise ValueError(f"action must have shape [{B}, {n}, 2], got {tuple(action.shape)}")
        # One reduction instead of an elementwise check; the exact check only when it fails.
        if not math.isfinite(float(action.sum())) and not bool(torch.isfinite(action).all()):
            raise ValueError("action contains NaN or inf")
        # The physics is not differentiable: a policy's output may carry a graph, drop it.
        a = action.detach().to(self.device, torch.float32).permute(2, 1, 0).contiguous()
        # Out of place: `a` may share the caller's storage (an action built from sim state).
        return a * clip_scale(a, self.cfg.v_max)

    def _drive_velocity(self, command: Tensor) -> Tensor:
        """The velocity ``[2, n, B]`` the robots' drive reaches this step for ``command``
        ``[2, n, B]``; turns the headings of differential-drive robots."""
        cfg = self.cfg
        max_dv = cfg.a_max * cfg.dt
        if self._drive is None:
            return holonomic_velocity(self._v, command, max_dv)
        limit = None
        if self._brake is not None:  # the layer again on the speed a unicycle can take
            limit = functools.partial(
                self._brake.limit_speed, position=self._p, velocity=self._v, walls=self._walls
            )
        velocity, self._theta = self._drive.step(
            command, self._theta, self._v, cfg.dt, max_dv, cfg.v_max, limit
        )
        return velocity

    def _done(self) -> tuple[Tensor, Tensor]:
        """``(terminated [B], truncated [B])``: every robot has reached its goal, or the
        episode has run ``max_steps`` steps."""
        terminated = self._reached.all(dim=0)
        return terminated, (self.steps >= self.cfg.max_steps) & ~terminated

    # ---------------------------------------------------------------------------------------
    # waypoints and rewards

    def _target(self) -> Tensor:
        """``[2, n, B]`` the point each robot heads for (:func:`envs.waypoints.targets`)."""
        gates = self._wh if self.cfg.waypoints == "gate" else None
        return waypoints.targets(self._p, self._waypoint, self._wp, self._wd, self._g, gates)

    def target(self) -> Tensor:
        """``[B, n, 2]`` the point each robot heads for: its current waypoint, or with
        ``waypoints="gate"`` the nearest point of that waypoint's gate; its goal past the
        exit."""
        return self._target().permute(2, 1, 0)

    def _in_corridor(self) -> Tensor:
        """``[n, B]`` robots that have passed the entry and not yet the exit."""
        return (self._waypoint > 0) & (self._waypoint < self._wp.shape[1])

    def in_corridor(self) -> Tensor:
        """``[B, n]`` robots that have passed the entry and not yet the exit."""
        return self._in_corridor().t()

    def _to_target_unit(self) -> Tensor:
        """``[2, n, B]`` unit vector from each robot to its target point (cached per step:
        the progress reward and the ``waypoint_direction`` feature share it)."""
        if "to_target" not in self._cache:
            d = self._target() - self._p
            self._cache["to_target"] = d.mul_(dot(d, d).clamp_min_(1e-12).rsqrt_())
        return self._cache["to_target"]

    def _usable_width(self) -> tuple[Tensor, Tensor]:
        """``(usable [B], lateral [2, B])``: the free width over the team's extent less the
        wall margins (CFI's ``w − 4r``, :func:`envs.rewards.free_width`) and the corridor's
        lateral axis at the team's centroid; once per step."""
        if "usable" not in self._cache:
            corridor = self.corridor
            if corridor.batch_size != self.num_envs:  # one corridor for every sub-env
                if getattr(self, "_shared_corridor", (None,))[0] is not corridor:
                    zeros = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
                    self._shared_corridor = (corridor, corridor.index(zeros))
                corridor = self._shared_corridor[1]
            w, lateral = rewards.free_width(corridor, self._p.permute(2, 1, 0).unsqueeze(1))
            usable = w[:, 0] - 2 * rewards.wall_margin(self.cfg.radius)
            self._cache["usable"] = (usable, lateral[:, 0].t())
        return self._cache["usable"]

    def _rest_lengths(self) -> Tensor:
        """``[n, n, B]`` the spring's rest lengths: the template's distances, or with
        ``reward.rest_lengths="width"`` the template scaled to the usable width where the team
        is (:func:`envs.rewards.rest_lengths`)."""
        if self.cfg.reward.rest_lengths == "template":
            return self._d
        spacing = 2 * self.cfg.radius + rewards.REST_CLEARANCE
        return rewards.rest_lengths(self.offsets, self._usable_width()[0], spacing)

    def _gap(self, travel_dir: Tensor) -> Tensor:
        """``[n, B]`` the gap-use term of ``reward.gap_mode``."""
        rc = self.cfg.reward
        if rc.gap_mode == "team_width":
            usable, lateral = self._usable_width()
            return rewards.team_width_gap(self._p, lateral, usable, self._template_width)
        return rewards.gap(
            self._p,
            self._wall_dist,
            travel_dir,
            self._in_corridor(),
            rc.gap_centre(self.cfg.radius),
        )

    def _compute_rewards(self, pair_d2: Tensor, travel_dir: Tensor, previous: Tensor) -> None:
        """The reward terms (:mod:`envs.rewards`) and weighted reward of the step just made,
        from the squared pair distances ``[n, n, B]`` after it, the travel direction at
        each robot's waypoint and the velocities before it (both ``[2, n, B]``); latches
        ``reached``."""
        rc = self.cfg.reward
        near = rewards.within_goal(self._p, self._g, rc.goal_radius)
        terms = {  # in REWARD_TERMS order
            "progress": rewards.progress(self._v, self._to_target_unit()),
            "goal": (near & ~self._reached).float(),
            "robot_collision": self._robot_hit.float().neg_(),
            "wall_collision": self._wall_hit.float().neg_(),
            "gap": self._gap(travel_dir),
            "spring": rewards.spring(pair_d2, self._rest_lengths(), self._pair_w),
            "damper": rewards.damper(self._v, self._pair_w),
            "smooth": rewards.smooth(self._v, previous, self.cfg.a_max * self.cfg.dt),
        }
        self._reached = self._reached | near
        self._terms, self._reward = terms, rewards.weighted_sum(terms, self._weights)

    # ---------------------------------------------------------------------------------------
    # observations

    def observation(self) -> Tensor:
        """``[B, n, obs_dim]`` the configured features (:data:`envs.features.FEATURE_REGISTRY`),
        concatenated in ``cfg.features`` order."""
        blocks = [compute(self) for compute in self._features]  # [k, n, B] each
        F = sum(block.shape[0] for block in blocks)
        if F * self.n * self.num_envs < _STACK_FROM:
            return torch.cat(blocks, 0).permute(2, 1, 0).contiguous()
        # Beyond the cache, one interleaving stack of the [B, n] planes is about 2x a permuting
        # copy of [F, n, B] (the same values).
        return torch.stack([plane for b in blocks for plane in b.transpose(1, 2).unbind(0)], -1)

    def ray_distances(self) -> Tensor:
        """``[B, n, n_rays]`` range to the nearest wall along evenly spaced world-frame rays,
        capped at ``ray_range``."""
        return self._walls.ray_ranges(self._p, self.cfg.ray_range).permute(2, 1, 0)


def _full(corridor: Corridor, num_envs: int) -> Corridor:
    """``corridor`` with one corridor per sub-env (a shared one repeated)."""
    if corridor.batch_size == num_envs:
        return corridor
    return corridor.index(torch.zeros(num_envs, dtype=torch.long, device=corridor.device))


def _pad(t: Tensor, dim: int, size: int) -> Tensor:
    """``t`` grown to ``size`` along ``dim`` by repeating its last slice."""
    extra = size - t.shape[dim]
    if extra == 0:
        return t
    last = t.narrow(dim, t.shape[dim] - 1, 1)
    return torch.cat(
        [t, last.expand(*(extra if d == dim % t.dim() else -1 for d in range(t.dim())))], dim
    )


def _far_walls(corridor: Corridor, size: int, beyond: float) -> Tensor:
    """``corridor.walls`` ``[B, S, 2, 2]`` grown to ``size`` segments with unit segments
    ``beyond`` (m) past each world's corner: farther than any world wall from every point
    inside the world, and than the rays reach, so no nearest-wall distance, ray, braking check
    or move ever meets them."""
    walls = corridor.walls
    extra = size - walls.shape[1]
    if extra == 0:
        return walls
    corner = corridor.world[:, [1, 3]] + beyond  # [B, 2]
    far = torch.stack([corner, corner + torch.tensor([1.0, 0.0], device=corner.device)], 1)
    return torch.cat([walls, far[:, None].expand(-1, extra, 2, 2)], 1)
