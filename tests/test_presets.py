"""Corridor shapes beyond the default ``random`` draws (docs/definitions.md §2): winding
corridors (``turns``), sharp corners, rooms, the ``varied`` training option and the held-out
``zigzag`` preset."""

import math
from pathlib import Path

import pytest
import torch
import yaml

from afor_trl.config import compose_config, validate
from envs import CorridorFormationSim, RandomCorridorConfig, presets
from envs.corridor import Corridor, segment_distance
from envs.presets import CORNER_RATIO, TeamExtent, random_corridor, zigzag

VARIED = Path(__file__).resolve().parents[1] / "conf" / "corridor" / "varied.yaml"


def draw(n: int, seed: int, team: TeamExtent | None = None, **params):
    """``n`` random corridors ``(centreline [n, K, 2], widths [n, K])`` of ``params``."""
    gen = torch.Generator().manual_seed(seed)
    c, w, _ = random_corridor(n, gen, "cpu", params=RandomCorridorConfig(**params), team=team)
    return c, w


def headings(c: torch.Tensor) -> torch.Tensor:
    """``[B, K - 1]`` each segment's heading off +y (rad, positive towards +x)."""
    d = c[:, 1:] - c[:, :-1]
    return torch.atan2(d[..., 0], d[..., 1])


def swings(h: list[float], tol: float = 1e-3) -> list[float]:
    """The heading changes (degrees) between consecutive extremes of the heading sequence
    ``h``, its first and last value included; reversals under ``tol`` (rad) are noise."""
    extremes, candidate, direction = [h[0]], h[0], 0
    for value in h[1:]:
        change = value - candidate
        if direction == 0:
            if abs(change) >= tol:
                direction, candidate = (1 if change > 0 else -1), value
        elif change * direction >= 0:
            candidate = value
        elif abs(change) >= tol:
            extremes.append(candidate)
            direction, candidate = -direction, value
    extremes.append(candidate)
    return [math.degrees(abs(b - a)) for a, b in zip(extremes, extremes[1:], strict=False)]


def test_swings_counts_heading_swings() -> None:
    assert swings([0.0, 0.5, 0.5, -0.5, -0.2, 0.0]) == pytest.approx(
        [math.degrees(x) for x in (0.5, 1.0, 0.5)]
    )
    assert swings([0.0, 0.1, 0.2, 0.2, 0.0]) == pytest.approx([math.degrees(0.2)] * 2)


