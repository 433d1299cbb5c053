"""The braking layer (envs.braking) against its definition over every teammate and every wall
segment, kept below as ``_reference_brake`` (and as ``BrakingLayer.dense``): the same bits on
random states (random corridors, teams of 2 to 9, robots against walls and each other, commands
up to the bound, 1 to 256 sub-envs), through rollouts with resets that redraw walls and
teleports, on exact ties and far from the origin; and ``WallTable.near`` as a superset of the
segments within reach."""

from __future__ import annotations

import pytest
import torch

import envs.braking
from envs import Corridor, CorridorFormationSim
from envs.batched import dot, self_pair_offset
from envs.braking import BrakingLayer
from envs.walls import WallTable

FORMATIONS = ("wedge", "line", "circle")


def _reference_brake(
    command: torch.Tensor,
    position: torch.Tensor,
    velocity: torch.Tensor,
    walls: WallTable,
    *,
    radius: float,
    margin: float,
    a_max: float,
    dt: float,
    self_pair: torch.Tensor,
) -> torch.Tensor:
    """The braking layer over every teammate and every wall segment, as first written (the
    logic of BrakingLayer.dense, verbatim)."""
    a, r = 0.5 * a_max, radius
    max_dv = a_max * dt
    # _constraints: [.., j, i, B] is teammate j of robot i.
    rel = position.unsqueeze(2) - position.unsqueeze(1)  # [2, j, i, B]: p_j − p_i
    d = dot(rel, rel).add_(self_pair).sqrt_()  # [j, i, B]
    gap = (d - (2 * r + margin)).clamp_(min=0)
    u = rel.div_(d)  # from i towards j
    away = dot(velocity.unsqueeze(2), u).sub_(max_dv).clamp_(min=0)  # j's, along u
    cap = torch.minimum(gap.mul(0.5 * a).sqrt_(), gap / (2 * dt)).add_(away)
    wall = walls.vectors(position)  # [2, S, n, B]: i to each segment's nearest point
    wall_d = dot(wall, wall).sqrt_().clamp_(min=1e-9)
    wall_gap = (wall_d - (r + margin)).clamp_(min=0)
    wall_cap = torch.minimum(wall_gap.mul(2 * a).sqrt_(), wall_gap / dt)
    dirs = torch.cat([u, wall.div_(wall_d)], dim=1)  # [2, n + S, n, B]
    caps = torch.cat([cap, wall_cap])
    # __call__
    for _ in range(envs.braking.BRAKING_ROUNDS):
        excess = (dot(command.unsqueeze(1), dirs) - caps).clamp_(min=0)  # [n + S, n, B]
        worst, k = excess.max(dim=0)
        if not bool(worst.gt(0).any()):
            break
        along = dirs.gather(1, k[None, None].expand(2, 1, -1, -1)).squeeze(1)
        command = command - along * worst
    return command


class _ReferenceLayer:
    """``_reference_brake`` behind the layer's call, to run a simulator with it."""

    def __init__(self, layer: BrakingLayer) -> None:
        self.kw = dict(
            radius=layer.radius,
            margin=layer.margin,
            a_max=2 * layer.decel,
            dt=layer.dt,
            self_pair=layer.self_pair,
        )

    def __call__(self, command, position, velocity, walls):
        return _reference_brake(command, position, velocity, walls, **self.kw)


def _sim(num_envs: int, n: int, seed: int, **options) -> CorridorFormationSim:
    formation = FORMATIONS[(n + seed) % len(FORMATIONS)]
    return CorridorFormationSim(
        num_envs, n, formation, "random", seed=seed, safety="brake", **options
    )


def _disc(gen: torch.Generator, shape: tuple[int, ...], radius: float) -> torch.Tensor:
    """``[2, *shape]`` vectors of norm up to ``radius`` (a quarter of them exactly at it)."""
    angle = torch.rand(shape, generator=gen) * (2 * torch.pi)
    norm = torch.rand(shape, generator=gen).sqrt() * radius
    norm = torch.where(torch.rand(shape, generator=gen) < 0.25, radius, norm)
    return torch.stack([angle.cos(), angle.sin()]) * norm


def _states(sim: CorridorFormationSim, gen: torch.Generator, count: int):
    """``count`` states ``(command, position, velocity)`` around the sim's, [2, n, B] each:
    robots moved on, pushed against walls and against each other, random velocities and
    commands up to v_max."""
    cfg = sim.cfg
    n, B = sim.n, sim.num_envs
    for k in range(count):
        sim.step(_disc(gen, (n, B), cfg.v_max).permute(2, 1, 0))
        p = sim._p.clone()
        kind = k % 3
        if kind == 1:  # against the nearest wall: a gap of 0 to 0.12 m past the radius
            vec = sim._wall_vec
            dist = sim._wall_dist.clamp_min(1e-6)
            gap = torch.rand(n, B, generator=gen) * 0.12 + cfg.radius
            p = p + vec * ((dist - gap) / dist).clamp_min(0)
        elif kind == 2 and n > 1:  # robot 0 next to robot 1
            d = p[:, 1] - p[:, 0]
            norm = dot(d, d).sqrt().clamp_min(1e-6)
            keep = 2 * cfg.radius + torch.rand(B, generator=gen) * 0.1
            p[:, 0] = p[:, 1] - d / norm * keep
        velocity = _disc(gen, (n, B), cfg.v_max)
        command = _disc(gen, (n, B), cfg.v_max)
        if k % 4 == 3:  # as the sim hands it over: a permuted view
            command = command.permute(0, 2, 1).contiguous().permute(0, 2, 1)
        yield command, p, velocity


