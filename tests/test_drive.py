"""Differential drive (``envs.drive``) and differential-drive robots in the simulator."""

from __future__ import annotations

import math

import pytest
import torch

from afor_trl.evaluate import EvaluateConfig
from afor_trl.evaluate import run as evaluate_run
from envs import CorridorFormationSim
from envs.drive import HUSKY, DifferentialDrive
from envs.heuristics import LeaderFollower

K = HUSKY.heading_gain


def test_the_command_becomes_forward_speed_and_yaw_rate():
    heading = torch.zeros(4)  # facing +x
    command = torch.tensor([[0.8, 0.0], [0.0, 0.5], [-0.6, 0.0], [0.3, 0.3]])
    v, omega = HUSKY.to_unicycle(command, heading)
    assert v.tolist() == pytest.approx([0.8, 0.0, -0.6, 0.3])  # the projection on the heading
    # Ahead: no turn; sideways: turn in place towards it; behind: backwards, no turn; 45°.
    assert omega.tolist() == pytest.approx([0.0, K * math.pi / 2, 0.0, K * math.pi / 4])
    forward_only = DifferentialDrive(reverse=False)
    v, omega = forward_only.to_unicycle(torch.tensor([[-0.6, 0.1]]), torch.zeros(1))
    assert v.item() == 0.0 and omega.item() == pytest.approx(
        K * math.atan2(0.1, -0.6)
    )  # turns first


def test_wheel_speeds_of_a_husky_and_their_limit():
    left, right = HUSKY.to_wheels(torch.tensor(0.5), torch.tensor(1.0))
    # (v ∓ ω·b/2) / r with b = 0.555 m, r = 0.165 m.
    assert left.item() == pytest.approx((0.5 - 0.2775) / 0.165)
    assert right.item() == pytest.approx((0.5 + 0.2775) / 0.165)
    assert HUSKY.from_wheels(left, right) == pytest.approx((0.5, 1.0))
    assert HUSKY.speed_max == pytest.approx(1.0)
    # Too fast for the wheels: both scaled by one factor, the curvature ω/v kept.
    left, right = HUSKY.to_wheels(torch.tensor(1.0), torch.tensor(3.0))
    assert max(abs(left.item()), abs(right.item())) == pytest.approx(HUSKY.wheel_speed_max)
    v, omega = HUSKY.from_wheels(left, right)
    assert (omega / v).item() == pytest.approx(3.0) and v.item() < 1.0
    with pytest.raises(ValueError, match="track must be a positive number"):
        DifferentialDrive(track=0.0)


def test_differential_robots_move_only_along_their_heading():
    sim = CorridorFormationSim(
        num_envs=3, n_robots=4, formation="line", corridor="bridge", seed=0, drive="differential"
    )
    sim.reset()
    # They start facing along the corridor (+y for bridge).
    assert torch.allclose(sim.heading, torch.full((3, 4), math.pi / 2), atol=1e-5)
    sideways = torch.tensor([1.0, 0.0]).expand(3, 4, 2).contiguous()
    before = sim.pos.clone()
    sim.step(sideways)
    # A sideways command turns them in place first: no sideways motion.
    assert (sim.pos - before)[..., 0].abs().max() < 1e-3
    assert (sim.heading < math.pi / 2 - 0.1).all()
    lf = LeaderFollower()
    for _ in range(120):
        heading = sim.heading.clone()
        sim.step(lf(sim))
        v = sim.vel
        mid = heading + 0.5 * (sim.heading - heading)
        lateral = -torch.sin(mid) * v[..., 0] + torch.cos(mid) * v[..., 1]
        assert lateral.abs().max() < 1e-4  # no slip
    assert "_theta" in sim.state_dict()["robots"]
    holonomic = CorridorFormationSim(num_envs=1, n_robots=3, corridor="bridge", seed=0)
    assert "_theta" not in holonomic.state_dict()["robots"]


def test_drive_options_are_validated():
    with pytest.raises(ValueError, match="drive must be"):
        CorridorFormationSim(num_envs=1, n_robots=3, drive="tracked")
    with pytest.raises(ValueError, match="unknown"):
        CorridorFormationSim(
            num_envs=1, n_robots=3, drive="differential", differential={"wheels": 4}
        )


def test_a_holonomic_policy_evaluated_on_differential_robots(tmp_path):
    cfg = EvaluateConfig(
        algo="lf", corridor="bridge", drive="differential", episodes=3, plots=False
    )
    row = evaluate_run(cfg, tmp_path)
    assert row["drive"] == "differential" and row["episodes"] == 3
    with pytest.raises(ValueError, match="drive must be"):
        EvaluateConfig(algo="lf", drive="tank")


def test_training_configs_take_drive_options():
    from afor_trl.config import ConfigError, compose_config, validate

    config = validate(compose_config(["env.drive=differential", "+env.differential.track=0.4"]))
    assert config.env.options()["differential"] == {"track": 0.4}
    with pytest.raises(ConfigError, match="unknown"):
        validate(compose_config(["env.drive=differential", "+env.differential.wheels=3"]))
