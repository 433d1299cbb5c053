"""Corridors and formations from files (``afor_trl.files``), in training and evaluation."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from afor_trl.config import ConfigError, compose_config, validate
from afor_trl.evaluate import EvaluateConfig
from afor_trl.evaluate import run as evaluate_run
from afor_trl.evaluation import make_env
from afor_trl.files import FileSpecError, is_file_spec, load_corridor_file, load_formation_file
from afor_trl.train import train

REPO = Path(__file__).resolve().parent.parent
POLICY = REPO / "checkpoints" / "no_layer" / "afor_wedge_n3-5-7-9_random_s0.pt"
CORRIDOR = "centreline: [[0, -2], [0, -0.5], [0.4, 0.5], [0, 2]]\nwidths: [2.0, 1.1, 1.1, 2.0]\n"
DIAMOND = "offsets: [[0, 0.4], [-0.35, -0.2], [0.35, -0.2], [0, -0.6]]\n"


@pytest.fixture
def files(tmp_path):
    corridor, formation = tmp_path / "corridor.yaml", tmp_path / "diamond.json"
    corridor.write_text(CORRIDOR)
    formation.write_text(
        json.dumps({"offsets": [[0, 0.4], [-0.35, -0.2], [0.35, -0.2], [0, -0.6]]})
    )
    return corridor, formation


def test_files_load_as_corridors_and_centred_formations(files):
    corridor, formation = files
    c = load_corridor_file(corridor)
    assert c.centreline.shape == (1, 4, 2) and c.widths[0].tolist() == pytest.approx(
        [2.0, 1.1, 1.1, 2.0]
    )
    assert c.world[0].tolist() == pytest.approx([-2.0, 2.4, -4.0, 4.0])  # the box + 2 m
    offsets = load_formation_file(formation)
    assert offsets.shape == (4, 2) and offsets.mean(0).abs().max() < 1e-6
    assert is_file_spec("a/b.yaml") and is_file_spec("c.JSON") and not is_file_spec("wedge")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("centreline: [[0, -2], [0, 2]]\n", "needs the keys"),
        (CORRIDOR + "colour: red\n", "unknown keys \\['colour'\\]"),
        ("centreline: [[0, -2], [0, 2]]\nwidths: [1, 2, 3]\n", "widths must be"),
        ("centreline: [[0, -2], [0, 2]]\nwidths: -1\n", "positive"),
        ("centreline: [0, 1, 2]\nwidths: 1\n", "list of \\[x, y\\]"),
        (CORRIDOR + "world: [0, 1]\n", "world must be"),
        ("centreline: [[0, -2], [0, 2]\n", "not YAML or JSON"),
    ],
)
def test_bad_corridor_files_are_refused_with_the_reason(tmp_path, text, message):
    path = tmp_path / "c.yaml"
    path.write_text(text)
    with pytest.raises(FileSpecError, match=message):
        load_corridor_file(path)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("offsets: [[0, 0]]\n", "two or more"),
        ("offsets: [[0, 0], [0, 0], [1, 0]]\n", "share an offset"),
        ("offsets: [[0, 0], [1, .nan]]\n", "finite"),
        (DIAMOND + "leader: 0\n", "unknown keys"),
        ("spacing: 0.5\n", "needs the keys"),
    ],
)
def test_bad_formation_files_are_refused_with_the_reason(tmp_path, text, message):
    path = tmp_path / "f.yaml"
    path.write_text(text)
    with pytest.raises(FileSpecError, match=message):
        load_formation_file(path)
    with pytest.raises(FileSpecError, match="no such file"):
        load_formation_file(tmp_path / "absent.yaml")


def test_the_config_validates_file_keys(files):
    corridor, formation = files
    with pytest.raises(ConfigError, match="name=file needs path"):
        validate(compose_config(["corridor=file"]))
    with pytest.raises(ConfigError, match="path is for name=file only"):
        validate(compose_config([f"+corridor.path={corridor}"]))
    with pytest.raises(ConfigError, match="4 robots: n_robots must be 4"):
        validate(compose_config(["formation=file", f"formation.path={formation}", "n_robots=5"]))
    with pytest.raises(ConfigError, match="unknown keys"):
        bad = corridor.with_name("bad.yaml")
        bad.write_text(CORRIDOR + "extra: 1\n")
        validate(compose_config(["corridor=file", f"corridor.path={bad}"]))
    config = validate(
        compose_config(
            [
                "corridor=file",
                f"corridor.path={corridor}",
                "formation=file",
                f"formation.path={formation}",
                "n_robots=4",
            ]
        )
    )
    env = make_env(config, 2, 0)
    assert torch.allclose(env.sim.offsets, load_formation_file(formation))
    assert torch.equal(env.sim.corridor.centreline[0], load_corridor_file(corridor).centreline[0])


def test_training_on_file_corridors_and_formations(files, tmp_path):
    corridor, formation = files
    overrides = [
        "train=smoke",
        "env.max_steps=30",
        "corridor=file",
        f"corridor.path={corridor}",
        "formation=file",
        f"formation.path={formation}",
        "n_robots=4",
    ]
    train(compose_config(overrides), tmp_path / "run")
    cells = json.loads((tmp_path / "run" / "test_metrics.json").read_text())
    # Tested on every preset and held-out random corridors, never on its own corridor.
    expected = {"random", "narrowing", "bridge", "curved", "user", "zigzag"}
    assert {c["corridor"] for c in cells} == expected
    assert {(c["formation"], c["n_robots"]) for c in cells} == {("file", 4)}
    # A corridor file the team does not fit in: a clear error before training.
    thin = tmp_path / "thin.yaml"
    thin.write_text("centreline: [[0, -2], [0, 2]]\nwidths: 0.2\n")
    with pytest.raises(ConfigError, match="cannot build the run's envs"):
        train(compose_config([*overrides[:3], f"corridor.path={thin}"]), tmp_path / "thin")


def test_evaluation_on_a_formation_file(files, tmp_path):
    corridor, formation = files
    row = evaluate_run(
        EvaluateConfig(
            checkpoint=str(POLICY),
            formation=str(formation),
            corridor=str(corridor),
            episodes=2,
            plots=False,
        ),
        tmp_path / "a",
    )
    assert row["n_robots"] == 4 and row["formation"] == str(formation)
    row = evaluate_run(
        EvaluateConfig(algo="lf", formation=str(formation), episodes=2, plots=False), tmp_path / "b"
    )
    assert row["n_robots"] == 4 and row["method"] == "lf"
    with pytest.raises(ConfigError, match="has 4 robots, not 6"):
        evaluate_run(
            EvaluateConfig(
                checkpoint=str(POLICY), formation=str(formation), n_robots=6, episodes=2
            ),
            tmp_path / "c",
        )
    with pytest.raises(FileSpecError, match="no such file"):
        EvaluateConfig(algo="lf", formation=str(tmp_path / "absent.yaml"))
