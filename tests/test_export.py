"""Policy export (``afor_trl.export``): the artefacts act as the TensorDict policy does, loaded
in a process where ``afor_trl``, ``envs``, ``tensordict`` and ``torchrl`` cannot be imported."""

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
from afor_trl.export import export_policy
from afor_trl.modules import make_afor_actor_critic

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
    assert description["files"] == {"pt2": "policy.pt2", "onnx": "policy.onnx"}
    check = description["check"]["max_abs_diff"]
    assert (
        set(check) == {"3", "5", "7", "9"} and max(max(d.values()) for d in check.values()) < 1e-4
    )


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
