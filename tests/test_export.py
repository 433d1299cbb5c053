"""Policy export (``afor_trl.export``): the artefacts act as the TensorDict policy does, and the
exported braking layer as the simulator's, loaded in a process where ``afor_trl``, ``envs``,
``tensordict`` and ``torchrl`` cannot be imported."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from afor_trl.checkpoint import load_policy, save_checkpoint
from afor_trl.config import config_with_overrides, validate
from afor_trl.evaluation import make_env, split_seed
from afor_trl.export import ExportedBrakingLayer, export_policy
from afor_trl.modules import make_afor_actor_critic
from envs import CorridorFormationSim

REPO = Path(__file__).resolve().parent.parent
POLICY = REPO / "checkpoints" / "no_layer" / "afor_circle_n3-5-7-9_random_s1.pt"

# Run in a fresh interpreter: the packages of this project cannot be imported there.
LOADER = """
import sys
class Blocked:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("afor_trl", "envs", "tensordict", "torchrl"):
            raise ImportError(f"{name} is not available on the robot")
sys.meta_path.insert(0, Blocked())
import numpy as np, onnxruntime, torch
folder = sys.argv[1]
inputs = np.load(folder + "/inputs.npz")
session = onnxruntime.InferenceSession(folder + "/policy.onnx")
program = torch.export.load(folder + "/policy.pt2").module()
out = {}
for n in (3, 7):
    obs, pos = inputs[f"observation_{n}"], inputs[f"position_{n}"]
    out[f"onnx_{n}"] = session.run(None, {"observation": obs, "position": pos})[0]
    with torch.no_grad():
        out[f"pt2_{n}"] = program(torch.from_numpy(obs), torch.from_numpy(pos)).numpy()
braking = onnxruntime.InferenceSession(folder + "/braking.onnx")
braking_pt2 = torch.export.load(folder + "/braking.pt2").module()
names = ("action", "position", "velocity", "wall_points")
for n in (3, 7):
    feed = {k: inputs[f"braking_{k}_{n}"] for k in names}
    out[f"braking_onnx_{n}"] = braking.run(None, feed)[0]
    with torch.no_grad():
        out[f"braking_pt2_{n}"] = braking_pt2(*(torch.from_numpy(feed[k]) for k in names)).numpy()
try:
    import afor_trl  # noqa: F401
    out["leak"] = np.ones(1)
except ImportError:
    pass
np.savez(folder + "/outputs.npz", **out)
"""


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    folder = tmp_path_factory.mktemp("export")
    # The shipped policy (trained without the braking layer), as selected with it: the
    # export describes the layer the policy is executed with (env.eval_safety).
    state = load_policy(POLICY)
    state["config"]["env"]["eval_safety"] = "brake"
    save_checkpoint(state, folder / "policy_in.pt")
    description = export_policy(folder / "policy_in.pt", folder, episodes=1)
    return folder, description


def _braking_states(n: int, steps: int = 40, num_envs: int = 8):
    """States of a sim with the braking layer driven into walls and teammates: the inputs of
    the exported layer (batch first, wall points: the nearest point of each segment) and the
    simulator's capped commands."""
    sim = CorridorFormationSim(num_envs, n, "circle", "curved", seed=n, safety="brake")
    gen = torch.Generator().manual_seed(n)
    inputs = {k: [] for k in ("action", "position", "velocity", "wall_points")}
    want = []
    for _ in range(steps):
        action = (torch.rand(num_envs, n, 2, generator=gen) * 2 - 1) * 1.2
        p, v = sim._p, sim._v
        inputs["action"].append(action)
        inputs["position"].append(sim.pos.clone())
        inputs["velocity"].append(sim.vel.clone())
        inputs["wall_points"].append((sim._walls.vectors(p) + p.unsqueeze(1)).permute(3, 2, 1, 0))
        want.append(sim._brake(sim._command(action), p, v, sim._walls).permute(2, 1, 0))
        sim.step(action)
    return {k: torch.cat(x).contiguous() for k, x in inputs.items()}, torch.cat(want)


