"""The scripted leader-follower solves a wide corridor (the env is solvable) and jams where the
corridor is narrower than its rigid formation, as the paper's L&F does; the reference holds the
template scaled to the usable width, and with the braking layer solves ``narrowing`` with a
higher CFI than L&F and greedy."""

import functools

import pytest
import torch

from afor_trl.conditions import Condition
from afor_trl.evaluation import evaluate_cell, scripted_method, user_corridor
from afor_trl.metrics import shape_integrity
from envs import Corridor, CorridorFormationSim
from envs.formations import slots_at
from envs.heuristics import SCRIPTED, FeedbackReference, LeaderFollower, Reference
from envs.rewards import wall_margin


def run(sim: CorridorFormationSim, policy, steps: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Rolls ``policy``; returns (robots that reached their goal with no collision event [B, n],
    sub-envs terminated [B])."""
    collided = torch.zeros_like(sim.reached)
    terminated = torch.zeros(sim.num_envs, dtype=torch.bool)
    for _ in range(steps):
        _, term, _ = sim.step(policy(sim))
        collided |= sim.robot_collision | sim.wall_collision
        terminated |= term
        if bool(terminated.all()):
            break
    return sim.reached & ~collided, terminated


def wide_corridor() -> Corridor:
    return Corridor.from_centreline(torch.tensor([[0.0, -1.5], [0.0, 0.7]]), 3.0, (-2, 2, -3, 3))


@pytest.mark.parametrize("formation", ["circle", "wedge", "line"])
def test_leader_follower_solves_a_wide_corridor(formation):
    sim = CorridorFormationSim(8, 5, formation, wide_corridor(), seed=0)
    success, terminated = run(sim, LeaderFollower(), 300)
    assert bool(terminated.all()), "every team should reach its goals within 15 s"
    assert float(success.float().mean()) == 1.0, "no robot should collide on the way"


@pytest.mark.parametrize("n", [3, 7])
def test_leader_follower_solves_a_wide_corridor_for_other_team_sizes(n):
    sim = CorridorFormationSim(4, n, "wedge", wide_corridor(), seed=1)
    _, terminated = run(sim, LeaderFollower(), 400)
    assert bool(terminated.all())


def test_leader_follower_jams_where_the_rigid_wedge_does_not_fit():
    # The narrowing staircase ends 1.1 m wide; the rigid 5-wedge is 1.54 m wide.
    sim = CorridorFormationSim(4, 5, "wedge", "narrowing", seed=0)
    success, terminated = run(sim, LeaderFollower(), 750)
    assert not bool(terminated.any())
    assert 0.0 < float(success.float().mean()) < 1.0


# ---------------------------------------------------------------------------------------------
# The reference: the centreline and the template scaled to the usable width, with the braking
# layer


def scripted_row(name: str, formation: str, episodes: int = 20) -> dict:
    method = scripted_method(formation, 5, name=name)
    row, _ = evaluate_cell(
        method,
        ("narrowing", formation, 5),
        episodes=episodes,
        seed=0,
        split="test",
        deltas=(0.5, 0.03),
        condition=Condition(safety="brake"),
    )
    return row


@pytest.mark.parametrize("formation", ["circle", "wedge", "line"])
def test_reference_solves_narrowing_and_keeps_the_formation_best(formation):
    ref = scripted_row("reference", formation)
    others = [scripted_row(name, formation) for name in ("lf", "greedy")]
    assert ref["sr"] == 100.0 and ref["team_sr"] == 100.0
    best = {d: max(row["cfi"][d] for row in others) for d in ("0.5", "0.03")}
    if formation == "circle":  # its corridor fits the rigid circle: L&F is near 100 already
        assert ref["cfi"]["0.5"] >= best["0.5"]
        assert ref["cfi"]["0.03"] > best["0.03"] + 10
    else:
        assert ref["cfi"]["0.5"] > best["0.5"] + 3
        assert ref["cfi"]["0.03"] > best["0.03"] + 10


@pytest.mark.parametrize("formation", ["wedge", "line", "circle"])
def test_reference_slots_are_as_wide_as_the_usable_width_in_the_narrowest_part(formation):
    sim = CorridorFormationSim(2, 5, formation, "narrowing", safety="brake", seed=0)
    ref = Reference()
    path = ref.path(sim)
    # The centroid 0.1 m into the last part (y in [0.5, 0.7]); its narrowest free width w
    # lies within the team's extent, and CFI's target is min(W*, w - 2·wall_margin(r)).
    y_last = float(sim.corridor.centreline[0, -2, 1])
    entry = float(path[1][0, 1])
    sigma = torch.full((2,), entry + y_last - float(sim.corridor.centreline[0, 0, 1]) + 0.1)
    slots, width = ref.slots(sim, sigma, path)
    w = float(sim.corridor.widths[0, -1])
    w_star = float(sim.offsets[:, 0].max() - sim.offsets[:, 0].min())
    expected = min(w_star, w - 2 * wall_margin(sim.cfg.radius))
    assert width.tolist() == pytest.approx([expected] * 2, abs=1e-5)
    across = slots[..., 0]  # the corridor runs along +y: across is x
    assert (across.amax(-1) - across.amin(-1)).tolist() == pytest.approx([expected] * 2, abs=1e-4)
    assert across.abs().amax() <= 0.5 * w - 2 * sim.cfg.radius + 1e-4  # 2r from either wall
    pair = torch.cdist(slots, slots) + 10 * torch.eye(5)
    assert float(pair.min()) >= 2 * sim.cfg.radius + ref.clearance - 1e-4


def test_reference_slots_keep_the_template_where_it_fits():
    sim = CorridorFormationSim(1, 5, "wedge", "narrowing", seed=0)
    ref = Reference()
    path = ref.path(sim)
    slots, width = ref.slots(sim, torch.zeros(1), path)  # at the start centre
    start = sim.start_centre[:, None] + slots_at(sim.offsets, sim.start_heading)
    assert float(width) == pytest.approx(float(sim.offsets[:, 0].max() - sim.offsets[:, 0].min()))
    assert torch.allclose(slots, start, atol=1e-5)


def test_reference_squeezes_a_line_into_an_echelon():
    # Across only below the spacing the robots need; the line turns so that they stay apart
    # (an echelon is a rotated line: its shape term stays 1).
    sim = CorridorFormationSim(1, 5, "line", "narrowing", seed=0)
    ref = Reference()
    local = ref.team_slots(sim, torch.tensor([0.4]), torch.tensor([0.4]))
    assert float(local[0, :, 0].max() - local[0, :, 0].min()) == pytest.approx(0.4, abs=1e-5)
    pair = torch.cdist(local[0], local[0]) + 10 * torch.eye(5)
    assert float(pair.min()) >= 2 * sim.cfg.radius + ref.clearance - 1e-5
    assert float(shape_integrity(local[0], sim.offsets)) == pytest.approx(1.0, abs=1e-4)


@pytest.mark.parametrize("n", [3, 5, 9])
def test_a_squeezed_line_folds_into_a_chevron_that_keeps_the_spacing(n):
    sim = CorridorFormationSim(1, n, "line", "narrowing", seed=0)
    chevron, echelon = Reference(fold="chevron"), Reference(fold="echelon")
    assert FeedbackReference()._chevron(torch.ones(n, n, dtype=torch.bool))  # auto: the line
    d = 2 * sim.cfg.radius + chevron.clearance
    middle = n // 2
    w_star = float(sim.offsets[:, 0].max() - sim.offsets[:, 0].min())
    folded = 0
    for fraction in (1.0, 0.7, 0.4, 0.2, 0.05, 0.0):
        t = torch.tensor([fraction * w_star])
        local = chevron.team_slots(sim, t, t)[0]
        across, along = local[:, 0], local[:, 1]
        assert float(across.max() - across.min()) == pytest.approx(float(t), abs=1e-5)
        pair = torch.cdist(local, local) + 10 * torch.eye(n)
        assert float(pair.min()) >= d - 1e-5, fraction
        ech = echelon.team_slots(sim, t, t)[0, :, 1]
        assert float(along.max() - along.min()) <= float(ech.max() - ech.min()) + 1e-5
        if float(along.max() - along.min()) > 1e-6:  # folded: the middle robot ahead of all
            folded += 1
            others = along.masked_fill(torch.arange(n) == middle, -torch.inf)
            assert float(along[middle]) > float(others.max())
    assert folded >= 3
    with pytest.raises(ValueError, match="fold"):
        Reference(fold="zigzag")


def test_chevron_folds_leave_the_wedge_and_the_circle_as_they_were():
    for formation in ("wedge", "circle"):
        sim = CorridorFormationSim(1, 7, formation, "narrowing", seed=0)
        for width in (1.0, 0.4, 0.1):
            t = torch.tensor([width])
            auto = FeedbackReference().team_slots(sim, t, t)
            assert torch.equal(auto, Reference(fold="echelon").team_slots(sim, t, t))


def test_reference_is_deterministic():
    positions = []
    for _ in range(2):
        sim = CorridorFormationSim(6, 5, "wedge", "random", safety="brake", seed=3)
        ref = Reference()
        for _ in range(80):
            sim.step(ref(sim))
        positions.append(sim.pos.clone())
    assert torch.equal(positions[0], positions[1])


@pytest.mark.parametrize(
    ("n", "formation", "corridor"),
    [
        (3, "wedge", "narrowing"),
        (3, "line", "curved"),
        (9, "circle", "random"),
        (9, "line", "bridge"),
    ],
)
def test_reference_commands_any_team(n, formation, corridor):
    sim = CorridorFormationSim(3, n, formation, corridor, safety="brake", seed=0)
    ref = Reference()
    start = sim.pos.clone()
    for _ in range(30):
        action = ref(sim)
        assert action.shape == (3, n, 2)
        assert bool(torch.isfinite(action).all())
        assert float(action.norm(dim=-1).max()) <= sim.cfg.v_max + 1e-5
        sim.step(action)
    assert float((sim.pos - start)[..., 1].mean()) > 0.05  # the team moves on along +y


def test_reference_takes_user_offsets_and_a_user_corridor():
    offsets = torch.tensor([[0.0, 0.4], [-0.5, 0.0], [0.5, 0.0], [0.0, -0.4]])
    sim = CorridorFormationSim(2, 4, offsets, user_corridor(), safety="brake", seed=0)
    ref = Reference()
    success, terminated = run(sim, ref, 750)
    assert bool(terminated.all()) and bool(success.all())


def test_reference_checks_its_gains():
    with pytest.raises(ValueError, match="cruise"):
        Reference(cruise=0.0)
    with pytest.raises(ValueError, match="narrow_slope"):
        Reference(narrow_slope=-1.0)


# The feedback reference: the same slots, led by the team's own centroid


def test_feedback_reference_is_a_function_of_the_state():
    """Its command in a state depends on that state only: a fresh instance, asked in the
    middle of an episode it never saw, commands what one that drove it all along does, and
    asking twice changes nothing."""
    sim = CorridorFormationSim(4, 5, "wedge", "random", safety="brake", seed=4)
    driver = FeedbackReference()
    for step in range(60):
        action = driver(sim)
        torch.testing.assert_close(driver(sim), action, rtol=0, atol=0)
        if step % 20 == 19:
            torch.testing.assert_close(FeedbackReference()(sim), action, rtol=0, atol=0)
        sim.step(action)


def test_feedback_reference_projects_points_on_the_path_to_their_arc_length():
    sim = CorridorFormationSim(2, 3, "wedge", "curved", seed=0)
    path = Reference.path(sim)
    vertices, arc, _ = path
    sigma = torch.stack([arc[:, -1] * f for f in (0.1, 0.37, 0.8)], 1)  # [B, 3]
    points, tangents = Reference().point_at(path, sigma)
    for k in range(3):
        torch.testing.assert_close(
            FeedbackReference.project(path, points[:, k]), sigma[:, k], atol=1e-4, rtol=0
        )
        # A point 5 cm beside the path, across its (smoothly turning) direction, projects to
        # about the same arc length (within 1 cm: the segments' own normals differ slightly).
        beside = points[:, k] + 0.05 * torch.stack([tangents[:, k, 1], -tangents[:, k, 0]], -1)
        torch.testing.assert_close(
            FeedbackReference.project(path, beside), sigma[:, k], atol=1e-2, rtol=0
        )
    # Before the start, on the first segment's line: a negative arc length.
    start_dir = vertices[:, 1] - vertices[:, 0]
    before = vertices[:, 0] - 0.2 * start_dir / start_dir.norm(dim=-1, keepdim=True)
    torch.testing.assert_close(
        FeedbackReference.project(path, before), torch.full((2,), -0.2), atol=1e-4, rtol=0
    )


@pytest.mark.parametrize("formation", ["wedge", "line"])
def test_feedback_reference_solves_narrowing_with_the_reference_s_formation(formation, monkeypatch):
    # With the reference's folds (the echelon): the feedback law keeps its formation.
    monkeypatch.setitem(SCRIPTED, "feedback", functools.partial(FeedbackReference, fold="echelon"))
    feedback = scripted_row("feedback", formation)
    ref = scripted_row("reference", formation)
    assert feedback["sr"] == 100.0
    assert feedback["cfi"]["0.5"] > ref["cfi"]["0.5"] - 3
