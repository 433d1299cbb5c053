"""Tests for the paper's metrics (CFI, oscillation), the evaluation command and the experiments
(``afor_trl.metrics``, ``afor_trl.evaluate``, ``afor_trl.experiments``), on constructed
trajectories with hand-computed values and on short real runs."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded

from afor_trl.config import ConfigError, compose_config, validate
from afor_trl.evaluate import (
    EvaluateConfig,
    ScriptedPolicy,
    episode_seed,
    evaluate_method,
    lf_method,
    load_corridor_file,
    load_method,
    summarise,
)
from afor_trl.evaluate import run as evaluate_run
from afor_trl.evaluation import make_env
from afor_trl.experiments import ExperimentsConfig, claims
from afor_trl.experiments import run as experiments_run
from afor_trl.files import FileSpecError
from afor_trl.metrics import (
    bootstrap_ci,
    cfi,
    collect_episodes,
    episode_metrics,
    episode_scores,
    free_width,
    oscillation,
    shape_integrity,
    template_width,
)
from afor_trl.modules import make_afor_actor_critic
from envs import Corridor, formation_offsets
from envs.heuristics import LeaderFollower

REPO = Path(__file__).resolve().parent.parent
POLICY = REPO / "checkpoints" / "no_layer" / "afor_wedge_n3-5-7-9_random_s0.pt"
R = 0.13
ROW_KEYS = {
    "method",
    "formation",
    "corridor",
    "n_robots",
    "train_seeds",
    "episodes",
    "sr",
    "sr_ci",
    "team_sr",
    "cfi",
    "cfi_ci",
    "osc_accel",
    "osc_reversals",
    "path_efficiency",
}


def straight(width: float = 1.0) -> Corridor:
    """A straight corridor along +y from y = −2 to 2, of constant free width."""
    return Corridor.from_centreline(
        torch.tensor([[0.0, -2.0], [0.0, 2.0]]), width, world=(-3.0, 3.0, -4.0, 4.0)
    )


def line_template(n: int = 3, spacing: float = 0.5) -> torch.Tensor:
    x = (torch.arange(n, dtype=torch.float32) - (n - 1) / 2) * spacing
    return torch.stack([x, torch.zeros(n)], -1)


# ------------------------------------------------------------------------------------------
# shape integrity (Procrustes without reflection)


def test_a_perfect_formation_scores_one_whatever_its_pose_and_scale():
    template = formation_offsets("wedge", 5)
    angle = torch.tensor(0.7)
    rot = torch.stack(
        [torch.stack([angle.cos(), -angle.sin()]), torch.stack([angle.sin(), angle.cos()])]
    )
    moved = 1.7 * template @ rot.T + torch.tensor([3.0, -1.0])
    assert shape_integrity(template, template).item() == pytest.approx(1.0, abs=1e-6)
    assert shape_integrity(moved, template).item() == pytest.approx(1.0, abs=1e-6)


def test_a_reflected_or_scrambled_formation_does_not():
    # A triangle mirrored left-right is robots 0 and 1 swapped: by hand, with the centred
    # points as complex numbers, |Σ conj(x) y|² / (‖x‖²‖y‖²) = (16/9) / (64/9) = 1/4.
    template = torch.tensor([[-1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    mirrored = template * torch.tensor([-1.0, 1.0])
    assert shape_integrity(mirrored, template).item() == pytest.approx(0.25, abs=1e-6)
    wedge = formation_offsets("wedge", 5)
    assert shape_integrity(wedge * torch.tensor([-1.0, 1.0]), wedge).item() < 0.9
    assert shape_integrity(wedge[[3, 0, 4, 1, 2]], wedge).item() < 0.9
    # A team collapsed onto one point has no shape.
    assert shape_integrity(torch.zeros(5, 2), wedge).item() == 0.0


def test_shape_integrity_is_batched():
    template = formation_offsets("circle", 6)
    batch = torch.stack([template, template * torch.tensor([-1.0, 1.0]), template + 1.0])
    values = shape_integrity(batch.view(3, 1, 6, 2), template)
    assert values.shape == (3, 1)
    assert values[0].item() == pytest.approx(1.0, abs=1e-6) and values[2].item() == pytest.approx(
        1.0, abs=1e-6
    )


# ------------------------------------------------------------------------------------------
# CFI


def test_a_team_at_the_target_width_scores_one_for_every_delta():
    # Free width 1.0: τ = 1.0 − 4r = 0.48 < W* = 1.0, so the target is 0.48.
    template = line_template()
    assert template_width(template) == pytest.approx(1.0)
    squeezed = line_template(spacing=0.24)  # W = 0.48, the same shape
    position = squeezed.view(1, 1, 3, 2).expand(1, 4, 3, 2)
    valid = torch.ones(1, 4, dtype=torch.bool)
    scores = cfi(position, valid, straight(1.0), template, R, deltas=(0.5, 0.3, 0.1, 0.03))
    for value in scores.values():
        assert value.item() == pytest.approx(1.0, abs=1e-5)


def test_the_gap_term_falls_linearly_from_delta_to_two_delta():
    template = line_template()
    valid = torch.ones(1, 1, dtype=torch.bool)
    # 0.15 m too wide: 1.5 δ for δ = 0.1, so gap = 0.5 and CFI = 0.5·0.5 + 0.5·1 = 0.75; for
    # δ = 0.5 the miss is inside the band (CFI 1), for δ = 0.05 it is 3δ away (CFI 0.5).
    wide = line_template(spacing=(0.48 + 0.15) / 2).view(1, 1, 3, 2)
    scores = cfi(wide, valid, straight(1.0), template, R, deltas=(0.5, 0.1, 0.05))
    assert scores[0.5].item() == pytest.approx(1.0, abs=1e-5)
    assert scores[0.1].item() == pytest.approx(0.75, abs=1e-5)
    assert scores[0.05].item() == pytest.approx(0.5, abs=1e-5)
    # β weighs the two terms.
    only_gap = cfi(wide, valid, straight(1.0), template, R, deltas=(0.1,), beta=1.0)
    assert only_gap[0.1].item() == pytest.approx(0.5, abs=1e-5)


def test_in_open_space_the_nominal_formation_is_the_target():
    template = line_template()
    # Behind the corridor's entry (y < −2): no robot inside, the target is W* = 1.0.
    nominal = (template + torch.tensor([0.0, -3.0])).view(1, 1, 3, 2)
    valid = torch.ones(1, 1, dtype=torch.bool)
    assert cfi(nominal, valid, straight(1.0), template, R, (0.03,))[0.03].item() == pytest.approx(
        1.0, abs=1e-5
    )
    squeezed = (line_template(spacing=0.24) + torch.tensor([0.0, -3.0])).view(1, 1, 3, 2)
    assert cfi(squeezed, valid, straight(1.0), template, R, (0.03,))[0.03].item() == pytest.approx(
        0.5, abs=1e-5
    )


def test_the_free_width_is_the_narrowest_over_the_teams_extent():
    # Width 2.0 up to y = 0, then a step to 0.8: a team straddling y = 0 meets the 0.8.
    corridor = Corridor.from_centreline(
        torch.tensor([[0.0, -2.0], [0.0, 0.0], [0.0, 0.0], [0.0, 2.0]]),
        torch.tensor([2.0, 2.0, 0.8, 0.8]),
        world=(-3.0, 3.0, -4.0, 4.0),
    )
    rear = torch.tensor([[[0.0, -1.5], [0.0, -0.5]]])  # [1, n=2, 2], all in the wide part
    straddling = torch.tensor([[[0.0, -0.5], [0.0, 0.5]]])
    w, lateral = free_width(corridor, torch.stack([rear, straddling], 1))  # [1, 2, 2, 2]
    assert w[0].tolist() == pytest.approx([2.0, 0.8])
    assert lateral[0, 0].abs().tolist() == pytest.approx([1.0, 0.0])


def test_cfi_counts_only_the_episodes_steps_and_checks_its_inputs():
    template = line_template()
    good = line_template(spacing=0.24).view(1, 1, 3, 2)
    collapsed = torch.zeros(1, 1, 3, 2)
    position = torch.cat([good, collapsed], 1)
    first_only = torch.tensor([[True, False]])
    assert cfi(position, first_only, straight(1.0), template, R, (0.1,))[
        0.1
    ].item() == pytest.approx(1.0, abs=1e-5)
    both = torch.ones(1, 2, dtype=torch.bool)
    # The collapsed step: W = 0, 0.48 off the target (gap 0) and no shape (ε 0).
    assert cfi(position, both, straight(1.0), template, R, (0.1,))[0.1].item() == pytest.approx(
        0.5, abs=1e-5
    )
    with pytest.raises(ValueError, match="delta"):
        cfi(position, both, straight(1.0), template, R, (0.0,))
    with pytest.raises(ValueError, match="valid step"):
        cfi(position, torch.zeros(1, 2, dtype=torch.bool), straight(1.0), template, R)


# ------------------------------------------------------------------------------------------
# oscillation


def test_steady_motion_does_not_oscillate():
    dt, T = 0.05, 20
    t = torch.arange(T + 1, dtype=torch.float32) * dt
    path = torch.stack([torch.zeros_like(t), -1.0 + 0.5 * t], -1)  # 0.5 m/s along +y
    position = (path.view(1, T + 1, 1, 2) + line_template(2).view(1, 1, 2, 2)).contiguous()
    valid = torch.ones(1, T, dtype=torch.bool)
    out = oscillation(position, valid, torch.tensor([[T - 1, T - 1]]), straight(2.0), dt)
    assert out["osc_accel"].item() == pytest.approx(0.0, abs=1e-4)
    assert out["osc_reversals"].item() == 0.0
    assert out["path_efficiency"].item() == pytest.approx(1.0, abs=1e-5)


def test_a_zigzag_reverses_every_step():
    # Lateral velocity ±0.2 m/s alternating each step, 0.5 m/s forward: every step after the
    # first reverses (19 in 1 s), each change of velocity is 0.4 m/s in 0.05 s (8 m/s²), and
    # the path is √(0.01² + 0.025²) per step for 0.025 of progress.
    dt, T = 0.05, 20
    vx = torch.tensor([0.2 if k % 2 == 0 else -0.2 for k in range(T)])
    steps = torch.stack([vx * dt, torch.full((T,), 0.5 * dt)], -1)
    path = torch.cat([torch.tensor([[0.0, -1.0]]), torch.tensor([[0.0, -1.0]]) + steps.cumsum(0)])
    position = path.view(1, T + 1, 1, 2).contiguous()
    valid = torch.ones(1, T, dtype=torch.bool)
    out = oscillation(position, valid, torch.tensor([[T - 1]]), straight(2.0), dt)
    assert out["osc_accel"].item() == pytest.approx(8.0, rel=1e-4)
    assert out["osc_reversals"].item() == pytest.approx(19 / (T * dt), rel=1e-6)
    straight_line = (path[-1] - path[0]).norm().item()
    assert out["path_efficiency"].item() == pytest.approx(
        straight_line / (T * math.hypot(0.01, 0.025)), rel=1e-4
    )
    # Below the deadband sideways motion has no sign; a robot that never arrives has no
    # path efficiency.
    slow = oscillation(position, valid, torch.tensor([[-1]]), straight(2.0), dt, deadband=0.3)
    assert slow["osc_reversals"].item() == 0.0 and math.isnan(slow["path_efficiency"].item())


# ------------------------------------------------------------------------------------------
# confidence intervals


def test_bootstrap_intervals():
    constant = torch.full((3, 50), 0.7)
    mean, (lo, hi) = bootstrap_ci(constant)
    assert mean == pytest.approx(0.7) and lo == pytest.approx(0.7) and hi == pytest.approx(0.7)
    g = torch.Generator().manual_seed(0)
    same = torch.rand(1, 300, generator=g).expand(3, 300)
    apart = same + torch.tensor([[-0.2], [0.0], [0.2]])
    mean, (lo, hi) = bootstrap_ci(apart)
    assert lo < mean < hi
    # Seeds that disagree widen the interval beyond the episodes' spread.
    _, (lo1, hi1) = bootstrap_ci(same)
    assert hi - lo > 3 * (hi1 - lo1)
    # Reproducible, and NaN scores are left out.
    assert bootstrap_ci(apart) == bootstrap_ci(apart)
    with_nan = torch.tensor([[1.0, float("nan"), 1.0]])
    assert bootstrap_ci(with_nan)[0] == 1.0
    assert math.isnan(bootstrap_ci(torch.full((2, 3), float("nan")))[0])
    with pytest.raises(ValueError, match="seeds, episodes"):
        bootstrap_ci(torch.ones(4))


# ------------------------------------------------------------------------------------------
# whole episodes


def lf_env(formation="wedge", n=5, corridor="narrowing", num_envs=6, seed=11):
    # Without the braking layer, as L&F is evaluated (lf_method).
    overrides = [f"formation={formation}", f"n_robots={n}", "env.safety=none"]
    return make_env(validate(compose_config(overrides)), num_envs, seed, corridor=corridor)


def test_collected_episodes_agree_with_the_training_metrics():
    env = lf_env()
    policy = ScriptedPolicy(env, LeaderFollower())
    episodes = collect_episodes(env, policy, seed=5)
    scores = episode_scores(episodes)
    # The same episodes through env.rollout and the metrics used in training.
    env.set_seed(5)
    rollout = env.rollout(env.sim.cfg.max_steps, policy, break_when_any_done=False)
    offsets = formation_offsets("wedge", 5)
    reference = episode_metrics(rollout, torch.cdist(offsets, offsets))
    assert scores["sr"].mean().item() == pytest.approx(reference["sr"])
    assert scores["team_sr"].mean().item() == pytest.approx(reference["team_success"])
    assert scores["formation_error"].mean().item() == pytest.approx(
        reference["formation_error"], rel=0.05
    )
    assert episodes.steps.float().mean().item() == pytest.approx(reference["episode_steps"])
    assert set(scores) >= {"cfi/0.5", "cfi/0.03", "osc_accel", "osc_reversals", "path_efficiency"}
    for value in scores.values():
        assert value.shape == (6,)
    # Arrivals precede the end of each episode; successes arrived.
    assert (episodes.arrived_at < episodes.steps.unsqueeze(-1)).all()
    assert (episodes.arrived_at[episodes.success] >= 0).all()


def test_collected_episodes_keep_each_robots_collision_events():
    # A circle of 7 that runs to its centre, then sideways: robots bump into each other, and
    # then into the walls.
    overrides = ["formation=circle", "n_robots=7", "env.max_steps=120", "env.safety=none"]
    config = validate(compose_config(overrides))
    env = make_env(config, 4, 11, corridor="narrowing")

    def policy(td):
        p = td.get(("agents", "position"))
        inward = p.mean(-2, keepdim=True) - p
        sideways = torch.tensor([1.0, 0.0]).expand_as(p)
        late = (env.sim.steps > 20).view(-1, 1, 1)
        return td.set(env.action_key, torch.where(late, sideways, inward.clamp(-1, 1) * 5))

    episodes = collect_episodes(env, policy, seed=3)
    env.set_seed(3)
    rollout = env.rollout(120, policy, break_when_any_done=False)
    done = rollout.get(("next", "done")).reshape(4, -1)
    first_episode = (done.long().cumsum(-1) - done.long()) == 0  # [E, T]
    for key, hit in (("robot", episodes.robot_hit), ("wall", episodes.wall_hit)):
        flags = rollout.get(("next", "agents", "info", f"{key}_collision_event")).squeeze(-1)
        assert hit.any(), key
        assert torch.equal(hit, (flags & first_episode.unsqueeze(-1)).any(1)), key
    # Success is an arrival without a collision event of either kind.
    clean = (episodes.arrived_at >= 0) & ~(episodes.robot_hit | episodes.wall_hit)
    assert torch.equal(episodes.success, clean)


def test_every_method_meets_the_same_episodes():
    assert episode_seed("test", 0, "random", 5) == episode_seed("test", 0, "random", 5)
    assert episode_seed("test", 0, "random", 5) != episode_seed("test", 0, "random", 7)
    assert episode_seed("test", 0, "random", 5) != episode_seed("test", 0, "narrowing", 5)
    assert episode_seed("test", 0, "random", 5) != episode_seed("validation", 0, "random", 5)
    afor = load_method([POLICY])
    lf = lf_method("wedge", 5)
    _, a = evaluate_method(afor, "wedge", "random", 5, episodes=3)
    _, b = evaluate_method(lf, "wedge", "random", 5, episodes=3)
    assert torch.equal(a.corridor.walls, b.corridor.walls) and torch.equal(
        a.position[:, 0], b.position[:, 0]
    )


# ------------------------------------------------------------------------------------------
# DGNN's decentralisation


@pytest.mark.parametrize("aggregation", ["dgnn", "afor_mean", "afor"])
def test_a_robots_action_depends_only_on_teammates_within_the_radius(aggregation):
    n, obs = 4, 6
    specs = Composite(
        agents=Composite(
            observation=Unbounded((n, obs)),
            position=Unbounded((n, 2)),
            action=Bounded(-1.0, 1.0, (n, 2)),
            shape=(n,),
        )
    )
    torch.manual_seed(0)
    actor, _ = make_afor_actor_critic(
        specs,
        comm_radius=1.0,
        aggregation=aggregation,
        encoder_cells=(16, 16),
        latent_dim=8,
        head_cells=8,
    )
    position = torch.tensor([[0.0, 0.0], [0.6, 0.0], [5.0, 0.0], [5.5, 0.0]])
    observation = torch.randn(n, obs)

    def loc(position, observation):
        td = TensorDict(
            {
                "agents": TensorDict(
                    {"observation": observation, "position": position}, batch_size=(n,)
                )
            }
        )
        return actor.module[0](td)["agents", "loc"]

    base = loc(position, observation)
    # Robot 2 is 4.4 m from robots 0 and 1: its state and motion (staying out of range) do not
    # change theirs; robot 3, its neighbour, does react.
    moved_obs, moved_pos = observation.clone(), position.clone()
    moved_obs[2] += 5.0
    moved_pos[2] = torch.tensor([6.0, 0.3])
    changed = loc(moved_pos, moved_obs)
    assert torch.allclose(changed[:2], base[:2], atol=1e-6)
    assert not torch.allclose(changed[3], base[3])
    # A neighbour within the radius does matter.
    near = observation.clone()
    near[1] += 5.0
    assert not torch.allclose(loc(position, near)[0], base[0])


# ------------------------------------------------------------------------------------------
# python -m afor_trl.evaluate


def test_evaluate_writes_a_row_of_the_schema_and_its_figures(tmp_path):
    cfg = EvaluateConfig(checkpoint=str(POLICY), corridor="narrowing", n_robots=5, episodes=4)
    row = evaluate_run(cfg, tmp_path)
    assert ROW_KEYS <= row.keys()
    assert (row["method"], row["formation"], row["corridor"], row["n_robots"]) == (
        "afor",
        "wedge",
        "narrowing",
        5,
    )
    assert row["train_seeds"] == [0] and row["episodes"] == 4
    assert set(row["cfi"]) == {"0.5", "0.3", "0.1", "0.03"} and 0 <= row["cfi"]["0.5"] <= 100
    assert row["sr_ci"][0] <= row["sr"] <= row["sr_ci"][1]
    assert json.loads((tmp_path / "metrics.json").read_text()) == row
    for name in ("metrics.md", "trajectories.png", "episode.gif"):
        assert (tmp_path / name).stat().st_size > 0


def test_evaluate_lf_on_a_corridor_file(tmp_path):
    corridor = tmp_path / "mine.yaml"
    corridor.write_text(
        "centreline: [[0, -2], [0, -0.5], [0.3, 0.5], [0, 2]]\nwidths: [2.0, 1.1, 1.1, 2.0]\n"
    )
    assert load_corridor_file(corridor).centreline.shape == (1, 4, 2)
    cfg = EvaluateConfig(
        algo="lf", formation="line", corridor=str(corridor), n_robots=3, episodes=3, plots=False
    )
    row = evaluate_run(cfg, tmp_path / "out")
    assert row["method"] == "lf" and row["train_seeds"] == [] and row["formation"] == "line"


def test_evaluate_greedy_with_and_without_the_braking_layer(tmp_path):
    """The greedy reference (every robot straight to its waypoint) collides on the bridge
    without the layer and much less with it; the row says which."""
    rows = {}
    for safety in ("none", "brake"):
        cfg = EvaluateConfig(
            algo="greedy", corridor="bridge", n_robots=5, episodes=4, safety=safety, plots=False
        )
        rows[safety] = evaluate_run(cfg, tmp_path / safety)
        assert rows[safety]["method"] == "greedy" and rows[safety]["safety"] == safety
    assert rows["none"]["sr"] < 50 < rows["brake"]["sr"]
    with pytest.raises(ValueError, match="safety must be"):
        EvaluateConfig(algo="greedy", safety="airbag")


def test_evaluate_refuses_bad_requests_before_any_rollout(tmp_path):
    with pytest.raises(ValueError, match="takes no checkpoint"):
        EvaluateConfig(algo="lf", checkpoint=str(POLICY))
    with pytest.raises(ValueError, match="takes no checkpoint"):
        EvaluateConfig(algo="greedy", checkpoint=str(POLICY))
    with pytest.raises(ValueError, match="give checkpoint"):
        EvaluateConfig()
    with pytest.raises(ValueError, match="no such file"):
        EvaluateConfig(checkpoint=str(tmp_path / "absent.pt"))
    with pytest.raises(ValueError, match="corridor must be"):
        EvaluateConfig(algo="lf", corridor="nowhere")
    with pytest.raises(ValueError, match="deltas"):
        EvaluateConfig(algo="lf", deltas=[0.5, -0.1])
    with pytest.raises(ValueError, match="episodes"):
        EvaluateConfig(algo="lf", episodes=0)
    # Not a policy; two files of one seed; files of different setups.
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(ConfigError, match="not a readable checkpoint"):
        load_method([junk])
    with pytest.raises(ConfigError, match="repeat a training seed"):
        load_method([POLICY, POLICY])
    with pytest.raises(ConfigError, match="different setups"):
        load_method([POLICY, REPO / "checkpoints" / "no_layer" / "afor_line_n3-5-7-9_random_s1.pt"])
    with pytest.raises(ConfigError, match="are afor.s policies"):
        evaluate_run(EvaluateConfig(checkpoint=str(POLICY), algo="bl"), tmp_path)
    # A corridor the team cannot be set up in, and corridor files that are not corridors.
    thin = tmp_path / "thin.yaml"
    thin.write_text("centreline: [[0, -2], [0, 2]]\nwidths: 0.2\n")
    with pytest.raises(ConfigError, match="cannot set up"):
        evaluate_run(
            EvaluateConfig(algo="lf", corridor=str(thin), episodes=2, plots=False), tmp_path
        )
    bad = tmp_path / "bad.yaml"
    bad.write_text("centreline: [[0, -2], [0, 2]]\n")
    with pytest.raises(FileSpecError, match="needs the keys"):
        load_corridor_file(bad)
    bad.write_text("centreline: [[0, -2], [0, 2]]\nwidths: [1, 2, 3]\n")
    with pytest.raises(FileSpecError, match="widths"):
        load_corridor_file(bad)


def cli(module: str, cwd: Path, *overrides: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-m", module, *overrides],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_evaluate_cli(tmp_path):
    done = cli(
        "afor_trl.evaluate",
        tmp_path,
        "algo=lf",
        "episodes=3",
        "plots=false",
        f"out={tmp_path / 'e'}",
    )
    assert done.returncode == 0, done.stderr[-3000:]
    row = json.loads((tmp_path / "e" / "metrics.json").read_text())
    assert row["corridor"] == "narrowing" and row["n_robots"] == 5 and row["episodes"] == 3
    bad = cli(
        "afor_trl.evaluate",
        tmp_path,
        f"checkpoint={tmp_path / 'nothing.pt'}",
        f"out={tmp_path / 'f'}",
    )
    assert bad.returncode == 2 and "no such file" in bad.stdout + bad.stderr
    assert "Traceback" not in bad.stderr


# ------------------------------------------------------------------------------------------
# python -m afor_trl.experiments


def test_experiments_from_checkpoints_report_what_is_missing(tmp_path):
    folder = tmp_path / "ck"
    folder.mkdir()
    shutil.copy(POLICY, folder)
    cfg = ExperimentsConfig(
        checkpoints=str(folder),
        train_seeds=[0, 1],
        methods=["afor", "bl", "lf"],
        formations=["wedge"],
        corridors=["narrowing"],
        episodes=3,
    )
    rows = experiments_run(cfg, tmp_path / "out")
    assert [(r["method"], r["train_seeds"]) for r in rows] == [("afor", [0]), ("lf", [])]
    assert all(ROW_KEYS <= r.keys() for r in rows)
    assert json.loads((tmp_path / "out" / "table1.json").read_text()) == rows
    text = (tmp_path / "out" / "table1.md").read_text()
    assert (
        "**Missing policies** (not evaluated): afor wedge seed 1; bl wedge seed 0; bl wedge seed 1"
        in text
    )
    assert "91.4/91.8/90.4/88.0" in text  # the paper's numbers beside ours
    assert (tmp_path / "out" / "table1_trajectories_wedge.png").is_file()
    with pytest.raises(ValueError, match="experiment must be"):
        ExperimentsConfig(experiment="table2")


def test_experiments_train_what_is_missing(tmp_path):
    cfg = ExperimentsConfig(
        experiment="team_sizes",
        source="train",
        checkpoints=str(tmp_path / "none"),
        train_seeds=[3],
        sizes=[3, 4],
        corridors=["narrowing"],
        episodes=2,
        train_overrides=[
            "train=smoke",
            "env.max_steps=30",
            "n_robots=[3,4]",
            "train.test_episodes=2",
        ],
    )
    rows = experiments_run(cfg, tmp_path / "out")
    assert [(r["method"], r["n_robots"], r["train_seeds"]) for r in rows] == [
        ("afor", 3, [3]),
        ("afor", 4, [3]),
    ]
    assert (tmp_path / "out" / "checkpoints" / "afor_wedge_n3-4_random_s3.pt").is_file()
    manifest = json.loads((tmp_path / "out" / "checkpoints" / "manifest.json").read_text())
    assert [(e["file"], e["method"], e["seed"], e["frames"]) for e in manifest] == [
        ("afor_wedge_n3-4_random_s3.pt", "afor", 3, 800)
    ]
    assert manifest[0]["command"].startswith(
        "python -m afor_trl.train algo=afor formation=wedge seed=3"
    )
    assert manifest[0]["code_version"] and manifest[0]["config"]["seed"] == 3
    assert manifest[0]["config"]["env"]["safety"] == "none"  # the paper's setting, as for L&F
    assert manifest[0]["config"]["env"]["eval_safety"] is None  # selected and tested so too
    assert (tmp_path / "out" / "team_sizes.png").is_file()
    assert "CFI δ=0.5" in (tmp_path / "out" / "team_sizes.md").read_text()


def test_claims_need_intervals_that_do_not_overlap():
    def row(method, cfi, accel):
        return {
            "method": method,
            "formation": "wedge",
            "corridor": "narrowing",
            "n_robots": 5,
            "sr": 100.0,
            "cfi_ci": {"0.5": cfi},
            "osc_accel_ci": accel,
        }

    text = " ".join(
        claims([row("afor", [90, 92], [0.1, 0.2]), row("bl", [80, 85], [0.3, 0.4])], [0.5])
    )
    assert (
        "CFI above bl at every δ: **holds**" in text
        and "less acceleration than BL: **holds**" in text
    )
    text = " ".join(
        claims([row("afor", [84, 92], [0.1, 0.35]), row("bl", [80, 85], [0.3, 0.4])], [0.5])
    )
    assert "**does not hold**" in text and "**not shown** (intervals overlap)" in text


def test_summarise_reports_percent_and_each_seed():
    scores = [
        {
            k: torch.full((4,), v)
            for k, v in {
                "sr": 0.5,
                "team_sr": 0.0,
                "cfi/0.5": 0.8,
                "osc_accel": 0.2,
                "osc_reversals": 0.1,
                "path_efficiency": 0.9,
                "formation_error": 0.05,
            }.items()
        }
        for _ in range(2)
    ]
    method = lf_method("wedge", 5)
    method.seeds = [0, 1]
    row = summarise(method, "wedge", "narrowing", 5, scores, [0.5])
    assert row["sr"] == pytest.approx(50.0) and row["cfi"]["0.5"] == pytest.approx(80.0)
    assert row["per_seed"]["sr"] == [0.5, 0.5] and row["train_seeds"] == [0, 1]


# ------------------------------------------------------------------------------------------
# robustness perturbations


def test_perturbations_act_on_what_the_policy_sees_and_does():
    from afor_trl.evaluate import Perturbation, PerturbedPolicy

    method = load_method([POLICY])
    env = make_env(method.config, 3, 7, n_robots=5, corridor="narrowing")
    actor = method.actors[0]
    td = env.reset()
    true_obs = td["agents", "observation"].clone()
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        clean = actor(td.clone())["agents", "action"]
        noisy = PerturbedPolicy(actor, env, Perturbation(obs_noise=0.1, seed=3))(td.clone())
        again = PerturbedPolicy(actor, env, Perturbation(obs_noise=0.1, seed=3))(td.clone())
        shaken = PerturbedPolicy(actor, env, Perturbation(action_noise=0.2))(td.clone())
        assert torch.equal(td["agents", "observation"], true_obs)  # the env's data untouched
        assert not torch.allclose(noisy["agents", "action"], clean)
        assert torch.equal(noisy["agents", "action"], again["agents", "action"])  # seeded
        assert (shaken["agents", "action"] - clean).std().item() == pytest.approx(0.2, rel=0.5)
        stall = PerturbedPolicy(actor, env, Perturbation(stall_robot=2, stall_step=0))(td.clone())
        assert (stall["agents", "action"][:, 2] == 0).all()
        assert torch.equal(stall["agents", "action"][:, [0, 1, 3, 4]], clean[:, [0, 1, 3, 4]])
    with pytest.raises(ConfigError, match="team has 5 robots"):
        PerturbedPolicy(actor, env, Perturbation(stall_robot=5))
    with pytest.raises(ValueError, match="obs_noise must be"):
        Perturbation(obs_noise=-1.0)
    with pytest.raises(ValueError, match="action_noise must be"):
        EvaluateConfig(algo="lf", action_noise=float("nan"))


def test_a_stalled_robot_fails_and_the_row_says_what_was_perturbed(tmp_path):
    cfg = EvaluateConfig(
        algo="lf", corridor="bridge", episodes=3, stall_robot=1, stall_step=0, plots=False
    )
    row = evaluate_run(cfg, tmp_path)
    assert row["perturbation"] == "robot 1 stops at step 0"
    assert row["sr"] <= 100 * 4 / 5 + 1e-6 and row["team_sr"] == 0.0
