"""Corridors and formations from YAML or JSON files, for training and evaluation.

A corridor file (``corridor=file corridor.path=PATH`` in training, ``corridor=PATH`` in
``afor_trl.evaluate``)::

    centreline: [[0, -2], [0, -0.5], [0.4, 0.5], [0, 2]]  # m, travel from first to last
    widths: [1.8, 1.0, 1.0, 1.8]  # free width at each point (or one number); repeat a point
                                  # with a new width for a step
    world: [-3, 3, -4, 4]  # optional: x0, x1, y0, y1; default: the centreline's box + 2 m

A formation file (``formation=file formation.path=PATH``; ``formation=PATH`` in evaluation)::

    offsets: [[0, 0.4], [-0.35, -0.2], [0.35, -0.2]]  # m, team frame (travel along +y),
                                                       # one row per robot; centred on load

(L&F leads with the foremost slot of a file's formation.)

A file's team size is its number of offsets: ``n_robots`` must match.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf
from torch import Tensor

from envs import Corridor, formation_offsets

__all__ = [
    "FILE",
    "FileSpecError",
    "is_file_spec",
    "load_corridor_file",
    "load_formation_file",
]

FILE = "file"  # corridor.name / formation.name of a file-defined corridor or formation
SUFFIXES = (".yaml", ".yml", ".json")


class FileSpecError(ValueError):
    """A corridor or formation file that cannot be read or built; the message names the file
    and the problem."""


def is_file_spec(value: Any) -> bool:
    """Whether ``value`` names a corridor or formation file (by its suffix)."""
    return isinstance(value, str) and Path(value).suffix.lower() in SUFFIXES


def _read(path: str | Path, what: str, keys: set[str], optional: set[str]) -> dict:
    path = Path(path)
    if not path.is_file():
        raise FileSpecError(f"{what} file {str(path)!r}: no such file")
    try:
        spec = OmegaConf.to_container(OmegaConf.load(path))
    except Exception as err:  # noqa: BLE001 - yaml and json parse errors alike
        raise FileSpecError(f"{what} file {str(path)!r} is not YAML or JSON: {err}") from None
    if not isinstance(spec, dict) or not keys <= spec.keys():
        raise FileSpecError(f"{what} file {str(path)!r} needs the keys {sorted(keys)}")
    unknown = spec.keys() - keys - optional
    if unknown:
        raise FileSpecError(
            f"{what} file {str(path)!r}: unknown keys {sorted(unknown)} "
            f"(allowed: {sorted(keys | optional)})"
        )
    return spec


def load_corridor_file(path: str | Path) -> Corridor:
    """The corridor of a corridor file (module docstring).

    Raises:
        FileSpecError: no such file, a missing or unknown key, or values the corridor cannot
            be built from (the message names which).
    """
    spec = _read(path, "corridor", {"centreline", "widths"}, {"world"})
    try:
        centreline = torch.tensor(spec["centreline"], dtype=torch.float32)
        widths = torch.tensor(spec["widths"], dtype=torch.float32)
        if centreline.dim() != 2 or centreline.shape[-1] != 2:
            raise ValueError(
                f"centreline must be a list of [x, y], got shape {tuple(centreline.shape)}"
            )
        if "world" in spec:
            world = tuple(float(v) for v in spec["world"])
        else:
            lo, hi = centreline.min(0).values - 2.0, centreline.max(0).values + 2.0
            world = (lo[0].item(), hi[0].item(), lo[1].item(), hi[1].item())
        if len(world) != 4:
            raise ValueError(f"world must be [x0, x1, y0, y1], got {list(world)}")
        return Corridor.from_centreline(centreline, widths, world=world)
    except (ValueError, TypeError, RuntimeError) as err:
        raise FileSpecError(f"corridor file {str(path)!r}: {err}") from None


def load_formation_file(path: str | Path) -> Tensor:
    """The template ``[n, 2]`` (centred) of a formation file.

    Raises:
        FileSpecError: no such file, a missing or unknown key, fewer than two robots, or
            non-finite or coinciding offsets.
    """
    spec = _read(path, "formation", {"offsets"}, set())
    try:
        offsets = torch.tensor(spec["offsets"], dtype=torch.float32)
        if offsets.dim() != 2 or offsets.shape[-1] != 2 or offsets.shape[0] < 2:
            raise ValueError(
                f"offsets must be two or more [x, y] rows, got shape {tuple(offsets.shape)}"
            )
        offsets = formation_offsets(offsets, offsets.shape[0])
        gaps = torch.cdist(offsets, offsets) + torch.eye(len(offsets)) * 1e9
        if gaps.min() <= 0:
            raise ValueError("two robots share an offset")
        return offsets
    except (ValueError, TypeError, RuntimeError) as err:
        raise FileSpecError(f"formation file {str(path)!r}: {err}") from None