@pytest.mark.parametrize("n", range(2, 10))
def test_layer_matches_the_reference_on_random_states(n):
    gen = torch.Generator().manual_seed(n)
    for num_envs in (1, 7, 64):
        sim = _sim(num_envs, n, seed=n + num_envs)
        layer = sim._brake
        ref = _ReferenceLayer(layer)
        for command, p, v in _states(sim, gen, 9):
            got = layer(command, p, v, sim._walls)
            want = ref(command, p, v, sim._walls)
            assert torch.equal(got, want), (n, num_envs, (got - want).abs().max())
            assert torch.equal(layer.dense(command, p, v, sim._walls), want)


def test_layer_matches_the_reference_through_a_rollout():
    """Two sims stepped alike, one on the reference: the same trajectories, through resets
    that redraw walls, teleports and a speed-up of the commands."""
    gen = torch.Generator().manual_seed(0)
    sims = [_sim(48, 5, seed=4) for _ in range(2)]
    sims[1]._brake = _ReferenceLayer(sims[0]._brake)
    n, B = 5, 48
    for step in range(80):
        speed = 0.3 if step < 10 else 1.0
        if step % 4 == 0:
            action = torch.full((B, n, 2), 0.8 * speed)  # into the walls
        else:
            action = _disc(gen, (n, B), speed).permute(2, 1, 0)
        if step % 9 == 5:
            mask = torch.rand(B, generator=gen) < 0.2
            for sim in sims:
                sim.reset(mask)  # random corridors: new walls there
        if step == 40:
            jump = sims[0].pos + torch.rand(B, 1, 2, generator=gen) * 0.05
            for sim in sims:
                sim.pos = jump
        for sim in sims:
            sim.step(action)
        assert torch.equal(sims[0].pos, sims[1].pos), step
        assert torch.equal(sims[0].vel, sims[1].vel), step


@pytest.mark.parametrize("full", [1, 2])
def test_the_later_rounds_over_the_moved_robots_only_change_nothing(monkeypatch, full):
    """After FULL_ROUNDS the rounds run over the robots the last round moved only: wherever
    that switch happens, the same bits as the definition, and some robots go through it."""
    monkeypatch.setattr(envs.braking, "FULL_ROUNDS", full)
    gen = torch.Generator().manual_seed(20 + full)
    sim = _sim(32, 7, seed=full)
    layer, ref = sim._brake, _ReferenceLayer(sim._brake)
    calls = []
    table = envs.braking._table
    monkeypatch.setattr(
        envs.braking, "_table", lambda rows, *a: calls.append(rows.numel()) or table(rows, *a)
    )
    for command, p, v in _states(sim, gen, 6):
        assert torch.equal(layer(command, p, v, sim._walls), ref(command, p, v, sim._walls))
    assert calls and 0 < max(calls) < 7 * 32


def test_large_batches_match():
    gen = torch.Generator().manual_seed(3)
    sim = _sim(256, 5, seed=3)
    layer, ref = sim._brake, _ReferenceLayer(sim._brake)
    for command, p, v in _states(sim, gen, 4):
        assert torch.equal(layer(command, p, v, sim._walls), ref(command, p, v, sim._walls))


def test_ties_go_to_the_first_constraint():
    """A robot on the axis of a straight corridor heading along it: each vertex ahead on the
    left wall ties with its mirror image on the right, exactly; the reference takes the left
    one (the lower segment index), and so must the layer."""
    ys = torch.linspace(-2.0, 2.0, 21)
    line = torch.stack([torch.zeros_like(ys), ys], dim=1)
    corridor = Corridor.from_centreline(line, 0.6, (-2.0, 2.0, -3.0, 3.0))
    walls = WallTable(corridor.walls, 2)
    # Robot 0 on the axis, robot 1 far ahead (out of reach); one sub-env.
    position = torch.tensor([[[0.0], [0.0]], [[-1.0], [1.9]]])  # [2, n, B]
    velocity = torch.zeros(2, 2, 1)
    command = torch.tensor([[[0.0], [0.0]], [[1.0], [0.0]]])
    layer = BrakingLayer(0.13, 0.02, 1.0, 0.05, self_pair_offset(2, 1, torch.device("cpu")))
    want = _ReferenceLayer(layer)(command, position, velocity, walls)
    got = layer(command, position, velocity, walls)
    assert torch.equal(got, want)
    assert float(want[0, 0, 0]) != 0.0  # a tie was broken, to one side


