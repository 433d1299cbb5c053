"""Episode metrics of docs/definitions.md §6 on ``CorridorFormationEnv`` data: success,
formation error, CFI, oscillation, whole-episode collection and bootstrap intervals.

- SR: the fraction of robots that reach their goal within the episode with no collision event
  (robot–robot or robot–wall) in it; team success: every robot of the episode succeeds.
- formation error: ``mean_{i<j} |d_ij − ‖p_i − p_j‖|`` per step, ``d_ij`` from the template.

Data are TensorDicts shaped ``[B, T]`` (sub-env, time) as the collector and ``env.rollout``
return them, with the per-robot flags at ``("next", "agents", "info", flag)`` ``[B, T, n, 1]``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields

import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from afor_trl.modules import DeterministicActor
from envs.corridor import Corridor
from envs.rewards import free_width, template_width, wall_margin

__all__ = [
    "CFI_DELTAS",
    "Episodes",
    "SuccessTracker",
    "bootstrap_ci",
    "cfi",
    "collect_episodes",
    "collect_many",
    "episode_scores",
    "formation_error",
    "free_width",
    "oscillation",
    "shape_integrity",
    "template_width",
]

COLLISION_FLAGS = ("robot_collision_event", "wall_collision_event")
# The fewest robots (sub-envs × team size) a batched collection steps at once (collect_many):
# a policy's matrix products over fewer rows may take another kernel and round otherwise
# (measured: at 5 rows or fewer), which would change the episodes of its last sub-envs.
MIN_ROWS = 32
# collect_many steps envs of at most this many wall segments as one (the fewer padded with far
# walls), and an env of more with those of its own count only: every sub-env's ray casts and
# wall distances run over the batch's segment count.
PAD_SEGMENTS_UP_TO = 64
CFI_DELTAS = (0.5, 0.3, 0.1, 0.03)  # m, the paper's Table I
REVERSAL_DEADBAND = 0.05  # m/s: slower sideways motion has no sign (oscillation())


def _flag(data: TensorDictBase, name: str) -> Tensor:
    """``[B, T, n]`` bool robot flag of each transition."""
    return data.get(("next", "agents", "info", name)).squeeze(-1)


def _collided(data: TensorDictBase) -> Tensor:
    """``[B, T, n]`` bool: robot had a collision event in the transition."""
    return _flag(data, COLLISION_FLAGS[0]) | _flag(data, COLLISION_FLAGS[1])


class SuccessTracker:
    """Per-robot success of the training episodes that end in each collector batch.

    An episode spans several batches, so each robot's "collided so far" flag is carried from
    one batch to the next (and saved in checkpoints, see :attr:`collided`).

    Args:
        num_envs: sub-envs ``B`` of the collector's env.
        n_robots: team size ``n``.
        device: where the flags live.
    """

    def __init__(self, num_envs: int, n_robots: int, device: torch.device | str) -> None:
        self.collided = torch.zeros(num_envs, n_robots, dtype=torch.bool, device=device)

    def update(self, batch: TensorDictBase) -> Tensor:
        """Consumes a ``[B, T]`` batch; returns ``[E, n]`` bool, the success of each robot in
        each of the ``E`` episodes that ended in the batch (in order of their last step)."""
        collided_at, at_goal = _collided(batch), _flag(batch, "at_goal")
        done = batch.get(("next", "done")).squeeze(-1)  # [B, T]
        collided, successes = self.collided, []
        for t in range(batch.shape[1]):
            collided = collided | collided_at[:, t]
            ended = done[:, t]
            successes.append((at_goal[:, t] & ~collided)[ended])
            collided = collided & ~ended.unsqueeze(-1)
        self.collided = collided
        return torch.cat(successes)


def formation_error(position: Tensor, desired: Tensor) -> Tensor:
    """``mean_{i<j} |d_ij − ‖p_i − p_j‖|`` of ``position`` ``[..., n, 2]`` against the template
    distances ``desired`` ``[n, n]``; returns ``[...]``."""
    n = position.shape[-2]
    i, j = torch.triu_indices(n, n, offset=1, device=position.device)
    distance = (position[..., i, :] - position[..., j, :]).norm(dim=-1)
    return (desired[i, j] - distance).abs().mean(-1)


# ---------------------------------------------------------------------------------------------
# Formation integrity (CFI) and oscillation, docs/definitions.md §6, on whole episodes


def shape_integrity(position: Tensor, template: Tensor) -> Tensor:
    """``ε = 1 − Procrustes disparity`` of ``position`` ``[..., n, 2]`` against ``template``
    ``[n, 2]`` (robot i ↔ slot i), over translation, rotation and uniform scale, with no
    reflection; returns ``[...]`` in [0, 1] (0 for a team collapsed to one point).

    In 2-D, with both point sets centred and read as complex numbers ``x`` (template) and
    ``y``, the best rotation and scale leave a disparity of ``1 − |Σ conj(x_i) y_i|² /
    (‖x‖² ‖y‖²)`` (scipy's ``procrustes`` would also allow the reflection, ``Σ x_i y_i``)."""
    x = template - template.mean(-2, keepdim=True)
    y = position - position.mean(-2, keepdim=True)
    x = torch.complex(x[..., 0], x[..., 1])
    y = torch.complex(y[..., 0], y[..., 1])
    cross = (x.conj() * y).sum(-1).abs().square()
    norms = x.abs().square().sum(-1) * y.abs().square().sum(-1)
    return torch.where(norms > 1e-12, cross / norms.clamp_min(1e-12), torch.zeros_like(cross))


def cfi(
    position: Tensor,
    valid: Tensor,
    corridor: Corridor,
    template: Tensor,
    radius: float,
    deltas: Sequence[float] = CFI_DELTAS,
    beta: float = 0.5,
    projected: tuple[Tensor, ...] | None = None,
) -> dict[float, Tensor]:
    """The contextual formation integrity of docs/definitions.md §6 of each episode, in [0, 1].

    Per step: ``W_t`` the team's width (centre to centre) on the corridor's lateral axis at its
    centroid; the target ``T_t = min(W*, w_t − 2·(2r))`` (the template's width, or the usable
    free width ``w_t`` of :func:`free_width` less twice the robot width);
    ``gap_t(δ) = clip(1 − max(0, |W_t − T_t| − δ)/δ, 0, 1)``; ``ε_t`` of
    :func:`shape_integrity`; ``CFI_t(δ) = β·gap_t(δ) + (1 − β)·ε_t``, averaged over the
    episode's steps.

    Args:
        position: ``[E, T, n, 2]`` positions after each step.
        valid: ``[E, T]`` bool, the steps of each episode (until every robot arrived or time
            ran out); every episode needs one.
        corridor: the ``E`` episodes' corridors.
        template: ``[n, 2]`` formation offsets in the team frame.
        radius: robot radius ``r``.
        deltas: tolerances ``δ`` (m), each > 0.
        beta: weight of the gap term, in [0, 1].
        projected: ``corridor.project`` of ``position`` (``[E, T·n]`` each), if already taken.

    Returns:
        ``{δ: [E]}``.
    """
    if any(not d > 0 for d in deltas):
        raise ValueError(f"every CFI delta must be > 0, got {list(deltas)}")
    if not 0 <= beta <= 1:
        raise ValueError(f"beta must be in [0, 1], got {beta}")
    steps = valid.float().sum(-1)
    if not (steps > 0).all():
        raise ValueError("every episode needs at least one valid step")
    w, lateral = free_width(corridor, position, projected)
    lat = (position * lateral.unsqueeze(-2)).sum(-1)  # [E, T, n]
    width = lat.amax(-1) - lat.amin(-1)
    target = torch.clamp(w - 2 * wall_margin(radius), max=template_width(template))
    miss = (width - target).abs()
    eps = shape_integrity(position, template.to(position))
    out = {}
    for d in deltas:
        gap = (1 - (miss - d).clamp_min(0) / d).clamp(0, 1)
        per_step = beta * gap + (1 - beta) * eps
        out[float(d)] = (per_step * valid).sum(-1) / steps
    return out


def oscillation(
    position: Tensor,
    valid: Tensor,
    arrived_at: Tensor,
    corridor: Corridor,
    dt: float,
    deadband: float = REVERSAL_DEADBAND,
    lateral: Tensor | None = None,
) -> dict[str, Tensor]:
    """The oscillation figures of docs/definitions.md §6 of each episode, from the positions alone.

    Velocities are the realised ones, ``v_t = (p_t − p_{t−1})/dt`` (a blocked move is a
    stop). Over the episode's steps (``valid``):

    - ``osc_accel``: mean ``‖v_t − v_{t−1}‖/dt`` over robots and steps (m/s²);
    - ``osc_reversals``: sign changes of the lateral velocity (on the corridor's lateral axis
      at the robot) per robot-second; speeds below ``deadband`` (m/s) carry no sign, so that
      standing still is not counted;
    - ``path_efficiency``: for each robot that reached its goal, the straight distance from its
      start to where it first reached it over the length of its path until then, averaged over
      those robots (NaN in an episode where none did).

    Args:
        position: ``[E, T + 1, n, 2]``: the start, then the position after each step.
        valid: ``[E, T]`` bool, the steps of each episode.
        arrived_at: ``[E, n]`` long, the step (0-based) at which each robot first reached its
            goal, or ``-1``.
        corridor: the ``E`` episodes' corridors.
        dt: the step length (s).
        deadband: the lateral speed below which a robot's sideways motion has no sign.
        lateral: the corridor's lateral axis at ``position[:, :-1]`` (``corridor.project``'s,
            ``[E, T·n, 2]``), if already taken.

    Returns:
        ``{"osc_accel", "osc_reversals", "path_efficiency"}``, each ``[E]``.
    """
    E, T1, n, _ = position.shape
    step = position[:, 1:] - position[:, :-1]  # [E, T, n, 2]
    v = step / dt
    both = valid[:, 1:] & valid[:, :-1]  # [E, T-1]
    accel = (v[:, 1:] - v[:, :-1]).norm(dim=-1).mean(-1) / dt  # [E, T-1]
    pairs = both.float().sum(-1)
    osc_accel = (accel * both).sum(-1) / pairs.clamp_min(1)
    osc_accel = torch.where(pairs > 0, osc_accel, torch.full_like(osc_accel, float("nan")))

    if lateral is None:
        _, _, lateral, _ = corridor.project(position[:, :-1].reshape(E, (T1 - 1) * n, 2))
    v_lat = (v * lateral.reshape(E, T1 - 1, n, 2)).sum(-1)  # [E, T, n]
    sign = torch.sign(v_lat) * (v_lat.abs() > deadband) * valid.unsqueeze(-1)
    t = torch.arange(T1 - 1, device=position.device).view(1, -1, 1).expand_as(sign)
    last = torch.where(sign != 0, t, torch.zeros_like(t)).cummax(1).values
    last_sign = sign.gather(1, last)  # the latest nonzero sign up to t (0 if none yet)
    flips = (sign[:, 1:] != 0) & (last_sign[:, :-1] != 0) & (sign[:, 1:] != last_sign[:, :-1])
    seconds = valid.float().sum(-1) * dt * n
    osc_reversals = flips.float().sum((1, 2)) / seconds.clamp_min(1e-9)

    arrived = arrived_at >= 0
    upto = t <= arrived_at.unsqueeze(1)  # [E, T, n]: transitions until the first arrival
    length = (step.norm(dim=-1) * upto).sum(1)  # [E, n]
    end = position.gather(1, (arrived_at.clamp_min(0) + 1).view(E, 1, n, 1).expand(E, 1, n, 2))
    straight = (end.squeeze(1) - position[:, 0]).norm(dim=-1)
    ratio = torch.where(arrived & (length > 0), straight / length.clamp_min(1e-9), 0.0)
    count = (arrived & (length > 0)).float().sum(-1)
    efficiency = ratio.sum(-1) / count.clamp_min(1)
    efficiency = torch.where(count > 0, efficiency, torch.full_like(efficiency, float("nan")))
    return {
        "osc_accel": osc_accel,
        "osc_reversals": osc_reversals,
        "path_efficiency": efficiency,
    }


# ---------------------------------------------------------------------------------------------
# Whole episodes: collection, per-episode scores, confidence intervals


@dataclass
class Episodes:
    """One episode of each of ``E`` sub-envs, from its reset to its end (:func:`collect_episodes`).

    Attributes:
        position: ``[E, T + 1, n, 2]``: the start, then the position after each step (after an
            episode's end: whatever the sub-env did next, masked by ``valid``).
        valid: ``[E, T]`` bool, the steps of each episode.
        success: ``[E, n]`` bool: at the goal at the end, with no collision event in between.
        arrived_at: ``[E, n]`` long: the step at which each robot first reached its goal, or −1.
        robot_hits: ``[E, T, n]`` bool: each step's blocked robot–robot moves (collision
            events) in the episode.
        wall_hits: ``[E, T, n]`` bool: each step's blocked robot–wall moves in the episode.
        corridor: the episodes' corridors (batch ``E``).
        goal: ``[E, n, 2]`` the robots' goals.
        template: ``[n, 2]`` formation offsets in the team frame.
        radius: robot radius (m).
        dt: step length (s).
    """

    position: Tensor
    valid: Tensor
    success: Tensor
    arrived_at: Tensor
    robot_hits: Tensor
    wall_hits: Tensor
    corridor: Corridor
    goal: Tensor
    template: Tensor
    radius: float
    dt: float

    @property
    def steps(self) -> Tensor:
        """``[E]`` length of each episode in steps."""
        return self.valid.sum(-1)

    @property
    def robot_hit(self) -> Tensor:
        """``[E, n]`` robots with a blocked robot–robot move in the episode."""
        return self.robot_hits.any(1)

    @property
    def wall_hit(self) -> Tensor:
        """``[E, n]`` robots with a blocked robot–wall move in the episode."""
        return self.wall_hits.any(1)


@torch.no_grad()
def collect_episodes(
    env: EnvBase,
    policy: Callable[[TensorDictBase], TensorDictBase],
    seed: int,
    max_steps: int | None = None,
) -> Episodes:
    """The first episode of every sub-env of a ``CorridorFormationEnv``, with the
    deterministic policy (the mode of its distribution), from episodes fixed by ``seed``. Stops
    as soon as every sub-env has ended one (at most ``max_steps``, the env's by default); a
    sub-env whose episode has ended is stepped on, not reset, until then. Draws nothing from
    the global torch RNG."""
    env.set_seed(seed)
    env.reset()
    return _collect([env], policy, max_steps, compact=False)[0]


@torch.no_grad()
def collect_many(
    envs: Sequence[EnvBase],
    actor: Callable[[TensorDictBase], TensorDictBase],
    max_steps: int | None = None,
) -> list[Episodes]:
    """:func:`collect_episodes` of each of ``envs`` (each already seeded and reset: at the start
    of its episodes) with one ``actor`` that reads nothing but the TensorDict it is given (a
    trained policy; not one bound to an env's simulator), batched: the envs whose sims are
    :attr:`~envs.scenario.CorridorFormationSim.batch_exact` and alike (team, formation,
    options; those of at most :data:`PAD_SEGMENTS_UP_TO` wall segments together, others with
    their own segment count) are stepped as one
    (:meth:`~envs.scenario.CorridorFormationSim.concatenate`), and the sub-envs whose
    episodes have ended are dropped from the batch whenever they are half of it, down to
    :data:`MIN_ROWS` robots; other envs, and envs of fewer robots, are collected one by one.
    Every episode, and so every score, is the same to the bit as :func:`collect_episodes`
    gives for that env alone (tested)."""
    envs = list(envs)
    out: list[Episodes | None] = [None] * len(envs)
    groups: list[tuple[tuple, list[int]]] = []
    for k, env in enumerate(envs):
        sim = env.sim
        if not sim.batch_exact or sim.num_envs * sim.n < MIN_ROWS:
            out[k] = _collect([env], actor, max_steps, compact=False)[0]
            continue
        # what CorridorFormationSim.concatenate needs alike, and the segment class
        S = sim._walls.num_segments
        key = (
            sim.n,
            sim.cfg,
            sim.device,
            sim.formation_name,
            sim.offsets.flatten().tolist(),
            0 if S <= PAD_SEGMENTS_UP_TO else S,
        )
        for alike, members in groups:
            if alike == key:
                members.append(k)
                break
        else:
            groups.append((key, [k]))
    for _, members in groups:
        batch = _collect([envs[k] for k in members], actor, max_steps, compact=True)
        for k, episodes in zip(members, batch, strict=True):
            out[k] = episodes
    return out


def _collect(
    envs: list[EnvBase],
    policy: Callable[[TensorDictBase], TensorDictBase],
    max_steps: int | None,
    compact: bool,
) -> list[Episodes]:
    """The episodes of ``envs`` (at their start) stepped as one env with ``policy`` (with
    ``compact``, the ended sub-envs dropped on the way), split back per env."""
    policy = DeterministicActor.wrap(policy)  # a trained actor: its action without its distribution
    sizes = [e.sim.num_envs for e in envs]
    starts = [_start(e.sim) for e in envs]
    if len(envs) == 1:
        env = envs[0]
    else:
        env = type(envs[0]).from_sim(type(envs[0].sim).concatenate([e.sim for e in envs]))
    sim, E = env.sim, sum(sizes)
    max_steps = sim.cfg.max_steps if max_steps is None else max_steps
    device = sim.device
    td = env.observe()
    rows = torch.arange(E, device=device)  # the sub-envs still stepped, in env order
    position = td.get(("agents", "position")).clone()
    positions, flags = [position], []  # flags per step: done [E], at_goal, robot, wall [E, n]
    ended = torch.zeros(E, dtype=torch.bool, device=device)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(max_steps):
            nxt = env.step(policy(td)).get("next")
            info = nxt.get(("agents", "info"))
            done = torch.ones(E, dtype=torch.bool, device=device)
            done[rows] = nxt.get("done").reshape(-1)
            step_flags = [done]
            for key in ("at_goal", *COLLISION_FLAGS):
                flag = torch.zeros(E, sim.n, dtype=torch.bool, device=device)
                flag[rows] = info.get(key).squeeze(-1)
                step_flags.append(flag)
            flags.append(step_flags)
            position = position.clone()
            position[rows] = nxt.get(("agents", "position"))  # an ended one keeps its last
            positions.append(position)
            ended |= done
            if ended.all():
                break
            td = nxt
            live = ~ended[rows]
            least = -(-MIN_ROWS // sim.n)  # sub-envs
            if compact and max(int(live.sum()), least) <= rows.numel() // 2:
                # the live sub-envs, and ended ones before them up to `least`
                keep = (live | (torch.cumsum(~live, 0) <= least - int(live.sum()))).nonzero()
                keep = keep.squeeze(-1)
                rows = rows[keep]
                env = type(env).from_sim(env.sim.select(keep))
                td = nxt[keep]
    if not ended.all():
        raise ValueError(f"an episode outlasted max_steps={max_steps}; pass the env's or more")
    done_t, at_goal_t, robot_t, wall_t = (torch.stack(f, 1) for f in zip(*flags, strict=True))
    position_t = torch.stack(positions, 1)
    out, offset = [], 0
    for size, start in zip(sizes, starts, strict=True):
        part = slice(offset, offset + size)
        offset += size
        first_done = done_t[part].long().argmax(1)  # every episode has ended
        T = int(first_done.max()) + 1  # the steps its own env would have run
        out.append(
            _episodes(
                position_t[part, : T + 1],
                done_t[part, :T],
                at_goal_t[part, :T],
                robot_t[part, :T],
                wall_t[part, :T],
                start,
            )
        )
    return out


def _start(sim) -> tuple[Corridor, Tensor, Tensor, float, float]:
    """What :class:`Episodes` keeps of a sim at its episodes' start: a copy of its corridors
    (one per sub-env), the goals, the template, the radius and dt."""
    E, corridor = sim.num_envs, sim.corridor
    if corridor.batch_size != E:
        corridor = corridor.index(torch.zeros(E, dtype=torch.long, device=corridor.device))
    corridor = Corridor(*(getattr(corridor, f.name).clone() for f in fields(Corridor)))
    return corridor, sim.goal.clone(), sim.offsets.clone(), sim.cfg.radius, sim.cfg.dt


def _episodes(
    position: Tensor,
    done: Tensor,
    at_goal: Tensor,
    robot_hit: Tensor,
    wall_hit: Tensor,
    start: tuple[Corridor, Tensor, Tensor, float, float],
) -> Episodes:
    """:class:`Episodes` from the positions ``[E, T + 1, n, 2]`` and the per-step flags
    (``done`` ``[E, T]``, the others ``[E, T, n]``) of a collection."""
    valid = (done.long().cumsum(-1) - done.long()) == 0
    at_goal = at_goal & valid.unsqueeze(-1)
    robot_hits = robot_hit & valid.unsqueeze(-1)
    wall_hits = wall_hit & valid.unsqueeze(-1)
    T = done.shape[1]
    steps = torch.arange(T, device=done.device).view(1, T, 1)
    first = torch.where(at_goal, steps, T).amin(1)
    corridor, goal, template, radius, dt = start
    return Episodes(
        position=position,
        valid=valid,
        success=at_goal.any(1) & ~(robot_hits | wall_hits).any(1),
        arrived_at=torch.where(first < T, first, torch.full_like(first, -1)),
        robot_hits=robot_hits,
        wall_hits=wall_hits,
        corridor=corridor,
        goal=goal,
        template=template,
        radius=radius,
        dt=dt,
    )


def episode_scores(episodes: Episodes, deltas: Sequence[float] = CFI_DELTAS) -> dict[str, Tensor]:
    """Every figure of docs/definitions.md §6 for each episode, ``[E]`` each: ``sr`` (the
    fraction of its robots that succeed), ``team_sr`` (1 where all do), ``formation_error``
    (m, mean over its steps), ``steps`` (its length), ``shape`` (:func:`shape_integrity` ε, mean
    over its steps), ``cfi/<δ>`` (:func:`cfi`) and the
    :func:`oscillation` figures."""
    ep = episodes
    after = ep.position[:, 1:]
    desired = torch.cdist(ep.template, ep.template).to(after)
    steps = ep.valid.float()
    error = (formation_error(after, desired) * steps).sum(-1) / steps.sum(-1)
    shape = shape_integrity(after, ep.template.to(after))
    scores = {
        "sr": ep.success.float().mean(-1),
        "team_sr": ep.success.all(-1).float(),
        "formation_error": error,
        "steps": steps.sum(-1),
        "shape": (shape * steps).sum(-1) / steps.sum(-1),
    }
    # Every position projected once: CFI takes those after each step, oscillation those before.
    E, T1, n, _ = ep.position.shape
    projected = ep.corridor.project(ep.position.reshape(E, T1 * n, 2))
    cfi_part = tuple(v[:, n:] for v in projected)
    lateral = projected[2][:, : (T1 - 1) * n]
    for d, value in cfi(
        after, ep.valid, ep.corridor, ep.template, ep.radius, deltas, projected=cfi_part
    ).items():
        scores[f"cfi/{d:g}"] = value
    scores.update(
        oscillation(ep.position, ep.valid, ep.arrived_at, ep.corridor, ep.dt, lateral=lateral)
    )
    return scores


def bootstrap_ci(
    scores: Sequence[Tensor] | Tensor,
    confidence: float = 0.95,
    resamples: int = 2000,
    seed: int = 0,
) -> tuple[float, tuple[float, float]]:
    """The mean of per-episode ``scores`` of several training seeds and its two-stage
    (hierarchical) bootstrap confidence interval: each resample draws the training seeds with
    replacement, then each drawn seed's episodes with replacement, so that the interval holds
    the spread between training runs as well as between episodes. NaN scores (e.g. path
    efficiency where no robot arrived) are left out.

    Args:
        scores: one ``[E]`` tensor per training seed (the same ``E`` for every seed), or
            ``[S, E]``.
        confidence: the interval's coverage, in (0, 1).
        resamples: bootstrap resamples.
        seed: of the resampling (the interval is reproducible).

    Returns:
        ``(mean, (low, high))``; NaN everywhere when every score is NaN.
    """
    values = torch.stack(list(scores)) if not isinstance(scores, Tensor) else scores
    values = values.detach().double().cpu()
    if values.dim() != 2 or values.numel() == 0:
        raise ValueError(f"scores must be [seeds, episodes], got shape {tuple(values.shape)}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if values.isnan().all():
        nan = float("nan")
        return nan, (nan, nan)
    S, E = values.shape
    g = torch.Generator().manual_seed(seed)
    runs = torch.randint(S, (resamples, S, 1), generator=g)
    eps = torch.randint(E, (resamples, S, E), generator=g)
    drawn = values[runs, eps]  # [R, S, E]
    means = drawn.nansum((1, 2)) / (~drawn.isnan()).sum((1, 2)).clamp_min(1)
    means = means[(~drawn.isnan()).any(-1).any(-1)]
    alpha = (1 - confidence) / 2
    low, high = torch.quantile(means, torch.tensor([alpha, 1 - alpha], dtype=means.dtype))
    return values.nanmean().item(), (low.item(), high.item())
