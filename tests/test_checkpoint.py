"""Tests for training checkpoints (``afor_trl.checkpoint``): simulator state, files, checks."""

from __future__ import annotations

import pickle

import pytest
import torch

import afor_trl.checkpoint
from afor_trl.checkpoint import (
    FORMAT_VERSION,
    check_compatible,
    load_checkpoint,
    save_checkpoint,
)
from afor_trl.config import ConfigError
from envs import CorridorFormationSim

B, N = 4, 3


def run(sim: CorridorFormationSim, actions: torch.Tensor) -> list[torch.Tensor]:
    """Steps ``sim`` through ``actions`` ``[T, B, n, 2]``, resetting ended sub-envs as a
    collector does; returns what a policy and the rewards would see at each step."""
    seen = []
    for action in actions:
        reward, terminated, truncated = sim.step(action)
        seen += [sim.observation().clone(), reward.clone()]
        sim.reset(terminated | truncated)
        seen.append(sim.observation().clone())
    return seen


@pytest.mark.parametrize("corridor", ["narrowing", "random"])
def test_simulator_state_restores_the_middle_of_episodes(corridor):
    # Random corridors are redrawn (in place) at each reset, from the sim's generator.
    sim = CorridorFormationSim(B, N, "wedge", corridor, seed=3, max_steps=7)
    g = torch.Generator().manual_seed(0)
    actions = torch.rand(40, B, N, 2, generator=g) * 2 - 1
    run(sim, actions[:10])
    state = sim.state_dict()
    expected = run(sim, actions[10:])

    fresh = CorridorFormationSim(B, N, "wedge", corridor, seed=99, max_steps=7)
    fresh.load_state_dict(state)
    assert all(torch.equal(a, b) for a, b in zip(run(fresh, actions[10:]), expected, strict=True))
    # The saved state is a copy: running on did not change it.
    again = CorridorFormationSim(B, N, "wedge", corridor, seed=99, max_steps=7)
    again.load_state_dict(state)
    assert all(torch.equal(a, b) for a, b in zip(run(again, actions[10:]), expected, strict=True))


def test_simulator_state_of_another_simulator_is_refused():
    state = CorridorFormationSim(B, N + 1, seed=0).state_dict()
    sim = CorridorFormationSim(B, N, seed=0)
    before = sim.pos.clone()
    with pytest.raises(ValueError, match="robots._p does not fit"):
        sim.load_state_dict(state)
    assert torch.equal(sim.pos, before)  # refused before anything was changed


def test_save_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint({"format_version": FORMAT_VERSION, "iteration": 1}, path)

    def crash(obj, f, *args, **kwargs):
        with open(f, "wb") as file:
            file.write(b"half a checkp")
        raise OSError("disk full")

    monkeypatch.setattr(afor_trl.checkpoint.torch, "save", crash)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint({"format_version": FORMAT_VERSION, "iteration": 2}, path)
    assert load_checkpoint(path, "cpu")["iteration"] == 1


class NotPlainData:
    """An object a weights-only load must refuse (unpickling it could run its code)."""


def refusal(path, key: str | None = None, policy: bool = False) -> str:
    """The one-line message with which ``path`` is refused."""
    load = afor_trl.checkpoint.load_policy if policy else load_checkpoint
    with pytest.raises(ConfigError) as info:
        load(path, "cpu") if key is None else load(path, "cpu", key=key)
    message = str(info.value)
    assert "\n" not in message and "weights_only" not in message
    return message


