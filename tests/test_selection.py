"""Which validation ``best_checkpoint.pt`` keeps (``afor_trl.selection``): a checkpoint must
first reach the SR bar, then wins on formation integrity and smoothness."""

from __future__ import annotations

import math

import pytest

from afor_trl.config import ConfigError, compose_config, validate
from afor_trl.selection import formation_score, selection_score


def row(sr, cfi=(0.9, 0.8, 0.6, 0.4), accel=0.5, reversals=0.3, team=None, error=0.1):
    r = {
        "eval/sr": sr,
        "eval/team_success": sr if team is None else team,
        "eval/formation_error": error,
        "eval/osc_accel": accel,
        "eval/osc_reversals": reversals,
    }
    r.update({f"eval/cfi/{d}": v for d, v in zip(("0.5", "0.3", "0.1", "0.03"), cfi, strict=True)})
    return r


def best(rows, **kw):
    return max(range(len(rows)), key=lambda k: selection_score(rows[k], **kw))


def test_the_formation_score_is_mean_cfi_less_smoothness_costs():
    r = row(1.0, cfi=(0.9, 0.8, 0.6, 0.5), accel=0.4, reversals=0.2)
    assert formation_score(r) == pytest.approx(0.7 - 0.1 * 0.4 - 0.1 * 0.2)
    # A validation of an older run, without the formation metrics, ranks below any other.
    assert formation_score({"eval/sr": 1.0}) == -math.inf


def test_a_checkpoint_must_succeed_first_then_wins_on_the_formation():
    rows = [
        row(1.00, cfi=(0.85, 0.7, 0.5, 0.3)),  # succeeds, poorer formation
        row(0.98, cfi=(0.95, 0.9, 0.8, 0.6)),  # succeeds (at the bar), better formation
        row(0.97, cfi=(0.99, 0.99, 0.99, 0.99)),  # the best formation, below the bar
    ]
    assert best(rows) == 1
    assert best(rows, min_sr=0.995) == 0  # only the first reaches this bar
    assert best(rows, selection="sr") == 0  # the older rule: SR first


def test_smoothness_breaks_a_tie_in_integrity():
    rows = [row(1.0, accel=0.8, reversals=0.5), row(1.0, accel=0.3, reversals=0.1)]
    assert best(rows) == 1


def test_below_the_bar_the_higher_sr_wins_then_the_formation():
    rows = [row(0.5, cfi=(0.99,) * 4), row(0.6, cfi=(0.5,) * 4), row(0.6, cfi=(0.7,) * 4)]
    assert best(rows) == 2


def test_the_sr_rule_ranks_team_success_then_the_formation_error():
    rows = [row(0.9, team=0.5, error=0.1), row(0.9, team=0.6, error=0.3), row(0.9, team=0.6)]
    assert best(rows, selection="sr") == 2


def test_selection_is_checked_naming_the_key():
    with pytest.raises(ConfigError, match="selection must be one of"):
        validate(compose_config(["train.selection=cfi"]))
    with pytest.raises(ConfigError, match="select_min_sr"):
        validate(compose_config(["train.select_min_sr=1.5"]))
    with pytest.raises(ValueError, match="selection must be one of"):
        selection_score(row(1.0), selection="cfi")
