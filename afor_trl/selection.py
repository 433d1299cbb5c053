"""Which validation ``best_checkpoint.pt`` keeps: a checkpoint must first succeed, then wins on
formation integrity and smoothness.

Every ``train.eval_every`` iterations the deterministic policy runs the validation episodes
(:func:`afor_trl.tasks.validate_policy`), which report SR, team success, CFI at every δ, shape
integrity ε, acceleration and lateral reversals (docs/definitions.md §6). With
``train.selection="formation"`` (the default) a validation ranks by :func:`selection_score`:

1. checkpoints whose validation SR reaches ``train.select_min_sr`` rank above all others;
2. among those, the higher :func:`formation_score` wins;
3. among the others, the higher SR wins, then the formation score.

``train.selection="sr"`` is the rule of policies trained before this one existed: SR, then team
success, then the lower formation error.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from afor_trl.metrics import CFI_DELTAS

__all__ = [
    "ACCEL_WEIGHT",
    "REVERSAL_WEIGHT",
    "SELECTIONS",
    "formation_score",
    "selection_score",
]

SELECTIONS = ("formation", "sr")
ACCEL_WEIGHT = 0.1  # per m/s² of mean acceleration (a_max = 1 m/s²)
REVERSAL_WEIGHT = 0.1  # per lateral velocity reversal per robot-second


def _value(row: Mapping[str, float], key: str) -> float:
    value = row.get(key, math.nan)
    return -math.inf if value is None or math.isnan(value) else float(value)


def formation_score(row: Mapping[str, float], prefix: str = "eval/") -> float:
    """The mean CFI over the four δ of docs/definitions.md §6 (in [0, 1]) less
    :data:`ACCEL_WEIGHT` × the mean acceleration (m/s²) and :data:`REVERSAL_WEIGHT` × the
    lateral reversals (per robot-second): integrity first, smoothness breaking near-ties (an
    acceleration of 0.3 m/s² costs as much as 3 points of CFI). ``-inf`` for a row without
    them (a validation of an older run)."""
    cfi = [_value(row, f"{prefix}cfi/{d:g}") for d in CFI_DELTAS]
    accel, reversals = _value(row, f"{prefix}osc_accel"), _value(row, f"{prefix}osc_reversals")
    if not all(math.isfinite(v) for v in (*cfi, accel, reversals)):
        return -math.inf
    return sum(cfi) / len(cfi) - ACCEL_WEIGHT * accel - REVERSAL_WEIGHT * reversals


def selection_score(
    row: Mapping[str, float], selection: str = "formation", min_sr: float = 0.98
) -> tuple[float, float, float]:
    """How a validation row (``eval/*`` metrics) ranks, higher is better (see the module
    docstring): ``(passed, primary, secondary)``, compared in that order."""
    sr = _value(row, "eval/sr")
    if selection == "sr":
        error = row.get("eval/formation_error", math.nan)
        error = math.inf if error is None or math.isnan(error) else float(error)
        return (sr, _value(row, "eval/team_success"), -error)
    if selection != "formation":
        raise ValueError(f"selection must be one of {list(SELECTIONS)}, got {selection!r}")
    score = formation_score(row)
    if sr >= min_sr:
        return (1.0, score, sr)
    return (0.0, sr, score)