def test_the_exported_policy_acts_as_the_tensordict_policy_without_this_package(exported):
    folder, _ = exported
    state = load_policy(POLICY)
    config = validate(config_with_overrides(state["config"]))
    inputs, expected = {}, {}
    for n in (3, 7):
        env = make_env(config, 6, split_seed("test", 0, 5), n_robots=n, corridor="curved")
        actor, _ = make_afor_actor_critic(env, **dataclasses.asdict(config.model))
        actor.load_state_dict(state["actor"])
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            rollout = env.rollout(30, actor, break_when_any_done=False)
        agents = rollout["agents"]
        inputs[f"observation_{n}"] = (
            agents["observation"].reshape(-1, n, agents["observation"].shape[-1]).numpy()
        )
        inputs[f"position_{n}"] = agents["position"].reshape(-1, n, 2).numpy()
        expected[n] = agents["action"].reshape(-1, n, 2).numpy()
        braking_inputs, expected[f"braking_{n}"] = _braking_states(n)
        inputs |= {f"braking_{k}_{n}": x.numpy() for k, x in braking_inputs.items()}
    np.savez(folder / "inputs.npz", **inputs)
    done = subprocess.run(
        [sys.executable, "-c", LOADER, str(folder)],
        cwd=folder,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    out = np.load(folder / "outputs.npz")
    assert "leak" not in out  # afor_trl really was out of reach
    for n in (3, 7):
        np.testing.assert_allclose(out[f"onnx_{n}"], expected[n], atol=1e-5)
        np.testing.assert_allclose(out[f"pt2_{n}"], expected[n], atol=1e-5)
        want = expected[f"braking_{n}"].numpy()
        capped = np.abs(want - inputs[f"braking_action_{n}"]).max(-1) > 1e-3
        assert capped.mean() > 0.2  # the layer binds in these states
        for program in ("onnx", "pt2"):
            np.testing.assert_allclose(out[f"braking_{program}_{n}"], want, atol=1e-5)


def test_the_exported_braking_layer_is_the_simulators_and_per_robot():
    inputs, want = _braking_states(5, steps=30)
    sim = CorridorFormationSim(1, 5, "circle", "curved", safety="brake").cfg
    layer = ExportedBrakingLayer(sim.radius, sim.safety_margin, sim.a_max, sim.dt, sim.v_max)
    names = ("action", "position", "velocity", "wall_points")
    got = layer(*(inputs[k] for k in names))
    torch.testing.assert_close(got, want, atol=1e-5, rtol=0)
    # Far wall points (padding) change nothing; a robot's command does not depend on the
    # other robots' actions or wall points.
    far = torch.full_like(inputs["wall_points"][:, :, :7], 1e4)
    padded = dict(inputs, wall_points=torch.cat([inputs["wall_points"], far], dim=2))
    torch.testing.assert_close(layer(*(padded[k] for k in names)), got, atol=0, rtol=0)
    other = dict(inputs, action=inputs["action"].clone(), wall_points=padded["wall_points"])
    other["action"][:, 1:] = 0.3
    other["wall_points"] = other["wall_points"].clone()
    other["wall_points"][:, 1:] = 1e4
    torch.testing.assert_close(layer(*(other[k] for k in names))[:, 0], got[:, 0], atol=0, rtol=0)


def test_the_description_says_what_goes_in_and_out(exported):
    folder, description = exported
    assert json.loads((folder / "policy.json").read_text()) == json.loads(json.dumps(description))
    inputs = description["interface"]["inputs"]
    features = inputs["observation"]["features"]
    assert sum(f["size"] for f in features) == inputs["observation"]["shape"][-1]
    assert [f["name"] for f in features][:2] == ["goal_relative", "velocity"]
    assert all(f["units"] and f["frame"] and f["meaning"] for f in features)
    assert description["interface"]["outputs"]["action"]["units"] == "m/s"
    assert description["comm_radius_m"] == 2.0 and description["control_period_s"] == 0.05
    assert description["limits"]["v_max"] == 1.0
    assert description["limits"]["safety"] == "brake"  # trained without, executed with it
    assert set(description["formation"]["circle"]) == {"3", "5", "7", "9"}
    assert description["files"] == {
        "pt2": "policy.pt2",
        "onnx": "policy.onnx",
        "braking_pt2": "braking.pt2",
        "braking_onnx": "braking.onnx",
    }
    check = description["check"]["max_abs_diff"]
    assert (
        set(check) == {"3", "5", "7", "9"} and max(max(d.values()) for d in check.values()) < 1e-4
    )
    braking = description["check"]["braking"]
    assert set(braking["max_abs_diff"]) == {"3", "5", "7", "9"}
    assert max(max(d.values()) for d in braking["max_abs_diff"].values()) < 1e-5
    assert 0 < braking["robot_commands_capped"] < braking["robot_commands"]
    assert list(description["interface"]["braking"]["inputs"]) == [
        "action",
        "position",
        "velocity",
        "wall_points",
    ]


def test_the_export_command_refuses_what_it_cannot_export(tmp_path):
    missing = subprocess.run(
        [sys.executable, "-m", "afor_trl.export", str(tmp_path / "none.pt")],
        capture_output=True,
        text=True,
    )
    assert missing.returncode == 2 and "no such checkpoint" in missing.stderr
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"junk")
    bad = subprocess.run(
        [sys.executable, "-m", "afor_trl.export", str(junk)], capture_output=True, text=True
    )
    assert (
        bad.returncode == 2
        and "not a readable checkpoint" in bad.stderr
        and "Traceback" not in bad.stderr
    )