def test_load_says_in_one_line_what_a_file_is_not(tmp_path):
    text = tmp_path / "notes.txt"
    text.write_text("hello world\n")
    assert (
        refusal(text)
        == f"resume={str(text)!r} is not a readable checkpoint: not a torch checkpoint file"
    )
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    assert refusal(junk).endswith("is not a readable checkpoint: not a torch checkpoint file")
    pickled = tmp_path / "object.pkl"  # a plain pickle, not torch.save's layout
    pickled.write_bytes(pickle.dumps(NotPlainData()))
    assert refusal(pickled).endswith(": not a torch checkpoint file")
    for legacy in (False, True):  # torch.save's zip layout and its older pickle stream
        code = tmp_path / f"object_{legacy}.pt"
        torch.save(NotPlainData(), code, _use_new_zipfile_serialization=not legacy)
        assert refusal(code).endswith(
            "is not a readable checkpoint: a torch file that holds objects other than tensors "
            "and plain containers, refused: a checkpoint must never run code on load"
        )
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(2)}, other)
    assert refusal(other).endswith(
        "a torch file, but not an afor_trl checkpoint: no 'format_version' entry"
    )
    listed = tmp_path / "listed.pt"
    torch.save([torch.zeros(2)], listed)
    assert refusal(listed).endswith("not an afor_trl checkpoint: it holds a list")
    newer = tmp_path / "newer.pt"
    torch.save({"format_version": FORMAT_VERSION + 1}, newer)
    assert f"format_version {FORMAT_VERSION + 1}, which this version does not read" in refusal(
        newer
    )
    older = tmp_path / "older.pt"  # format 1: the networks' earlier layout, still read
    torch.save({"format_version": 1, "iteration": 3}, older)
    assert load_checkpoint(older, "cpu")["iteration"] == 3


def test_the_message_names_the_key_that_gave_the_file(tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"junk")
    # load_checkpoint reads resume=, load_policy (evaluate, experiments, export) checkpoint=.
    assert refusal(junk).startswith(f"resume={str(junk)!r} is not")
    assert refusal(junk, policy=True).startswith(f"checkpoint={str(junk)!r} is not")
    assert refusal(junk, key="best").startswith(f"best={str(junk)!r} is not")
    no_policy = tmp_path / "no_policy.pt"
    save_checkpoint({"format_version": FORMAT_VERSION, "config": {}}, no_policy)
    assert refusal(no_policy, policy=True).startswith(
        f"checkpoint={str(no_policy)!r} holds no policy: an afor_trl checkpoint without "
        "['observation_dim', 'iteration', 'frames', 'actor', 'critic']"
    )


def test_check_compatible_names_every_difference():
    config = {"n_robots": 5, "algo": {"name": "afor", "reward": {"alpha": 0.5}}, "logger": "csv"}
    state = {"config": config, "observation_dim": 11}
    check_compatible(state, {**config, "logger": "none", "device": "cuda"}, 11, "ck.pt")
    ours = {"n_robots": 7, "algo": {"name": "bl", "reward": {"alpha": 1.0}}, "logger": "csv"}
    with pytest.raises(ConfigError) as info:
        check_compatible(state, ours, 13, "ck.pt")
    message = str(info.value)
    for difference in (
        "n_robots: checkpoint 5, this run 7",
        "algo.name: checkpoint 'afor', this run 'bl'",
        "algo.reward.alpha: checkpoint 0.5, this run 1.0",
        "observation size: checkpoint 11, this run 13",
    ):
        assert difference in message
    assert "logger" not in message
    # The overrides that give this run the checkpoint's values, also for changed defaults.
    assert "here: algo.name=afor algo.reward.alpha=0.5 n_robots=5)" in message


def test_an_older_run_resumes_under_the_rules_it_was_trained_with():
    """A checkpoint written before selection and the wall margin changed stores neither
    train.selection nor gap_target=null: the message names both overrides."""
    old = {"train": {"epochs": 4}, "algo": {"reward": {"gap_target": 0.1}}}
    ours = {
        "train": {"epochs": 4, "selection": "formation"},
        "algo": {"reward": {"gap_target": None}},
    }
    with pytest.raises(ConfigError, match="here: algo.reward.gap_target=0.1 train.selection=sr"):
        check_compatible({"config": old, "observation_dim": 3}, ours, 3, "ck.pt")