def walls_of(c: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """``[B, 2 (K - 1), 2, 2]``: the left and right wall polylines of corridors ``c``, ``w``."""
    K = c.shape[1]
    return Corridor.from_centreline(c, w, (-50.0, 50.0, -50.0, 50.0)).walls[:, : 2 * (K - 1)]


def crossings(segs_a: torch.Tensor, segs_b: torch.Tensor) -> torch.Tensor:
    """``[B]`` how many segments of ``segs_a`` ``[B, S, 2, 2]`` properly cross one of
    ``segs_b`` ``[B, T, 2, 2]``."""
    p, r = segs_a[:, :, None, 0], segs_a[:, :, None, 1] - segs_a[:, :, None, 0]
    q, s = segs_b[:, None, :, 0], segs_b[:, None, :, 1] - segs_b[:, None, :, 0]

    def cross(u, v):
        return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

    denom = cross(r, s)
    t = cross(q - p, s) / denom
    v = cross(q - p, r) / denom
    hit = (denom.abs() > 1e-12) & (t > 0) & (t < 1) & (v > 0) & (v < 1)
    return hit.flatten(1).sum(1)


# ---------------------------------------------------------------------------------------------
# the default distribution is unchanged


def test_default_random_corridors_are_the_pinned_draws() -> None:
    """The draws of the default distribution, as computed before the new shapes existed (to
    1e-6 m: exact on the machine that pinned them; another CPU's sin may differ in its last
    bit, a changed draw moves them by far more)."""
    gen = torch.Generator().manual_seed(0)
    c, w, after = random_corridor(3, gen, "cpu")
    pinned_c = [
        [[-0.04677104949951172, -1.3257169723510742], [-0.008152520284056664, 0.0],
         [0.09366251528263092, 1.1784151792526245]],
        [[0.002075839787721634, -1.60386323928833], [0.38555124402046204, 0.0],
         [0.12533268332481384, 1.4256563186645508]],
        [[0.010117634199559689, -0.9086700677871704], [-0.02656388469040394, 0.0],
         [-0.029784200713038445, 0.8077067732810974]],
    ]  # fmt: skip
    pinned_w = [
        [2.08522891998291, 1.133865475654602, 1.3525878190994263, 1.6884509325027466],
        [1.762404203414917, 1.1454017162322998, 1.4244009256362915, 1.231256127357483],
        [1.1988718509674072, 1.0507553815841675, 1.2481985092163086, 1.6114438772201538],
    ]
    torch.testing.assert_close(c[:, [3, 12, 20]], torch.tensor(pinned_c), atol=1e-6, rtol=0)
    torch.testing.assert_close(w[:, [0, 7, 15, 24]], torch.tensor(pinned_w), atol=1e-6, rtol=0)
    assert after.tolist() == [1.0] * 3
    gen = torch.Generator().manual_seed(7)
    c, w, _ = random_corridor(2, gen, "cpu", team=TeamExtent(0.6, 0.6, 1.6))
    pinned_c = [
        [[-0.00962645560503006, -0.9101744294166565], [-0.1838713139295578, 0.9101744294166565]],
        [[0.045862920582294464, -0.6810020804405212], [-0.08824125677347183, 0.6810020804405212]],
    ]
    pinned_w = [
        [1.4013171195983887, 2.0739734172821045, 1.0125579833984375],
        [2.091031312942505, 1.0771534442901611, 1.255039930343628],
    ]
    torch.testing.assert_close(c[:, [6, 18]], torch.tensor(pinned_c), atol=1e-6, rtol=0)
    torch.testing.assert_close(w[:, [2, 10, 22]], torch.tensor(pinned_w), atol=1e-6, rtol=0)


def test_new_options_change_nothing_while_off() -> None:
    """With turns and rooms at [0, 0] the other new keys draw nothing: the same corridors, bit
    for bit, and the generator where the default leaves it."""
    team = TeamExtent(0.5, 0.5, 1.9)
    off = dict(turn_angle=(60.0, 90.0), turn_radius=(0.3, 3.0), sharp_fraction=1.0)
    off |= dict(room_width=(2.9, 3.5), room_length=(0.1, 0.2))
    for params in (RandomCorridorConfig(), RandomCorridorConfig(**off)):
        gen = torch.Generator().manual_seed(3)
        c, w, _ = random_corridor(5, gen, "cpu", params=params, team=team)
        if params == RandomCorridorConfig():
            reference = c, w, torch.rand(4, generator=gen)
        else:
            assert torch.equal(c, reference[0]) and torch.equal(w, reference[1])
            assert torch.equal(torch.rand(4, generator=gen), reference[2])


# ---------------------------------------------------------------------------------------------
# turns, sharp corners and rooms


def test_turns_make_legs_heading_alternately_to_either_side() -> None:
    c, w = draw(64, 0, turns=(2, 3), turn_angle=(30.0, 50.0), vertices=81)
    h = headings(c)
    torch.testing.assert_close(h[:, [0, -1]], torch.zeros(64, 2), atol=1e-5, rtol=0)
    for k in range(64):
        signs = [1 if v > 0 else -1 for v in h[k].tolist() if abs(v) > 1e-3]
        changes = sum(a != b for a, b in zip(signs, signs[1:], strict=False))
        assert changes >= 2, k  # the heading changes side at every turn
    # Each leg heads off +y by half a turn angle: 15-25°.
    off_y = h.abs().amax(1)
    assert (off_y <= math.radians(25.0) + 1e-4).all()
    assert (off_y >= math.radians(15.0) - 1e-4).all()
    # Straight legs: a leg's segments share one heading.
    straight = (h.diff(dim=1).abs() < 1e-5).float().mean(1)
    assert (straight > 0.25).all()
    # The corridor still runs along +y from entry to exit.
    assert (c[:, 1:, 1] > c[:, :-1, 1]).all()


def test_turns_of_zero_keep_the_sine_bend() -> None:
    """A corridor drawn with no turns (turns low end 0) is bent by the sine modes as before."""
    c, _ = draw(200, 1, turns=(0, 3))
    straight = (headings(c).diff(dim=1).abs() < 1e-4).float().mean(1)
    assert (straight < 0.5).any() and (straight > 0.5).any()


@pytest.mark.parametrize(
    ("team", "params"),
    [
        (None, dict(turns=(1, 3), sharp_fraction=1.0)),
        (TeamExtent(0.5, 0.5, 2.2), dict(turns=(1, 3), sharp_fraction=1.0, rooms=(1, 1))),
        (TeamExtent(0.5, 0.5, 1.0), dict(turns=(2, 3), sharp_fraction=0.5, vertices=33)),
    ],
)
def test_turns_keep_the_drawn_width_and_walls_never_fold(team, params, monkeypatch) -> None:
    """The cap at tight bends never bites on a turned corridor: the widths are the drawn
    ones; no wall crosses the centreline, and each wall segment runs forward along its
    centreline segment (a folded wall would run backwards)."""
    c, w = draw(256, 2, team, **params)
    monkeypatch.setattr(presets, "_cap_to_curvature", lambda c, w: w)
    c_drawn, w_drawn = draw(256, 2, team, **params)
    assert torch.equal(c, c_drawn)
    assert torch.equal(w, w_drawn)
    walls = walls_of(c, w)
    centre = torch.stack([c[:, :-1], c[:, 1:]], 2)
    assert crossings(walls, centre).sum() == 0
    K = c.shape[1]
    d = (c[:, 1:] - c[:, :-1])[:, None]  # [B, 1, K - 1, 2]
    runs = walls[..., 1, :] - walls[..., 0, :]
    forward = (runs.view(-1, 2, K - 1, 2) * d).sum(-1) / (d * d).sum(-1)
    assert forward.min() > 0.02


def test_sharp_corners_turn_at_the_smallest_radius_that_keeps_the_width() -> None:
    """Constant width 1 m, three sharp turns of 40-50°: every vertex is 0.5 m from its
    nearest wall (the width as drawn at the corners), and the tightest bend has the radius
    1 m / CORNER_RATIO (the inner wall nearly a point)."""
    c, w = draw(
        64, 4, turns=(3, 3), turn_angle=(40.0, 50.0), sharp_fraction=1.0,
        open_width=(1.0, 1.0), narrow_width=(1.0, 1.0), length=(4.0, 5.0), vertices=41,
    )  # fmt: skip
    assert torch.equal(w, torch.ones_like(w))
    dist, _ = segment_distance(c, walls_of(c, w))
    torch.testing.assert_close(dist, torch.full_like(dist, 0.5), atol=1e-4, rtol=0)
    seg = (c[:, 1:] - c[:, :-1]).norm(dim=-1)
    turn = headings(c).diff(dim=1).abs()
    radius = (0.5 * (seg[:, 1:] + seg[:, :-1]) / turn.clamp_min(1e-9)).amin(1)
    assert (radius > 0.9 / CORNER_RATIO).all() and (radius < 1.02 / CORNER_RATIO).all()


def test_smooth_turns_take_their_drawn_radius() -> None:
    c, _ = draw(32, 5, turns=(2, 2), turn_radius=(2.0, 2.5), open_width=(1.2, 1.4))
    seg = (c[:, 1:] - c[:, :-1]).norm(dim=-1)
    turn = headings(c).diff(dim=1).abs()
    radius = (0.5 * (seg[:, 1:] + seg[:, :-1]) / turn.clamp_min(1e-9)).amin(1)
    assert (radius > 1.9).all()


def test_rooms_are_wider_than_the_doors_on_either_side() -> None:
    """narrow → wide room → narrow: the widest vertex is a room's (wider than any open
    width), and on each side of it the corridor narrows to a door before its end."""
    c, w = draw(
        128, 6, rooms=(1, 1), narrow_parts=(1, 1), narrow_width=(0.7, 1.0),
        narrow_length=(0.3, 0.4), step_fraction=1.0, open_width=(1.3, 1.6),
        room_width=(2.0, 2.5), room_length=(0.8, 1.0), length=(3.0, 4.0), bend=0.0, vertices=33,
    )  # fmt: skip
    top, j = w.max(1)
    assert (top >= 2.0).all()
    for k in range(128):
        assert w[k, : j[k]].min() <= 1.0 and w[k, j[k] :].min() <= 1.0, k


def test_rooms_follow_no_curriculum_but_their_doors_do() -> None:
    kwargs = dict(rooms=(1, 1), narrow_parts=(1, 1), open_width=(1.3, 1.6), bend=0.0)
    _, easy = draw(64, 7, difficulty=0.0, **kwargs)
    _, hard = draw(64, 7, difficulty=1.0, **kwargs)
    assert easy.amax(1).min() >= 1.8 - 1e-6  # the room stays
    assert easy.amin(1).min() >= 1.3 - 1e-6  # the doors open up to the open width
    assert (hard.amin(1) <= 1.3 + 1e-6).all()


# ---------------------------------------------------------------------------------------------
# conf/corridor/varied.yaml and the held-out zigzag


def varied_params() -> RandomCorridorConfig:
    options = yaml.safe_load(VARIED.read_text())
    assert options.pop("name") == "random"
    return RandomCorridorConfig(**options)


def test_varied_is_a_hydra_option_of_the_random_corridor() -> None:
    params = validate(compose_config(["corridor=varied"])).corridor.params()
    assert params == varied_params()
    assert params.turns[1] > 0 and params.rooms[1] > 0 and 0 < params.sharp_fraction < 1
    sim = CorridorFormationSim(4, 5, "wedge", "random", seed=0, corridor_params=params)
    sim.reset()
    assert sim.wall_dist.min() >= sim.cfg.radius


@pytest.mark.parametrize(("formation", "n"), [("wedge", 3), ("line", 9), ("circle", 9)])
def test_varied_never_draws_the_zigzag(formation: str, n: int) -> None:
    """zigzag's three heading swings of 60° or more: no corridor of varied has them (its
    turns turn by 50° at most and its sine bends swing twice at most)."""
    from envs.formations import formation_offsets

    team = TeamExtent.of(formation_offsets(formation, n), 0.13)
    gen = torch.Generator().manual_seed(n)
    c, _, _ = random_corridor(2000, gen, "cpu", params=varied_params(), team=team)
    most = max(sum(s >= 60.0 for s in swings(h)) for h in headings(c).tolist())
    assert most <= 2
    zz, _, _ = zigzag(1, None, "cpu")
    big = [s for s in swings(headings(zz)[0].tolist()) if s >= 60.0]
    assert len(big) == 3 and all(s <= 75.0 for s in big)


def test_zigzag_shape() -> None:
    """Sharp corners at the kept width, a 0.95 m part right after the first corner, a 2.2 m
    room between narrower parts, entering and leaving along +y."""
    c, w, after = zigzag(2, None, "cpu")
    assert c.shape == (2, presets.ZIGZAG_VERTICES, 2) and after.tolist() == [1.0, 1.0]
    assert torch.equal(c[0], c[1]) and torch.equal(w[0], w[1])
    h = headings(c)
    torch.testing.assert_close(h[:, [0, -1]], torch.zeros(2, 2), atol=1e-5, rtol=0)
    assert (c[:, 1:, 1] > c[:, :-1, 1]).all()  # along +y throughout
    assert math.degrees(h.abs().max()) == pytest.approx(34.0, abs=1e-3)
    # The first corner's arc keeps the 1.1 m width; the 0.95 m part starts right after it.
    leg = int((h[0] - math.radians(-33.0)).abs().lt(1e-4).nonzero()[0])  # the second leg
    assert w[0, leg - 1].item() == pytest.approx(1.1)
    assert w[0, leg + 1].item() == pytest.approx(0.95)
    # The room and its doors: 0.9 m, 2.2 m, 1.0 m in that order.
    room = (w[0] >= 2.2 - 1e-6).nonzero().squeeze(1)
    assert len(room) >= 3
    assert w[0, : room[0]].min() == pytest.approx(0.9)
    assert w[0, room[-1] :].min() == pytest.approx(1.0)
    walls = walls_of(c[:1], w[:1])
    dist, _ = segment_distance(c[:1], walls)
    # Where the width is the same over 6 vertices either way, a vertex is w/2 from the walls.
    steady = torch.ones_like(w[:1], dtype=torch.bool)
    for k in range(1, 7):
        steady &= (w[:1].roll(k, 1) == w[:1]) & (w[:1].roll(-k, 1) == w[:1])
    assert steady.sum() > 20
    torch.testing.assert_close(dist[steady], 0.5 * w[:1][steady], atol=1e-4, rtol=0)
    assert crossings(walls, torch.stack([c[:1, :-1], c[:1, 1:]], 2)).item() == 0


@pytest.mark.parametrize("n", [3, 5, 9])
@pytest.mark.parametrize("formation", ["circle", "wedge", "line"])
def test_zigzag_fits_every_team(n: int, formation: str) -> None:
    sim = CorridorFormationSim(2, n, formation, "zigzag", seed=n)
    r = sim.cfg.radius
    assert sim.wall_dist.min() >= r
    goal_dist, _ = segment_distance(sim.goal.contiguous(), sim.corridor.walls)
    assert goal_dist.min() >= r
    assert validate(compose_config(["corridor=zigzag"])).corridor.name == "zigzag"


# ---------------------------------------------------------------------------------------------
# validation


@pytest.mark.parametrize(
    ("params", "key"),
    [
        (dict(turns=(-1, 2)), "turns"),
        (dict(turns=(2, 1)), "turns"),
        (dict(turns=(0.5, 2)), "turns"),
        (dict(turns=(0, 9)), "turns"),
        (dict(turns=[1]), "turns"),
        (dict(turn_angle=(20.0, 150.0)), "turn_angle"),
        (dict(turn_angle=(0.0, 30.0)), "turn_angle"),
        (dict(turn_radius=(1.0, 0.5)), "turn_radius"),
        (dict(sharp_fraction=1.5), "sharp_fraction"),
        (dict(rooms=(0, 4)), "rooms"),
        (dict(rooms=(1, 1), room_width=(1.0, 2.0)), "room_width"),
        (dict(room_length=(0.5, float("nan"))), "room_length"),
        (dict(goal_room=(2.0, 1.0)), "goal_room"),
        (dict(goal_room=(0.0, 1.0)), "goal_room"),
        (dict(turns=(0, 8), turn_angle=(100.0, 120.0)), "vertices"),
    ],
)
def test_out_of_range_values_name_the_key(params: dict, key: str) -> None:
    with pytest.raises(ValueError, match=f"^{key}"):
        RandomCorridorConfig(**params)


def test_goal_room_widens_the_world_past_the_goal_only() -> None:
    """goal_room moves the world's edge behind the goals, drawn per corridor, after the
    corridor's own draws: the same corridors, starts and goals as the default, whose edge
    stays 0.5 m behind the goals."""
    team = TeamExtent(front=0.13, back=0.13, half_width=1.2)

    def draw(**params):
        gen = torch.Generator().manual_seed(3)
        return presets.build("random", 64, team, gen, "cpu", params=RandomCorridorConfig(**params))

    (base, base_start, base_goal), (wide, start, goal) = draw(), draw(goal_room=(1.0, 2.0))
    assert torch.equal(base.centreline, wide.centreline) and torch.equal(base.widths, wide.widths)
    assert torch.equal(base_start, start) and torch.equal(base_goal, goal)
    torch.testing.assert_close(base.world[:, 3] - base_goal[:, 1], torch.full((64,), 0.5))
    behind = wide.world[:, 3] - goal[:, 1]
    assert bool(((behind >= 1.0 - 1e-6) & (behind <= 2.0 + 1e-6)).all())
    assert float(behind.std()) > 0.1
    torch.testing.assert_close(wide.world[:, :3], base.world[:, :3])
