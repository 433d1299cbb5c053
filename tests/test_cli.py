"""Tests for ``python -m afor_trl.train`` as a user runs it: end to end, a bad value, Ctrl-C
and SIGTERM (preemption), and a local sweep side by side. Each test starts a fresh process."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf
from test_train import SMOKE, read_metrics

REPO = Path(__file__).resolve().parent.parent


def cli(*overrides: str) -> list[str]:
    return [sys.executable, "-m", "afor_trl.train", *overrides]


def cli_env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(REPO), "HYDRA_FULL_ERROR": "0"}


def run_cli(cwd: Path, *overrides: str, timeout: int = 120) -> subprocess.CompletedProcess:
    """``python -m afor_trl.train *overrides`` in ``cwd``, its output captured."""
    return subprocess.run(
        cli(*overrides), cwd=cwd, env=cli_env(), capture_output=True, text=True, timeout=timeout
    )


def test_cli_runs_end_to_end(tmp_path):
    run_dir = tmp_path / "run"
    overrides = [*SMOKE, "env.max_steps=20", "formation=circle", "n_robots=4"]
    done = run_cli(tmp_path, *overrides, f"hydra.run.dir={run_dir}")
    assert done.returncode == 0, done.stderr[-3000:]
    assert [r["frames"] for r in read_metrics(run_dir)] == ["400", "800"]
    resolved = OmegaConf.load(run_dir / ".hydra" / "config.yaml")
    assert (resolved.n_robots, resolved.formation.name, resolved.env.max_steps) == (4, "circle", 20)
    assert (run_dir / "checkpoint.pt").exists() and (run_dir / "learning_curve.png").exists()


def test_cli_bad_value_exits_with_its_message(tmp_path):
    done = run_cli(tmp_path, "train.lr=-1", f"hydra.run.dir={tmp_path / 'run'}")
    assert done.returncode == 2
    assert "invalid config train: lr must be > 0, got -1.0" in done.stdout + done.stderr
    assert "Traceback" not in done.stderr


def signal_after_two_iterations(
    command: list[str], cwd: Path, run_dir: Path, signum: int
) -> tuple[int, str, str]:
    """Runs ``command``, sends it ``signum`` once two iterations are logged, and returns its
    exit status, stdout and stderr."""
    proc = subprocess.Popen(
        command, cwd=cwd, env=cli_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            if (run_dir / "metrics.csv").exists() and len(read_metrics(run_dir)) >= 2:
                break
            time.sleep(0.2)
        proc.send_signal(signum)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        proc.kill()
    return proc.returncode, stdout, stderr


def test_cli_ctrl_c_writes_a_usable_checkpoint(tmp_path):
    run_dir = tmp_path / "run"
    overrides = [*SMOKE, "train.total_frames=400000", "train.checkpoint_every=100000"]
    command = cli(*overrides, "train.eval_every=0", f"hydra.run.dir={run_dir}")
    returncode, _, stderr = signal_after_two_iterations(command, tmp_path, run_dir, signal.SIGINT)
    assert returncode == 130, stderr[-3000:]
    assert "Traceback" not in stderr
    state = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    # The iteration under way when the signal came, finished and saved with every logged row.
    assert state["iteration"] == len(read_metrics(run_dir)) >= 2
    assert state["frames"] == 400 * state["iteration"]
    assert len(state["history"]) == state["iteration"]
    assert f"resume={run_dir / 'checkpoint.pt'}" in stderr + (run_dir / "train.log").read_text()


def test_cli_sigterm_checkpoints_and_the_same_command_goes_on(tmp_path):
    """What a cluster does at preemption: SIGTERM, then (requeued) the same command again."""
    run_dir = tmp_path / "run"
    overrides = [*SMOKE, "train.total_frames=6000", "train.checkpoint_every=1000"]
    command = cli(
        *overrides, "train.eval_every=0", "train.test_episodes=0", f"hydra.run.dir={run_dir}"
    )
    returncode, stdout, stderr = signal_after_two_iterations(
        command, tmp_path, run_dir, signal.SIGTERM
    )
    assert returncode == 143, stderr[-3000:]
    logged = stdout + stderr + (run_dir / "train.log").read_text()
    assert "SIGTERM: stopping after this iteration" in logged and "Traceback" not in stderr
    state = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    stopped_at = state["iteration"]
    assert 2 <= stopped_at < 15 and stopped_at == len(read_metrics(run_dir))
    # The requeued job: the same command, nothing added; it finds its checkpoint and goes on.
    again = subprocess.run(
        command, cwd=tmp_path, env=cli_env(), capture_output=True, text=True, timeout=120
    )
    assert again.returncode == 0, again.stderr[-3000:]
    logged = again.stdout + again.stderr + (run_dir / "train.log").read_text()
    assert f"resumed {run_dir / 'checkpoint.pt'} at iteration {stopped_at}" in logged
    assert [int(r["iteration"]) for r in read_metrics(run_dir)] == list(range(1, 16))
    assert torch.load(run_dir / "checkpoint.pt", weights_only=True)["iteration"] == 15


def test_cli_sweeps_over_team_size_lists_side_by_side_with_joblib(tmp_path):
    """A local -m sweep runs its jobs side by side (Hydra's joblib launcher), one torch thread
    each by default, and list values (a run over several team sizes) sweep like any other."""
    sweep_dir = tmp_path / "sweep"
    overrides = [*SMOKE, "env.max_steps=20", "train.total_frames=400", "train.test_episodes=0"]
    done = run_cli(
        tmp_path,
        "-m",
        "hydra/launcher=joblib",
        "hydra.launcher.n_jobs=2",
        *overrides,
        "n_robots=[3,4],5",
        f"hydra.sweep.dir={sweep_dir}",
        timeout=180,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    jobs = sorted(p for p in sweep_dir.iterdir() if p.is_dir())
    assert len(jobs) == 2
    sizes = sorted(str(OmegaConf.load(j / ".hydra" / "config.yaml").n_robots) for j in jobs)
    assert sizes == ["5", "[3, 4]"]
    for job in jobs:
        assert [r["frames"] for r in read_metrics(job)] == ["400"]
