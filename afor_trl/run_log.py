"""What a training run records in its directory: ``metrics.csv`` (one row per iteration), an
optional stream to TorchRL's TensorBoard, Weights & Biases or MLflow logger, and
``learning_curve.png``. (``metrics.csv`` stays one table written here: TorchRL's
``CSVLogger`` writes one file per metric.)

Every logged number has one name, the same in the CSV header, in TensorBoard and in the code
(:data:`METRICS`); a reader can search for it.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from afor_trl.config import LoggerKind, LoggerOptions
from afor_trl.metrics import CFI_DELTAS
from afor_trl.plots import plot_learning_curve
from envs import REWARD_TERMS

__all__ = ["METRICS", "RunLog", "make_stream_logger"]

METRICS = (
    "iteration",
    "frames",
    "time/iteration_s",
    "time/fps",  # frames per second of the whole iteration (collection, GAE, updates)
    "time/elapsed_s",  # wall-clock since the run started, evaluations included
    "optim/lr",
    "train/reward",  # mean per robot and step
    *(f"train/term/{term}" for term in REWARD_TERMS),  # unweighted, mean per robot and step
    "train/episodes",  # episodes that ended in the batch
    "train/sr",
    "train/team_success",
    "train/difficulty",  # corridor=random's difficulty under train.curriculum
    "loss/objective",
    "loss/critic",
    "loss/entropy",
    "loss/imitation",  # train.teacher's term, weighted (0 without a teacher)
    "policy/entropy",
    "policy/kl_approx",
    "policy/clip_fraction",
    "value/explained_variance",
    "optim/grad_norm",
    "optim/updates",  # minibatch steps taken (fewer than epochs × minibatches on a KL stop)
    "eval/sr",
    "eval/team_success",
    "eval/formation_error",  # m, mean over pairs and steps
    "eval/episode_steps",
    *(f"eval/cfi/{d:g}" for d in CFI_DELTAS),  # in [0, 1]
    "eval/shape",  # shape integrity ε in [0, 1]
    "eval/osc_accel",  # m/s², mean over robots and steps
    "eval/osc_reversals",  # lateral velocity reversals per robot-second
    "eval/formation_score",  # afor_trl.selection.formation_score
)
METRICS_FILE = "metrics.csv"
TEST_METRICS_NAME = "test_metrics.json"  # a run's end-of-run test of best_checkpoint.pt
LEARNING_CURVE_FILE = "learning_curve.png"


class RunLog:
    """Writes the metrics of a run and keeps them in :attr:`history` (saved in checkpoints).

    Args:
        run_dir: the run's directory.
        kind: which files to write, see :class:`~afor_trl.config.LoggerKind`.
        history: rows already logged by the run this one resumes; written first.
        extra_metrics: columns after :data:`METRICS`, e.g. a multi-task run's per-task
            validation SR ``eval/sr/<formation>_n<size>``.
    """

    def __init__(
        self,
        run_dir: Path,
        kind: LoggerKind,
        history: list[dict[str, float]],
        options: LoggerOptions,
        extra_metrics: Sequence[str] = (),
        hparams: dict[str, Any] | None = None,
    ) -> None:
        self.run_dir = run_dir
        self.kind = kind
        self.history: list[dict[str, float]] = []
        self._file = self._csv = self._stream = None
        if kind is not LoggerKind.none:
            self._file = open(run_dir / METRICS_FILE, "w", newline="")
            fields = [*METRICS, *extra_metrics]
            # Columns an older run logged and this version no longer does (e.g. eval/return).
            fields += [k for k in dict.fromkeys(k for r in history for k in r) if k not in fields]
            self._csv = csv.DictWriter(self._file, fieldnames=fields, restval="")
            self._csv.writeheader()
        self._stream = make_stream_logger(kind, run_dir, options)
        if self._stream is not None and hparams:
            self._stream.log_hparams(_flat(hparams))
        for row in history:
            self.log(row)

    def log(self, row: dict[str, float]) -> None:
        """Records one iteration; ``row`` has ``iteration``, ``frames`` and any of
        :data:`METRICS` (others raise ``ValueError``)."""
        self.history.append(dict(row))
        if self._csv is not None:
            self._csv.writerow(row)
            self._file.flush()
        if self._stream is not None:
            for name, value in row.items():
                if name not in ("iteration", "frames") and not math.isnan(value):
                    self._stream.log_scalar(name, value, step=int(row["frames"]))

    def plot(self) -> Path:
        """Draws ``learning_curve.png`` from :attr:`history`; returns its path."""
        path = self.run_dir / LEARNING_CURVE_FILE
        plot_learning_curve(self.history, path)
        return path

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
        if self.kind is LoggerKind.wandb:
            import wandb

            wandb.finish()
        elif self.kind is LoggerKind.mlflow:
            import mlflow

            mlflow.end_run()


def make_stream_logger(kind: LoggerKind, run_dir: Path, options: LoggerOptions):
    """TorchRL's logger for ``kind`` (``torchrl.record.loggers``), writing under ``run_dir``
    unless ``options`` send it elsewhere; ``None`` for ``csv`` and ``none``."""
    name = options.name or run_dir.name
    if kind is LoggerKind.tensorboard:
        from torchrl.record.loggers import TensorboardLogger

        return TensorboardLogger(exp_name="tensorboard", log_dir=str(run_dir))
    if kind is LoggerKind.wandb:
        from torchrl.record.loggers import WandbLogger

        return WandbLogger(
            exp_name=name, offline=options.offline, save_dir=str(run_dir), project=options.project
        )
    if kind is LoggerKind.mlflow:
        from torchrl.record.loggers import MLFlowLogger

        # MLflow >= 3.10 stores runs in a database, not in plain files.
        uri = options.tracking_uri or f"sqlite:///{(run_dir / 'mlflow.db').resolve()}"
        artifacts = None if options.tracking_uri else str((run_dir / "mlartifacts").resolve())
        return MLFlowLogger(exp_name=name, tracking_uri=uri, artifact_location=artifacts)
    return None


def _flat(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"train.lr": 3e-4, ...}``: nested config values as loggers' hyperparameters."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            flat.update(_flat(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = (
                value if isinstance(value, int | float | str | bool) else str(value)
            )
    return flat
