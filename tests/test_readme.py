"""The README's Python examples run as written, and the user's guide names only files that
exist."""

import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
# The user's guide: the README and the reference pages it links (docs/design_notes.md, a record
# of what was tried, may name reports that are gone).
DOCS = ("definitions", "implementation", "metrics", "deployment")
GUIDE = (README, *(ROOT / "docs" / f"{name}.md" for name in DOCS))
# A repository path named in the text, e.g. `docs/metrics.md` or checkpoints/default/.
REPO_PATH = re.compile(
    r"(?<![\w./<-])((?:afor_trl|benchmarks|checkpoints|conf|docs|envs|notebooks|results|tests)"
    r"/[\w./-]*\w)(?![\w<>*])"
)
LINK = re.compile(r"\]\(([^)#\s]*)(?:#([^)\s]*))?\)")  # a markdown link: (target, anchor)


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


def _anchors(page: Path) -> set[str]:
    """GitHub's anchors of a page's headings: lower case, punctuation dropped, spaces to '-'."""
    headings = re.findall(r"^#+ (.+)$", page.read_text(), re.M)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-") for h in headings}


def test_the_guide_names_only_files_and_sections_that_exist():
    missing = []
    for page in GUIDE:
        text = page.read_text()
        missing += [f"{page.name}: {p}" for p in REPO_PATH.findall(text) if not (ROOT / p).exists()]
        for target, anchor in LINK.findall(text):
            if "://" in target:
                continue
            linked = page.parent / target if target else page
            if not linked.exists():
                missing.append(f"{page.name}: ({target})")
            elif anchor and linked.suffix == ".md" and anchor not in _anchors(linked):
                missing.append(f"{page.name}: ({target}#{anchor})")
    assert not missing, missing
