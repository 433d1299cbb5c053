"""The README's Python examples run as written."""

import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_examples_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the examples write episode.gif
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    assert len(blocks) >= 4
    namespace: dict = {}
    for block in blocks:
        exec(compile(block, str(README), "exec"), namespace)
    assert (tmp_path / "episode.gif").stat().st_size > 0
    assert tuple(namespace["td"]["agents", "state_value"].shape) == (8, 10, 5, 1)


def test_the_readme_builds_the_user_corridor_of_the_generalisation_test(tmp_path, monkeypatch):
    import torch

    from afor_trl.evaluation import user_corridor

    monkeypatch.chdir(tmp_path)
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    namespace: dict = {}
    for block in blocks:
        exec(compile(block, str(README), "exec"), namespace)
        if "mine" in namespace:
            break
    assert torch.equal(namespace["mine"].walls, user_corridor().walls)