def test_new_walls_are_measured_afresh():
    """Walls redrawn under a sub-env after the last distances were taken: near() measures
    them, not the buffered distances to the old walls."""
    gen = torch.Generator().manual_seed(5)
    sim = _sim(16, 4, seed=5)
    layer, ref = sim._brake, _ReferenceLayer(sim._brake)
    sim.step(torch.zeros(16, 4, 2))
    p, v = sim._p, sim._v
    sim._walls.update(torch.tensor([3, 7]), sim.corridor.walls[[8, 9]])  # other walls there
    for speed in (0.1, 0.5, 1.0):
        command = _disc(gen, (4, 16), speed)
        assert torch.equal(layer(command, p, v, sim._walls), ref(command, p, v, sim._walls))


def test_vectors_to_are_the_wall_tables_vectors():
    sim = _sim(8, 6, seed=1)
    gen = torch.Generator().manual_seed(1)
    p = sim._p + torch.randn(sim._p.shape, generator=gen) * 0.5
    walls = sim._walls
    want = walls.vectors(p)  # [2, S, n, B]
    S, B = walls.num_segments, 8
    params = walls.params.view(7, S, B)
    wx, wy = WallTable.vectors_to(params[:, :, None, :], p[0], p[1])
    assert torch.equal(torch.stack([wx, wy]), want)
    # Any selection, any layout: segment 3 of sub-env 5 for every robot there.
    wx, wy = WallTable.vectors_to(params[:, 3, 5, None], p[0, :, 5], p[1, :, 5])
    assert torch.equal(torch.stack([wx, wy]), want[:, 3, :, 5])


@pytest.mark.parametrize("shift", [0.0, 0.04, 0.2, 0.6])
def test_near_marks_every_segment_within_reach(shift):
    """From the distances of the last step, for robots moved up to a step's move (and farther:
    measured afresh), every segment within reach is marked, and not many more."""
    gen = torch.Generator().manual_seed(2)
    sim = _sim(64, 5, seed=2)
    for _ in range(5):
        sim.step(_disc(gen, (5, 64), 1.0).permute(2, 1, 0))
    p = sim._p + _disc(gen, (5, 64), shift)
    reach = torch.rand(5, 64, generator=gen) * 1.5
    wall = sim._walls.vectors(p)
    d = dot(wall, wall).sqrt()  # [S, n, B]
    near = sim._walls.near(p, reach)
    assert bool(near[d < reach].all())
    assert not bool(near[d > reach + 2 * (shift + 0.05) + 0.01].any())


def test_far_from_the_origin():
    """Float rounding in distances grows with the coordinates: near()'s slack does."""
    gen = torch.Generator().manual_seed(6)
    sim = _sim(32, 5, seed=6)
    shift = torch.tensor([250.0, -400.0])
    walls = WallTable(sim.corridor.walls + shift, 5)
    layer, ref = sim._brake, _ReferenceLayer(sim._brake)
    for command, p, v in _states(sim, gen, 6):
        p = p + shift[:, None, None]
        assert torch.equal(layer(command, p, v, walls), ref(command, p, v, walls))


def test_the_speed_limit_of_unicycles_keeps_every_cap_and_the_direction():
    """BrakingLayer.limit_speed (differential drive): the move keeps its heading and sign, its
    speed never grows, its component towards every teammate and wall segment is within that
    constraint's cap, and a speed already within every cap is left as it is."""
    gen = torch.Generator().manual_seed(3)
    sim = _sim(16, 5, 1)
    layer = sim._brake
    for _, p, velocity in _states(sim, gen, 9):
        n, B = sim.n, sim.num_envs
        angle = torch.rand(n, B, generator=gen) * (2 * torch.pi)
        heading = torch.stack([angle.cos(), angle.sin()])
        speed = (torch.rand(n, B, generator=gen) * 2 - 1) * sim.cfg.v_max
        limited = layer.limit_speed(speed, heading, p, velocity, sim._walls)
        assert (limited.abs() <= speed.abs()).all()
        assert (limited * speed >= 0).all()  # no reversal
        dirs, caps = layer._constraints(p, velocity, sim._walls)
        move = (heading * limited).unsqueeze(1)  # [2, 1, n, B]
        assert (dot(move, dirs) <= caps * (1 + 1e-5) + 1e-6).all()
        free = (dot((heading * speed).unsqueeze(1), dirs) <= caps).all(0)
        assert torch.equal(limited[free], speed[free])
        assert (limited.abs() < speed.abs()).logical_and(~free).sum() == (~free).sum()


def test_unicycles_with_the_layer_stop_short_of_walls_and_each_other():
    """A team of differential-drive robots all driven at full speed in one direction, into the
    walls and each other: with the layer, no move is ever blocked; without it, many are."""
    hits = {}
    for safety in ("none", "brake"):
        sim = CorridorFormationSim(
            32, 5, "wedge", "random", seed=4, drive="differential", safety=safety
        )
        sim.reset()
        push = torch.tensor([0.7, 0.7]).expand(32, 5, 2).contiguous()
        count = 0
        for k in range(120):
            sim.step(push if k < 60 else -push)
            count += int(sim._wall_hit.sum() + sim._robot_hit.sum())
        hits[safety] = count
    assert hits["brake"] == 0 and hits["none"] > 100, hits
